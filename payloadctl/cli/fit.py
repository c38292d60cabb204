"""`payloadctl fit-dmdc` and `fit-havok`: the thesis's black-box models (sec. 4.4-4.5) into model files."""

from __future__ import annotations

from pathlib import Path

import typer

from ..errors import DataError

from .errors import UsageError, options, window_error
from .app import app
from .common import MOST_DELAYS, END_OPTION, JSON_OPTION, START_OPTION, emit, output_option, parse_list, read_table, reads, warn

TABLE_ARG = reads(typer.Argument(..., help="Smoothed flight table (.parquet) from `payloadctl smooth`."))
DELAYS = typer.Option(..., "--delays", "-q", min=1, max=MOST_DELAYS, help="Delay coordinates q (samples, the current one included).")
RANK = typer.Option(..., "--rank", "-p", min=1, help="SVD truncation rank p.")
TRAIN_SECONDS = typer.Option(None, "--train-seconds", help="Training length in seconds, floor(T / ts) samples. Default: all samples after the test window (honest) or the whole record (thesis).")
TRAIN_SAMPLES = typer.Option(None, "--train-samples", min=2, help="Training length in samples, instead of --train-seconds.")
TEST_SECONDS = typer.Option(None, "--test-seconds", help="Test window: the first this many seconds of the table. Default by the windows rule (see `search --help`): 50 s on a flight of 90 s or more, else 5/9 of it; the model file keeps it and the rule's 20 s (or scaled) rollout horizon for predict.")
OUTPUTS = typer.Option(None, "--outputs", help="Comma-separated output columns (default from --axes: vn,swing_n).")
INPUTS = typer.Option(None, "--inputs", help="Comma-separated input columns (default from --axes: an_sp).")
AXES_OPT = typer.Option("n", "--axes", help="Plant preset: n (y = vn, swing_n; u = an_sp) or ne (y = vn, ve, swing_n, swing_e; u = an_sp, ae_sp).")
PROTOCOL = typer.Option("honest", "--protocol", help="honest: training after the test window (plus half the smoothing window); thesis: the thesis code's in-sample protocol (reference/thesis-protocol.md).")
SCALING = typer.Option("degrees", "--scaling", help="Units of the outputs inside the fit: degrees (angles in degrees, as the thesis code; the truncated SVD is not scale-invariant) or none (table units).")


def signal_columns(axes: str, outputs: str | None, inputs: str | None) -> tuple[list[str], list[str]]:
    """Output and input columns from --axes, overridden by --outputs/--inputs."""
    from ..models.fitting import AXES
    from ..table import check_signals

    if axes not in AXES:
        raise UsageError(f"--axes must be one of {', '.join(AXES)}, got {axes!r}")
    outs, ins = parse_list(outputs) or AXES[axes][0], parse_list(inputs) or AXES[axes][1]
    with options({"outputs": "--outputs", "inputs": "--inputs"}):
        check_signals(outs, ins)  # the model validator's rule, before any work: no model a later stage refuses
    return outs, ins


def fit_command(method: str, table: Path, output: Path, delays: int, rank: int, train_seconds, train_samples,
                test_seconds, outputs, inputs, axes, protocol, scaling, stabilise, as_json, start=None, end=None,
                disturbance: str = "none") -> None:
    from ..errors import WindowError
    from ..models.affine import DISTURBANCES, with_affine_term
    from ..models.fitting import identify
    from ..models.prediction import with_scoring
    from ..models.protocol import HORIZON_SECONDS, ROLLOUTS, flight_windows
    from ..numerics import single_threaded_blas
    from ..store.model import write_model

    if disturbance not in DISTURBANCES:
        raise UsageError(f"--disturbance must be one of {', '.join(DISTURBANCES)}, got {disturbance!r}")
    outs, ins = signal_columns(axes, outputs, inputs)
    flight = read_table(table, start, end)
    try:
        rule = flight_windows(len(flight), flight.ts)
    except WindowError as exc:
        if test_seconds is None:
            raise window_error(exc, str(table)) from None
        rule = None
    test_seconds = rule.test_seconds if test_seconds is None else test_seconds
    try:
        with single_threaded_blas(), options({"test_seconds": "--test-seconds"}):
            model = identify(flight, method, delays, rank, outputs=outs, inputs=ins, protocol=protocol,
                             test_seconds=test_seconds, train_seconds=train_seconds, train_samples=train_samples,
                             stabilise=stabilise, scaling=scaling)
            if disturbance == "affine":
                model = with_affine_term(model, flight)
            radius = float(model.eigenvalue_magnitudes[0])
    except DataError as exc:
        raise window_error(exc, str(table)) from None
    model = with_scoring(model, HORIZON_SECONDS if rule is None else rule.horizon_seconds, ROLLOUTS,
                         None if rule is None else rule.to_dict())
    write_model(output, model)
    if radius > 1.0:
        warn(f"{output}: the model is unstable (spectral radius {radius:.4f} > 1): open-loop predictions grow without bound over long horizons")
    for text in model.warnings:
        warn(f"{output}: {text} (predict scores it; export-mpc refuses it)")
    train, test = model.windows["train"], model.windows["test"]
    summary = {
        "output": str(output), "method": method, "delays": delays, "rank": rank, "protocol": protocol,
        "outputs": outs, "inputs": ins, "u_bar": model.u_bar.tolist(),
        "train": {"start_s": train["start_s"], "stop_s": train["stop_s"], "samples": train["samples"]},
        "test": {"start_s": test["start_s"], "stop_s": test["stop_s"], "samples": test["samples"]},
        "spectral_radius": radius, "singular_values": len(model.singular_values),
        **({"stabilise_passes": model.options["stabilise_passes"]} if method == "havok" else {}),
        **({"disturbance": model.options["disturbance"]} if "disturbance" in model.options else {}),
        "warnings": model.warnings,
    }
    emit(summary, as_json,
         f"{method} q = {delays}, p = {rank} ({protocol}): trained on {train['samples']} samples "
         f"({train['start_s']:.2f}..{train['stop_s']:.2f} s), test window 0..{test['stop_s']:.2f} s; "
         f"spectral radius {radius:.4f} -> {output}")


@app.command("fit-dmdc")
def fit_dmdc_command(
    table: Path = TABLE_ARG,
    output: Path = output_option("Model file to write (.json, schema payloadctl.model)."),
    delays: int = DELAYS, rank: int = RANK,
    train_seconds: float = TRAIN_SECONDS, train_samples: int = TRAIN_SAMPLES, test_seconds: float = TEST_SECONDS,
    outputs: str = OUTPUTS, inputs: str = INPUTS, axes: str = AXES_OPT, protocol: str = PROTOCOL, scaling: str = SCALING,
    disturbance: str = typer.Option("none", "--disturbance", help="none: eq. 4.5 as the thesis fits it; affine: a constant disturbance c [output units per step] fitted inside the least squares (steady wind, a blown payload, a setpoint bias), stored as the input offset that carries it (docs/method.md)."),
    start: float = START_OPTION, end: float = END_OPTION,
    as_json: bool = JSON_OPTION,
) -> None:
    """Fit DMDc with delay coordinates (thesis eqs. 4.4-4.10): G = [A A_d B] by truncated SVD.

    The input's training mean u_bar is removed before fitting and stored in the model."""
    fit_command("dmdc", table, output, delays, rank, train_seconds, train_samples, test_seconds, outputs, inputs,
                axes, protocol, scaling, True, as_json, start, end, disturbance)


@app.command("fit-havok")
def fit_havok_command(
    table: Path = TABLE_ARG,
    output: Path = output_option("Model file to write (.json, schema payloadctl.model)."),
    delays: int = DELAYS, rank: int = RANK,
    train_seconds: float = TRAIN_SECONDS, train_samples: int = TRAIN_SAMPLES, test_seconds: float = TEST_SECONDS,
    outputs: str = OUTPUTS, inputs: str = INPUTS, axes: str = AXES_OPT, protocol: str = PROTOCOL, scaling: str = SCALING,
    stabilise: bool = typer.Option(True, "--stabilise/--no-stabilise", help="The thesis code's eigenvalue correction of Lambda (|lambda| > 1 moved just inside the unit circle)."),
    start: float = START_OPTION, end: float = END_OPTION,
    as_json: bool = JSON_OPTION,
) -> None:
    """Fit HAVOK with control (thesis eqs. 4.11-4.18): regression on the truncated SVD's time
    series, the delay rows forced to the exact shift (Fig. 4.4)."""
    fit_command("havok", table, output, delays, rank, train_seconds, train_samples, test_seconds, outputs, inputs,
                axes, protocol, scaling, stabilise, as_json, start, end)
