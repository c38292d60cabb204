"""The onboard chain flown for real over MAVLink on 127.0.0.1: `simulate --mavlink` (a PX4-like
vehicle, 2x real time) flown by `run-controller` from another process, against the in-process
`simulate --controller` on the same schedule and seed; the offboard-loss failsafe when
run-controller is killed; OFFBOARD refused without a setpoint stream. Every process and wait
is bounded in time; the vehicle binds port 0 and prints the port it got."""

from __future__ import annotations

import math
import os
import re
import subprocess
import sys
import threading
import time

import numpy as np
import pytest

pytest.importorskip("pymavlink")
from pymavlink import mavutil  # noqa: E402

from payloadctl.px4_modes import LOITER, OFFBOARD, POSCTL, custom_mode  # noqa: E402
from payloadctl.sim.mavlink_vehicle import braking_speed, setpoint_axes  # noqa: E402

from conftest import run_cli  # noqa: E402
from mpc_helpers import controller_document  # noqa: E402

SPEED_UP = 2
#: generous slack for a loaded test machine (vehicle seconds; 2x: half that in wall time)
SLACK = ("--stale-after", "0.3", "--late-after", "0.2")


class Process:
    """`payloadctl ARGS` in the background, its stderr collected line by line."""

    def __init__(self, *args, cwd):
        self.proc = subprocess.Popen([sys.executable, "-m", "payloadctl", *map(str, args)], cwd=cwd, text=True,
                                     stdout=subprocess.PIPE, stderr=subprocess.PIPE, env={**os.environ, "COLUMNS": "200"})
        self.lines: list[str] = []
        self.reader = threading.Thread(target=lambda: self.lines.extend(iter(self.proc.stderr.readline, "")), daemon=True)
        self.reader.start()

    def wait_for(self, pattern: str, timeout_s: float = 30.0) -> re.Match:
        end = time.monotonic() + timeout_s
        while time.monotonic() < end:
            for line in list(self.lines):
                if (m := re.search(pattern, line)) is not None:
                    return m
            if self.proc.poll() is not None and not self.reader.is_alive():
                break
            time.sleep(0.02)
        self.proc.kill()
        raise AssertionError(f"no {pattern!r} on stderr within {timeout_s} s:\n{''.join(self.lines)}")

    def finish(self, timeout_s: float = 60.0) -> tuple[int, str]:
        try:
            out = self.proc.stdout.read() if self.proc.wait(timeout_s) is not None else ""
        except subprocess.TimeoutExpired:
            self.proc.kill()
            raise
        self.reader.join(5)
        return self.proc.returncode, out


def vehicle(work, schedule: str, duration: float, output: str, *extra) -> tuple[Process, int]:
    (work / "schedule.csv").write_text(schedule)
    v = Process("simulate", "--mavlink", "udp:127.0.0.1:0", "--speed-up", SPEED_UP, "--schedule", "schedule.csv",
                "--duration", duration, "--seed", 3, "--json", "-o", output, *extra, cwd=work)
    return v, int(v.wait_for(r"vehicle on udp:127\.0\.0\.1:(\d+)", timeout_s=300).group(1))  # minutes: a busy machine


@pytest.fixture(scope="module")
def controller(tmp_path_factory):
    from payloadctl.store.controller import write_controller

    path = tmp_path_factory.mktemp("mavlink") / "controller.json"
    write_controller(path, controller_document()[0])  # north-only: vn, swing_n -> an_sp
    return path


def test_run_controller_flies_the_vehicle_like_the_in_process_closed_loop(controller, tmp_path):
    """North steps of 1.2 m/s and an east step of 0.4 m/s (axes ne), 18 s: the swing RMS over
    MAVLink within 10% of `simulate --controller` on the same schedule and seed; east, which
    this controller has no input for, flown by the vehicle's velocity loop in both."""
    import json

    import pandas as pd

    schedule, duration = "time_s,vn_sp,ve_sp\n3,1.2,0.4\n11,-1.2,0.4\n", 18.0
    plant = ("--axes", "ne")
    v, port = vehicle(tmp_path, schedule, duration, "mavlink.parquet", *plant, "--compare-pid")
    rc = run_cli("run-controller", controller, "--connect", f"udpout:127.0.0.1:{port}", "--speed-up", SPEED_UP,
                 "--duration", duration - 0.5, *SLACK, "--json", cwd=tmp_path)
    code, out = v.finish()
    assert code == 0, "".join(v.lines)
    flown, link = json.loads(out), rc.json()
    assert link["stopped"] is None and link["type_mask"] == 3247  # east as velocity vy, afy ignored
    record = flown["mavlink"]
    assert [e["mode"] for e in record["events"]] == ["OFFBOARD"] and record["final_mode"] == "OFFBOARD"
    assert record["offboard_s"] > duration - 2.0 and record["setpoints_rejected"] == {}
    assert record["setpoints_received"] >= 0.95 * link["setpoints_sent"]

    local = run_cli("simulate", "--controller", controller, "--schedule", "schedule.csv", "--duration", duration,
                    "--seed", 3, *plant, "--json", "-o", "local.parquet", cwd=tmp_path).json()
    over, here, pid = (d["swing_rms_rad"] for d in (flown["closed_loop"]["mpc"], local["closed_loop"]["mpc"],
                                                    flown["closed_loop"]["pid"]))
    print(f"swing RMS: over MAVLink {math.degrees(over):.3f} deg, in process {math.degrees(here):.3f} deg, "
          f"PID alone {math.degrees(pid):.3f} deg")
    assert over == pytest.approx(here, rel=0.10)
    assert over < 0.7 * pid  # the link really carried the swing damping
    for name in ("mavlink.parquet", "local.parquet"):  # east held at its reference, over the link and in process
        table = pd.read_parquet(tmp_path / name)
        late = table["time"] > table["time"].iloc[-1] - 3.0
        assert table.loc[late, "ve"].mean() == pytest.approx(0.4, abs=0.05)


def test_run_controller_stops_on_a_vehicle_clock_at_another_speed(controller, tmp_path):
    """A vehicle at 2x flown without --speed-up: the clock check stops commanding (exit 3)
    within about a second, and the vehicle, which may have entered OFFBOARD, holds."""
    import json

    v, port = vehicle(tmp_path, "time_s,vn_sp\n1,0.5\n", 5.0, "clock.parquet", "--offboard-loss-timeout", "0.5")
    rc = run_cli("run-controller", controller, "--connect", f"udpout:127.0.0.1:{port}", "--prestream", "0.2",
                 "--late-after", "0.2", "--json", check=3, cwd=tmp_path)
    assert re.search(r"the vehicle's clock runs at (1\.[6-9]|2\.[0-4])\dx real time, not the 1x", rc.stderr), rc.stderr
    assert rc.json()["seconds"] < 1.5
    code, out = v.finish()
    assert code == 0 and json.loads(out)["mavlink"]["final_mode"] in ("POSCTL", "AUTO.LOITER")


def _tlog(path) -> dict:
    """HEARTBEAT custom modes and NAMED_VALUE_FLOAT swing_n, LOCAL_POSITION_NED of a tlog, by time."""
    log = mavutil.mavlink_connection(str(path))
    out = {"mode": [], "swing": [], "position": []}
    try:
        while (m := log.recv_match(type=["HEARTBEAT", "NAMED_VALUE_FLOAT", "LOCAL_POSITION_NED"])) is not None:
            if m.get_type() == "HEARTBEAT":
                out["mode"].append((m._timestamp, m.custom_mode))
            elif m.get_type() == "NAMED_VALUE_FLOAT" and m.name == "swing_n":
                out["swing"].append((m.time_boot_ms * 1e-3, m.value))
            elif m.get_type() == "LOCAL_POSITION_NED":
                out["position"].append((m.time_boot_ms * 1e-3, m.x, m.vx))
    finally:
        log.close()
    return {k: np.array(v) for k, v in out.items()}


def test_killing_run_controller_mid_flight_falls_back_to_hold(controller, tmp_path):
    """SIGKILL to run-controller while the vehicle flies at 1.2 m/s: after COM_OF_LOSS_T (1 s)
    without a setpoint the vehicle brakes and holds (AUTO.LOITER) where the braking profile
    stops it; its log's heartbeats and truth record it. The swing stays bounded: braking from
    1.2 m/s at up to 2.2 m/s^2 swings the payload a little more than the PID's own 1.2 m/s step
    on the same schedule (measured 14.1 against 12.1 deg), well under 1.5 times it, and the
    hold's position loop then damps it (under half the peak in the last 3 s).
    Load-proof: the waits are on the processes' own lines with deadlines of minutes; the kill comes
    6 s of vehicle time after OFFBOARD (the vehicle's clock catches up when it lags), and the flight
    lasts long enough that a kill seconds late still leaves more than 6 s of hold to check; the
    runner's slack is wide enough that a busy machine does not stop it before the kill."""
    import json

    v, port = vehicle(tmp_path, "time_s,vn_sp\n2,1.2\n", 20.0, "kill.tlog", "--compare-pid", "--peer-timeout", "300")
    rc = Process("run-controller", controller, "--connect", f"udpout:127.0.0.1:{port}", "--speed-up", SPEED_UP,
                 "--stale-after", "0.6", "--late-after", "1.0", "--connect-timeout", "120", cwd=tmp_path)
    offboard_s = float(v.wait_for(r"t = ([\d.]+) s: OFFBOARD: requested", timeout_s=300).group(1))
    time.sleep(6.0 / SPEED_UP)  # about 6 s of vehicle time in OFFBOARD, 5 s after the 1.2 m/s step at t = 12 s
    assert rc.proc.poll() is None, f"run-controller stopped before the kill:\n{''.join(rc.lines)}"
    rc.proc.kill()
    rc.finish(60)
    code, out = v.finish(300)
    assert code == 0, "".join(v.lines)
    flown = json.loads(out)
    record = flown["mavlink"]
    assert [e["mode"] for e in record["events"]] == ["OFFBOARD", "AUTO.LOITER"] and record["final_mode"] == "AUTO.LOITER"
    lost = record["events"][1]["time_s"]
    assert "offboard lost" in record["events"][1]["event"]
    assert lost - record["last_setpoint_s"] == pytest.approx(1.0, abs=0.03)  # COM_OF_LOSS_T, one 20 ms tick
    assert offboard_s + 3.0 < lost  # flown a while first (a lagging vehicle clock may take a little off the 6 s)
    # the vehicle's log says so: heartbeats OFFBOARD, then AUTO.LOITER to the end; the truth sidecar too
    log = _tlog(tmp_path / "kill.tlog")
    modes = log["mode"][:, 1].astype(int).tolist()
    assert modes[0] == POSCTL and OFFBOARD in modes and modes[-3:] == [LOITER] * 3
    truth = json.loads((tmp_path / "kill.tlog.truth.json").read_text())
    assert truth["mavlink"]["events"] == record["events"]
    # hold: swing bounded by the PID's own step response, the vehicle stopped near the hold point
    t, swing = log["swing"].T
    assert t[-1] - lost > 6.0  # the hold long enough to judge
    after = np.abs(swing[t > lost])
    pid_peak = flown["closed_loop"]["pid"]["swing_peak_rad"]
    print(f"kill: offboard lost at {lost:.2f} s; swing peak after it {math.degrees(after.max()):.2f} deg, "
          f"last 3 s {math.degrees(after[-150:].max()):.2f} deg; PID-only step peak {math.degrees(pid_peak):.2f} deg; "
          f"final speed {log['position'][-1, 2]:.3f} m/s; OFFBOARD at {offboard_s:.2f} s, flight end {t[-1]:.2f} s")
    assert after.max() <= 1.5 * pid_peak
    assert after[-150:].max() <= 0.5 * after.max()  # decaying in the hold
    tp, x, vx = log["position"].T
    i = np.searchsorted(tp, lost)
    stop = x[i] + sum(braking_speed(abs(vx[i]), tau) * 0.01 for tau in np.arange(0, 5, 0.01)) * np.sign(vx[i])
    assert vx[i] > 1.0 and abs(vx[-1]) < 0.2
    assert x[-1] == pytest.approx(stop, abs=0.3)  # held where the braking profile stopped it


def test_offboard_is_refused_without_a_setpoint_stream(tmp_path):
    """PX4's rule: DO_SET_MODE OFFBOARD is TEMPORARILY_REJECTED until setpoints stream; with a
    stream it is accepted; a position setpoint is refused as not simulated; when the stream
    stops the vehicle holds after COM_OF_LOSS_T."""
    import json

    v, port = vehicle(tmp_path, "time_s,vn_sp\n1,0.0\n", 6.0, "refuse.parquet", "--offboard-loss-timeout", "0.5")
    link = mavutil.mavlink_connection(f"udpout:127.0.0.1:{port}", source_system=255, source_component=190)

    def ack_of_offboard(stream: bool) -> int:
        start = time.monotonic()
        if stream:  # 0.2 s (0.4 s of vehicle time) of setpoints first, as PX4 wants
            while time.monotonic() - start < 0.2:
                send_setpoint(0b110000111111)
                time.sleep(0.02)
        link.mav.command_long_send(1, 1, 176, 0, 1, 6, 0, 0, 0, 0, 0)
        while time.monotonic() - start < 2.0:
            if stream:
                send_setpoint(0b110000111111)
            m = link.recv_match(type="COMMAND_ACK", blocking=True, timeout=0.02)
            if m is not None and m.command == 176:
                return m.result
        raise AssertionError("no COMMAND_ACK")

    def send_setpoint(mask):
        link.mav.set_position_target_local_ned_send(0, 1, 1, 1, mask, 0, 0, 0, 0, 0, 0, 0.1, 0.0, 0.0, 0, 0)

    try:
        link.mav.heartbeat_send(18, 8, 0, 0, 4)
        assert link.recv_match(type="HEARTBEAT", blocking=True, timeout=10) is not None
        assert ack_of_offboard(stream=False) == 1  # MAV_RESULT_TEMPORARILY_REJECTED
        send_setpoint(0b110111111000)  # a position setpoint: not taken, so still no stream
        assert ack_of_offboard(stream=False) == 1
        assert ack_of_offboard(stream=True) == 0  # MAV_RESULT_ACCEPTED
    finally:
        link.close()
    code, out = v.finish()
    assert code == 0, "".join(v.lines)
    record = json.loads(out)["mavlink"]
    assert [e["mode"] for e in record["events"]] == ["POSCTL", "POSCTL", "OFFBOARD", "AUTO.LOITER"]
    assert record["events"][0]["event"].startswith("OFFBOARD refused")
    assert record["setpoints_rejected"] == {"position setpoint (not simulated)": 1}
    lost = record["events"][3]["time_s"]
    assert lost - record["last_setpoint_s"] == pytest.approx(0.5, abs=0.03)


def test_px4_modes_and_setpoint_rules():
    assert custom_mode(6) == OFFBOARD == 6 << 16 and LOITER == (4 << 16) | (3 << 24) and POSCTL == 3 << 16

    class Msg:
        coordinate_frame, vx, vy, afx, afy = 1, 0.5, -0.25, 1.5, math.nan

    def axes(mask, **fields):
        m = Msg()
        m.type_mask = mask
        m.__dict__.update(fields)
        return setpoint_axes(m)

    assert axes(0b110000111111, afy=0.2) == (("accel", 1.5), ("accel", 0.2))
    assert axes(3247) == (("accel", 1.5), ("velocity", -0.25))  # run-controller's north-only mask
    assert axes(0b110000111111).startswith("non-finite")  # afy NaN where it is used
    assert axes(0b110000000111).startswith("each horizontal axis")  # velocity and acceleration both
    assert axes(0b110111111111).startswith("each horizontal axis")  # nothing for the axes
    assert axes(0b111000111111 | 512).startswith("force")
    assert axes(0b110000111111, coordinate_frame=8, afy=0.0).startswith("frame 8")


@pytest.mark.parametrize("args, message", [
    (("--mavlink", "udp:10.1.2.3:14540"), "loopback"),
    (("--mavlink", "serial:/dev/ttyS0"), "not a MAVLink connection string"),
    (("--mavlink", "udpout:127.0.0.1:0"), "port 0"),
    (("--mavlink", "udp:127.0.0.1:0", "--speed-up", "nan"), "--speed-up"),
    (("--speed-up", "2"), "need --mavlink"),
    (("--mavlink", "udp:127.0.0.1:0", "--controller", "absent.json"), "exclude each other"),
])
def test_vehicle_link_options_are_checked_before_any_work(tmp_path, args, message):
    r = run_cli("simulate", "-o", tmp_path / "x.parquet", "--duration", "5", *args, check=2)
    assert message in r.stderr and not (tmp_path / "x.parquet").exists()


def test_vehicle_without_a_peer_gives_up_in_time(tmp_path):
    start = time.monotonic()
    r = run_cli("simulate", "-o", tmp_path / "x.parquet", "--duration", "5", "--mavlink", "udp:127.0.0.1:0",
                "--peer-timeout", "0.5", check=3)
    assert "no MAVLink peer sent a HEARTBEAT within 0.5 s" in r.stderr and not (tmp_path / "x.parquet").exists()
    assert time.monotonic() - start < 15


def test_logs_carry_the_modes_a_mavlink_flight_flew_in(tmp_path):
    """ULog vehicle_status.nav_state and tlog HEARTBEAT custom_mode follow raw["custom_mode"]."""
    from pyulog import ULog

    from payloadctl.logs.tlog_writer import write_sim_tlog
    from payloadctl.logs.ulog_writer import write_sim_ulog
    from payloadctl.sim import Schedule, SimParams, simulate
    from payloadctl.store.profile import read_profile

    from conftest import EXAMPLES

    result = simulate(SimParams(), Schedule.steps([(1.0, 0.5)]), 6.0)
    t = result.log["time"] - result.log["time"][0]
    result.raw["custom_mode"] = np.where(t < 2.0, POSCTL, np.where(t < 4.0, OFFBOARD, LOITER))
    with open(tmp_path / "m.ulg", "wb") as fh:
        write_sim_ulog(fh, result, read_profile(EXAMPLES / "honeybee.toml"))
    with open(tmp_path / "m.tlog", "wb") as fh:
        write_sim_tlog(fh, result)
    status = ULog(str(tmp_path / "m.ulg"), ["vehicle_status"]).data_list[0].data["nav_state"]
    assert status.tolist() == [2, 2, 14, 14, 4, 4, 4]  # 1 Hz: POSCTL, OFFBOARD, AUTO_LOITER
    modes = _tlog(tmp_path / "m.tlog")["mode"][:, 1].astype(int).tolist()
    assert modes == [POSCTL] * 2 + [OFFBOARD] * 2 + [LOITER] * 3


def test_a_flight_no_controller_took_over_is_labelled_pid(tmp_path):
    """Issue 21: a vehicle whose peer never streams setpoints flies its own PID the whole time, and
    its closed-loop summary says pid, not mpc."""
    import json

    from pymavlink import mavutil

    v, port = vehicle(tmp_path, "time_s,vn_sp\n1,1.0\n", 4.0, "pid.parquet")
    peer = mavutil.mavlink_connection(f"udpout:127.0.0.1:{port}", source_system=1, source_component=191)
    try:
        while v.proc.poll() is None:
            peer.mav.heartbeat_send(mavutil.mavlink.MAV_TYPE_ONBOARD_CONTROLLER, mavutil.mavlink.MAV_AUTOPILOT_INVALID,
                                    0, 0, mavutil.mavlink.MAV_STATE_ACTIVE)
            time.sleep(0.2)
    finally:
        peer.close()
    code, out = v.finish()
    assert code == 0, "".join(v.lines)
    flown = json.loads(out)
    assert flown["mavlink"]["offboard_s"] == 0 and "mpc" not in flown["closed_loop"] and "pid" in flown["closed_loop"]


def test_identify_in_flight_over_mavlink_engages_and_hands_back_to_the_pid(tmp_path):
    """Issue 26 across processes: `run-controller --identify-in-flight` listens to `simulate --mavlink`
    (4x real time, its PID flying a random schedule), identifies in its worker, engages OFFBOARD when
    a controller passed and the swing is small, and hands back to the PID (POSCTL) when the swing
    passes --disengage-above; the vehicle's own record agrees. The vehicle is then stopped: the run
    ends as the stream does, with the PID flying (exit 0), its log the summary's events. Waits are
    on the vehicle's messages, each with a deadline."""
    import json

    speed = 4  # a loaded machine's identifications take longer in vehicle time: the vehicle flies long, the waits end it
    v = Process("simulate", "--mavlink", "udp:127.0.0.1:0", "--speed-up", speed, "--duration", 1200, "--seed", 11,
                "--identify-in-flight", "--json", "-o", "v.parquet", cwd=tmp_path)
    port = int(v.wait_for(r"vehicle on udp:127\.0\.0\.1:(\d+)").group(1))
    rc = Process("run-controller", "--identify-in-flight", "--connect", f"udpout:127.0.0.1:{port}", "--speed-up", speed,
                 "--engage-below", "3.5", "--disengage-above", "4", "--late-after", "1", "--stale-after", "0.5",
                 "--identify-every", 4, "--log", "events.jsonl", "--json", cwd=tmp_path)
    try:
        v.wait_for(r"OFFBOARD: requested by 1/191", timeout_s=240)
        v.wait_for(r"POSCTL: requested by 1/191", timeout_s=120)
    finally:
        v.proc.kill()
    code, out = rc.finish(30)
    assert code == 0, "".join(rc.lines)
    summary = json.loads(out)
    events = [json.loads(line) for line in (tmp_path / "events.jsonl").read_text().splitlines()]
    kinds = [e["event"] for e in events]
    print("\n".join(f"{e['t_s']:7.2f} {e['event']} {e.get('passed', e.get('why', e.get('result', '')))} {e.get('wall_s', '')}"
                    for e in events), summary["tick_us"])
    assert summary["engagements"] >= 1 and summary["disengagements"] >= 1 and summary["offboard_s"] > 0
    assert summary["setpoints_sent"] > 0 and "stale measurement" in summary["stopped"] and not summary["stopped_engaged"]
    engage, disengage = kinds.index("engage"), kinds.index("disengage")
    passed = [e for e in events[:engage] if e["event"] == "identification" and e["passed"]]
    assert passed and 15.0 <= passed[-1]["data_end_s"] <= events[engage]["t_s"]
    assert re.match(r"swing \d+\.\d deg > 4\.0 deg", events[disengage]["why"]), events[disengage]
    modes = [(e["mode"], e["result"]) for e in events if e["event"] == "mode"]
    assert modes[:4] == [("OFFBOARD", "requested"), ("OFFBOARD", "accepted"), ("POSCTL", "requested"), ("POSCTL", "accepted")]
    assert summary["identifications"] == kinds.count("identification") and summary["tick_us"]["p99"] > 0
    assert set(summary["tick_phases_us"]) == {"receive", "step", "send", "record", "identify"}
    assert summary["start_late_us"]["p99"] >= 0 and isinstance(summary["realtime"], bool)


def test_the_vehicle_reports_the_in_flight_spans_from_its_modes():
    """simulate --mavlink --identify-in-flight's in_flight: the first OFFBOARD entry is the engagement,
    the swing RMS before and after it against the PID flight over the same spans."""
    from payloadctl.control.inflight import mavlink_spans
    from payloadctl.sim import Schedule, SimParams, simulate

    params = SimParams(initial_swing=(0.1, 0.0, 0.0, 0.0))
    flown = simulate(params, Schedule.steps([(2.0, 1.0)]), 12.0, seed=1)
    pid = simulate(params, Schedule.steps([(2.0, -1.0)]), 12.0, seed=1)  # another flight: ratios not 1
    start = float(flown.truth["signals"]["time"][0])
    flown.truth["mavlink"] = {"offboard_s": 4.0, "modes": [
        {"time_s": start, "mode": "POSCTL"}, {"time_s": start + 6.0, "mode": "OFFBOARD"},
        {"time_s": start + 9.0, "mode": "POSCTL"}, {"time_s": start + 11.0, "mode": "OFFBOARD"}]}
    report = mavlink_spans(flown, pid)
    assert report["engaged_at_s"] == 6.0 and report["engagements"] == 2 and report["disengagements"] == 1

    def rms(result, first, last):
        t = result.truth["signals"]["time"] - start
        s = (t >= first) & (t < last)
        a = np.hypot(result.truth["signals"]["swing_n"][s], result.truth["signals"]["swing_e"][s])
        return float(np.sqrt(np.mean(a * a)))

    for span, (first, last) in (("before", (0, 6.0)), ("after", (6.0, 99))):
        assert report[span]["swing_rms_rad"] == pytest.approx(rms(flown, first, last), rel=1e-3)
        assert report[span]["ratio"] == pytest.approx(rms(flown, first, last) / rms(pid, first, last), rel=1e-3)
