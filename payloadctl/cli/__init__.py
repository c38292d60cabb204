"""The `payloadctl` command line: typer commands only (parse, call, write, report).

Conventions every command follows: `-o/--output` names what it writes; `--json` prints a
machine-readable summary on stdout and nothing else there; human messages and progress go
to stderr; exit 0 on success, 2 on bad usage, 3 on bad or insufficient input data, with a
one-line message naming the file and the problem (a traceback only with `--debug`). Every
path parameter is declared an input or an output (`common.reads`, `common.writes`); before a
command runs, one check refuses (exit 2) an output naming one of its inputs or another output,
through symbolic and hard links too (tests/test_paths.py enumerates every command).
"""

from __future__ import annotations

import functools
import importlib
import inspect
import math
import os
import signal
import sys
import threading
import traceback
import warnings

import typer

from .app import app

#: command -> the module that registers it on `app` when imported
COMMANDS = {
    "simulate": "simulate",
    "ingest": "ingest",
    "smooth": "smooth",
    "estimate-mass": "whitebox",
    "estimate-length": "whitebox",
    "estimate-swing": "swing",
    "fit-dmdc": "fit",
    "fit-havok": "fit",
    "predict": "predict",
    "search": "search",
    "export-mpc": "mpc",
    "export-shaper": "shaping",
    "run-controller": "mpc",
    "keygen": "keys",
    "report": "report",
}


#: the typer release series whose private coercion API `_plain_coercion` was written and tested against
TYPER_COERCION_VERSION = "0.29."


def _plain_coercion() -> None:
    """Let typer skip its pydantic coercion where it would hand the value back as it is: an option
    left unset (None), a str, int or float value of exactly its annotated type (a default) and a
    Path or list of Paths (made Paths, then typer's own path checks). Any other value still goes
    through typer's adapter, built when first needed. Typer builds one pydantic adapter per option
    on every call (28 for `search`, 0.12 s with pydantic's import); the values are the same."""
    if not typer.__version__.startswith(TYPER_COERCION_VERSION):  # other internals: typer's own coercion
        return
    try:
        from typer._coercion import build_runtime_param
        from typer._param_types import coerce_cli_path
        from typer.core import _TyperParameter
    except ImportError:  # another typer: its own coercion
        return
    from pathlib import Path
    from typing import get_args, get_origin

    class Plain:
        full = None  # typer's own, built at the first value it must coerce

        def coerce(self, value, param, ctx):
            descriptor = param.type_descriptor
            annotation, info = descriptor.validation_annotation, descriptor.parameter_info
            multi = param.multiple or param.nargs == -1
            simple = info.parser is None and descriptor.file_annotation is None and not descriptor.is_choice
            if value is None:
                return () if multi else None
            if simple and not multi and annotation in (str, int, float) and type(value) is annotation \
                    and (annotation is str or info.min is info.max is None and not info.clamp):
                return value
            if simple and info.path_type is None:
                if annotation is Path and not multi and isinstance(value, (str, Path)):
                    return coerce_cli_path(Path(value), info, path_type=Path, param=param, ctx=ctx)
                if multi and get_origin(annotation) is list and get_args(annotation) == (Path,) \
                        and isinstance(value, (list, tuple)) and all(isinstance(v, (str, Path)) for v in value):
                    return [coerce_cli_path(Path(v), info, path_type=Path, param=param, ctx=ctx) for v in value]
            if self.full is None:
                self.full = build_runtime_param(param.type_descriptor)
            return self.full.coerce(value, param=param, ctx=ctx)

    def get_runtime_param(self):
        if self._runtime_param is None:
            self._runtime_param = Plain()
        return self._runtime_param

    _TyperParameter.get_runtime_param = get_runtime_param


_plain_coercion()


def _register(argv: list[str]) -> None:
    """Import the module of the command being run, none for the root help or an unknown command
    (app.LazyCommands lists them from its table; importing every command module costs 0.3-1 s)."""
    name = next((a for a in argv if not a.startswith("-")), None)
    _import([COMMANDS[name]] if name in COMMANDS else [])


def register_all() -> None:
    """Import every command module (for tests and tools that inspect all commands)."""
    _import(list(dict.fromkeys(COMMANDS.values())))


def _import(modules: list[str]) -> None:
    for module in modules:
        importlib.import_module(f"{__name__}.{module}")
    for command in app.registered_commands:
        if not getattr(command.callback, "checked", False):
            _bound_options(command.callback)
            command.callback = _checked(command.callback)


def _bound_options(callback) -> None:
    """Move the min=/max= of `callback`'s numeric options into their `bounds`, checked by
    `_checked` after the finiteness check (the parser's own range check would pass a NaN and
    word an infinity as out of range), shown as <int> or <float> with the range after the help."""
    from typer.models import ParameterInfo

    for parameter in inspect.signature(callback).parameters.values():
        info = parameter.default
        if isinstance(info, ParameterInfo) and (info.min is not None or info.max is not None):
            info.bounds = (info.min, info.max)
            info.min = info.max = None
            info.metavar = info.metavar or ("<int>" if "int" in str(parameter.annotation) else "<float>")
            low, high = info.bounds
            shown = (f"{low:g} <= x <= {high:g}" if low is not None and high is not None else
                     f"x >= {low:g}" if low is not None else f"x <= {high:g}")
            info.help = f"{info.help or ''}  [{shown}]"


def _range_text(low, high) -> str:
    """'in [1, 500]', 'at least 0' or 'at most 7200'."""
    if low is not None and high is not None:
        return f"in [{low:g}, {high:g}]"
    return f"at least {low:g}" if low is not None else f"at most {high:g}"


def _checked(callback):
    """`callback` refusing (exit 2), before it runs, a NaN or infinite value of any of its float
    options, a numeric option outside its bounds (`_bound_options`) and an output that names one
    of its inputs or another output (the paths it declares with common.reads and common.writes:
    `check_declared_paths`)."""

    @functools.wraps(callback)
    def checked(**kwargs):
        from .common import check_declared_paths
        from .errors import UsageError

        parameters = inspect.signature(callback).parameters
        for name, value in kwargs.items():
            info = parameters[name].default
            declared = getattr(info, "param_decls", None)
            option = max(declared, key=len) if declared else name.upper()
            if isinstance(value, float) and not math.isfinite(value):
                raise UsageError(f"{option} must be a finite number, got {value}")
            low, high = getattr(info, "bounds", (None, None))
            if value is not None and not isinstance(value, bool) and isinstance(value, (int, float)):
                if low is not None and value < low or high is not None and value > high:
                    raise UsageError(f"{option} must be {_range_text(low, high)}, got {value:g}")
        check_declared_paths(callback, kwargs)
        return callback(**kwargs)

    checked.checked = True
    return checked


def _interrupt(signum, frame) -> None:
    """Signal handler: stop worker processes at once, then unwind (outputs rolled back)."""
    from ..errors import Interrupted
    from ..store.atomic import interrupt

    for sig in INTERRUPTS:  # a second signal while unwinding is ignored
        signal.signal(sig, signal.SIG_IGN)
    if "multiprocessing" in sys.modules:
        import multiprocessing

        for child in multiprocessing.active_children():
            child.terminate()
    interrupt(Interrupted(signum))


#: signals that end a command cleanly: no output, no temporary file, exit 128 + signal number
INTERRUPTS = (signal.SIGINT, signal.SIGTERM, signal.SIGHUP)


def main(argv: list[str] | None = None) -> None:
    """Console-script entry point: run the app in one output transaction and map errors to exit
    codes, with SIGINT, SIGTERM and SIGHUP turned into a clean stop (handlers restored after)."""
    argv = sys.argv[1:] if argv is None else argv
    debug = "--debug" in argv or bool(os.environ.get("PAYLOADCTL_DEBUG"))
    argv = [a for a in argv if a != "--debug"]  # accepted anywhere, before or after the command
    previous = {}
    if threading.current_thread() is threading.main_thread():
        for sig in INTERRUPTS:
            previous[sig] = signal.getsignal(sig)
            if previous[sig] is not signal.SIG_IGN:  # nohup and background jobs keep ignoring
                signal.signal(sig, _interrupt)
    try:
        _run(argv, debug)
    finally:
        for sig, handler in previous.items():
            signal.signal(sig, handler)


def _run(argv: list[str], debug: bool) -> None:
    from ..errors import Interrupted, PayloadctlError
    from ..store.atomic import transaction
    from .common import err_console, printable

    _register(argv)
    try:
        with transaction(), warnings.catch_warnings():
            if not debug:  # numerical warnings (overflow, invalid value) are the library's; its errors say what failed
                warnings.simplefilter("ignore", RuntimeWarning)
            code = app(args=argv, prog_name="payloadctl", standalone_mode=False)
            if isinstance(code, int) and code:  # typer returns a typer.Exit's code here
                raise typer.Exit(code)
    except typer.Exit as exc:
        sys.exit(exc.exit_code)
    except Interrupted as exc:
        err_console.print(f"payloadctl: interrupted by {exc} (no output written)", markup=False, highlight=False)
        sys.exit(128 + exc.signum)
    except typer.Abort:
        err_console.print("payloadctl: aborted")
        sys.exit(130)
    except PayloadctlError as exc:
        if debug:  # the traceback, then the same line and exit code as without --debug
            traceback.print_exc()
        err_console.print(f"payloadctl: error: {printable(exc)}", markup=False, highlight=False, soft_wrap=True)
        sys.exit(exc.exit_code)
    except OSError as exc:  # the system refused a read or write: disk full, read-only, permissions
        if debug:
            traceback.print_exc()
        where = f"{exc.filename}: " if exc.filename else ""
        err_console.print(f"payloadctl: error: {where}{exc.strerror or exc}", markup=False, highlight=False,
                          soft_wrap=True)
        sys.exit(3)
    except KeyboardInterrupt:
        err_console.print("payloadctl: interrupted (no output written)", markup=False, highlight=False)
        sys.exit(130)
    except Exception as exc:
        if hasattr(exc, "show") and hasattr(exc, "exit_code"):  # the CLI parser's own usage errors
            exc.show()
            sys.exit(exc.exit_code)
        # anything else is a bug: say so in one line
        if debug:
            raise
        err_console.print(
            f"payloadctl: internal error: {exc.__class__.__name__}: {printable(exc)} (rerun with --debug for a traceback)",
            markup=False,
            highlight=False,
            soft_wrap=True,
        )
        sys.exit(1)


def run() -> None:
    """Process entry point (console script, `python -m payloadctl`): `main`, then flush the standard
    streams and end the process without the interpreter's teardown, which takes 0.2 s once numba's
    kernels are loaded. Outputs are complete by then (written atomically, files closed)."""
    try:
        main()
        code = 0
    except SystemExit as exc:
        if exc.code is None or isinstance(exc.code, int):
            code = exc.code or 0
        else:
            print(exc.code, file=sys.stderr)
            code = 1
    for stream in (sys.stdout, sys.stderr):
        try:
            stream.flush()
        except (OSError, ValueError):  # a closed pipe: nothing left to say
            pass
    os._exit(code)

