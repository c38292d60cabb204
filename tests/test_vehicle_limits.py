"""The vehicle's limits on what the runner sends (issue 25 High 1, Medium 9, 11, 12): shaper files'
amplitudes checked on load, shaped setpoints and their rate bounded, references beyond the speed
limit refused (CLI, in process, over the loopback link), implausible measurements and other
MAVLink senders never flown, a resealed controller's own bounds never trusted."""

from __future__ import annotations

import numpy as np
import pytest

from payloadctl.control.limits import VehicleLimits
from payloadctl.control.shaper import Shaper, shaper_document, zvd
from payloadctl.errors import DataError
from payloadctl.runner import Runner, ShaperRunner
from payloadctl.store.controller import seal, validate

from mpc_helpers import controller_document

MODE = [{"frequency_hz": 0.5, "damping_ratio": 0.05}]


def _shaper_file(times, amplitudes, kind="zvd", ts=0.03) -> dict:
    return seal(shaper_document(Shaper(np.array(times), np.array(amplitudes)), kind, MODE, ts))


@pytest.mark.parametrize("kind, amplitudes, message", [
    ("zvd", [1000.0, -999.0, 0.0], "of a zvd shaper must be non-negative"),
    ("zv", [1.2, -0.2], "of a zv shaper must be non-negative"),
    ("custom", [1000.0, -999.0, 0.0], "exceed 1 in magnitude"),
])
def test_a_resealed_shaper_with_unbounded_amplitudes_is_refused(kind, amplitudes, message):
    """The probe's resealed shaper (amplitudes [1000, -999, 0], summing to 1, self-tests matching)."""
    with pytest.raises(DataError, match=message):
        validate(_shaper_file([0.0, 1.0, 2.0][: len(amplitudes)], amplitudes, kind))


def test_shaped_setpoint_and_its_rate_are_bounded_by_the_vehicle():
    """A shaper of another kind (a negative impulse, bounded) that overshoots 2x: a step to 10 m/s
    gives at most the speed limit out, changing at most accel_mps2 ts per tick, starting from the
    measured velocity (2 m/s) rather than the shaper's own first value (0)."""
    doc = _shaper_file([0.0, 3.0, 6.0], [1.0, 1.0, -1.0], kind="custom")
    step = 15.0 * 0.03
    reference = [0.0] * 10 + [10.0] * 390

    def fly(limits):
        runner = ShaperRunner(doc, limits=limits)
        return np.array([runner.command({"vn_sp": r, "ve_sp": 0.0, "vn": 2.0, "ve": 0.0, "vd": 0.0})["vn_sp"]
                         for r in reference])

    out = fly(VehicleLimits(speed_mps=12.0, accel_mps2=15.0))
    assert out[0] == pytest.approx(2.0 - step)
    assert np.max(np.abs(np.diff(out))) <= step + 1e-12
    assert out.max() == pytest.approx(12.0)  # the 2x overshoot (20 m/s) clipped to the speed limit
    assert out[-1] == pytest.approx(10.0)
    free = fly(VehicleLimits(speed_mps=30.0, accel_mps2=15.0))
    assert free.max() == pytest.approx(20.0)


@pytest.mark.parametrize("signals, message", [
    ({"vn_sp": 1000.0, "ve_sp": 0.0}, "reference vn_sp = 1000 m/s is beyond the vehicle's speed limit 12 m/s"),
    ({"vn_sp": 1.0, "ve_sp": 1e30}, "reference ve_sp = 1e[+]30 m/s is beyond"),
    ({"vn_sp": 1.0, "ve_sp": 0.0, "vn": 1e6}, r"implausible measurement vn = 1e\+06, outside its physical range \[-100, 100\]"),
])
def test_a_runner_refuses_references_beyond_the_speed_limit_and_implausible_measurements(signals, message):
    shaper = ShaperRunner(seal(shaper_document(zvd(0.5, 0.05), "zvd", MODE, 0.03)))
    with pytest.raises(DataError, match=message):
        shaper.command(signals)
    mpc = Runner(controller_document()[0])
    with pytest.raises(DataError, match=message):
        mpc.command({"vn": 0.0, "swing_n": 0.0, **signals})
    with pytest.raises(DataError, match="implausible measurement swing_n = 4"):
        mpc.command({"vn": 0.0, "swing_n": 4.0, "vn_sp": 1.0})


def test_the_runner_never_exceeds_the_vehicle_limits_whatever_the_file_says():
    """Medium 12: a resealed controller with u_bar 14 m/s^2 and bounds +-15 puts at most the
    vehicle's acceleration limit on the wire; a tighter file bound still holds."""
    doc, _ = controller_document()
    forged = seal({**doc, "u_bar": [14.0], "bounds": {**doc["bounds"], "accel_min": -15.0, "accel_max": 15.0}})
    runner = Runner(forged, self_test=False)  # the forger would have recomputed the self-tests
    u = [runner.command({"vn": 0.0, "swing_n": 0.0, "vn_sp": 0.0})["an_sp"] for _ in range(20)]
    assert max(map(abs, u)) == pytest.approx(5.0)  # VehicleLimits().accel_mps2, not 14
    tight = Runner(forged, self_test=False, limits=VehicleLimits(accel_mps2=2.0))
    assert max(abs(tight.command({"vn": 0.0, "swing_n": 0.0, "vn_sp": 0.0})["an_sp"]) for _ in range(20)) == pytest.approx(2.0)
    honest = Runner(doc, limits=VehicleLimits(accel_mps2=15.0))  # the file's own 3 m/s^2 is the tighter
    assert max(abs(honest.command({"vn": 0.0, "swing_n": 0.0, "vn_sp": 10.0})["an_sp"]) for _ in range(20)) <= 3.0


def test_profile_limits_are_validated_on_load(tmp_path):
    from payloadctl.store.profile import read_profile

    base = tmp_path / "p.toml"
    base.write_text('vehicle_mass_kg = 0.8\n[limits]\nspeed_mps = 4.0\n')
    assert read_profile(base).limits == VehicleLimits(speed_mps=4.0)
    base.write_text('vehicle_mass_kg = 0.8\n[limits]\nspeed_mps = 1e9\n')
    with pytest.raises(DataError, match=r"limits.speed_mps must be a number in \(0, 30\]"):
        read_profile(base)
    base.write_text('vehicle_mass_kg = 0.8\n[limits]\nspeed = 4.0\n')
    with pytest.raises(DataError, match="limits.speed is unknown"):
        read_profile(base)


def test_run_controller_refuses_a_reference_beyond_the_speed_limit(tmp_path):
    """High 1 through the CLI: `run-controller shaper.json --reference 1000` exits 2 in one line,
    before connecting; --max-speed and the profile's [limits] set the bound."""
    from conftest import run_cli

    from payloadctl.store.controller import write_controller

    write_controller(tmp_path / "shaper.json", shaper_document(zvd(0.5, 0.05), "zvd", MODE, 0.03))
    r = run_cli("run-controller", "shaper.json", "--reference", "1000", "--connect", "udpin:127.0.0.1:1", check=2, cwd=tmp_path)
    assert r.stderr.strip().count("\n") == 0
    assert "--reference vn = 1000 m/s is beyond the vehicle's speed limit 12 m/s" in r.stderr
    r = run_cli("run-controller", "shaper.json", "--reference", "0,3", "--max-speed", "2", check=2, cwd=tmp_path)
    assert "--reference ve = 3 m/s is beyond the vehicle's speed limit 2 m/s" in r.stderr
    (tmp_path / "p.toml").write_text('vehicle_mass_kg = 0.8\n[limits]\nspeed_mps = 1.5\n')
    r = run_cli("run-controller", "shaper.json", "--reference", "2", "--profile", "p.toml", check=2, cwd=tmp_path)
    assert "limit 1.5 m/s" in r.stderr
    r = run_cli("run-controller", "shaper.json", "--max-accel", "100", check=2, cwd=tmp_path)
    assert "accel_mps2 must be a number in (0, 15]" in r.stderr


# --- over the loopback MAVLink link (the fake PX4 of test_offboard) ---

pytest.importorskip("pymavlink")


@pytest.mark.parametrize("px4, stop", [
    ({"vn_sp": lambda t: 1e30}, "reference vn_sp = 1e+30 m/s is beyond the vehicle's speed limit 12 m/s"),
    ({"vx": 1e6}, "implausible measurement vn = 1e+06, outside its physical range [-100, 100]"),
])
def test_link_values_beyond_the_limits_stop_before_any_setpoint(px4, stop):
    """High 1 and Medium 11 over MAVLink: a NAMED_VALUE_FLOAT vn_sp = 1e30 or LOCAL_POSITION_NED
    vx = 1e6 m/s is treated like NaN: nothing is sent, the front end stops (the failsafe takes over)."""
    from test_offboard import fly

    shaper = ShaperRunner(seal(shaper_document(zvd(0.5, 0.05), "zvd", MODE, 0.03)))
    for runner in (shaper, None):  # a shaper and the MPC
        _, result, setpoints, _ = fly(measure_for_s=3.0, duration_s=1.0, runner=runner, **px4)
        assert result["stopped"] == stop
        assert result["setpoints_sent"] == 0 and not setpoints


def test_only_the_autopilot_is_listened_to():
    """Medium 9: a second sender (system 99) with a heartbeat, vn_sp = 3 m/s and vx = -5 m/s
    interleaved with the autopilot's is ignored (the shaped setpoint follows the autopilot's
    vn_sp = 1 m/s), and the summary counts what was ignored; with --target-system the autopilot
    is the one named even when the other heartbeat comes first."""
    from test_offboard import fly

    for target, spoof_start in ((None, 0.3), (1, 0.0)):
        shaper = ShaperRunner(seal(shaper_document(zvd(0.5, 0.05), "zvd", MODE, 0.03)))
        spoofer = {"system": 99, "vx": -5.0, "vn_sp": lambda t: 3.0, "start_s": spoof_start}
        _, result, setpoints, _ = fly(measure_for_s=10.0, duration_s=1.5, runner=shaper, vn_sp=lambda t: 1.0,
                                      spoofer=spoofer, target_system=target, **({"start_s": 0.2} if target else {}))
        assert result["stopped"] is None and result["autopilot"] == "1/1"
        assert result["ignored_messages"]["99/1"] > 50
        vx = np.array([m.vx for _, m in setpoints])
        assert len(vx) > 30 and np.all(vx <= 1.0 + 1e-6)
