"""The typer application that every command module registers on."""

from __future__ import annotations

import typer
from typer.core import TyperCommand, TyperGroup

from .. import __version__

#: every command and the start of its help (what the root --help lists, up to click's cut: the first
#: sentence or about 100 characters), so that listing them imports no command module; in the order
#: --help shows them (tests/test_cli_conventions.py checks it against each command's own help)
COMMAND_SUMMARIES = {
    "simulate": "Simulate a flight of a velocity-controlled multirotor carrying a suspended payload.",
    "ingest": "Turn a flight log into the canonical flight table on a uniform time grid (time on the autopilot clock).",
    "smooth": "Smooth the states (loess: local quadratic, tricube weights) and the acceleration-setpoint input (gaussian,",
    "estimate-mass": "Payload mass [kg] from the extra hover thrust by recursive least squares (thesis sec.",
    "estimate-length": "Cable length [m] from the payload swing: FFT of the free swing (thesis) or an equation-error regression",
    "estimate-swing": "Swing angles [rad] from the vehicle's own signals: the cable force in the horizontal force balance m_q",
    "fit-dmdc": "Fit DMDc with delay coordinates (thesis eqs.",
    "fit-havok": "Fit HAVOK with control (thesis eqs.",
    "predict": "Open-loop rollouts from measured initial conditions (the newest output and the q - 1 before it), driven",
    "search": "Score every combination of delays q, rank p and training length by mean NMAE over equispaced open-loop",
    "export-mpc": "Export a swing-damping linear MPC (condensed QP, OSQP) as a controller file for the onboard runner.",
    "run-controller": "Run the controller onboard: PX4 measurements in, SET_POSITION_TARGET_LOCAL_NED acceleration setpoints",
    "export-shaper": "Export an input shaper: a prefilter of the velocity setpoint in front of the vehicle's own velocity loop.",
    "keygen": "Make an Ed25519 key pair: sign controllers with `export-mpc --sign-key KEY`, load them on the vehicle",
    "report": "Run ingest, estimate-mass, estimate-swing, smooth, estimate-length, search, predict, export-mpc, export-shaper",
}


class LazyCommands(TyperGroup):
    """The root command group: lists every command of COMMAND_SUMMARIES, each as a stub when its
    module is not imported (cli._register imports the one being run, so a stub never runs)."""

    def list_commands(self, ctx) -> list[str]:
        return list(COMMAND_SUMMARIES)

    def get_command(self, ctx, name: str):
        command = super().get_command(ctx, name)
        if command is None and name in COMMAND_SUMMARIES:
            command = TyperCommand(name, help=COMMAND_SUMMARIES[name])
        return command


app = typer.Typer(
    name="payloadctl",
    cls=LazyCommands,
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
