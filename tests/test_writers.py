"""The log writers read back with the real libraries (pyulog, pymavlink, mcap_ros2), and
`payloadctl simulate` as a user runs it: formats, determinism, bad input, fixtures."""

from __future__ import annotations

import io
import json
import math

import numpy as np
import pytest
from conftest import FIXTURES, real_flight, run_cli, run_cli_here

from payloadctl.logs.mcap_writer import write_sim_mcap
from payloadctl.logs.tlog_writer import EPOCH_S, write_sim_tlog
from payloadctl.logs.ulog_writer import TOPICS, write_sim_ulog
from payloadctl.sim import Schedule, SimParams, random_step_schedule, simulate
from payloadctl.store.profile import read_profile

PROFILE = read_profile(FIXTURES.parent / "examples" / "honeybee.toml")


@pytest.fixture(scope="module")
def flight():
    return simulate(SimParams(axes="ne", wind_mean=0.5), random_step_schedule(12, 2, axes="ne"), 12.0, seed=2)


@pytest.fixture(scope="module")
def ulog_bytes(flight):
    buf = io.BytesIO()
    write_sim_ulog(buf, flight, PROFILE)
    return buf.getvalue()


def test_ulog_reads_back_with_pyulog(flight, ulog_bytes, tmp_path):
    from pyulog import ULog

    path = tmp_path / "f.ulg"
    path.write_bytes(ulog_bytes)
    u = ULog(str(path))
    assert not u.file_corruption
    topics = {d.name: d.data for d in u.data_list}
    assert set(topics) == {t.name for t in TOPICS}
    lp, sp = topics["vehicle_local_position"], topics["vehicle_local_position_setpoint"]
    assert len(lp["timestamp"]) == 1201 and len(topics["vehicle_attitude"]["timestamp"]) == 2401
    np.testing.assert_array_equal(lp["timestamp"][:3], [10_000_000, 10_010_000, 10_020_000])
    np.testing.assert_allclose(lp["vx"], flight.log["vn"][::2], rtol=1e-6, atol=1e-7)
    np.testing.assert_allclose(lp["z"], flight.raw["position"][::2, 2], rtol=1e-6)
    np.testing.assert_allclose(sp["acceleration[1]"], flight.log["ae_sp"][::4], rtol=1e-6, atol=1e-7)
    assert np.all(np.isnan(sp["x"]))
    np.testing.assert_allclose(topics["vehicle_attitude"]["q[2]"], flight.log["qy"], atol=1e-7)
    assert topics["vehicle_status"]["nav_state"][0] == 14 and topics["vehicle_status"]["arming_state"][0] == 2
    hte = topics["hover_thrust_estimate"]
    assert hte["valid"][0] == 0 and hte["valid"][-1] == 1
    # adc_report: the profile's calibration applied to the raw counts gives the joystick angles back
    adc = topics["adc_report"]
    for axis, key in ((PROFILE.about_y, "joystick_about_y"), (PROFILE.about_x, "joystick_about_x")):
        slot = int(np.flatnonzero([adc[f"channel_id[{k}]"][0] == axis.channel_id for k in range(12)])[0])
        angle = np.radians(axis.scale_deg * adc[f"raw_data[{slot}]"] + axis.offset_deg) - axis.offset_rad
        np.testing.assert_allclose(angle, flight.raw[key][::2], atol=math.radians(axis.scale_deg) / 2 + 1e-9)
    truth = json.loads(u.msg_info_dict["payloadctl_truth"])
    assert truth["payload_mass_kg"] == 0.2 and truth["seed"] == 2 and truth["params"]["axes"] == "ne"
    assert u.initial_parameters["THR_MDL_FAC"] == 0.0
    assert u.initial_parameters["MPC_THR_HOVER"] == pytest.approx(0.277, abs=0.001)


def test_ulog_formats_match_a_real_px4_log(ulog_bytes, tmp_path):
    from pyulog import ULog

    real = ULog(str(next(real_flight("noload-w0.5").glob("*.ulg"))), message_name_filter_list=[t.name for t in TOPICS])
    path = tmp_path / "f.ulg"
    path.write_bytes(ulog_bytes)
    ours = ULog(str(path))
    for name, fmt in real.message_formats.items():
        if name in ours.message_formats:
            assert ours.message_formats[name].fields == fmt.fields, name
    assert {"vehicle_local_position", "vehicle_attitude", "adc_report"} <= set(real.message_formats)


def test_tlog_reads_back_with_pymavlink(flight, tmp_path):
    from pymavlink import mavutil

    path = tmp_path / "f.tlog"
    with open(path, "wb") as fh:
        write_sim_tlog(fh, flight)
    log = mavutil.mavmmaplog(str(path))
    counts = {log.id_to_name[k]: n for k, n in log.counts.items()}
    assert counts["LOCAL_POSITION_NED"] == 601 and counts["NAMED_VALUE_FLOAT"] == 3 * 601 and counts["HEARTBEAT"] == 13
    named, pos = {}, []
    while (m := log.recv_match(type=["NAMED_VALUE_FLOAT", "LOCAL_POSITION_NED", "POSITION_TARGET_LOCAL_NED"])) is not None:
        if m.get_type() == "NAMED_VALUE_FLOAT":
            named.setdefault(m.name, []).append(m.value)
        elif m.get_type() == "LOCAL_POSITION_NED":
            pos.append((m._timestamp, m.time_boot_ms, m.vx))
        else:
            assert m.type_mask & 0b111 == 0b111 and not m.type_mask & (8 | 64)
    np.testing.assert_allclose(named["swing_e"], flight.log["swing_e"][::4], atol=1e-7)
    np.testing.assert_allclose(named["hover_thr"], flight.log["hover_thrust"][::4], atol=1e-7)
    stamp, boot_ms, vx = np.array(pos).T
    np.testing.assert_allclose(boot_ms, np.round(flight.log["time"][::4] * 1e3))
    np.testing.assert_allclose(stamp - EPOCH_S, flight.log["time"][::4], atol=1e-6)
    np.testing.assert_allclose(vx, flight.log["vn"][::4], atol=1e-6)


def test_mcap_reads_back_with_mcap_ros2(flight, tmp_path):
    from mcap.reader import make_reader
    from mcap_ros2.decoder import DecoderFactory

    path = tmp_path / "f.mcap"
    with open(path, "wb") as fh:
        write_sim_mcap(fh, flight)
    by_topic = {}
    with open(path, "rb") as fh:
        for _, channel, _, msg in make_reader(fh, decoder_factories=[DecoderFactory()]).iter_decoded_messages():
            by_topic.setdefault(channel.topic, []).append(msg)
    vel = by_topic["/mavros/local_position/velocity_local"]
    assert len(vel) == 601 and vel[10].header.stamp.sec == 10 and vel[10].header.stamp.nanosec == 200_000_000
    np.testing.assert_allclose([v.twist.linear.x for v in vel], flight.log["ve"][::4])  # ENU x = east
    np.testing.assert_allclose([v.twist.linear.z for v in vel], -flight.log["vd"][::4])
    target = by_topic["/mavros/setpoint_raw/target_local"]
    np.testing.assert_allclose([t.acceleration_or_force.y for t in target], flight.log["an_sp"][::4])
    pose = by_topic["/mavros/local_position/pose"][300]
    q = pose.pose.orientation
    nose_enu = [1 - 2 * (q.y ** 2 + q.z ** 2), 2 * (q.x * q.y + q.w * q.z)]  # base_link x axis in ENU
    assert math.atan2(nose_enu[1], nose_enu[0]) == pytest.approx(math.pi / 2, abs=1e-6)  # heading north
    debug = by_topic["/mavros/debug_value/named_value_float"]
    swing_n = [d.value_float for d in debug if d.name == "swing_n"]
    np.testing.assert_allclose(swing_n, flight.log["swing_n"][::4], atol=1e-7)
    with open(path, "rb") as fh:
        meta = {m.name: m.metadata for m in make_reader(fh).iter_metadata()}
    assert json.loads(meta["payloadctl_truth"]["json"])["cable_length_m"] == 1.0


def test_writers_are_deterministic(flight, ulog_bytes):
    for write, args in ((write_sim_ulog, (PROFILE,)), (write_sim_tlog, ()), (write_sim_mcap, ())):
        a, b = io.BytesIO(), io.BytesIO()
        write(a, flight, *args)
        write(b, flight, *args)
        assert a.getvalue() == b.getvalue(), write.__name__
    assert ulog_bytes[:7] == b"ULog\x01\x12\x35"


def test_simulate_cli_writes_each_format_and_is_byte_identical(tmp_path):
    first = run_cli("simulate", "--duration", "8", "--seed", "4", "--axes", "ne", "-o", tmp_path / "a.tlog", "--json").json()
    assert first["format"] == "tlog" and first["files"] == [str(tmp_path / "a.tlog"), str(tmp_path / "a.tlog.truth.json")]
    # the same flight made in this process gives the same bytes (no wall clock, no randomness left)
    same = simulate(SimParams(axes="ne"), random_step_schedule(8, 4, axes="ne"), 8.0, seed=4)
    buf = io.BytesIO()
    write_sim_tlog(buf, same)
    assert (tmp_path / "a.tlog").read_bytes() == buf.getvalue()
    assert json.loads((tmp_path / "a.tlog.truth.json").read_text())["seed"] == 4
    run_cli("simulate", "--duration", "8", "--payload", "double", "-o", tmp_path / "a.parquet")
    from payloadctl.store.flight import read_flight

    f = read_flight(tmp_path / "a.parquet")
    assert f.ts == 0.03 and len(f.data) == 267 and f.meta["ground_truth"]["params"]["payload"] == "double"


@pytest.mark.parametrize("args, code", [
    (["-o", "{d}/x.txt"], 2),
    (["-o", "{d}/missing/x.ulg"], 2),
    (["--length", "-1", "-o", "{d}/x.ulg"], 2),
    (["--mass", "0", "-o", "{d}/x.ulg"], 2),
    (["--schedule", "{d}/bad.csv", "-o", "{d}/x.ulg"], 3),
])
def test_bad_input_exits_cleanly_and_leaves_nothing(tmp_path, args, code):
    (tmp_path / "bad.csv").write_text("time_s,vn_sp\n0,1\n0,2\n")
    result = run_cli_here("simulate", *[a.format(d=tmp_path) for a in args], check=code)  # in this process: refusals
    assert result.stderr.startswith("payloadctl: error:") and len(result.stderr.strip().splitlines()) == 1
    assert sorted(p.name for p in tmp_path.iterdir()) == ["bad.csv"]


def test_schedule_files_csv_and_toml(tmp_path):
    from payloadctl.errors import DataError
    from payloadctl.store.schedule import read_schedule

    (tmp_path / "s.csv").write_text("time_s,vn_sp,ve_sp\n2,1.5,0\n10,-1,0.5\n")
    (tmp_path / "s.toml").write_text("[[step]]\ntime_s = 2\nvn_sp = 1.5\n[[step]]\ntime_s = 10\nvn_sp = -1\nve_sp = 0.5\n")
    a, b = read_schedule(tmp_path / "s.csv"), read_schedule(tmp_path / "s.toml")
    assert a == b and a.time_s == (2.0, 10.0) and a.ve_sp == (0.0, 0.5)
    vn, ve = a.sample(np.array([0.0, 2.0, 9.99, 11.0]))
    np.testing.assert_array_equal(vn, [0.0, 1.5, 1.5, -1.0])
    (tmp_path / "x.csv").write_text("time_s,speed\n1,2\n")
    with pytest.raises(DataError, match="unknown column"):
        read_schedule(tmp_path / "x.csv")


def test_fixtures_exist_and_are_small():
    names = ["single-l1.0-mp0.2", "double-l1.0-0.6", "noload", "single-l0.5-mp0.2-ne"]
    for name in names:
        for ext in ("ulg", "tlog", "mcap", "parquet"):
            path = FIXTURES / f"{name}.{ext}"
            assert path.is_file(), path
            assert path.stat().st_size < 1_000_000, path
        assert (FIXTURES / f"{name}.tlog.truth.json").is_file()


@pytest.mark.parametrize("ext", ["ulg", "tlog", "mcap"])
def test_ingest_recovers_the_true_swing_from_each_fixture(ext):
    """Round trip through the ingest reader: the ULog's raw ADC counts, composed with the
    attitude, give the simulator's true swing angles back (to the sensor noise)."""
    read_log = pytest.importorskip("payloadctl.logs").read_log
    path = FIXTURES / f"single-l0.5-mp0.2-ne.{ext}"
    truth = json.loads((FIXTURES / "single-l0.5-mp0.2-ne.tlog.truth.json").read_text())
    flight = read_log(path, PROFILE)
    sched = truth["schedule"]
    again = simulate(SimParams.from_dict(truth["params"]), Schedule.steps(zip(sched["time_s"], sched["vn_sp"], sched["ve_sp"])),
                     truth["duration_s"], seed=truth["seed"])
    assert again.ground_truth() == truth  # the ground truth rebuilds the very flight
    t = flight.data["time"].to_numpy()
    s = again.truth["signals"]
    for name in ("swing_n", "swing_e"):
        true = np.interp(t, s["time"], s[name])
        error = flight.data[name].to_numpy() - (true - true.mean())  # the profile removes the mean
        assert np.std(error) < math.radians(0.45), name
    assert np.max(np.abs(flight.data["vn"].to_numpy() - np.interp(t, s["time"], s["velocity"][:, 0]))) < 0.05


def test_simulated_battery_reaches_every_format_and_a_thesis_folder(tmp_path):
    """simulate --battery: the voltage, sagging with the charge drawn, travels as ULog
    battery_status, tlog SYS_STATUS and MCAP /mavros/battery, and ingest keeps it as battery_v;
    a ulog2csv battery_status export beside a thesis processed.csv gives it too."""
    import pandas as pd

    from payloadctl.logs import read_log

    result = simulate(SimParams(battery_v0=16.4), random_step_schedule(15, 3), 15.0, seed=3)
    v = result.log["battery_v"]
    assert 15.0 < v[-1] < v[0] < 16.4 and not {"battery_v0", "battery_v_nominal"} - set(result.truth["params"])
    assert "battery_v0" not in simulate(SimParams(), random_step_schedule(2, 3), 2.0, seed=3).truth["params"]
    for ext, write in (("ulg", lambda fh: write_sim_ulog(fh, result, PROFILE)), ("tlog", lambda fh: write_sim_tlog(fh, result)),
                       ("mcap", lambda fh: write_sim_mcap(fh, result))):
        path = tmp_path / f"f.{ext}"
        with open(path, "wb") as fh:
            write(fh)
        table = read_log(path, PROFILE).data
        # 10 Hz (ULog) or 5 Hz samples interpolated onto the grid: the R I ripple of manoeuvres is ~0.01 V
        expect = np.interp(table.time, result.log["time"], v)
        assert np.max(np.abs(table.battery_v - expect)) < 0.03, ext
        assert abs(np.mean(table.battery_v - expect)) < 0.002, ext
    folder = tmp_path / "thesis"
    folder.mkdir()
    t = np.round(np.arange(10.0, 20.0, 0.03), 2)
    pd.DataFrame({"time": t, **{c: np.zeros_like(t) for c in ("angle.x", "angle.y", "vel.x", "vel.y", "vel.z", "vel_sp.x",
                  "vel_sp.y", "vel_sp.z", "acc_sp.x", "acc_sp.y", "acc_sp.z")}}).to_csv(folder / "processed.csv", index=False)
    stamps = np.arange(9.0, 21.0, 0.1)
    pd.DataFrame({"timestamp": np.round(stamps * 1e6).astype(np.int64), "voltage_v": 15.0 - 0.01 * stamps,
                  "voltage_filtered_v": 15.5 - 0.01 * stamps}).to_csv(folder / "log_7_battery_status_0.csv", index=False)
    table = read_log(folder / "processed.csv", fmt="thesis-csv").data
    np.testing.assert_allclose(table.battery_v, 15.5 - 0.01 * table.time, atol=1e-9)  # voltage_filtered_v first
