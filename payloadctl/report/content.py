"""The numbers of a flight's report (report.json): the verdict with its thresholds, the
swing modes, the fleet row. Pure functions of documents and arrays."""

from __future__ import annotations

import math

import numpy as np

#: report.json's format (docs/formats.md)
SCHEMA, VERSION = "payloadctl.report", 1

#: the verdict's thresholds, stated on the page
THRESHOLDS = {
    # a controller must cut the swing RMS of the step flight to at most this share of PID's
    "swing_rms_ratio_max": 0.7,
    # ... without slowing the velocity rise by more than this factor
    "rise_ratio_max": 2.0,
    # ... nor swinging more than PID in the disturbance scenario (ratio of swing RMS)
    "disturbance_swing_ratio_max": 1.0,
    # the MPC predicts with the identified model: its test NMAE must beat the ARX baseline's
    "model_to_baseline_nmae_max": 1.0,
}

SHAPERS = ("zvd", "zv")

#: the closed-loop metrics kept in report.json (simulate's closed_loop has more, per step)
LOOP_KEYS = ("swing_rms_rad", "swing_peak_rad", "rise_time_s", "settling_time_s", "overshoot_pct",
             "hold_velocity_error_rms_mps", "peak_accel_sp_mps2")


def _ratio(loop: dict | None, name: str, key: str) -> float | None:
    value = ((loop or {}).get("ratio") or {}).get(name, {}).get(key)
    return None if value is None or not math.isfinite(value) else float(value)


def controller_checks(name: str, steps: dict | None, disturbance: dict | None) -> dict:
    """Whether controller `name` passes each threshold in the step and disturbance comparisons
    (closed_loop sections of `simulate --compare`): {check: {value, limit, passed}}."""
    checks = {}
    for check, loop, key, limit in (
            ("swing_rms_ratio", steps, "swing_rms_rad", THRESHOLDS["swing_rms_ratio_max"]),
            ("rise_ratio", steps, "rise_time_s", THRESHOLDS["rise_ratio_max"]),
            ("disturbance_swing_ratio", disturbance, "swing_rms_rad", THRESHOLDS["disturbance_swing_ratio_max"])):
        value = _ratio(loop, name, key)
        checks[check] = {"value": value, "limit": limit, "passed": value is not None and value <= limit}
    return checks


def curve_checks(point: dict, default_checks: dict) -> dict:
    """The thresholds' checks of one --reference-accel point of the MPC's curve: its own swing and
    rise ratios; the disturbance check of the default MPC (the reference ramp does not act on a
    disturbance at a constant setpoint, so the feedback's rejection is the same)."""
    checks = {}
    for check, key, limit in (("swing_rms_ratio", "swing_rms_ratio", THRESHOLDS["swing_rms_ratio_max"]),
                              ("rise_ratio", "rise_ratio", THRESHOLDS["rise_ratio_max"])):
        value = point.get(key)
        checks[check] = {"value": value, "limit": limit, "passed": value is not None and value <= limit}
    checks["disturbance_swing_ratio"] = dict(default_checks["disturbance_swing_ratio"])
    return checks


def verdict(steps: dict | None, disturbance: dict | None, model_nmae: float | None,
            baseline_nmae: float | None, curve: list[dict] | None = None,
            default_accel_mps2: float | None = None) -> dict:
    """Fly the MPC, fly a shaper, or do not fly, with the reasons: the MPC when its model beats
    the ARX baseline and it passes every threshold (and swings no more than a passing shaper),
    at export-mpc's own --reference-accel (`default_accel_mps2`, the steps comparison's MPC) or,
    where that fails, at the point of the `reference_accel_curve` that passes with the least
    swing (named in the decision); else the best passing shaper (ZVD before ZV); else do not fly."""
    model_ok = (model_nmae is not None and baseline_nmae is not None
                and model_nmae <= THRESHOLDS["model_to_baseline_nmae_max"] * baseline_nmae)
    candidates = {name: controller_checks(name, steps, disturbance)
                  for name in ("mpc", *SHAPERS) if name in ((steps or {}).get("ratio") or {})}
    variants = {}  # candidate name -> A [m/s^2] of the curve's other MPC points
    if "mpc" in candidates:
        for point in curve or []:
            a = point.get("reference_accel_mps2")
            name = f"mpc at --reference-accel {a:g}" if a is not None else None
            if point.get("controller") == "mpc" and name and a != default_accel_mps2:
                candidates[name] = curve_checks(point, candidates["mpc"])
                variants[name] = a
    passing = {n: c for n, c in candidates.items() if all(v["passed"] for v in c.values())}
    reasons = []
    if "mpc" in candidates and not model_ok:
        reasons.append("the identified model does not beat the ARX baseline on the test window"
                       if model_nmae is not None and baseline_nmae is not None else "no model test score beside a baseline")
    for name, checks in candidates.items():
        failed = [f"{k} {v['value']:.2f} > {v['limit']:g}" if v["value"] is not None else f"{k} not measured"
                  for k, v in checks.items() if not v["passed"]]
        if failed:
            reasons.append(f"{name}: " + ", ".join(failed))
    shaper = next((n for n in SHAPERS if n in passing), None)
    mpcs = [n for n in ("mpc", *variants) if n in passing]
    mpc = "mpc" if "mpc" in mpcs else min(mpcs, key=lambda n: passing[n]["swing_rms_ratio"]["value"], default=None)
    if mpc is not None and model_ok and (shaper is None or passing[mpc]["swing_rms_ratio"]["value"]
                                         <= passing[shaper]["swing_rms_ratio"]["value"]):
        decision = "fly the MPC" if mpc == "mpc" else f"fly the MPC with --reference-accel {variants[mpc]:g}"
        reasons.insert(0, f"the {'MPC' if mpc == 'mpc' else mpc.replace('mpc', 'MPC')} passes every threshold "
                          f"(swing RMS x{passing[mpc]['swing_rms_ratio']['value']:.2f} of PID)")
    elif shaper is not None:
        decision = f"fly the {shaper.upper()} shaper"
        reasons.insert(0, f"the {shaper.upper()} shaper passes every threshold "
                          f"(swing RMS x{passing[shaper]['swing_rms_ratio']['value']:.2f} of PID)")
    else:
        decision = "do not fly"
        if not candidates:
            reasons.insert(0, "no controller could be flown in simulation")
    return {"decision": decision, "reasons": reasons, "thresholds": dict(THRESHOLDS), "checks": candidates,
            "model_beats_baseline": bool(model_ok),
            "reference_accel_mps2": variants.get(mpc) if decision.startswith("fly the MPC") else None}



def reference_accel_curve(steps: dict | None, default_accel_mps2: float | None, variants: dict) -> list[dict]:
    """The MPC's swing-vs-rise trade-off as export-mpc's --reference-accel varies, beside the
    shapers, on one step schedule: per point {controller, reference_accel_mps2 (None for a
    shaper), swing_rms_ratio, rise_ratio}, both ratios to PID's flight of the steps comparison
    (`steps`: the "simulate steps" closed_loop section); `variants` {A [m/s^2]: the MPC's metrics
    flown with that A on the same schedule}; the steps comparison's own MPC is the point at
    `default_accel_mps2`. MPC points by increasing A, then ZV, ZVD. Empty without PID's flight."""
    from ..control.closed_loop import ratio

    pid = (steps or {}).get("pid")
    if not pid:
        return []
    mpc = dict(variants)
    if "mpc" in steps and default_accel_mps2 is not None:
        mpc[float(default_accel_mps2)] = steps["mpc"]
    points = [("mpc", a, mpc[a]) for a in sorted(mpc)] + [(n, None, steps[n]) for n in reversed(SHAPERS) if n in steps]
    return [{"controller": name, "reference_accel_mps2": a, "swing_rms_ratio": ratio(m, pid, "swing_rms_rad"),
             "rise_ratio": ratio(m, pid, "rise_time_s")} for name, a, m in points]


def swing_mode_list(mode: dict | None) -> list[dict]:
    """[{frequency_hz, damping_ratio}] of a control.mpc.swing_mode result (empty if none)."""
    if not mode:
        return []
    return [{"frequency_hz": float(mode["frequency_hz"]), "damping_ratio": float(mode["damping_ratio"])}]


def integrate_position(velocity: np.ndarray, ts: float) -> np.ndarray:
    """Position [m] from velocity [m/s] by the trapezoidal rule, starting at 0."""
    v = np.asarray(velocity, dtype=float)
    return np.concatenate([[0.0], np.cumsum(0.5 * (v[1:] + v[:-1]) * ts)])


def dig(doc: dict, key: str):
    """The value at dotted `key` in nested dicts and lists (an index part: 0, 1, ...; None where absent)."""
    for part in key.split("."):
        if isinstance(doc, list) and part.isdigit() and int(part) < len(doc):
            doc = doc[int(part)]
        elif isinstance(doc, dict) and part in doc:
            doc = doc[part]
        else:
            return None
    return doc


#: the fleet table's columns: (heading, dotted key in report.json, format)
FLEET_COLUMNS = (
    ("payload mass [kg]", "whitebox.payload_mass_kg", "{:.3f}"),
    ("cable length [m]", "whitebox.cable_length_m", "{:.3f}"),
    ("swing frequency [Hz]", "whitebox.swing_mode.frequency_hz", "{:.3f}"),
    ("swing damping ratio", "whitebox.swing_mode.damping_ratio", "{:.3f}"),
    ("model test NMAE", "identification.test_nmae", "{:.4f}"),
    ("ARX baseline NMAE", "identification.baseline.test_nmae", "{:.4f}"),
    ("verdict", "controller.verdict.decision", "{}"),
)
