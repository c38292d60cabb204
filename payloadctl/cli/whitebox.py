"""`payloadctl estimate-mass` and `estimate-length`: the white-box parameters (thesis sec. 4.3)."""

from __future__ import annotations

import copy
from pathlib import Path

import numpy as np
import typer

from ..errors import DataError

from .errors import UsageError
from ..store.atomic import write_bytes
from ..store.estimates import read_mass_estimate, write_length_estimate, write_mass_estimate
from ..store.profile import read_profile, write_profile
from ..whitebox import length as wl
from ..whitebox import mass as wm
from .app import app
from .common import JSON_OPTION, check_paths, emit, input_path, positive, warn

PROFILE_OPTION = typer.Option(..., "--profile", help="Vehicle profile (.toml): vehicle mass [kg], thrust model, rigging offset [m].")
PLOT_OPTION = typer.Option(None, "--plot", help="Write a PNG plot here.", dir_okay=False)


def _hover(flight, settle_s, max_accel, path, voltage=False):
    accel = None
    if all(c in flight.data.columns for c in ("an_sp", "ae_sp", "ad_sp")) and max_accel > 0:
        accel = flight.data[["an_sp", "ae_sp", "ad_sp"]].to_numpy(float)
    try:
        return wm.hover_samples(flight.data["time"].to_numpy(float), flight.column("hover_thrust", "estimate-mass"),
                                accel, settle_s, max_accel, flight.data["battery_v"].to_numpy(float) if voltage else None)
    except DataError as exc:
        raise DataError(exc.message, str(path)) from None


def _has_voltage(flight) -> bool:
    return "battery_v" in flight.data.columns and bool(flight.data["battery_v"].notna().any())


@app.command("estimate-mass")
def estimate_mass(
    table: Path = typer.Argument(..., help="Flight table (.parquet) with a hover_thrust column."),
    profile: Path = PROFILE_OPTION,
    reference: Path = typer.Option(None, "--reference", help="No-load flight table (.parquet): the bare vehicle's hover thrust. Default: the profile's [thrust] hover_thrust_noload."),
    thr_mdl_fac: float = typer.Option(None, "--thr-mdl-fac", help="Thrust curve factor f in T = (1-f) u + f u^2 [1], overriding the log's THR_MDL_FAC and the profile."),
    sag: str = typer.Option("none", "--sag", help="Battery-sag model: none (constant), trend (linear drift over the flight, compare at take-off)."),
    forgetting: float = typer.Option(1.0, "--forgetting", help="RLS forgetting factor per sample, 0 < lambda <= 1 (1: ordinary least squares)."),
    settle_seconds: float = typer.Option(10.0, "--settle-seconds", min=0.0, help="Drop this long after the first valid sample while PX4's estimator converges [s]."),
    max_accel: float = typer.Option(1.0, "--max-accel", min=0.0, help="Use only samples with |acceleration setpoint| below this [m/s^2] (hover); 0 keeps all."),
    true_mass: float = typer.Option(None, "--true-mass", min=0.0, help="Known payload mass [kg], to report the error."),
    voltage_compensation: bool = typer.Option(True, "--voltage-compensation/--no-voltage-compensation", help="Where the table and the --reference table both have battery_v [V], compare effective throttles u V / V_ref (V_ref: the reference's median voltage) instead of u."),
    calibrate_known_mass: float = typer.Option(None, "--calibrate-known-mass", help="Known payload mass [kg]: fit the thrust-curve factor that explains it and write the profile with it ([thrust] model = px4, thr_mdl_fac) to -o."),
    plot: Path = PLOT_OPTION,
    output: Path = typer.Option(None, "-o", "--output", help="Mass estimate to write (.json, schema payloadctl.mass-estimate); with --calibrate-known-mass the calibrated profile (.toml).", dir_okay=False),
    as_json: bool = JSON_OPTION,
) -> None:
    """Payload mass [kg] from the extra hover thrust by recursive least squares (thesis sec. 4.3.1).

    Thrust curve T = (1-f) u + f u^2: f from --thr-mdl-fac, else (profile [thrust] model = "px4")
    the profile's thr_mdl_fac, else the log's THR_MDL_FAC parameter; model "linear": f = 0."""
    check_paths([table, profile, reference], {"-o": output, "--plot": plot})
    positive({"--calibrate-known-mass": calibrate_known_mass})
    if calibrate_known_mass is not None and (output is None or calibrate_known_mass <= 0):
        raise UsageError("--calibrate-known-mass needs a positive mass [kg] and -o CALIBRATED.toml")
    prof = read_profile(input_path(profile))
    from ..store.flight import read_flight

    flight = read_flight(input_path(table))
    if sag not in wm.SAG_MODELS:
        raise UsageError(f"--sag must be one of {', '.join(wm.SAG_MODELS)}, got {sag!r}")
    if not 0 < forgetting <= 1:
        raise UsageError(f"--forgetting must be in (0, 1], got {forgetting}")
    try:
        fac, fac_source = wm.thrust_curve_factor(prof, flight.meta, thr_mdl_fac)
    except DataError as exc:
        raise DataError(exc.message, str(profile)) from None
    if reference is None and prof.hover_thrust_noload is None:
        raise UsageError("estimate-mass needs --reference NOLOAD_TABLE or [thrust] hover_thrust_noload in the profile")
    ref_flight = read_flight(input_path(reference)) if reference is not None else None
    if not voltage_compensation:
        why_not = "--no-voltage-compensation"
    elif ref_flight is None:
        why_not = "the reference is the profile's hover_thrust_noload, which has no battery voltage"
    else:
        pairs = ((table, flight), (reference, ref_flight))
        lacking = [str(path) for path, f in pairs if not _has_voltage(f)]
        scaled = [str(path) for path, f in pairs if f.meta.get("px4_parameters", {}).get("MC_BAT_SCALE_EN")]
        if scaled:  # PX4 multiplies its thrust by battery_status.scale after the hover-thrust estimator
            why_not = f"PX4 battery scaling (MC_BAT_SCALE_EN) already compensates the hover thrust of {' and '.join(dict.fromkeys(scaled))}"
        else:
            why_not = f"no battery_v in {' nor '.join(dict.fromkeys(lacking))}" if lacking else None
    samples = _hover(flight, settle_seconds, max_accel, table, why_not is None)
    compensation = {"applied": why_not is None, "reason": why_not or "battery_v in both tables", "v_ref_v": None}
    if ref_flight is not None:
        ref_samples = _hover(ref_flight, settle_seconds, max_accel, reference, why_not is None)
        if why_not is None:
            v_ref = float(np.median(ref_samples.voltage))
            compensation.update(v_ref_v=v_ref, table_median_v=float(np.median(samples.voltage)))
            samples, ref_samples = wm.compensate_voltage(samples, v_ref), wm.compensate_voltage(ref_samples, v_ref)
        hover_ref, ref_source = wm.reference_hover_thrust(ref_samples, sag), str(reference)
    else:
        hover_ref, ref_source = prof.hover_thrust_noload, "profile [thrust] hover_thrust_noload"
    try:
        if calibrate_known_mass is not None:
            fac = wm.calibrate_thrust_curve(samples, prof.vehicle_mass_kg, hover_ref, calibrate_known_mass, sag, forgetting)
            fac_source = f"calibrated on {table} with a {calibrate_known_mass:g} kg payload"
        est = wm.estimate_payload_mass(samples, prof.vehicle_mass_kg, hover_ref, fac, sag, forgetting)
    except DataError as exc:
        raise DataError(exc.message, str(table)) from None
    summary = {
        "payload_mass_kg": est.payload_mass_kg, "std_kg": est.std_kg, "vehicle_mass_kg": est.vehicle_mass_kg,
        "hover_thrust_reference": est.hover_thrust_ref, "reference": ref_source,
        "thr_mdl_fac": est.thr_mdl_fac, "thrust_curve_source": fac_source, "sag": sag,
        "sag_rate_kg_per_s": est.sag_rate_kg_per_s, "forgetting": forgetting,
        "median_ratio_kg": est.median_ratio_kg, "voltage_compensation": compensation,
        "samples_used": est.samples_used, "samples_total": est.samples_total,
        "samples_dropped": {"invalid": samples.dropped_invalid, "settling": samples.dropped_settling,
                            "manoeuvre": samples.dropped_manoeuvre},
        "settle_seconds": settle_seconds, "max_accel_m_s2": max_accel,
        "table": {"path": str(table), "sha256": flight.meta.get("sha256")},
    }
    if true_mass is not None:
        summary["error_kg"] = est.payload_mass_kg - true_mass
    if calibrate_known_mass is not None:
        document = copy.deepcopy(prof.document)
        document.setdefault("thrust", {}).update(model="px4", thr_mdl_fac=fac)
        write_profile(output, document)
        summary["calibrated_profile"] = str(output)
    elif output is not None:
        write_mass_estimate(output, summary)
    if plot is not None:
        from ..plotting.whitebox import mass_convergence_png

        write_bytes(plot, mass_convergence_png(est, true_mass))
    human = (f"payload mass {est.payload_mass_kg:.3f} +/- {est.std_kg:.3f} kg from {est.samples_used} of "
             f"{est.samples_total} samples (thrust curve f = {fac:g}, {fac_source}; reference hover thrust "
             f"{hover_ref:.4f}; plain median ratio {est.median_ratio_kg:.3f} kg; battery voltage compensation "
             + (f"on, V_ref = {compensation['v_ref_v']:.2f} V)" if compensation["applied"] else f"off: {compensation['reason']})"))
    if true_mass is not None:
        human += f"; error {est.payload_mass_kg - true_mass:+.3f} kg"
    emit(summary, as_json, human)


@app.command("estimate-length")
def estimate_length(
    table: Path = typer.Argument(..., help="Flight table (.parquet): swing angles, velocity, velocity setpoint."),
    profile: Path = PROFILE_OPTION,
    method: str = typer.Option("regression", "--method", help="fft (thesis sec. 4.3.2: swing frequency, eq. 4.3) or regression (pendulum equation on the moving pivot)."),
    axis: str = typer.Option("n", "--axis", help="Swing axis: n (swing_n, vn) or e (swing_e, ve)."),
    skip_seconds: float = typer.Option(3.0, "--skip-seconds", min=0.0, help="fft: seconds after each velocity step excluded from the spectrum [s]."),
    min_step: float = typer.Option(0.3, "--min-step", min=0.0, help="fft: smallest velocity-setpoint change that counts as a step [m/s]."),
    diff_window: float = typer.Option(1.2, "--diff-window", help="regression: Savitzky-Golay smoother span before differentiating [s]."),
    payload_mass: float = typer.Option(None, "--payload-mass", help="Payload mass [kg] for eq. 4.3 (fft)."),
    mass_estimate: Path = typer.Option(None, "--mass-estimate", help="Payload mass from `estimate-mass -o mass.json` (fft).", dir_okay=False),
    true_length: float = typer.Option(None, "--true-length", help="Known cable length [m]: report the percentage error (thesis eq. 7.1)."),
    calibrate_known_length: float = typer.Option(None, "--calibrate-known-length", help="Known cable length [m]: compute the rigging offset and write the profile with it to -o."),
    plot: Path = PLOT_OPTION,
    output: Path = typer.Option(None, "-o", "--output", help="Length estimate (.json), or with --calibrate-known-length the calibrated profile (.toml).", dir_okay=False),
    as_json: bool = JSON_OPTION,
) -> None:
    """Cable length [m] from the payload swing: FFT of the free swing (thesis) or an equation-error
    regression l th'' + c th' + g sin th = -a cos th over the whole flight; minus the profile's rigging offset."""
    check_paths([table, profile, mass_estimate], {"-o": output, "--plot": plot})
    positive({"--payload-mass": payload_mass, "--true-length": true_length, "--diff-window": diff_window,
              "--calibrate-known-length": calibrate_known_length})
    if method not in ("fft", "regression"):
        raise UsageError(f"--method must be fft or regression, got {method!r}")
    if axis not in ("n", "e"):
        raise UsageError(f"--axis must be n or e, got {axis!r}")
    if calibrate_known_length is not None and (output is None or calibrate_known_length <= 0):
        raise UsageError("--calibrate-known-length needs a positive length [m] and -o CALIBRATED.toml")
    if payload_mass is not None and mass_estimate is not None:
        raise UsageError("give --payload-mass or --mass-estimate, not both")
    prof = read_profile(input_path(profile))
    if mass_estimate is not None:
        payload_mass = float(read_mass_estimate(input_path(mass_estimate))["payload_mass_kg"])
    if method == "fft" and payload_mass is None:
        raise UsageError("--method fft needs the payload mass for eq. 4.3: --payload-mass KG or --mass-estimate mass.json")
    from ..store.flight import read_flight

    flight = read_flight(input_path(table))
    swing_col, vel_col = f"swing_{axis}", f"v{axis}"
    needed = [swing_col, f"{vel_col}_sp"] if method == "fft" else [swing_col, vel_col]
    try:
        flight.require(needed, f"estimate-length --method {method}")
        swing = flight.column(swing_col, "estimate-length")
        if method == "fft":
            est = wl.fft_length(swing, flight.column(f"{vel_col}_sp", "estimate-length"), flight.ts,
                                prof.vehicle_mass_kg, payload_mass, skip_seconds, min_step)
        else:
            est = wl.regression_length(swing, flight.column(vel_col, "estimate-length"), flight.ts,
                                       wl.differentiator_window(diff_window, flight.ts))
    except DataError as exc:
        raise DataError(exc.message, str(table)) from None
    effective = est.effective_length_m
    offset = prof.length_offset_m
    if calibrate_known_length is not None:
        offset = effective - calibrate_known_length
    cable = effective - offset
    summary = {
        "cable_length_m": cable, "effective_length_m": effective, "length_offset_m": offset,
        "method": method, "axis": axis, "peaks_hz": est.peaks_hz,
        "double_pendulum_like": est.double_pendulum_like, "damping_per_s": est.damping_per_s,
        "residual": est.residual, "r_squared": est.r_squared, "segments": est.segments, "samples": est.samples,
        "vehicle_mass_kg": prof.vehicle_mass_kg, "payload_mass_kg": payload_mass,
        "table": {"path": str(table), "sha256": flight.meta.get("sha256")},
    }
    if method == "fft":
        summary["skip_seconds"] = skip_seconds
    else:
        summary["diff_window_s"] = diff_window
    if true_length is not None:
        summary["true_length_m"] = true_length
        summary["error_percent"] = wl.percent_error(true_length, cable)
        summary["error_percent_effective"] = wl.percent_error(true_length, effective)
    if calibrate_known_length is not None:
        document = copy.deepcopy(prof.document)
        document.setdefault("rigging", {})["length_offset_m"] = offset
        write_profile(output, document)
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
        human += f"; error {summary['error_percent']:+.1f} % (eq. 7.1)"
    emit(summary, as_json, human)
