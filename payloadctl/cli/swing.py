"""`payloadctl estimate-swing`: the swing angles from velocity and attitude, without a swing sensor."""

from __future__ import annotations

from pathlib import Path

import typer

from ..errors import DataError
from .errors import UsageError
from .app import app
from .common import (END_OPTION, JSON_OPTION, START_OPTION, emit, info, input_path, output_option, read_table, reads,
                     warn, writes)

VELOCITY, ATTITUDE = ("vn", "ve", "vd"), ("qw", "qx", "qy", "qz")


#: the lightest payload the swing estimator can see, relative to the vehicle (the swing's amplitude
#: in the force balance scales with 1 / ratio: below this it is the vehicle's own noise)
MIN_MASS_RATIO = 1e-3


def _ratio(mass_estimate: Path | None, mass_ratio: float | None,
           vehicle_mass_kg: float | None = None) -> tuple[float | None, float, str | None]:
    """(mass ratio or None for the joint fit, its relative std, where it came from); `vehicle_mass_kg`
    (the profile's) in place of the mass estimate's own."""
    if mass_ratio is not None:
        if not (mass_ratio == 0 or MIN_MASS_RATIO <= mass_ratio < 10):
            raise UsageError(f"--mass-ratio must be 0 (no payload) or in [{MIN_MASS_RATIO:g}, 10), got {mass_ratio:g}")
        return mass_ratio, 0.0, "--mass-ratio"
    if mass_estimate is None:
        return None, 0.0, None
    from ..store.estimates import read_mass_estimate
    from ..whitebox.swing_estimate import mass_ratio as ratio_of

    doc = read_mass_estimate(input_path(mass_estimate))
    if vehicle_mass_kg is not None:
        doc = dict(doc, vehicle_mass_kg=vehicle_mass_kg)
    ratio, ratio_std, significant = ratio_of(doc)
    payload = f"payload {float(doc['payload_mass_kg']):.3f} +/- {float(doc.get('std_kg', 0.0)):.3f} kg"
    return ratio, ratio_std, f"{mass_estimate} ({payload}{'' if significant else ': no payload'})"


@app.command("estimate-swing")
def estimate_swing(
    table: Path = reads(typer.Argument(..., help="Flight table (.parquet) with velocity vn, ve, vd [m/s] and the attitude quaternion qw..qz.")),
    output: Path = output_option("Flight table to write (.parquet): the input plus swing_n_est, swing_e_est [rad] and their 1-sigma uncertainty *_std [rad].", parquet=True),
    mass_estimate: Path = reads(typer.Option(None, "--mass-estimate", help="Payload mass from `estimate-mass -o mass.json` (mass ratio m_p / m_q from it). Default: the joint fit of force balance and pendulum.", dir_okay=False)),
    mass_ratio: float = typer.Option(None, "--mass-ratio", help="Mass ratio m_p / m_q [1] (0: no payload)."),
    profile: Path = reads(typer.Option(None, "--profile", help="Vehicle profile (.toml), as the other analysis commands take: its vehicle mass m_q [kg] makes --mass-estimate's payload the mass ratio (default: the estimate's own vehicle mass).", dir_okay=False)),
    length_estimate: Path = reads(typer.Option(None, "--length-estimate", help="Cable length from `estimate-length -o length.json` (its effective length [m]); default: fitted.", dir_okay=False)),
    causal: bool = typer.Option(False, "--causal", help="The recursive estimator the onboard runner uses (past samples only) instead of the offline smoother (the same filter with a backward pass)."),
    replace: bool = typer.Option(False, "--replace", help="Write the estimate as swing_n, swing_e for the rest of the pipeline (a measured swing is kept as swing_n_measured, swing_e_measured)."),
    plot: Path = writes(typer.Option(None, "--plot", help="Write a PNG of estimate (and measurement, where the table has one) against time.", dir_okay=False)),
    start: float = START_OPTION, end: float = END_OPTION,
    as_json: bool = JSON_OPTION,
) -> None:
    """Swing angles [rad] from the vehicle's own signals: the cable force in the horizontal force
    balance m_q a = T_h + m_p g tan(theta) - D v (tilt from the attitude quaternion), band-limited,
    fitted jointly with the pendulum driven by the vehicle's acceleration (docs/formats.md)."""
    import numpy as np

    from ..store.estimates import read_length_estimate
    from ..store.flight import write_flight
    from ..whitebox import swing_estimate as se

    if mass_estimate is not None and mass_ratio is not None:
        raise UsageError("give --mass-estimate or --mass-ratio, not both")
    vehicle_mass = None
    if profile is not None:
        from ..store.profile import read_profile

        vehicle_mass = read_profile(input_path(profile)).vehicle_mass_kg
    ratio, ratio_std, source = _ratio(mass_estimate, mass_ratio, vehicle_mass)
    length = None
    if length_estimate is not None:
        length = float(read_length_estimate(input_path(length_estimate))["effective_length_m"])
    flight = read_table(table, start, end)
    try:
        flight.require(list(VELOCITY + ATTITUDE), "estimate-swing")
    except DataError as exc:
        raise DataError(exc.message + "; ingest keeps the attitude where the log has vehicle_attitude / ATTITUDE_QUATERNION", str(table)) from None
    ts = flight.ts
    if len(flight) * ts < 3 * se.SETTLE_S:
        raise DataError(f"estimate-swing needs at least {3 * se.SETTLE_S:g} s of flight, the table has {len(flight) * ts:.1f} s", str(table))
    v = np.stack([flight.column(c) for c in VELOCITY], 1)
    q = np.stack([flight.column(c) for c in ATTITUDE], 1)
    names = flight.names
    measured_cols = se.measured_columns(names, flight.meta)

    try:
        model = se.swing_model(v, q, ts, ratio, source, length)
    except se.NoConvergence as exc:
        raise DataError(exc.message + ": give the mass ratio with --mass-estimate mass.json (estimate-mass, its thrust curve calibrated once "
                        "with --calibrate-known-mass on a flight with a known payload) or --mass-ratio",
                        str(table)) from None
    source, joint = model.ratio_source, model.joint_fit
    if ratio is not None and joint["converged"] and ratio > 0 and abs(joint["ratio"] / ratio - 1) > 0.3:
        warn(f"{table}: the joint fit's mass ratio {joint['ratio']:.3f} differs from {source}'s {ratio:.3f} by more than 30 %")
    if not model.ratio > 0:
        info(f"{table}: no payload ({source}): the swing estimate is zero")
    est = se.estimate_swing(v, q, ts, model, causal, ratio_std)
    swing = est.swing

    data = {c: flight.column(c) for c in names}
    comparison = measured = None
    if measured_cols is not None:
        measured = np.stack([data[c] for c in measured_cols], 1)
        comparison = se.compare_axes(swing, measured, ts, model.band_hz)
    data = est.columns(data, measured_cols, replace)
    estimator = model.record(ts, causal, replace)
    params = {"mass_source": source, "mass_ratio": model.ratio, "length_source": str(length_estimate) if length_estimate else "fitted",
              "causal": causal, "replace": replace}
    out = type(flight)(data, dict(flight.meta)).with_stage("estimate-swing", params)
    out.meta["swing_estimator"] = estimator
    write_flight(output, out)
    if plot is not None:
        from ..plotting.whitebox import swing_png
        from ..store.atomic import write_bytes

        write_bytes(plot, swing_png(data["time"], swing, measured, ts))
    summary = {"output": str(output), "estimator": estimator, "comparison": comparison,
               "estimate_rms_deg": [float(np.degrees(np.std(swing[:, i]))) for i in range(2)]}
    human = (f"{output}: swing estimated ({'causal' if causal else 'offline'}) with mass ratio {model.ratio:.3f} "
             f"({source}), drag {model.drag:.3f} 1/s, pendulum {model.length_m:.2f} m; "
             f"RMS {summary['estimate_rms_deg'][0]:.2f} / {summary['estimate_rms_deg'][1]:.2f} deg (n / e)")
    if comparison:
        for ax, c in comparison.items():
            fit = "zero estimate" if c["correlation"] is None else f"correlation {c['correlation']:.3f}, gain {c['gain']:.2f}, lag {c['lag_s']:+.3f} s"
            human += f"\n  {ax}: {fit}, RMS error {c['rms_error_deg']:.2f} deg (measured RMS {c['measured_rms_deg']:.2f} deg)"
    emit(summary, as_json, human)
