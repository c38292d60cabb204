"""The MAVLink front end against a fake PX4 on 127.0.0.1: setpoint stream, type_mask, rate,
values, the offboard request after the pre-stream, and the stop on stale measurements."""

from __future__ import annotations

import math
import socket
import threading
import time

import numpy as np
import pytest

pytest.importorskip("pymavlink")
from pymavlink import mavutil  # noqa: E402

from payloadctl.control.offboard import TYPE_MASK, LinkSettings, OffboardLink, type_mask  # noqa: E402
from payloadctl.runner import Runner  # noqa: E402

from mpc_helpers import controller_document  # noqa: E402


def free_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def fake_px4(port: int, received: list, measure_for_s: float, run_for_s: float, vz: float = 0.02,
             swing: float = 0.05, vn_sp=None, vx: float = 0.5, system: int = 1, start_s: float = 0.0,
             stop: threading.Event | None = None) -> None:
    """PX4 stand-in (MAVLink system `system`, component 1): heartbeat, LOCAL_POSITION_NED and
    NAMED_VALUE_FLOAT swing_n (and vn_sp(t) when given) at 50 Hz from `start_s` until
    `measure_for_s`, recording every message it receives until `run_for_s` or until `stop` is set."""
    link = mavutil.mavlink_connection(f"udpout:127.0.0.1:{port}", source_system=system, source_component=1)
    t0 = time.monotonic()
    while (now := time.monotonic() - t0) < run_for_s and not (stop is not None and stop.is_set()):
        if start_s <= now < measure_for_s:
            ms = int(now * 1e3)
            link.mav.heartbeat_send(2, 12, 0, 0, 4)
            link.mav.local_position_ned_send(ms, 0.0, 0.0, -10.0, vx, 0.0, vz)
            link.mav.named_value_float_send(ms, b"swing_n", swing)
            if vn_sp is not None:
                link.mav.named_value_float_send(ms, b"vn_sp", vn_sp(now))
        while (msg := link.recv_match(blocking=False)) is not None:
            received.append((time.monotonic() - t0, msg))
        time.sleep(0.02)
    link.close()


def fly(measure_for_s: float, duration_s: float, slow_tick_s: float = 0.0, late_after_s: float = 0.5, runner=None,
        spoofer: dict | None = None, target_system: int | None = None, **px4):
    """The front end against the fake PX4 (and a second sender with the `spoofer` keywords of
    `fake_px4`, if given); the deadline slack is generous (0.5 s) so that a loaded test machine
    does not trip it, except where a test slows the ticks on purpose."""
    runner = runner or Runner(controller_document()[0])
    if slow_tick_s:
        command = runner.command
        runner.command = lambda signals: (time.sleep(slow_tick_s), command(signals))[1]
    port, received = free_port(), []
    px4 = threading.Thread(target=fake_px4, args=(port, received, measure_for_s, duration_s + 0.8), kwargs=px4)
    px4.start()
    other = None
    if spoofer is not None:
        other = threading.Thread(target=fake_px4, args=(port, received, measure_for_s, duration_s + 0.8), kwargs=spoofer)
        other.start()
    settings = LinkSettings(reference=(1.0, 0.0), duration_s=duration_s, prestream_s=0.5, stale_after_s=0.1,
                            connect_timeout_s=5.0, late_after_s=late_after_s, target_system=target_system)
    result = OffboardLink(runner, f"udpin:127.0.0.1:{port}", settings).run()
    px4.join()
    if other is not None:
        other.join()
    setpoints = [(t, m) for t, m in received if m.get_type() == "SET_POSITION_TARGET_LOCAL_NED"]
    return runner, result, setpoints, received


def test_setpoint_stream_type_mask_rate_and_values():
    runner, result, setpoints, received = fly(measure_for_s=10.0, duration_s=1.5)
    assert result["stopped"] is None and result["offboard_requested"]
    assert TYPE_MASK == 0b110000111111  # position, velocity, yaw, yaw rate ignored; acceleration used
    assert type_mask(["an_sp", "ae_sp"]) == TYPE_MASK
    # this controller is north-only: east goes as the reference velocity vy, afy ignored (never afy = 0)
    assert type_mask(runner.inputs) == 0b110010101111 == 3247
    assert len(setpoints) == result["setpoints_sent"] >= 40  # 1.5 s at 33 Hz, a few lost to the start
    first = setpoints[0][1]
    assert all(m.type_mask == 3247 and m.coordinate_frame == mavutil.mavlink.MAV_FRAME_LOCAL_NED for _, m in setpoints)
    # the stream's first value is the runner's command for the same measurements (a fresh
    # runner, after the same untimed warm-up solve); MAVLink carries float32
    twin = Runner(runner.document)
    signals = {"vn": 0.5, "swing_n": 0.05, "vn_sp": 1.0}
    twin.command(signals)
    twin.reset()
    expected = twin.command(signals)["an_sp"]
    assert first.afx == pytest.approx(expected, abs=1e-6)
    assert first.afz == pytest.approx(-0.02, abs=1e-6) and np.isnan(first.afy) and first.vy == 0.0
    times = np.array([t for t, _ in setpoints])
    assert (len(times) - 1) / (times[-1] - times[0]) == pytest.approx(1 / 0.03, rel=0.1)  # one per ts = 30 ms
    commands = [(t, m) for t, m in received if m.get_type() == "COMMAND_LONG"]
    assert len(commands) == 1 and commands[0][1].command == 176 and commands[0][1].param2 == 6
    assert commands[0][0] - setpoints[0][0] >= 0.4  # offboard is requested only after the pre-stream


def test_a_shaper_file_streams_its_shaped_velocity_setpoints():
    """A shaper file (kind shaper) flies over the link as velocity setpoints (type_mask 3527):
    a ZV shaper for 1 Hz sends half of a 1 m/s step of vn_sp and the rest 0.5 s later, each
    change at most the vehicle's acceleration limit (5 m/s^2) per tick, from the measured 0.5 m/s."""
    from payloadctl.control.shaper import shaper_document, zv
    from payloadctl.runner import ShaperRunner
    from payloadctl.store.controller import seal

    shaper = ShaperRunner(seal(shaper_document(zv(1.0, 0.0), "zv", [{"frequency_hz": 1.0, "damping_ratio": 0.0}], 0.03)))
    step_at = 1.0  # fake PX4 time [s]
    runner, result, setpoints, _ = fly(measure_for_s=10.0, duration_s=2.5, runner=shaper,
                                       vn_sp=lambda t: 1.0 if t >= step_at else 0.0)
    assert result["stopped"] is None and type_mask(None) == 0b110111000111 == 3527
    assert len(setpoints) == result["setpoints_sent"] >= 60
    assert all(m.type_mask == 3527 and m.vz == 0.0 and m.vy == 0.0 and np.isnan(m.afx) for _, m in setpoints)
    vx = np.array([m.vx for _, m in setpoints])
    times = np.array([t for t, _ in setpoints])
    step = 5.0 * 0.03  # VehicleLimits().accel_mps2 ts
    assert vx[0] == pytest.approx(0.5 - step) and vx[-1] == pytest.approx(1.0)
    assert np.max(np.abs(np.diff(vx))) <= step + 1e-6
    half = times[np.isclose(vx, 0.5, atol=1e-6)]  # the first impulse only
    assert half[-1] - half[0] == pytest.approx(0.5 - 0.5 / 5.0, abs=0.1)  # less the ramp up to it
    ramps = (vx > 1e-6) & (vx < 1 - 1e-6) & ~np.isclose(vx, 0.5, atol=1e-6)
    assert np.sum(ramps) <= 2 * 3 + 2 + 4  # the ramps out of 0.5 m/s and between the levels, the split ticks


def test_stale_measurements_stop_the_stream():
    _, result, setpoints, _ = fly(measure_for_s=1.0, duration_s=3.0)
    assert result["stopped"].startswith("stale measurement")
    last = setpoints[-1][0]
    assert last < 1.0 + 0.1 + 0.15  # nothing after the measurements went stale (plus delivery slack)
    assert result["seconds"] < 1.5


def test_missed_deadline_stops_the_stream():
    """Ticks that take longer than the slack (here 60 ms against 50 ms) end the stream at once."""
    _, result, setpoints, _ = fly(measure_for_s=3.0, duration_s=2.0, slow_tick_s=0.06, late_after_s=0.05)
    assert result["stopped"].startswith("missed deadline (tick took")
    assert result["setpoints_sent"] == 0 and not setpoints  # the first slow tick sends nothing


@pytest.mark.parametrize("field", ["vz", "swing"])
@pytest.mark.parametrize("value", [float("nan"), float("inf")])
def test_non_finite_measurement_stops_before_any_setpoint(field, value):
    """Hardening 1: a NaN or inf velocity (vertical too) or swing never reaches a setpoint."""
    _, result, setpoints, _ = fly(measure_for_s=3.0, duration_s=1.0, **{field: value})
    assert result["stopped"].startswith("non-finite measurement")
    assert result["setpoints_sent"] == 0 and not setpoints


def test_setpoint_is_checked_finite_field_by_field():
    """Every field of the setpoint (the vertical one too) is checked before it is sent."""
    runner = Runner(controller_document()[0])
    link = OffboardLink(runner, "udpin:127.0.0.1:1")
    good = link.setpoint({"vn": 0.5, "swing_n": 0.05, "vd": 0.1, "vn_sp": 1.0, "ve_sp": 0.0})
    assert len(good) == 6 and good[5] == pytest.approx(-0.1) and math.isfinite(good[3])
    runner.command = lambda signals: {"an_sp": float("nan")}
    assert link.setpoint({"vn": 0.5, "swing_n": 0.05, "vd": 0.1, "vn_sp": 1.0, "ve_sp": 0.0}).startswith("non-finite setpoint")


def test_run_controller_exits_non_zero_on_a_nan_vertical_speed(tmp_path):
    """Hardening 1 through the CLI: vz = NaN from the vehicle -> nothing sent, exit 3, one line."""
    from conftest import run_cli
    from payloadctl.canonical import dumps_json

    path = tmp_path / "c.json"
    path.write_text(dumps_json(controller_document()[0]))
    port, received, stop = free_port(), [], threading.Event()
    # the stand-in sends until the command has ended, however long a loaded machine takes to start it
    px4 = threading.Thread(target=fake_px4, args=(port, received, 120.0, 120.0), kwargs={"vz": float("nan"), "stop": stop})
    px4.start()
    try:
        r = run_cli("run-controller", path, "--connect", f"udpin:127.0.0.1:{port}", "--connect-timeout", "60",
                    "--duration", "1", check=3)  # the timeout a bound only: the NaN ends it at the first message
    finally:
        stop.set()
        px4.join()
    assert "non-finite measurement vd = nan" in r.stderr
    assert not [m for _, m in received if m.get_type() == "SET_POSITION_TARGET_LOCAL_NED"]


def test_run_controller_takes_a_shaper_file(tmp_path):
    """run-controller loads a shaper file (once refused, exit 2) and waits for the vehicle's
    measurements like for an MPC: with no peer it gives up after --connect-timeout (exit 3)."""
    from conftest import run_cli

    from payloadctl.control.shaper import shaper_document, zvd
    from payloadctl.store.controller import write_controller

    write_controller(tmp_path / "shaper.json", shaper_document(zvd(0.5, 0.05), "zvd", [{"frequency_hz": 0.5, "damping_ratio": 0.05}], 0.03))
    result = run_cli("run-controller", "shaper.json", "--connect", f"udpin:127.0.0.1:{free_port()}", "--connect-timeout", "0.5",
                     check=3, cwd=tmp_path)
    assert "shaper zvd, 2.00 s, self-tests passed" in result.stderr
    assert "no heartbeat and measurements (LOCAL_POSITION_NED vn, ve, vd) within 0.5 s" in result.stderr


def test_a_measurement_a_busy_machine_delays_is_not_stale():
    """Issue 21: the loopback demo stopped after 4 setpoints on a busy laptop (stale after 100 ms):
    by default a measurement 150 ms old still commands, one 300 ms old stops it, and the stop names
    the option."""
    import time

    from payloadctl.control.offboard import STALE_AFTER_S

    link = OffboardLink(Runner(controller_document()[0]), "udpin:127.0.0.1:1")
    assert link.settings.stale_after_s == STALE_AFTER_S == 0.25
    now = time.monotonic()
    for age, fresh in [(0.15, True), (0.3, False)]:
        link.values = {name: (0.0, now - age) for name in ("vn", "swing_n", "vd")}
        assert (link._signals(now) is not None) is fresh, age


def test_run_controller_probe_every_reaches_the_in_flight_hand_over(monkeypatch):
    """Issue 26: `run-controller --identify-in-flight --probe-every S` probes the engaged controller every
    S vehicle seconds (the hand-over's watch_every_s; a run without it never probes); --probe-every
    alone is a usage error naming --identify-in-flight, and --help states its unit."""
    from conftest import run_cli_here

    from payloadctl.control.offboard import InflightLink
    from payloadctl.errors import DataError

    seen = []

    def run(self):  # no vehicle: the hand-over the command built is all this test needs
        seen.append(self.handover.settings)
        raise DataError("no vehicle in this test", self.connect)

    monkeypatch.setattr(InflightLink, "run", run)
    for extra, probes in ((["--probe-every", "20"], 20.0), ([], None)):
        r = run_cli_here("run-controller", "--identify-in-flight", "--connect", "udpin:127.0.0.1:14999", *extra, check=3)
        assert "no vehicle in this test" in r.stderr and seen[-1].watch_every_s == probes
    r = run_cli_here("run-controller", "c.json", "--probe-every", "20", check=2)
    assert "--probe-every" in r.stderr and "need --identify-in-flight" in r.stderr
    r = run_cli_here("run-controller", "--help")
    text = " ".join(r.stdout.split("--probe-every", 1)[1].split("--log", 1)[0].split())
    assert "seconds [vehicle s]" in text and "10 <= x <= 600" in text


def test_the_in_flight_link_asks_anew_only_after_the_hand_over_took_the_last_result():
    """Over MAVLink an identification often takes longer than --identify-every: the next one is due as the
    last result arrives. It must be asked for after the hand-over took that result, so that its swing
    mode is among those the next one must agree with ("consistent"; asked in the same tick, the mode was
    missing and the double pendulum seed 11 failed twice)."""
    import queue

    from payloadctl.control.inflight import Handover, HandoverSettings
    from payloadctl.control.offboard import InflightLink

    h = Handover(0.03, Runner, HandoverSettings(latency_s=0.0))  # as run-controller: a result is used on arrival
    rng = np.random.default_rng(1)
    t, signals = 0.0, {}
    while (request := h.request(t)) is None:  # noise up to the first identification, due at 15 s
        signals = dict(zip(("vn", "ve", "vd", "swing_n", "swing_e", "an_sp", "ae_sp"), rng.normal(0.0, 0.1, 7)))
        h.observe(t, signals, (signals["an_sp"], signals["ae_sp"]))
        t += 0.03
    link = InflightLink(h, "udpin:127.0.0.1:1")
    jobs = []
    link.jobs = type("Jobs", (), {"put": lambda self, job: jobs.append(job)})()
    link.worker = type("Worker", (), {"is_alive": lambda self: True, "exitcode": None})()
    link.built, link.running = queue.SimpleQueue(), (request, time.perf_counter())
    found = {"omega": 3.7, "damping_ratio": 0.05, "k_mps2_rad": 2.5}
    link.built.put((None, {"passed": False, "checks": [{"check": "consistent", "passed": False, "detail": "alone"}],
                           "swing_mode": found, "model": None, "seconds": {}, "samples": 500}, None))
    h.next_identification = t  # the next one is due already (the last took longer than the period)
    link._identify(t)
    assert jobs == [] and link.running is None  # the result delivered; nothing asked in its tick
    h.step(t + 0.03, signals)  # the hand-over takes it
    link._identify(t + 0.03)
    assert len(jobs) == 1 and found in jobs[0][1]  # the next one agrees with it or fails
