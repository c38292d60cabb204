"""Issue 7's proof, as a user runs it: a training flight simulated with the default sensor
noise (swing 0.3 deg std to 5 Hz, velocity 0.01 m/s), ingest, smooth, search, export-mpc, then
`simulate --controller --compare-pid --json` on a different schedule of 2-3 m/s steps. The
MPC must cut swing RMS and peak by half against PID alone, with a 10-90% rise time at most
1.4 times PID's (l = 1 m; benchmarks/bench_closed_loop.py prints every payload)."""

from __future__ import annotations

import math

import pytest

from payloadctl.control.closed_loop import step_response_metrics, step_test_schedule

from conftest import EXAMPLES


@pytest.fixture(scope="module")
def flown(tmp_path_factory):
    from conftest import run_cli

    work = tmp_path_factory.mktemp("closed_loop")
    schedule, duration = step_test_schedule(4, seed=0)
    (work / "steps.csv").write_text("time_s,vn_sp\n" + "".join(f"{t},{v}\n" for t, v in zip(schedule.time_s, schedule.vn_sp)))

    def cli(*args):
        return run_cli(*args, cwd=work)

    cli("simulate", "-o", "train.ulg", "--duration", "300", "--seed", "1", "--length", "1.0")
    cli("ingest", "train.ulg", "-p", EXAMPLES / "honeybee.toml", "-o", "train.parquet")
    cli("smooth", "train.parquet", "-o", "smooth.parquet")
    cli("search", "smooth.parquet", "-o", "search.parquet", "--method", "dmdc", "--delays", "4:24:4",
        "--rank", "2:24", "--train-seconds", "240", "--model", "model.json")
    cli("export-mpc", "model.json", "-o", "controller.json")
    result = cli("simulate", "-o", "test.parquet", "--schedule", "steps.csv", "--duration", f"{duration:.3f}",
                 "--seed", "7", "--length", "1.0", "--controller", "controller.json", "--compare-pid", "--json")
    return result.json()["closed_loop"]


def test_mpc_halves_the_swing_without_slowing_down_too_much(flown):
    mpc, pid = flown["mpc"], flown["pid"]
    assert pid["peak_accel_sp_mps2"] > 4.0  # the schedule drives PID into its acceleration limit region
    assert mpc["swing_rms_rad"] <= 0.5 * pid["swing_rms_rad"]
    assert mpc["swing_peak_rad"] <= 0.5 * pid["swing_peak_rad"]
    assert mpc["rise_time_s"] <= 1.4 * pid["rise_time_s"]
    assert mpc["settling_time_s"] < pid["settling_time_s"]  # PID's is its own overshoot
    assert math.degrees(mpc["swing_peak_rad"]) < 13.0  # the soft 11.5 deg bound, give or take the model
    assert mpc["steps"] == pid["steps"] == 4


def test_step_metrics_on_a_known_response():
    """A first-order response with time constant tau: 10-90% rise = tau ln 9, 5% settling = tau ln 20."""
    import numpy as np

    t = np.arange(0, 20, 0.001)
    sp = np.where(t >= 1.0, 2.0, 0.0)
    v = np.where(t >= 1.0, 2.0 * (1 - np.exp(-(t - 1.0) / 0.5)), 0.0)
    m = step_response_metrics(t, v, sp)
    assert m["rise_time_s"] == pytest.approx(0.5 * math.log(9), abs=2e-3)
    assert m["settling_time_s"] == pytest.approx(0.5 * math.log(20), abs=2e-3)
