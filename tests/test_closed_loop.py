"""Issues 7 and 12 as a user runs them: a training flight simulated with the default sensor
noise (swing 0.3 deg std to 5 Hz, velocity 0.01 m/s), ingest, smooth, search, export-mpc with
its defaults (the structured control model and the reference ramp), then `simulate --controller
--compare pid,zv,zvd --json` on a different schedule of 2-3 m/s steps, for a 1 m and a 0.5 m
cable (benchmarks/bench_closed_loop.py prints every payload and scenario). The MPC must beat
the better input shaper on the swing-vs-rise trade, settle about as fast as PID and hold.
"""

from __future__ import annotations

import math

import pytest

from payloadctl.control.closed_loop import step_response_metrics, step_test_schedule

from conftest import EXAMPLES


def fly_pipeline(work, length: float) -> dict:
    """Train, identify, export and fly one cable length; the `closed_loop` summary."""
    from conftest import run_cli_here  # in this process: six commands, their kernels loaded once

    schedule, duration = step_test_schedule(4, seed=0)
    (work / "steps.csv").write_text("time_s,vn_sp\n" + "".join(f"{t},{v}\n" for t, v in zip(schedule.time_s, schedule.vn_sp)))

    def cli(*args):
        return run_cli_here(*args, cwd=work)

    plant = ("--length", str(length))
    cli("simulate", "-o", "train.ulg", "--duration", "300", "--seed", "1", *plant)
    cli("ingest", "train.ulg", "--profile", EXAMPLES / "honeybee.toml", "-o", "train.parquet")
    cli("smooth", "train.parquet", "-o", "smooth.parquet")
    cli("search", "smooth.parquet", "-o", "search.parquet", "--method", "dmdc", "--delays", "4:24:4",
        "--rank", "2:24", "--train-seconds", "240", "--model", "model.json")
    cli("export-mpc", "model.json", "-o", "controller.json")
    result = cli("simulate", "-o", "test.parquet", "--schedule", "steps.csv", "--duration", f"{duration:.3f}",
                 "--seed", "7", *plant, "--controller", "controller.json", "--compare", "pid,zv,zvd", "--json")
    return result.json()["closed_loop"]


@pytest.fixture(scope="module", params=[1.0, 0.5], ids=["l1", "l0.5"])
def flown(request, tmp_path_factory):
    return request.param, fly_pipeline(tmp_path_factory.mktemp(f"closed_loop_{request.param}"), request.param)


def test_mpc_beats_the_better_shaper(flown):
    """Issue 12's trade: rise x RMS^2 and swing peak at most 0.95 x those of the better shaper
    (ZV or ZVD, the lower rise x RMS^2), settling at most 1.2 x PID's, no sustained oscillation."""
    length, loop = flown
    mpc, pid = loop["mpc"], loop["pid"]
    better = min((loop["zv"], loop["zvd"]), key=lambda m: m["rise_x_rms2"])
    assert pid["peak_accel_sp_mps2"] > 4.0  # the schedule drives PID into its acceleration limit region
    assert mpc["rise_x_rms2"] <= 0.95 * better["rise_x_rms2"]
    assert mpc["swing_peak_rad"] <= 0.95 * better["swing_peak_rad"]
    assert mpc["settling_time_s"] <= 1.2 * pid["settling_time_s"]
    assert mpc["hold_velocity_error_rms_mps"] <= max(1.5 * pid["hold_velocity_error_rms_mps"], 0.05)
    assert mpc["hold_swing_rms_rad"] < pid["hold_swing_rms_rad"]
    assert mpc["steps"] == pid["steps"] == 4


def test_shapers_fly_beside_the_mpc_on_the_same_schedule(flown):
    """ZV and ZVD, tuned to the closed-loop swing mode of the controller file's model, scored
    against the unshaped reference: less swing than PID, paid for in rise time."""
    length, loop = flown
    assert set(loop) == {"mpc", "pid", "zv", "zvd", "ratio"} and set(loop["ratio"]) == {"mpc", "zv", "zvd"}
    for name in ("mpc", "pid", "zv", "zvd"):
        m = loop[name]
        assert m["steps"] == 4 and len(m["per_step"]) == 4
        for key in ("overshoot_pct", "hold_velocity_error_rms_mps", "hold_swing_rms_rad", "rise_x_rms2", "classes"):
            assert m[key] is not None
    zv, zvd, pid = loop["zv"], loop["zvd"], loop["pid"]
    assert zvd["swing_rms_rad"] < zv["swing_rms_rad"] < 0.6 * pid["swing_rms_rad"]
    assert zvd["swing_peak_rad"] < 0.45 * pid["swing_peak_rad"]
    assert pid["rise_time_s"] < zv["rise_time_s"] < zvd["rise_time_s"]
    # PID's swing rings through every hold; the shapers' has died out
    assert zvd["hold_swing_rms_rad"] < 0.5 * pid["hold_swing_rms_rad"]
    assert loop["ratio"]["zvd"]["swing_rms_rad"] == pytest.approx(zvd["swing_rms_rad"] / pid["swing_rms_rad"])


def test_step_metrics_on_a_known_response():
    """A first-order response with time constant tau: 10-90% rise = tau ln 9, 5% settling = tau ln 20."""
    import numpy as np

    t = np.arange(0, 20, 0.001)
    sp = np.where(t >= 1.0, 2.0, 0.0)
    v = np.where(t >= 1.0, 2.0 * (1 - np.exp(-(t - 1.0) / 0.5)), 0.0)
    m = step_response_metrics(t, v, sp)
    assert m["rise_time_s"] == pytest.approx(0.5 * math.log(9), abs=2e-3)
    assert m["settling_time_s"] == pytest.approx(0.5 * math.log(20), abs=2e-3)
