"""`payloadctl smooth`: the thesis's preprocessing smoothers (MATLAB smoothdata semantics)."""

from __future__ import annotations

from pathlib import Path

import typer

from ..errors import DataError
from .errors import UsageError, options
from ..constants import SMOOTHED_INPUTS, SMOOTHED_STATES, SMOOTHERS
from .app import app
from .common import END_OPTION, JSON_OPTION, START_OPTION, emit, output_option, read_table, reads

_METHODS = "|".join(SMOOTHERS)


@app.command("smooth")
def smooth_command(
    table: Path = reads(typer.Argument(..., help="Flight table (.parquet) from `payloadctl ingest`.")),
    output: Path = output_option("Smoothed flight table to write (.parquet).", parquet=True),
    state_method: str = typer.Option("loess", help=f"Smoother for {', '.join(SMOOTHED_STATES)}: {_METHODS}."),
    state_window: int = typer.Option(20, help="State smoothing window [samples] (thesis: 20)."),
    input_method: str = typer.Option("gaussian", help=f"Smoother for {', '.join(SMOOTHED_INPUTS)}: {_METHODS}."),
    input_window: int = typer.Option(8, help="Input smoothing window [samples] (thesis: 6 until 2021-08-27, then 8)."),
    start: float = START_OPTION, end: float = END_OPTION,
    as_json: bool = JSON_OPTION,
) -> None:
    """Smooth the states (loess: local quadratic, tricube weights) and the acceleration-setpoint
    input (gaussian, sigma = window/5) as MATLAB's smoothdata does (thesis sec. 4.6.6).

    Other columns pass through unchanged; method and window go into the table's history."""
    for name, method, window in (("state", state_method, state_window), ("input", input_method, input_window)):
        if method in SMOOTHERS and (window < 1 or (method == "loess" and window < 3) or (method == "sgolay" and window % 2 == 0)):
            raise UsageError(f"--{name}-window {window} does not suit {method} (loess: >= 3, sgolay: odd)")
    from ..smoothing import smooth_flight
    from ..store.flight import write_flight

    flight = read_table(table, start, end)
    for name, window in (("state", state_window), ("input", input_window)):
        if window > len(flight.data):
            raise UsageError(f"--{name}-window {window} is longer than the table ({len(flight.data)} samples)")
    try:
        with options({"state_method": "--state-method", "input_method": "--input-method"}):
            smoothed = smooth_flight(flight, state_method, state_window, input_method, input_window)
    except DataError as exc:
        raise DataError(exc.message, str(table)) from None
    write_flight(output, smoothed)
    params = smoothed.meta["history"][-1]["params"]
    emit({"output": str(output), "samples": len(smoothed.data), **params}, as_json,
         f"smoothed {len(smoothed.data)} samples: states {state_method}/{state_window}, "
         f"inputs {input_method}/{input_window} -> {output}")
