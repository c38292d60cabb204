"""Closed loop: the simulator flown with the onboard runner in place of the PID velocity loop,
and the step-response metrics that compare it with the PID-only baseline.

Metrics are computed on the simulator's true (noise-free) signals on its 200 Hz log grid:
swing RMS and peak over the flight from the first step on (every pendulum link), and per
velocity step (changes of at least `min_step` m/s) the 10-90% rise time and the 5% settling
time (the last entry into a band of 5% of the step size around the new setpoint before the
next step; a step that never settles counts its whole interval), averaged over the steps.
"""

from __future__ import annotations

import math

import numpy as np


class RunnerHook:
    """The simulator's controller hook around a Runner: the same `Runner.command` the MAVLink
    front end calls, with the north (and east) acceleration setpoints it returns; an axis the
    controller has no input for stays with the vehicle's velocity loop (NaN), as it does over
    MAVLink, never a zero acceleration by omission."""

    def __init__(self, runner):
        self.runner = runner
        self.ts = runner.ts
        self.ticks = 0

    def command(self, t: float, signals: dict) -> tuple[float, float]:
        out = self.runner.command(signals)
        self.ticks += 1
        return out.get("an_sp", math.nan), out.get("ae_sp", math.nan)


def swing_links(result) -> dict:
    """True swing angles [rad] by name: swing_n (link 1) and, for a double pendulum, swing2_n."""
    sig = result.truth["signals"]
    links = {"swing_n": np.asarray(sig["swing_n"])}
    if result.truth["params"]["payload"] == "double":
        links["swing2_n"] = np.asarray(sig["angles"])[:, 2]
    if result.truth["params"]["axes"] == "ne":
        links["swing_e"] = np.asarray(sig["swing_e"])
    return links


def step_response_metrics(time, velocity, setpoint, min_step: float = 0.2) -> dict:
    """Mean 10-90% rise time and 5% settling time [s] over the setpoint steps of one axis."""
    change = np.flatnonzero(np.abs(np.diff(setpoint)) > 1e-9) + 1
    bounds = list(change) + [len(setpoint)]
    rises, settles = [], []
    for k, i in enumerate(change):
        end = bounds[k + 1]
        before, after = setpoint[i - 1], setpoint[i]
        size = after - before
        if abs(size) < min_step:
            continue
        progress = (velocity[i:end] - velocity[i]) / (after - velocity[i]) if abs(after - velocity[i]) > 1e-9 else None
        if progress is None:
            continue
        t10 = np.flatnonzero(progress >= 0.1)
        t90 = np.flatnonzero(progress >= 0.9)
        if len(t10) and len(t90):
            rises.append(time[i + t90[0]] - time[i + t10[0]])
        outside = np.flatnonzero(np.abs(velocity[i:end] - after) > 0.05 * abs(size))
        last = outside[-1] + 1 if len(outside) else 0
        settles.append(time[min(i + last, end - 1)] - time[i])
    return {"rise_time_s": float(np.mean(rises)) if rises else None,
            "settling_time_s": float(np.mean(settles)) if settles else None,
            "steps": len(settles)}


def metrics(result, axis: str = "n") -> dict:
    """swing_rms_rad, swing_peak_rad (link 1; per link under `links`), rise_time_s, settling_time_s."""
    sig = result.truth["signals"]
    time = np.asarray(sig["time"])
    col = 0 if axis == "n" else 1
    setpoint = np.asarray(result.log["vn_sp" if axis == "n" else "ve_sp"])
    start = int(np.argmax(np.abs(np.diff(setpoint)) > 1e-9)) if np.any(np.diff(setpoint)) else 0
    links = {}
    for name, angle in swing_links(result).items():
        a = angle[start:]
        links[name] = {"swing_rms_rad": float(np.sqrt(np.mean(a * a))), "swing_peak_rad": float(np.max(np.abs(a)))}
    out = dict(links["swing_n"])
    out.update(step_response_metrics(time, np.asarray(sig["velocity"])[:, col], setpoint))
    out["peak_accel_sp_mps2"] = float(np.max(np.abs(result.log["an_sp" if axis == "n" else "ae_sp"])))
    if len(links) > 1:
        out["links"] = links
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


def closed_loop_report(result, params, schedule, duration: float, seed: int, compare_pid: bool) -> tuple[dict, str]:
    """(summary, human text) of a closed-loop flight, with the PID-only baseline when asked."""
    report = {"mpc": metrics(result)}
    if compare_pid:
        report["pid"] = metrics(fly(params, schedule, duration, seed, None))
        report["ratio"] = {k: (report["mpc"][k] / report["pid"][k] if report["mpc"][k] is not None and report["pid"][k] else None)
                           for k in ("swing_rms_rad", "swing_peak_rad", "rise_time_s", "settling_time_s")}
    lines = []
    for name in ("mpc", "pid"):
        if name in report:
            m = report[name]
            lines.append(f"\n{name}: swing RMS {np.degrees(m['swing_rms_rad']):.2f} deg, peak {np.degrees(m['swing_peak_rad']):.2f} deg, "
                         f"rise {_fmt(m['rise_time_s'])} s, settling {_fmt(m['settling_time_s'])} s")
    return report, "".join(lines)


def _fmt(value) -> str:
    return "n/a" if value is None else f"{value:.2f}"
