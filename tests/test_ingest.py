"""Ingest: format detection, the swing composition, resampling, segments, the tlog / MCAP /
DataFlash readers on small logs written here, and every bad-input case (exit 3, no file left)."""

from __future__ import annotations

import json

import numpy as np
import pytest
from conftest import EXAMPLES, run_cli
from ingest_logs import signals, write_dataflash, write_mcap, write_px4_v114_ulog, write_tlog

from payloadctl.errors import DataError
from payloadctl.logs import read_log
from payloadctl.logs.detect import detect_format
from payloadctl.logs.raw import Signal
from payloadctl.logs.ros2_mcap import enu_flu_to_ned_frd
from payloadctl.logs.segment import bridge, longest_span
from payloadctl.logs.swing import quaternion_to_matrix, remove_heading, swing_angles
from payloadctl.store.flight import read_flight

HONEYBEE = EXAMPLES / "honeybee.toml"
SIGNALS = signals(rate=25.0)
COLUMNS = ["vn", "ve", "vd", "vn_sp", "ve_sp", "vd_sp", "an_sp", "ae_sp", "ad_sp", "swing_n", "swing_e", "hover_thrust", "qw", "qx", "qy", "qz"]


@pytest.fixture(scope="module")
def logs(tmp_path_factory):
    folder = tmp_path_factory.mktemp("logs")
    write_tlog(folder / "a.tlog", SIGNALS)
    write_tlog(folder / "dv.tlog", SIGNALS, debug_vect=True)
    write_tlog(folder / "gap.tlog", SIGNALS, drop=(110.0, 110.5))
    write_mcap(folder / "a.mcap", SIGNALS, truth={"length": 0.8}, chunk_size=20_000)
    write_dataflash(folder / "a.bin", SIGNALS)
    write_px4_v114_ulog(folder / "v114.ulg", SIGNALS)
    return folder


def _truth(flight, column):
    return np.interp(flight.data["time"], SIGNALS["time"], SIGNALS[column])


# --- pure functions ---------------------------------------------------------------------


def test_swing_of_a_level_vehicle_is_the_joystick_angle():
    a = np.array([0.1, -0.2])
    n, e = swing_angles(a, np.zeros(2), np.array([[1.0, 0, 0, 0]] * 2))
    np.testing.assert_allclose(n, a, atol=1e-15)  # about body y tilts the payload toward north
    n, e = swing_angles(np.zeros(2), a, None)
    np.testing.assert_allclose(e, -a, atol=1e-15)  # about body x (right-handed) swings it west: angle.x = -swing_e


def test_heading_does_not_change_the_swing_and_tilt_adds_to_it():
    yaw, pitch = np.radians(75), 0.05
    q = np.array([[np.cos(yaw / 2) * np.cos(pitch / 2), -np.sin(yaw / 2) * np.sin(pitch / 2), np.cos(yaw / 2) * np.sin(pitch / 2), np.sin(yaw / 2) * np.cos(pitch / 2)]])
    q_level = remove_heading(q)
    np.testing.assert_allclose(q_level, [[np.cos(pitch / 2), 0, np.sin(pitch / 2), 0]], atol=1e-15)
    n, e = swing_angles(np.array([0.1]), np.array([0.0]), q)
    assert n[0] == pytest.approx(0.1 + pitch, abs=1e-12) and e[0] == pytest.approx(0, abs=1e-12)


def test_enu_flu_to_ned_frd_maps_axes():
    rng = np.random.default_rng(1)
    q = rng.normal(size=(5, 4))
    q /= np.linalg.norm(q, axis=1, keepdims=True)
    ned_enu = np.array([[0, 1, 0], [1, 0, 0], [0, 0, -1]])
    flu_frd = np.diag([1, -1, -1])
    expected = ned_enu @ quaternion_to_matrix(q) @ flu_frd
    np.testing.assert_allclose(quaternion_to_matrix(enu_flu_to_ned_frd(q)), expected, atol=1e-12)


def test_longest_span_and_bridging():
    t = np.arange(0, 100.0)
    armed = Signal(t, (t > 10) & (t < 90), ("ok",), "armed")
    air = Signal(t, ((t > 20) & (t < 40)) | ((t > 45) & (t < 80)), ("ok",), "air")
    assert longest_span([armed, air]) == (46.0, 79.0)
    bridged = Signal(t, bridge(t, air.values[:, 0], 10.0), ("ok",), "air")
    assert longest_span([armed, bridged]) == (21.0, 79.0)
    with pytest.raises(DataError, match="no span"):
        longest_span([Signal(t, t < 0, ("ok",), "never")])


def test_detect_format_from_content(tmp_path, logs):
    renamed = tmp_path / "flight.bin"  # a tlog under a misleading name
    renamed.write_bytes((logs / "a.tlog").read_bytes())
    assert detect_format(renamed) == "tlog"
    assert detect_format(logs / "a.mcap") == "mcap"
    (tmp_path / "p.csv").write_text("time,angle.x,angle.y,vel.x\n0,1,2,3\n")
    assert detect_format(tmp_path / "p.csv") == "thesis-csv"


# --- readers ----------------------------------------------------------------------------


def test_tlog_reader_recovers_the_signals(logs):
    flight = read_log(logs / "a.tlog")
    assert flight.meta["source"]["format"] == "tlog"
    for column in COLUMNS:  # float32 on the wire; the all-ignored POSITION_TARGET messages are skipped
        np.testing.assert_allclose(flight.data[column], _truth(flight, column), atol=2e-6, err_msg=column)
    assert flight.data["time"].iloc[0] == pytest.approx(100.0)  # time_boot_ms, not the tlog's wall clock


def test_ulog_px4_v114_layout_and_multi_instance(logs):
    flight = read_log(logs / "v114.ulg", columns=["vn", "ve", "vd", "vn_sp", "an_sp", "ad_sp", "qw", "qz"])
    assert flight.meta["mapping"]["accel_sp"].startswith("trajectory_setpoint.acceleration[0]")
    for column in flight.data.columns[1:]:  # instance 0 of vehicle_local_position, not the bogus instance 1
        np.testing.assert_allclose(flight.data[column], _truth(flight, column), atol=2e-6, err_msg=column)
    with pytest.raises(DataError, match=r"lacks column\(s\) swing_n, swing_e \(looked for adc_report .*it holds: .*vehicle_local_position\[1\]"):
        read_log(logs / "v114.ulg")


def test_ulog_cut_short_or_corrupt_is_read_as_far_as_it_goes(tmp_path, logs):
    data = (logs / "v114.ulg").read_bytes()
    cut = tmp_path / "cut.ulg"
    cut.write_bytes(data[: len(data) // 2 + 7])
    flight = read_log(cut, columns=["vn"], end=110.0)
    assert "cut short" in flight.meta["warnings"][0] and "not a complete message" in flight.meta["warnings"][0]
    np.testing.assert_allclose(flight.data["vn"], _truth(flight, "vn"), atol=2e-6)
    clipped = read_log(cut, columns=["vn"], end=125.0)  # a window past the data is clipped, with a warning
    assert any("clipped" in w and "truncated" in w for w in clipped.meta["warnings"])
    assert clipped.data["time"].iloc[-1] < 125.0
    corrupt = bytearray(data)
    corrupt[len(data) // 2 : len(data) // 2 + 64] = bytes(64)  # zeroed message headers mid-file
    bad = tmp_path / "bad.ulg"
    bad.write_bytes(bytes(corrupt))
    flight = read_log(bad, columns=["vn"], end=110.0)
    assert "corrupt" in flight.meta["warnings"][0]


def test_dataflash_reader_maps_by_profile(logs):
    flight = read_log(logs / "a.bin")
    assert flight.meta["source"]["format"] == "dataflash"
    assert flight.meta["mapping"]["velocity"].startswith("XKF1[C=0].VN")  # EKF core 0 only
    for column in COLUMNS:
        np.testing.assert_allclose(flight.data[column], _truth(flight, column), atol=2e-6, err_msg=column)


def test_tlog_debug_vect_swing_by_profile(tmp_path, logs):
    profile = tmp_path / "p.toml"
    profile.write_text(HONEYBEE.read_text() + '\n[mavlink]\nswing = "debug_vect"\ndebug_vect = "swing"\n')
    from payloadctl.store.profile import read_profile

    prof = read_profile(profile)
    flight = read_log(logs / "dv.tlog", prof)
    swing = _truth(flight, "swing_n")
    np.testing.assert_allclose(flight.data["swing_n"], swing - swing.mean(), atol=2e-6)  # profile removes the mean


def test_tlog_segment_auto_uses_heartbeats(logs):
    flight = read_log(logs / "a.tlog", segment="auto")
    assert flight.meta["history"][-1]["params"]["segment_span"]
    assert flight.data["time"].iloc[0] == pytest.approx(100.0, abs=0.05)


def test_mcap_reader_matches_the_tlog(logs):
    mcap, tlog = read_log(logs / "a.mcap"), read_log(logs / "a.tlog")
    assert mcap.meta["ground_truth"] == {"length": 0.8}
    for column in COLUMNS:
        np.testing.assert_allclose(mcap.data[column], tlog.data[column], atol=2e-6, err_msg=column)
        np.testing.assert_allclose(mcap.data[column], _truth(mcap, column), atol=1e-6 if column.startswith(("swing", "hover")) else 1e-12, err_msg=column)


def test_mcap_without_footer_reads_its_complete_chunks(tmp_path, logs):
    data = (logs / "a.mcap").read_bytes()
    cut = tmp_path / "cut.mcap"
    cut.write_bytes(data[: len(data) // 2])
    flight = read_log(cut, end=105.0)
    assert "no footer" in flight.meta["warnings"][0]
    np.testing.assert_allclose(flight.data["vn"], _truth(flight, "vn"), atol=1e-12)
    clipped = read_log(cut, start=100.0, end=129.0)  # a window past the data is clipped, with a warning
    assert any("clipped" in w and "truncated" in w for w in clipped.meta["warnings"])
    assert clipped.data["time"].iloc[-1] < 129.0


def test_generic_csv_mapped_by_the_profile(tmp_path):
    import pandas as pd

    names = {"vn": "v_north", "ve": "v_east", "vd": "v_down", "an_sp": "a_n", "ae_sp": "a_e", "ad_sp": "a_d", "swing_n": "sn_deg", "swing_e": "se_deg"}
    table = pd.DataFrame({"t_ms": SIGNALS["time"] * 1e3} | {src: SIGNALS[c] * (180 / np.pi if c.startswith("swing") else 1) for c, src in names.items()})
    table.to_csv(tmp_path / "log.csv", index=False)
    profile = tmp_path / "p.toml"
    mapping = "\n".join(f'{c} = "{src}"' for c, src in names.items())
    profile.write_text(
        f'vehicle_mass_kg = 1.0\n[swing_sensor]\nremove_mean = false\n[csv]\ntime = "t_ms"\ntime_unit = "ms"\n[csv.columns]\n{mapping}\n'
        f"[csv.scale]\nswing_n = {np.pi / 180!r}\nswing_e = {np.pi / 180!r}\n"
    )
    from payloadctl.store.profile import read_profile

    flight = read_log(tmp_path / "log.csv", read_profile(profile))
    assert flight.meta["source"]["format"] == "csv"
    for column in names:
        np.testing.assert_allclose(flight.data[column], _truth(flight, column), atol=1e-12, err_msg=column)
    assert "vn_sp" not in flight.data  # optional and not mapped
    with pytest.raises(DataError, match=r"\[csv\] section"):
        read_log(tmp_path / "log.csv")


def test_columns_limits_and_requires(logs):
    flight = read_log(logs / "a.tlog", columns=["hover_thrust"], ts=0.1)
    assert list(flight.data.columns) == ["time", "hover_thrust"] and flight.ts == 0.1
    with pytest.raises(DataError, match="battery_v"):
        read_log(logs / "a.tlog", columns=["battery_v"])


def test_short_gaps_are_listed_long_ones_refused(logs):
    flight = read_log(logs / "gap.tlog", max_gap=1.0)
    assert flight.meta["gaps"] == [[109.96, 110.52]]  # the samples either side of the 0.5 s dropout at 25 Hz
    with pytest.raises(DataError, match=r"gap of 0\.5\d\d s .* longer than the largest gap interpolated, max_gap = 0.25"):
        read_log(logs / "gap.tlog")


# --- bad input through the CLI: one line, exit 3, nothing written -----------------------


def _cli(capsys, *args) -> tuple[int, str, str]:
    """payloadctl ARGS in this process (the same main() as the console script): exit code, stderr, stdout."""
    from payloadctl.cli import main

    capsys.readouterr()
    try:
        main([str(a) for a in args])
        code = 0
    except SystemExit as exc:
        code = exc.code
    captured = capsys.readouterr()
    return code, captured.err, captured.out


def _refused(tmp_path, capsys, *args, match):
    out = tmp_path / "out.parquet"
    code, err, _ = _cli(capsys, "ingest", *args, "-o", out)
    assert code == 3 and match in err and err.count("\n") == 1, err
    assert err.startswith("payloadctl: error: ") and "Traceback" not in err
    assert list(tmp_path.glob("*out.parquet*")) == []


def test_bad_inputs_exit_3_without_output(tmp_path, capsys, logs):
    empty = tmp_path / "empty.ulg"
    empty.write_bytes(b"")
    _refused(tmp_path, capsys, empty, match="file is empty")
    junk = tmp_path / "junk.ulg"
    junk.write_bytes(bytes(range(256)) * 4)
    _refused(tmp_path, capsys, junk, match="not a flight log")
    _refused(tmp_path, capsys, logs / "a.tlog", "--start", "500", "--end", "510", match="outside the log's data")
    _refused(tmp_path, capsys, logs / "gap.tlog", match="longer than the largest gap interpolated")
    _refused(tmp_path, capsys, logs / "a.tlog", "--columns", "battery_v", match="it holds: ATTITUDE_QUATERNION")
    bad = tmp_path / "bad.toml"
    bad.write_text(HONEYBEE.read_text().replace("ts = 0.03", 'ts = "fast"'))
    _refused(tmp_path, capsys, logs / "a.tlog", "--profile", bad, match="profile key ts must be float")
    unknown = tmp_path / "unknown.toml"
    unknown.write_text(HONEYBEE.read_text() + '\n[mavlink]\nswing_north = "sn"\n')
    _refused(tmp_path, capsys, logs / "a.tlog", "--profile", unknown, match="profile key mavlink.swing_north is unknown")
    cut = tmp_path / "cut.mcap"
    cut.write_bytes((logs / "a.mcap").read_bytes()[:2000])
    _refused(tmp_path, capsys, cut, match="MCAP")
    code, err, _ = _cli(capsys, "ingest", logs / "a.tlog", "--segment", "sometimes", "-o", tmp_path / "out.parquet")
    assert code == 2 and "--segment must be 'auto'" in err  # a usage error, not a data error


def test_cli_json_and_inspect(tmp_path, capsys, logs):
    out = tmp_path / "f.parquet"
    summary = run_cli("ingest", logs / "a.mcap", "--profile", HONEYBEE, "--start", "101", "--end", "111", "-o", out, "--json").json()  # as a user runs it
    assert summary["rows"] == 334 and summary["start"] == 101.0  # 101 + k 0.03 <= 111
    flight = read_flight(out)
    assert flight.meta["history"][0]["stage"] == "ingest" and flight.meta["source"]["format"] == "mcap"
    assert abs(flight.data["swing_n"].mean()) < 1e-15  # the profile's remove_mean
    code, _, stdout = _cli(capsys, "ingest", logs / "a.tlog", "--inspect", "--json")
    report = json.loads(stdout)
    assert report["format"] == "tlog" and "LOCAL_POSITION_NED" in report["topics"]
    assert report["missing"] == ["battery_v"] and report["missing_required"] == []


def test_inspect_of_a_ulog_needs_no_profile():
    """Issue 21: `ingest --inspect` shows a ULog without a profile and says the swing needs one."""
    from conftest import FIXTURES

    r = run_cli("ingest", "--inspect", FIXTURES / "single-l1.0-mp0.2.ulg", "--json")
    report = r.json()
    assert report["format"] == "ulog" and "adc_report" in report["topics"]
    assert "vehicle_local_position.vx,vy,vz" in report["mapping"].values()
    assert "need a vehicle profile (--profile)" in report["swing_sensor"] and "swing_n" in report["missing"]
    with_profile = run_cli("ingest", "--inspect", FIXTURES / "single-l1.0-mp0.2.ulg", "--profile", HONEYBEE, "--json").json()
    assert with_profile["swing_sensor"] == "present"
