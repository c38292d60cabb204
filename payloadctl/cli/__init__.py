"""The `payloadctl` command line: typer commands only (parse, call, write, report).

Conventions every command follows: `-o/--output` names what it writes; `--json` prints a
machine-readable summary on stdout and nothing else there; human messages and progress go
to stderr; exit 0 on success, 2 on bad usage, 3 on bad or insufficient input data, with a
one-line message naming the file and the problem (a traceback only with `--debug`).
"""

from __future__ import annotations

import importlib
import os
import sys

import typer

from .app import app

#: command modules; each registers its commands on `app` when imported
COMMAND_MODULES = (
    "simulate",
    "ingest",
    "smooth",
    "whitebox",
    "fit",
    "predict",
    "search",
    "mpc",
)


def _register() -> None:
    for name in COMMAND_MODULES:
        try:
            importlib.import_module(f"{__name__}.{name}")
        except ModuleNotFoundError as exc:
            if exc.name != f"{__name__}.{name}":
                raise


def main(argv: list[str] | None = None) -> None:
    """Console-script entry point: run the app and map errors to exit codes."""
    from ..errors import PayloadctlError
    from .common import err_console

    argv = sys.argv[1:] if argv is None else argv
    debug = "--debug" in argv or bool(os.environ.get("PAYLOADCTL_DEBUG"))
    _register()
    try:
        app(args=argv, prog_name="payloadctl", standalone_mode=False)
    except typer.Exit as exc:
        sys.exit(exc.exit_code)
    except typer.Abort:
        err_console.print("payloadctl: aborted")
        sys.exit(130)
    except PayloadctlError as exc:
        if debug:
            raise
        err_console.print(f"payloadctl: error: {exc}", markup=False, highlight=False, soft_wrap=True)
        sys.exit(exc.exit_code)
    except KeyboardInterrupt:
        sys.exit(130)
    except Exception as exc:
        if hasattr(exc, "show") and hasattr(exc, "exit_code"):  # the CLI parser's own usage errors
            exc.show()
            sys.exit(exc.exit_code)
        # anything else is a bug: say so in one line
        if debug:
            raise
        err_console.print(
            f"payloadctl: internal error: {exc.__class__.__name__}: {exc} (rerun with --debug for a traceback)",
            markup=False,
            highlight=False,
            soft_wrap=True,
        )
        sys.exit(1)
