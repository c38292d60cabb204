"""`payloadctl predict`: open-loop rollouts of a model on a flight table, scored by NMAE (sec. 4.6.2)."""

from __future__ import annotations

import math
from pathlib import Path

import typer

from ..errors import DataError

from .errors import UsageError, window_error
from .app import app
from .common import (END_OPTION, JSON_OPTION, START_OPTION, emit, input_path, parse_list, read_table, reads, warn,
                     writes)


#: predict's options for the windows of errors.WindowError (a model file brings its test window)
PREDICT_WINDOWS = {"horizon": "--horizon-seconds (or --start-seconds)", "test": "--test-seconds (with --whitebox)"}


def _floats(text: str | None, option: str) -> list[float] | None:
    items = parse_list(text)
    if items is None:
        return None
    try:
        values = [float(t) for t in items]
    except ValueError:
        raise UsageError(f"{option} takes comma-separated numbers of seconds, got {text!r}") from None
    if not all(math.isfinite(v) for v in values):
        raise UsageError(f"{option} takes finite numbers of seconds, got {text!r}")
    return values


def _whitebox_parameters(mass_estimate: Path | None, length_estimate: Path | None) -> dict:
    from ..store.estimates import read_length_estimate, read_mass_estimate

    if mass_estimate is None or length_estimate is None:
        raise UsageError("--whitebox needs --mass-estimate MASS.json and --length-estimate LENGTH.json")
    mass = read_mass_estimate(input_path(mass_estimate))
    length = read_length_estimate(input_path(length_estimate))
    effective = length.get("effective_length_m") or length["cable_length_m"]
    return {
        "vehicle_mass": float(mass["vehicle_mass_kg"]),
        "payload_mass": float(mass["payload_mass_kg"]),
        "length": float(effective),
        "damping": float(length.get("damping_per_s") or 0.0),
    }


@app.command("predict")
def predict(
    paths: list[Path] = reads(typer.Argument(..., help="MODEL TABLE: a model file (.json) and a smoothed flight table (.parquet); with --whitebox only TABLE.")),
    output: Path = writes(typer.Option(None, "-o", "--output", help="Write measured and predicted signals per rollout here (.parquet, schema payloadctl.prediction).", dir_okay=False), parquet=True),
    rollouts: int = typer.Option(None, "--rollouts", min=1, max=1000, help="Number of equispaced rollout starts in the test window. Default: the model file's (search, fit-*: 10, the thesis's), else 10."),
    horizon_seconds: float = typer.Option(None, "--horizon-seconds", help="Length of each rollout [s]. Default: the model file's (the windows rule of `search --help`: 20 s on a flight of 90 s or more, scaled on shorter ones); with --whitebox or a model file without one, the windows rule on this table."),
    start_seconds: str = typer.Option(None, "--start-seconds", help="Comma-separated rollout starts (s since the table's first sample), instead of the equispaced ones."),
    protocol: str = typer.Option(None, "--protocol", help="Normalisation and start spacing: honest (range over the test window) or thesis (range over the whole record). Default: the model's own."),
    whitebox: bool = typer.Option(False, "--whitebox", help="Roll out the linearised pendulum on a cart with the white-box estimates instead of a model file."),
    mass_estimate: Path = reads(typer.Option(None, "--mass-estimate", help="Mass estimate (.json from estimate-mass): vehicle and payload mass (kg).", dir_okay=False)),
    length_estimate: Path = reads(typer.Option(None, "--length-estimate", help="Length estimate (.json from estimate-length): effective swing length (m), damping (1/s).", dir_okay=False)),
    test_seconds: float = typer.Option(None, "--test-seconds", help="With --whitebox: the test window, the first this many seconds [s] (a model file brings its own). Default by the windows rule: 50 s on a flight of 90 s or more, else 5/9 of it."),
    plot: Path = writes(typer.Option(None, "--plot", help="Write a PNG of measured against predicted signals per output and rollout.", dir_okay=False)),
    online_offset: bool = typer.Option(True, "--online-offset/--no-online-offset", help="Apply the online input-disturbance estimate a model file records (options.online_offset: search's auto and ensemble picks): each rollout's input offset estimated from the samples before its start. --no-online-offset: the model as fitted."),
    start: float = START_OPTION, end: float = END_OPTION,
    as_json: bool = JSON_OPTION,
) -> None:
    """Open-loop rollouts from measured initial conditions (the newest output and the q - 1 before
    it), driven by the measured input minus u_bar, scored by NMAE per output (eq. 4.20: mean
    absolute error over each run / the output's range) and averaged over the runs."""
    from ..errors import WindowError
    from ..models.prediction import score, score_whitebox
    from ..models.protocol import ROLLOUTS, flight_windows
    from ..numerics import single_threaded_blas
    from ..store.atomic import sha256_file, write_bytes
    from ..store.model import read_model, write_prediction

    starts = _floats(start_seconds, "--start-seconds")
    if whitebox:
        if len(paths) != 1:
            raise UsageError("predict --whitebox takes one TABLE (no model file)")
        (table,) = paths
        params = _whitebox_parameters(mass_estimate, length_estimate)
        model_path, title = None, "white box (pendulum on a cart)"
    else:
        if len(paths) != 2:
            raise UsageError("predict takes MODEL TABLE (or --whitebox TABLE)")
        model_path, table = paths
        model = read_model(input_path(model_path))
        title = f"{model.method} q = {model.delays}, p = {model.rank}"
    flight = read_table(table, start, end)
    if horizon_seconds is None and (whitebox or "horizon_seconds" not in model.windows) or (whitebox and test_seconds is None):
        try:
            rule = flight_windows(len(flight), flight.ts)
        except WindowError as exc:
            raise window_error(exc, str(table)) from None
        horizon_seconds = rule.horizon_seconds if horizon_seconds is None else horizon_seconds
        test_seconds = rule.test_seconds if test_seconds is None else test_seconds
    rollouts = ROLLOUTS if rollouts is None and whitebox else rollouts
    try:
        with single_threaded_blas():
            if whitebox:
                result = score_whitebox(flight, **params, test_seconds=test_seconds, n_rollouts=rollouts,
                                        horizon_seconds=horizon_seconds, start_seconds=starts)
                used = "honest"
            else:
                result = score(model, flight, protocol, rollouts, horizon_seconds, starts, online_offset)
                used = protocol or model.windows["protocol"]
    except DataError as exc:
        raise window_error(exc, str(table), PREDICT_WINDOWS) from None
    if result.diverged:
        worst = ", ".join(f"{o} {v:.3g}" for o, v in zip(result.outputs, result.nmae) if o in result.diverged)
        raise DataError(f"the rollouts diverged (NMAE {worst}): the model is unstable on this flight; refit it "
                        "(search selects stable models unless --allow-unstable; another --delays or --rank)", str(model_path))
    in_sample = False
    if not whitebox and starts and model.provenance.get("table_sha256") == flight.meta.get("sha256"):
        from ..models.protocol import Windows, in_training

        in_sample = in_training(Windows.from_dict(model.windows), result.starts, int(result.predicted.shape[1]))
    ts = flight.ts
    summary = {
        **result.summary(),
        "protocol": used,
        "in_sample": in_sample,
        "starts_s": [round(int(s) * ts, 9) for s in result.starts],
        "horizon_samples": int(result.predicted.shape[1]),
        "model": str(model_path) if model_path else "whitebox",
        "online_offset": None if whitebox or not online_offset else model.options.get("online_offset"),
        **({"whitebox": params} if whitebox else {}),
        "warnings": [] if whitebox else model.warnings,
    }
    time = flight.data["time"].to_numpy(dtype=float)
    if output is not None:
        meta = {
            **summary,
            "model": {"path_name": model_path.name, "sha256": sha256_file(model_path)} if model_path else {"whitebox": params},
            "table": {"sha256": flight.meta.get("sha256"), "source": flight.meta.get("source", {})},
            "scale": result.scale.tolist(),
        }
        write_prediction(output, result, time, meta)
    if plot is not None:
        from ..plotting.models import prediction_png

        write_bytes(plot, prediction_png(result, time, title))
    for text in summary["warnings"]:
        warn(f"{model_path}: {text} (scored; export-mpc refuses it)")
    per = ", ".join(f"{k} {v:.4f}" for k, v in summary["nmae"].items())
    label = f"{used} windows, in-sample: a rollout overlaps the training window" if in_sample else used
    emit(summary, as_json, f"{title} ({label}): NMAE {per}; mean {summary['nmae_mean']:.4f} over {len(result.starts)} rollouts"
         + (f" -> {output}" if output else ""))
