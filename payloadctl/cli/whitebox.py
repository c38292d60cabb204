"""`payloadctl estimate-mass` and `estimate-length`: the white-box parameters (thesis sec. 4.3)."""

from __future__ import annotations

from pathlib import Path

import typer

from .errors import UsageError, options
from .app import app
from .common import END_OPTION, JSON_OPTION, START_OPTION, emit, input_path, positive, read_table, reads, warn, writes

PROFILE_OPTION = reads(typer.Option(..., "--profile", help="Vehicle profile (.toml): vehicle mass [kg], thrust model, rigging offset [m]."))
PLOT_OPTION = writes(typer.Option(None, "--plot", help="Write a PNG plot here.", dir_okay=False))


@app.command("estimate-mass")
def estimate_mass(
    table: Path = reads(typer.Argument(..., help="Flight table (.parquet) with a hover_thrust column.")),
    profile: Path = PROFILE_OPTION,
    reference: Path = reads(typer.Option(None, "--reference", help="No-load flight table (.parquet): the bare vehicle's hover thrust. Default: the profile's [thrust] hover_thrust_noload.")),
    thr_mdl_fac: float = typer.Option(None, "--thr-mdl-fac", help="Thrust curve factor f in T = (1-f) u + f u^2 [1], overriding the log's THR_MDL_FAC and the profile."),
    sag: str = typer.Option("none", "--sag", help="Battery-sag model: none (constant), trend (linear drift over the flight, compare at take-off)."),
    forgetting: float = typer.Option(1.0, "--forgetting", help="RLS forgetting factor per sample, 0 < lambda <= 1 (1: ordinary least squares)."),
    settle_seconds: float = typer.Option(10.0, "--settle-seconds", min=0.0, help="Drop this long after the first valid sample while PX4's estimator converges [s]."),
    max_accel: float = typer.Option(1.0, "--max-accel", min=0.0, help="Use only samples with |acceleration setpoint| below this [m/s^2] (hover); 0 keeps all."),
    true_mass: float = typer.Option(None, "--true-mass", min=0.0, help="Known payload mass [kg], to report the error."),
    voltage_compensation: bool = typer.Option(True, "--voltage-compensation/--no-voltage-compensation", help="Where the table and the --reference table both have battery_v [V], compare effective throttles u V / V_ref (V_ref: the reference's median voltage) instead of u."),
    calibrate_known_mass: float = typer.Option(None, "--calibrate-known-mass", help="Known payload mass [kg]: fit the thrust-curve factor that explains it and write the profile with it ([thrust] model = px4, thr_mdl_fac) to -o."),
    plot: Path = PLOT_OPTION,
    output: Path = writes(typer.Option(None, "-o", "--output", help="Mass estimate to write (.json, schema payloadctl.mass-estimate); with --calibrate-known-mass the calibrated profile (.toml).", dir_okay=False)),
    start: float = START_OPTION, end: float = END_OPTION,
    as_json: bool = JSON_OPTION,
) -> None:
    """Payload mass [kg] from the extra hover thrust by recursive least squares (thesis sec. 4.3.1).

    Thrust curve T = (1-f) u + f u^2: f from --thr-mdl-fac, else (profile [thrust] model = "px4")
    the profile's thr_mdl_fac, else the log's THR_MDL_FAC parameter; model "linear": f = 0."""
    from ..store.atomic import write_bytes
    from ..store.estimates import write_mass_estimate
    from ..store.profile import read_profile, write_profile
    from ..whitebox import mass as wm

    positive({"--calibrate-known-mass": calibrate_known_mass})
    if calibrate_known_mass is not None and output is None:
        raise UsageError("--calibrate-known-mass needs a positive mass [kg] and -o CALIBRATED.toml")
    prof = read_profile(input_path(profile))

    flight = read_table(table, start, end)
    ref_flight = read_table(reference) if reference is not None else None
    with options({"sag": "--sag", "forgetting": "--forgetting", "known_payload_kg": "--calibrate-known-mass",
                  "reference": "--reference"}):
        report = wm.estimate_mass(flight, prof, ref_flight, thr_mdl_fac=thr_mdl_fac, sag=sag, forgetting=forgetting,
                                  settle_s=settle_seconds, max_accel=max_accel, voltage_compensation=voltage_compensation,
                                  known_payload_kg=calibrate_known_mass, true_mass_kg=true_mass,
                                  names=(str(table), str(reference), str(profile)))
    if not voltage_compensation:
        report.voltage_compensation["reason"] = "--no-voltage-compensation"
    est, compensation = report.estimate, report.voltage_compensation
    fac, fac_source, hover_ref = est.thr_mdl_fac, report.thrust_curve_source, est.hover_thrust_ref
    summary = report.to_dict()
    if report.calibrated_profile is not None:
        write_profile(output, report.calibrated_profile)
        summary["calibrated_profile"] = str(output)
    elif output is not None:
        write_mass_estimate(output, summary)
    if plot is not None:
        from ..plotting.whitebox import mass_convergence_png

        write_bytes(plot, mass_convergence_png(est, true_mass, report.thrust_curve_kg))
    if report.thrust_curve_kg is not None:
        low, high = report.thrust_curve_kg
        warn(f"{table}: the thrust curve is uncalibrated ({fac_source}, f = {fac:g}): a linear to quadratic curve "
             f"(f = 0..1) gives {low:.3f}..{high:.3f} kg; calibrate it once with --calibrate-known-mass on a flight "
             "with a known payload (or set [thrust] model = \"px4\" and thr_mdl_fac in the profile)")
    human = (f"payload mass {est.payload_mass_kg:.3f} +/- {report.std_kg:.3f} kg "
             f"({'statistical and thrust curve' if report.thrust_curve_kg is not None else 'statistical'}) from {est.samples_used} of "
             f"{est.samples_total} samples (thrust curve f = {fac:g}, {fac_source}; reference hover thrust "
             f"{hover_ref:.4f}; plain median ratio {est.median_ratio_kg:.3f} kg; battery voltage compensation "
             + (f"on, V_ref = {compensation['v_ref_v']:.2f} V)" if compensation["applied"] else f"off: {compensation['reason']})"))
    if true_mass is not None:
        human += f"; error {est.payload_mass_kg - true_mass:+.3f} kg"
    emit(summary, as_json, human)


@app.command("estimate-length")
def estimate_length(
    table: Path = reads(typer.Argument(..., help="Flight table (.parquet): swing angles, velocity, velocity setpoint.")),
    profile: Path = PROFILE_OPTION,
    method: str = typer.Option("regression", "--method", help="fft (thesis sec. 4.3.2: swing frequency, eq. 4.3) or regression (pendulum equation on the moving pivot)."),
    axis: str = typer.Option("n", "--axis", help="Swing axis: n (swing_n, vn) or e (swing_e, ve)."),
    skip_seconds: float = typer.Option(3.0, "--skip-seconds", min=0.0, help="fft: seconds after each velocity step excluded from the spectrum [s]."),
    min_step: float = typer.Option(0.3, "--min-step", min=0.0, help="fft: smallest velocity-setpoint change that counts as a step [m/s]."),
    diff_window: float = typer.Option(1.2, "--diff-window", help="regression: Savitzky-Golay smoother span before differentiating [s]."),
    payload_mass: float = typer.Option(None, "--payload-mass", help="Payload mass [kg] for eq. 4.3 (fft)."),
    mass_estimate: Path = reads(typer.Option(None, "--mass-estimate", help="Payload mass from `estimate-mass -o mass.json` (fft).", dir_okay=False)),
    true_length: float = typer.Option(None, "--true-length", help="Known cable length [m]: report the percentage error (thesis eq. 7.1)."),
    calibrate_known_length: float = typer.Option(None, "--calibrate-known-length", help="Known cable length [m]: compute the rigging offset and write the profile with it to -o."),
    plot: Path = PLOT_OPTION,
    output: Path = writes(typer.Option(None, "-o", "--output", help="Length estimate (.json), or with --calibrate-known-length the calibrated profile (.toml).", dir_okay=False)),
    start: float = START_OPTION, end: float = END_OPTION,
    as_json: bool = JSON_OPTION,
) -> None:
    """Cable length [m] from the payload swing: FFT of the free swing (thesis) or an equation-error
    regression l th'' + c th' + g sin th = -a cos th over the whole flight; minus the profile's rigging offset."""
    from ..store.atomic import write_bytes
    from ..store.estimates import read_mass_estimate, write_length_estimate
    from ..store.profile import read_profile, write_profile
    from ..whitebox import length as wl

    positive({"--payload-mass": payload_mass, "--true-length": true_length, "--diff-window": diff_window,
              "--calibrate-known-length": calibrate_known_length})
    if calibrate_known_length is not None and output is None:
        raise UsageError("--calibrate-known-length needs a positive length [m] and -o CALIBRATED.toml")
    if payload_mass is not None and mass_estimate is not None:
        raise UsageError("give --payload-mass or --mass-estimate, not both")
    prof = read_profile(input_path(profile))
    if mass_estimate is not None:
        payload_mass = float(read_mass_estimate(input_path(mass_estimate))["payload_mass_kg"])
    flight = read_table(table, start, end)
    with options({"method": "--method", "axis": "--axis", "known_length_m": "--calibrate-known-length",
                  "payload_mass_kg": "--payload-mass KG or --mass-estimate mass.json"}):
        report = wl.estimate_length(flight, prof, method, axis, payload_mass_kg=payload_mass, skip_s=skip_seconds,
                                    min_step=min_step, diff_window_s=diff_window, known_length_m=calibrate_known_length,
                                    true_length_m=true_length, name=str(table))
    est, effective, offset, cable = report.estimate, report.estimate.effective_length_m, report.length_offset_m, report.cable_length_m
    summary = report.to_dict()
    if report.calibrated_profile is not None:
        write_profile(output, report.calibrated_profile)
        summary["calibrated_profile"] = str(output)
    elif output is not None:
        write_length_estimate(output, summary)
    if plot is not None:
        from ..plotting.whitebox import length_png

        write_bytes(plot, length_png(est, flight.ts))
    if est.double_pendulum_like:
        warn((f"two well-separated swing frequencies ({est.peaks_hz[0]:.3f} and {est.peaks_hz[1]:.3f} Hz): "
             "the payload behaves like a double pendulum; the length is the dominant mode's effective length"))
    human = f"{method}: effective length {effective:.3f} m"
    if offset:
        human += f", cable length {cable:.3f} m after the rigging offset {offset:+.3f} m"
    if calibrate_known_length is not None:
        human += f"; calibrated profile written to {output}"
    if est.damping_per_s is not None:
        human += f"; damping {est.damping_per_s:.3f} 1/s, RMS residual {est.residual:.3f} m/s^2, R^2 {est.r_squared:.3f}"
    human += f"; peaks {', '.join(f'{f:.3f}' for f in est.peaks_hz)} Hz"
    if true_length is not None:
        human += f"; the cable length is {wl.error_words(true_length, cable)} (eq. 7.1: {summary['error_percent']:+.1f} %)"
    emit(summary, as_json, human)
