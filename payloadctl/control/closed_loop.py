"""Closed loop: the simulator flown with the onboard runner (an MPC, or an input shaper in
front of the vehicle's velocity PID) and the metrics that compare controllers on one flight.

Every metric is computed on the simulator's true (noise-free) signals on its 200 Hz log grid
and scored against the unshaped reference schedule (truth signal `reference`), so a shaper's
delay counts against it (docs/formats.md, "closed-loop metrics"):

- swing RMS and peak over the flight from the first step on (the whole flight without steps),
  per pendulum link; the velocity error RMS over the same span;
- per velocity step (a reference change of at least `MIN_STEP` m/s), and per step-size class
  (`STEP_CLASSES`): 10-90% rise time (from the velocity at the step; a step that never
  reaches 90% counts its whole hold), velocity overshoot [% of the step], 5% settling time
  (the last entry into a band of 5% of the step around the new reference, capped at the hold
  length), all averaged over the steps;
- sustained oscillation: `hold_velocity_error_rms_mps` and `hold_swing_rms_rad`, the RMS of
  the velocity error and of the swing over the last `HOLD_TAIL_S` s of every hold (the
  interval between reference changes), pooled over the holds;
- `rise_x_rms2`: mean rise time x swing RMS^2 [s rad^2], the swing-vs-rise trade-off a
  shaper moves along (a shorter rise costs swing) and a better controller beats.
"""

from __future__ import annotations

import math

import numpy as np

MIN_STEP = 0.2  # m/s: smaller reference changes are not scored as steps
SETTLING_BAND = 0.05  # fraction of the step
HOLD_TAIL_S = 4.0  # s: the end of each hold that measures sustained oscillation
#: step-size classes [m/s]: name -> [low, high)
STEP_CLASSES = {"<1.5": (0.0, 1.5), "1.5-3": (1.5, 3.0), ">3": (3.0, math.inf)}
#: metrics that `closed_loop_report` divides by PID's
RATIO_KEYS = ("swing_rms_rad", "swing_peak_rad", "rise_time_s", "settling_time_s", "overshoot_pct",
              "hold_velocity_error_rms_mps", "hold_swing_rms_rad", "rise_x_rms2", "velocity_error_rms_mps")


class RunnerHook:
    """The simulator's controller hook around a runner: the same `command(signals)` the MAVLink
    front end calls, returning the north and east acceleration setpoints of an MPC (an axis the
    controller has no input for stays with the vehicle's velocity loop: NaN, as it does over
    MAVLink, never a zero acceleration by omission) or, for a runner whose `setpoint` is
    "velocity" (a shaper), the shaped velocity setpoints."""

    def __init__(self, runner):
        self.runner = runner
        self.ts = runner.ts
        self.setpoint = getattr(runner, "setpoint", "acceleration")
        self.names = ("vn_sp", "ve_sp") if self.setpoint == "velocity" else ("an_sp", "ae_sp")
        self.ticks = 0

    def command(self, t: float, signals: dict) -> tuple[float, float]:
        out = self.runner.command(signals)
        self.ticks += 1
        if self.setpoint == "velocity":
            return out.get("vn_sp", signals["vn_sp"]), out.get("ve_sp", signals["ve_sp"])
        return out.get("an_sp", math.nan), out.get("ae_sp", math.nan)


def swing_links(result, axis: str = "n") -> dict:
    """True swing angles [rad] of one axis by name: swing_<axis> (link 1) and, for a double
    pendulum, swing2_<axis> (the lower link's absolute angle)."""
    sig = result.truth["signals"]
    links = {f"swing_{axis}": np.asarray(sig[f"swing_{axis}"])}
    if result.truth["params"]["payload"] == "double":
        ang = np.asarray(sig["angles"])
        a, b = ang[:, 2], ang[:, 3]
        links[f"swing2_{axis}"] = a if axis == "n" else np.arctan2(np.sin(b), np.cos(a) * np.cos(b))
    return links


def _rms(x) -> float:
    x = np.asarray(x, dtype=float)
    return float(np.sqrt(np.mean(x * x))) if x.size else None


def _mean(values) -> float | None:
    values = [v for v in values if v is not None]
    return float(np.mean(values)) if values else None


def step_class(size: float) -> str:
    return next(name for name, (lo, hi) in STEP_CLASSES.items() if lo <= abs(size) < hi)


def step_response_metrics(time, velocity, reference, swing=None, min_step: float = MIN_STEP) -> dict:
    """Step and hold metrics of one axis (module docstring): means over the steps, per step
    (`per_step`) and per step-size class (`classes`); `swing` (link 1) adds hold_swing_rms_rad."""
    time, velocity, reference = (np.asarray(a, dtype=float) for a in (time, velocity, reference))
    change = np.flatnonzero(np.abs(np.diff(reference)) > 1e-9) + 1
    bounds = list(change) + [len(reference)]
    dt = time[1] - time[0]
    tail = max(1, int(round(HOLD_TAIL_S / dt)))
    steps, windows = [], []
    for k, i in enumerate(change):
        end = bounds[k + 1]
        window = slice(max(i, end - tail), end)
        windows.append(window)
        before, after = reference[i - 1], reference[i]
        size = after - before
        if abs(size) < min_step:
            continue
        hold = float(time[end - 1] - time[i])
        v = velocity[i:end]
        rise = hold
        if abs(after - v[0]) > 1e-9:
            progress = (v - v[0]) / (after - v[0])
            t10, t90 = np.flatnonzero(progress >= 0.1), np.flatnonzero(progress >= 0.9)
            if len(t10):
                rise = float(time[i + t90[0]] - time[i + t10[0]]) if len(t90) else float(time[end - 1] - time[i + t10[0]])
        outside = np.flatnonzero(np.abs(v - after) > SETTLING_BAND * abs(size))
        last = outside[-1] + 1 if len(outside) else 0  # the last entry into the band
        settle = float(time[i + min(last, len(v) - 1)] - time[i])
        step = {"time_s": float(time[i]), "size_mps": float(size), "class": step_class(size), "hold_s": hold,
                "rise_time_s": rise, "settling_time_s": settle,
                "overshoot_pct": float(max(0.0, np.max((v - after) * np.sign(size))) / abs(size) * 100.0),
                "hold_velocity_error_rms_mps": _rms(velocity[window] - reference[window])}
        if swing is not None:
            step["hold_swing_rms_rad"] = _rms(swing[window])
        steps.append((step, window))

    def summary(chosen, holds) -> dict:
        out = {key: _mean(s[key] for s, _ in chosen) for key in ("rise_time_s", "settling_time_s", "overshoot_pct")}
        idx = np.concatenate([np.arange(w.start, w.stop) for w in holds]) if holds else np.zeros(0, int)
        out["hold_velocity_error_rms_mps"] = _rms(velocity[idx] - reference[idx]) if len(idx) else None
        if swing is not None:
            out["hold_swing_rms_rad"] = _rms(swing[idx]) if len(idx) else None
        out["steps"] = len(chosen)
        return out

    out = summary(steps, windows)
    out["classes"] = {name: summary(chosen, [w for _, w in chosen])
                      for name in STEP_CLASSES if (chosen := [s for s in steps if s[0]["class"] == name])}
    out["per_step"] = [s for s, _ in steps]
    return out


def axis_metrics(result, axis: str = "n") -> dict:
    """The metrics of one axis (module docstring): link 1's at the top, every link's swing
    RMS, peak and hold RMS under `links` (double pendulum)."""
    sig = result.truth["signals"]
    time = np.asarray(sig["time"])
    col = 0 if axis == "n" else 1
    reference = np.asarray(sig["reference"])[:, col]
    velocity = np.asarray(sig["velocity"])[:, col]
    moved = np.flatnonzero(np.abs(np.diff(reference)) > 1e-9)
    start = int(moved[0]) + 1 if len(moved) else 0
    links = swing_links(result, axis)
    first = f"swing_{axis}"
    out = {}
    per_link = {}
    for name, angle in links.items():
        a = angle[start:]
        per_link[name] = {"swing_rms_rad": _rms(a), "swing_peak_rad": float(np.max(np.abs(a)))}
        if name != first:
            per_link[name]["hold_swing_rms_rad"] = step_response_metrics(time, velocity, reference, angle)["hold_swing_rms_rad"]
    out.update(per_link[first])
    out["velocity_error_rms_mps"] = _rms(velocity[start:] - reference[start:])
    out.update(step_response_metrics(time, velocity, reference, links[first]))
    out["rise_x_rms2"] = out["rise_time_s"] * out["swing_rms_rad"] ** 2 if out["rise_time_s"] is not None else None
    accel = np.asarray(result.log["an_sp" if axis == "n" else "ae_sp"])
    out["peak_accel_sp_mps2"] = float(np.max(np.abs(accel)))
    if len(per_link) > 1:
        out["links"] = per_link
    return out


def metrics(result) -> dict:
    """The north axis's metrics (`axis_metrics`), with the east axis's under axes.e for a
    two-axis flight."""
    out = axis_metrics(result, "n")
    if result.truth["params"]["axes"] == "ne":
        out["axes"] = {"e": axis_metrics(result, "e")}
    return out


def fly(params, schedule, duration: float, seed: int = 0, runner=None):
    """A simulated flight of `schedule`, with the runner in the loop when given (PID alone otherwise)."""
    from ..sim import simulate

    hook = None
    if runner is not None:
        runner.reset()
        hook = RunnerHook(runner)
    return simulate(params, schedule, duration=duration, seed=seed, controller=hook)


def step_test_schedule(steps: int = 4, seed: int = 0, interval_s: tuple = (12.0, 16.0), start_s: float = 2.0):
    """A closed-loop test schedule of north steps of 2-3 m/s: setpoints alternate in sign with
    magnitudes U(1, 1.5) m/s (the first step, from hover, is 1-1.5 m/s), each held U(interval_s) s."""
    from ..sim import Schedule

    rng = np.random.default_rng([seed, 7])
    rows, t = [], start_s
    for k in range(steps):
        rows.append((round(t, 3), round(float((-1) ** k * rng.uniform(1.0, 1.5)), 3)))
        t += rng.uniform(*interval_s)
    return Schedule.steps(rows), t


def ratio(m: dict, base: dict, key: str) -> float | None:
    """m[key] / base[key] (None where either is missing or the base is zero)."""
    return m[key] / base[key] if m.get(key) is not None and base.get(key) else None


def ratios(m: dict, base: dict) -> dict:
    """`ratio` for each of RATIO_KEYS."""
    return {k: ratio(m, base, k) for k in RATIO_KEYS}


def closed_loop_report(flights: dict) -> tuple[dict, str]:
    """(summary, human text) of flights of one schedule by controller name ("mpc", "pid", "zv",
    ...): each one's `metrics`, and with "pid" among them `ratio` {name: ratios to PID's}
    (per axis under `ratio_axes` for a two-axis flight)."""
    report = {name: metrics(result) for name, result in flights.items()}
    if "pid" in report:
        pid = report["pid"]
        report["ratio"] = {name: ratios(m, pid) for name, m in report.items() if name != "pid"}
        if "axes" in pid:
            report["ratio_axes"] = {"e": {name: ratios(m["axes"]["e"], pid["axes"]["e"])
                                          for name, m in report.items() if name not in ("pid", "ratio")}}
    lines = []
    for name, m in report.items():
        if name in ("ratio", "ratio_axes"):
            continue
        ratio = report.get("ratio", {}).get(name)
        text = (f"\n{name}: swing RMS {np.degrees(m['swing_rms_rad']):.2f} deg, peak {np.degrees(m['swing_peak_rad']):.2f} deg, "
                f"rise {_fmt(m['rise_time_s'])} s, settling {_fmt(m['settling_time_s'])} s, "
                f"overshoot {_fmt(m['overshoot_pct'], 1)} %, hold velocity error {_fmt(m['hold_velocity_error_rms_mps'], 3)} m/s")
        if ratio:
            text += f" (x PID: RMS {_fmt(ratio['swing_rms_rad'])}, peak {_fmt(ratio['swing_peak_rad'])}, rise {_fmt(ratio['rise_time_s'])})"
        lines.append(text)
    return report, "".join(lines)


def _fmt(value, digits: int = 2) -> str:
    return "n/a" if value is None else f"{value:.{digits}f}"
