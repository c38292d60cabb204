"""The typer application that every command module registers on."""

from __future__ import annotations

import typer

from .. import __version__

app = typer.Typer(
    name="payloadctl",
    help=(
        "Flight logs of a multirotor carrying a suspended payload in; identified models "
        "and swing-damping MPC controllers out.\n\n"
        "Pipeline: ingest -> smooth -> estimate-mass / estimate-length (white box) and "
        "fit-dmdc / fit-havok / search (black box) -> predict -> export-mpc -> run-controller. "
        "`payloadctl report FLIGHT --profile vehicle.toml` runs them all and writes one page per flight."
    ),
    no_args_is_help=True,
    add_completion=False,
    pretty_exceptions_enable=False,
    rich_markup_mode=None,
    add_help_option=False,  # the root's --help is `_help` below: typer's own builds a pydantic adapter on every call
)


def _version(value: bool) -> None:
    if value:
        typer.echo(f"payloadctl {__version__}")
        raise typer.Exit()


def _help(ctx: typer.Context, value: bool) -> None:
    if value:
        typer.echo(ctx.get_help())
        raise typer.Exit()


@app.callback()
def _root(
    help_: bool = typer.Option(False, "--help", callback=_help, is_eager=True, expose_value=False,
                               help="Show this message and exit."),
    debug: bool = typer.Option(False, "--debug", help="Show a full traceback on errors."),
    version: bool = typer.Option(False, "--version", callback=_version, is_eager=True, help="Print the version and exit."),
) -> None:
    """payloadctl."""
