"""Hardening (issue 25, Medium 5 and 10 and the previous probe's remnants): values checked where
they enter (bounded options, connection strings, files validated on write with the loader's
checks), plausible battery voltages, nonsense refused, messages that name the right thing."""

from __future__ import annotations

import json
import os
import shutil

import numpy as np
import pytest

from conftest import FIXTURES, ROOT, run_cli, run_cli_here


def one_line_error(r, *needles):
    """The CLI's error is one line (no traceback, no internal error) holding every needle."""
    lines = [line for line in r.stderr.strip().splitlines() if line.strip()]
    assert "internal error" not in r.stderr and "Traceback" not in r.stderr, r.stderr
    assert lines and all(n in r.stderr for n in needles), r.stderr
    return lines


@pytest.fixture(scope="module")
def work(tmp_path_factory):
    """A folder with a table, a profile, a model and an MPC controller."""
    folder = tmp_path_factory.mktemp("values")
    shutil.copy(FIXTURES / "single-l1.0-mp0.2.parquet", folder / "t.parquet")
    shutil.copy(ROOT / "examples" / "honeybee.toml", folder / "prof.toml")
    run_cli("fit-dmdc", "t.parquet", "-o", "m.json", "-q", "3", "-p", "4", "--test-seconds", "20", cwd=folder)
    run_cli("export-mpc", "m.json", "--stabilise", "--control-model", "identified", "-o", "c.json", cwd=folder)
    return folder


# --- connection strings: one parser for run-controller --connect and simulate --mavlink --------------

@pytest.mark.parametrize("text, kind, host, port", [
    ("udp://:14540", "udpin", "0.0.0.0", 14540),
    ("udpin://0.0.0.0:14540", "udpin", "0.0.0.0", 14540),
    ("udpout://10.0.0.2:14550", "udpout", "10.0.0.2", 14550),
    ("tcp://px4.local:5760", "tcp", "px4.local", 5760),
    ("udp:127.0.0.1:14540", "udpin", "127.0.0.1", 14540),
    ("udpout:127.0.0.1:14550", "udpout", "127.0.0.1", 14550),
    ("tcpin:0.0.0.0:5760", "tcpin", "0.0.0.0", 5760),
])
def test_connection_strings_in_mavsdk_and_pymavlink_forms(text, kind, host, port):
    from payloadctl.control.connection import parse_connection

    link = parse_connection(text)
    assert (link.kind, link.host, link.port) == (kind, host, port)
    assert link.pymavlink == f"{kind}:{host}:{port}"


def test_serial_connection_strings_carry_the_baud_rate():
    from payloadctl.control.connection import DEFAULT_BAUD, parse_connection

    assert parse_connection("serial:///dev/ttyUSB0:57600").device == "/dev/ttyUSB0"
    assert parse_connection("serial:///dev/ttyUSB0:921600").baud == 921600
    assert parse_connection("/dev/ttyACM0").baud == DEFAULT_BAUD
    assert parse_connection("/dev/ttyACM0,115200").baud == 115200


@pytest.mark.parametrize("text, message", [
    ("udp:127.0.0.1:99999", "port '99999' is not an integer in [0, 65535]"),
    ("udp://:-1", "port '-1'"),
    ("tcp://:5760", "needs a HOST"),
    ("udpout://127.0.0.1:0", "port 0"),
    ("bogus:xx", "not a MAVLink connection string"),
    ("udp://127.0.0.1", "no PORT"),
    ("serial:///dev/ttyUSB0:0", "baud rate '0'"),
])
def test_bad_connection_strings_are_setting_errors(text, message):
    from payloadctl.errors import SettingError
    from payloadctl.control.connection import parse_connection

    with pytest.raises(SettingError, match=message.replace("[", r"\[").replace("]", r"\]")) as info:
        parse_connection(text)
    assert info.value.setting == "connect" and "udp://[HOST]:PORT" in str(info.value)


def test_run_controller_refuses_a_bad_port_and_a_regular_file_as_one_usage_line(work):
    r = run_cli("run-controller", "c.json", "--connect", "udp:127.0.0.1:99999", check=2, cwd=work)
    assert len(one_line_error(r, "--connect", "99999")) == 1
    r = run_cli("run-controller", "c.json", "--connect", "prof.toml", check=2, cwd=work)
    assert len(one_line_error(r, "--connect", "not a serial device")) == 1


def test_run_controller_opens_a_mavsdk_url_and_names_each_measurement_by_its_message(work):
    """udpin://HOST:PORT opens (no peer: the connect timeout, exit 3), and the timeout names the
    message of each measurement: velocities from LOCAL_POSITION_NED, the swing from NAMED_VALUE_FLOAT."""
    import socket

    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    r = run_cli("run-controller", "c.json", "--connect", f"udpin://127.0.0.1:{port}", "--connect-timeout", "0.3",
                check=3, cwd=work)
    one_line_error(r, "LOCAL_POSITION_NED vn, vd; NAMED_VALUE_FLOAT swing_n")


def test_simulate_mavlink_uses_the_same_parser():
    r = run_cli("simulate", "-o", "x.parquet", "--mavlink", "udp:127.0.0.1:99999", check=2)
    one_line_error(r, "--mavlink", "99999")


# --- bounded numeric options: finite, in range, refused before any work ------------------------------
# (these and the file checks below run the entry point's main in this process, conftest.run_cli_here:
# the same exit code and lines as a subprocess, without a subprocess's start for each refusal)

BOUNDED = {
    "fit-dmdc -q 2000": (["fit-dmdc", "t.parquet", "-o", "x.json", "-q", "2000", "-p", "4"], "--delays"),
    "simulate --duration 1e7": (["simulate", "-o", "s.parquet", "--duration", "1e7"], "--duration"),
    "simulate --duration 1e6 --log-rate 1": (["simulate", "-o", "s.parquet", "--duration", "1e6", "--log-rate", "1"], "--duration"),
    "simulate --log-rate 1e9": (["simulate", "-o", "s.parquet", "--duration", "2", "--log-rate", "1e9"], "--log-rate"),
    "simulate --length 1e-300": (["simulate", "-o", "s.parquet", "--duration", "2", "--length", "1e-300"], "--length"),
    "simulate --sensor-noise -1": (["simulate", "-o", "s.parquet", "--duration", "2", "--sensor-noise", "-1"], "--sensor-noise"),
    "simulate --battery 100": (["simulate", "-o", "s.parquet", "--duration", "2", "--battery", "100"], "--battery"),
    "simulate --battery 1e9": (["simulate", "-o", "s.parquet", "--duration", "2", "--battery", "1e9"], "--battery"),
    "simulate --battery 0.5": (["simulate", "-o", "s.parquet", "--duration", "2", "--battery", "0.5"], "--battery"),
    "simulate --battery 16.4 --duration 3000": (["simulate", "-o", "s.parquet", "--battery", "16.4", "--duration", "3000"], "empty after"),
    "search --delays 2:1000000": (["search", "t.parquet", "-o", "s.parquet", "--method", "dmdc", "--delays", "2:1000000"], "--delays"),
    "search --rank 2:100000": (["search", "t.parquet", "-o", "s.parquet", "--method", "dmdc", "--rank", "2:100000"], "--rank"),
    "search --jobs 1000000": (["search", "t.parquet", "-o", "s.parquet", "--method", "dmdc", "--jobs", "1000000"], "--jobs"),
    "export-mpc --disturbance-std 1e300": (["export-mpc", "m.json", "-o", "x.json", "--disturbance-std", "1e300"], "--disturbance-std"),
    "export-mpc --weights swing=1e300": (["export-mpc", "m.json", "-o", "x.json", "--weights", "swing=1e300"], "--weights"),
    "export-mpc --whitebox --ts 0": (["export-mpc", "--whitebox", "-o", "x.json", "--ts", "0"], "--ts"),
    "export-shaper --ts 1e300": (["export-shaper", "--from", "c.json", "-o", "x.json", "--ts", "1e300"], "--ts"),
    "estimate-swing --mass-ratio 1e-300": (["estimate-swing", "t.parquet", "-o", "s.parquet", "--mass-ratio", "1e-300"], "--mass-ratio"),
    "fit-dmdc --test-seconds 0": (["fit-dmdc", "t.parquet", "-o", "x.json", "-q", "3", "-p", "4", "--test-seconds", "0"], "--test-seconds"),
}


@pytest.mark.parametrize("args, option", BOUNDED.values(), ids=BOUNDED.keys())
def test_numeric_options_are_bounded_up_front(work, args, option):
    """Each was an internal error, a hang or a silent nonsense output: now exit 2 naming the option
    (the sensor noise in the unit it was given), before any work, nothing written."""
    r = run_cli_here(*args, check=2, cwd=work)
    one_line_error(r, option)
    assert "RuntimeWarning" not in r.stderr and "0.0174" not in r.stderr
    assert not (work / "s.parquet").exists() and not (work / "x.json").exists()


def _options(command: str) -> dict:
    """{parameter name: typer OptionInfo} of a registered command."""
    import inspect

    from payloadctl.cli import register_all
    from payloadctl.cli.app import app

    register_all()
    (callback,) = [c.callback for c in app.registered_commands if c.name == command]
    return {name: p.default for name, p in inspect.signature(callback).parameters.items()}


def test_bounded_options_show_their_type_not_a_range_metavar():
    """Every command's bounded options get <int> or <float> (a new command too: set at registration)."""
    from payloadctl.cli import COMMANDS

    for command in COMMANDS:
        for name, info in _options(command).items():
            if getattr(info, "bounds", None) is not None:
                assert info.metavar in ("<int>", "<float>"), (command, name)
    for command in ("fit-dmdc", "search"):
        text = run_cli(command, "--help").stdout
        assert "range>" not in text and "<int>" in text


def test_the_ts_options_match_the_controller_limits():
    from payloadctl.control.document import HARD_LIMITS

    for command in ("export-mpc", "export-shaper"):
        ts = _options(command)["ts"]
        assert ts.bounds == (HARD_LIMITS["ts_min"], HARD_LIMITS["ts_max"])


def test_search_starts_no_more_workers_than_units(monkeypatch):
    """--jobs beyond the work: the pool is sized by the units, not the option."""
    import concurrent.futures as cf

    from payloadctl.models.search import executors

    sizes = []

    class Pool(cf.ThreadPoolExecutor):
        def __init__(self, max_workers, **kw):
            sizes.append(max_workers)
            super().__init__(max_workers)

    monkeypatch.setattr(cf, "ProcessPoolExecutor", Pool)
    monkeypatch.setattr(executors, "_unit_task", lambda spec, unit, n: unit)
    import types

    assert executors.execute(types.SimpleNamespace(method="dmdc"), ["a", "b"], jobs=200) == ["a", "b"]
    assert sizes == [2]


# --- nonsense refused ------------------------------------------------------------------------------

@pytest.mark.parametrize("option, value, message", [
    ("--outputs", "vn,vn", "name vn more than once"),
    ("--inputs", "vn", "vn cannot be both an output and an input"),
    ("--outputs", "time,vn", "time is the table's clock"),
])
def test_fit_refuses_repeated_time_and_two_sided_columns(work, option, value, message):
    r = run_cli_here("fit-dmdc", "t.parquet", "-o", "x.json", "-q", "3", "-p", "4", option, value, check=2, cwd=work)
    one_line_error(r, message)
    assert not (work / "x.json").exists()


def _estimate(path, schema, **values):
    doc = {"schema": f"payloadctl.{schema}", "schema_version": 1, **values}
    path.write_text(json.dumps(doc))
    return path


@pytest.mark.parametrize("mass, length, message", [
    (-0.161, 1.0, "payload_mass_kg = -0.161 is negative"),
    (0.2, -99.0, "cable_length_m = -99.0 is not positive"),
    (0.2, 0.0, "cable_length_m = 0.0 is not positive"),
])
def test_estimate_files_with_negative_masses_or_lengths_are_refused(work, tmp_path, mass, length, message):
    _estimate(tmp_path / "mass.json", "mass-estimate", payload_mass_kg=mass, std_kg=0.01, vehicle_mass_kg=0.796)
    _estimate(tmp_path / "length.json", "length-estimate", cable_length_m=length, effective_length_m=length,
              damping_per_s=None, method="fft", peaks_hz=[0.5], vehicle_mass_kg=0.796, payload_mass_kg=None)
    r = run_cli_here("export-mpc", "--whitebox", "--mass-estimate", tmp_path / "mass.json", "--length-estimate",
                     tmp_path / "length.json", "-o", tmp_path / "c.json", check=3)
    one_line_error(r, message)
    assert not (tmp_path / "c.json").exists()


def test_estimate_writers_refuse_what_the_readers_refuse(tmp_path):
    from payloadctl.errors import DataError
    from payloadctl.store.estimates import write_mass_estimate

    with pytest.raises(DataError, match="negative.*not written"):
        write_mass_estimate(tmp_path / "m.json", {"payload_mass_kg": -0.2, "std_kg": 0.01, "vehicle_mass_kg": 0.8})
    assert not (tmp_path / "m.json").exists()


def test_estimate_swing_refuses_a_zero_length_estimate(work, tmp_path):
    _estimate(tmp_path / "length.json", "length-estimate", cable_length_m=0.0, effective_length_m=0.0,
              damping_per_s=None, method="fft", peaks_hz=[0.5], vehicle_mass_kg=0.796, payload_mass_kg=None)
    r = run_cli("estimate-swing", work / "t.parquet", "-o", tmp_path / "s.parquet", "--length-estimate",
                tmp_path / "length.json", check=3)
    one_line_error(r, "length.json", "not positive")


def _resealed_model(work, tmp_path, edit):
    from payloadctl.canonical import dumps_json
    from payloadctl.canonical import checksum

    doc = json.loads((work / "m.json").read_text())
    edit(doc)
    doc["checksum"] = {"algorithm": "sha256", "value": checksum(doc)}
    (tmp_path / "edited.json").write_text(dumps_json(doc))
    return tmp_path / "edited.json"


@pytest.mark.parametrize("edit, message", [
    (lambda d: d.update(rank=True), "delays and rank must be positive integers"),
    (lambda d: d.update(delays=True), "delays and rank must be positive integers"),
    (lambda d: d.update(singular_values=["a", 1.0]), "singular_values' is not a numeric array"),
])
def test_model_files_with_json_true_counts_or_strings_are_data_errors(work, tmp_path, edit, message):
    path = _resealed_model(work, tmp_path, edit)
    r = run_cli_here("predict", path, work / "t.parquet", "--horizon-seconds", "2", check=3)
    one_line_error(r, message)


@pytest.mark.parametrize("text, message", [
    ("[" * 100000 + "]" * 100000, "nested too deeply"),
    ('{"schema": "payloadctl.model", "ts": Infinity}', "Infinity is not a JSON number"),
    ('{"schema": "payloadctl.model", "ts": NaN}', "NaN is not a JSON number"),
])
def test_json_nesting_and_non_finite_constants_are_data_errors(work, tmp_path, text, message):
    (tmp_path / "m.json").write_text(text)
    r = run_cli("predict", tmp_path / "m.json", work / "t.parquet", check=3)
    one_line_error(r, "m.json", message)
    (tmp_path / "c.json").write_text(text)
    r = run_cli("run-controller", tmp_path / "c.json", check=3)
    one_line_error(r, "c.json")


def test_a_controller_horizon_of_json_true_is_refused():
    import copy

    from mpc_helpers import controller_document
    from payloadctl.errors import DataError
    from payloadctl.store.controller import seal, validate

    doc = copy.deepcopy(controller_document()[0])
    doc["horizon"] = True
    with pytest.raises(DataError, match="horizon True"):
        validate(seal(doc))


def test_predict_says_an_unstable_model_diverged_instead_of_printing_its_nmae(work, tmp_path):
    import dataclasses

    from payloadctl.store.model import read_model, write_model

    model = read_model(work / "m.json")
    write_model(tmp_path / "u.json", dataclasses.replace(model, A=1.5 * model.A))
    r = run_cli("predict", tmp_path / "u.json", work / "t.parquet", "--horizon-seconds", "10", check=3)
    one_line_error(r, "u.json", "the rollouts diverged")
    assert run_cli("predict", work / "m.json", work / "t.parquet", "--horizon-seconds", "10", "--json").json()["nmae_mean"] < 1


def test_predict_labels_starts_inside_the_training_window_in_sample(work):
    """The model trained on 20..30 s of t.parquet: a rollout from 25 s there is in-sample, one from
    1 s honest; on another table the training window says nothing."""
    inside = run_cli("predict", "m.json", "t.parquet", "--start-seconds", "25", "--horizon-seconds", "2", "--json", cwd=work)
    assert inside.json()["in_sample"] is True and inside.json()["protocol"] == "honest"
    assert "in-sample" in run_cli("predict", "m.json", "t.parquet", "--start-seconds", "25", "--horizon-seconds", "2",
                                  cwd=work).stderr
    outside = run_cli("predict", "m.json", "t.parquet", "--start-seconds", "1", "--horizon-seconds", "2", cwd=work)
    assert "(honest)" in outside.stderr and "in-sample" not in outside.stderr


# --- files validated on write with the loader's checks (item 5) -------------------------------------

THESIS_COLUMNS = ["angle.x", "angle.y", "vel.x", "vel.y", "vel.z", "vel_sp.x", "vel_sp.y", "vel_sp.z",
                  "acc_sp.x", "acc_sp.y", "acc_sp.z"]


def _thesis_csv(path, edit=None, rows=300):
    lines = ["time," + ",".join(THESIS_COLUMNS)]
    for k in range(rows):
        cells = [f"{0.1 * np.sin(0.1 * k + j):.6f}" for j in range(len(THESIS_COLUMNS))]
        if edit is not None:
            cells = edit(k, cells)
        lines.append(f"{372.38 + 0.03 * k!r}," + ",".join(cells))
    path.write_text("\n".join(lines) + "\n")
    return path


def _cell(column, value, rows=(50,)):
    j = THESIS_COLUMNS.index(column)
    return lambda k, cells: cells[:j] + [value] + cells[j + 1:] if k in rows else cells


@pytest.mark.parametrize("edit, message", [
    (_cell("vel.x", "150"), "column vn holds 150 m/s, outside the physical range"),
    (_cell("vel.x", "1e308"), "column vn holds 1e+308 m/s"),
    (_cell("angle.y", str(np.degrees(17.0))), "column swing_n holds 17 rad"),
    (lambda k, cells: [cells[0], "nan"] + cells[2:], "angle.y, angle.x hold fewer than two rows of finite numbers"),
])
def test_thesis_csv_out_of_range_is_refused_naming_the_csv(tmp_path, edit, message):
    csv = _thesis_csv(tmp_path / "p.csv", edit)
    r = run_cli_here("ingest", csv, "--format", "thesis-csv", "-o", tmp_path / "f.parquet", check=3)
    one_line_error(r, "p.csv", message)
    assert not (tmp_path / "f.parquet").exists()


@pytest.mark.parametrize("edit, rows", [
    (_cell("vel.x", "nan", (50, 51)), 2),
    (_cell("vel.x", "inf"), 1),
    (_cell("vel.x", "abc"), 1),
    (lambda k, cells: cells[:-2] if k == 50 else cells, 1),  # a ragged row: two cells short
])
def test_thesis_csv_bad_cells_are_counted_as_gaps_not_hidden(tmp_path, edit, rows):
    csv = _thesis_csv(tmp_path / "p.csv", edit)
    r = run_cli_here("ingest", csv, "--format", "thesis-csv", "-o", tmp_path / "f.parquet", "--json")
    assert len(r.json()["gaps"]) == 1 and f"{rows} row(s) of" in r.stderr and "interpolated over" in r.stderr
    clean = run_cli_here("ingest", _thesis_csv(tmp_path / "q.csv"), "--format", "thesis-csv", "-o", tmp_path / "g.parquet",
                         "--json")
    assert clean.json()["gaps"] == [] and "row(s) of" not in clean.stderr


@pytest.mark.parametrize("column, value, message", [
    ("vn", 150.0, "column vn holds 150 m/s"),
    ("hover_thrust", -0.01, "column hover_thrust holds -0.01"),
])
def test_flight_writer_refuses_what_the_loader_refuses(tmp_path, column, value, message):
    from payloadctl.errors import DataError
    from payloadctl.store.flight import read_flight, write_flight
    from payloadctl.table import Flight

    flight = read_flight(FIXTURES / "single-l1.0-mp0.2.parquet")
    data = flight.data.copy()
    data.loc[10, column] = value
    with pytest.raises(DataError, match=f"{message}.*not written"):
        write_flight(tmp_path / "f.parquet", Flight(data, flight.meta))
    assert not (tmp_path / "f.parquet").exists()


@pytest.mark.parametrize("line, message", [
    ("scale_deg = nan", "swing_sensor.about_y.scale_deg must be a finite number"),
    ("scale_deg = inf", "swing_sensor.about_y.scale_deg must be a finite number"),
])
def test_profile_numbers_must_be_finite(tmp_path, work, line, message):
    text = (ROOT / "examples" / "honeybee.toml").read_text().replace("scale_deg = 0.038980944549164", line)
    (tmp_path / "p.toml").write_text(text)
    r = run_cli_here("ingest", FIXTURES / "single-l1.0-mp0.2.ulg", "--profile", tmp_path / "p.toml", "-o",
                     tmp_path / "f.parquet", check=3)
    one_line_error(r, "p.toml", message)


def test_profile_writer_refuses_what_the_loader_refuses(tmp_path):
    import tomllib

    from payloadctl.errors import DataError
    from payloadctl.store.profile import write_profile

    doc = tomllib.loads((ROOT / "examples" / "honeybee.toml").read_text())
    doc["thrust"]["thr_mdl_fac"] = 1.5
    with pytest.raises(DataError, match="thr_mdl_fac must be in"):
        write_profile(tmp_path / "p.toml", doc)
    assert not (tmp_path / "p.toml").exists()


# --- battery plausibility (item 10) ----------------------------------------------------------------

@pytest.mark.parametrize("voltage, cells, ok", [
    ([16.4, 15.9, 15.2], 4, True),
    ([99.0] * 3, 4, False),
    ([99.0] * 3, None, True),  # without the profile's cell count, a 23-cell pack could read 99 V
    ([120.0] * 3, None, False),  # no pack up to 24 cells does
    ([1e-9] * 3, None, False),
    (np.linspace(16.0, 1.0, 50), 4, False),
    ([3.9, 3.8], None, True),  # a 1S pack
])
def test_voltage_plausibility_by_cell_count(voltage, cells, ok):
    from payloadctl.battery import implausible_voltage

    assert (implausible_voltage(voltage, cells) is None) == ok


@pytest.fixture(scope="module")
def battery_flights():
    """(loaded, no-load) 40 s flights on a battery, simulated in-process."""
    from payloadctl.sim import SimParams, random_step_schedule, simulate

    def fly(payload, mass, seed, v0):
        params = SimParams(payload=payload, mass=mass, battery_v0=v0)
        return simulate(params, random_step_schedule(40, seed, "n"), 40.0, seed).to_flight()

    return fly("single", 0.3, 23, 16.4), fly("none", 0.2, 10, 14.8)


def _with_voltage(flight, voltage):
    from payloadctl.table import Flight

    data = flight.data.copy()
    data["battery_v"] = voltage(len(data)) if callable(voltage) else np.full(len(data), voltage)
    return Flight(data, flight.meta)


@pytest.mark.parametrize("voltage", [99.0, 1e-9, lambda n: np.linspace(15.5, 1.0, n)],
                         ids=["99 V", "1e-9 V", "ramp to 1 V"])
def test_estimate_mass_refuses_an_implausible_battery_voltage(battery_flights, voltage):
    from payloadctl.errors import DataError
    from payloadctl.store.profile import read_profile
    from payloadctl.whitebox.mass import estimate_mass

    loaded, noload = battery_flights
    profile = read_profile(ROOT / "examples" / "honeybee.toml")
    assert 0.27 < estimate_mass(loaded, profile, noload).estimate.payload_mass_kg < 0.33
    with pytest.raises(DataError, match="battery_v is implausible.*4-cell pack") as info:
        estimate_mass(_with_voltage(loaded, voltage), profile, noload, names=("loaded.parquet", "ref.parquet", "p.toml"))
    assert info.value.path == "loaded.parquet"
    assert estimate_mass(_with_voltage(loaded, voltage), profile, noload, voltage_compensation=False).estimate.payload_mass_kg > 0


def test_a_negative_payload_is_never_an_estimate(battery_flights):
    """The loaded flight as the no-load reference: the hover thrust falls below it, which no payload
    does (an error, not -0.3 kg); a negative estimate within its noise reads as no payload (0 kg)."""
    import dataclasses

    from payloadctl.errors import DataError
    from payloadctl.store.profile import read_profile
    from payloadctl.whitebox.mass import estimate_mass, estimate_payload_mass, hover_samples, never_negative

    loaded, noload = battery_flights
    profile = read_profile(ROOT / "examples" / "honeybee.toml")
    with pytest.raises(DataError, match="below the no-load reference"):
        estimate_mass(noload, profile, loaded)
    t = np.arange(0, 60, 0.03)
    est = estimate_payload_mass(hover_samples(t, np.full_like(t, 0.3), settle_s=0), 0.8, 0.3)
    assert never_negative(dataclasses.replace(est, payload_mass_kg=-0.002, std_kg=0.001)).payload_mass_kg == 0.0
    with pytest.raises(DataError):
        never_negative(dataclasses.replace(est, payload_mass_kg=-0.01, std_kg=0.001))


# --- messages that name the right thing ------------------------------------------------------------

def test_a_tlog_cut_inside_its_last_message_says_so(tmp_path):
    data = (FIXTURES / "single-l1.0-mp0.2.tlog").read_bytes()
    (tmp_path / "cut.tlog").write_bytes(data[:-1])
    r = run_cli("ingest", "--inspect", tmp_path / "cut.tlog")
    assert "cut short by 1 byte(s)" in r.stderr and "-1 byte" not in r.stderr


def test_debug_keeps_the_exit_code_of_a_data_error(tmp_path):
    r = run_cli("smooth", tmp_path / "missing.parquet", "-o", tmp_path / "s.parquet", "--debug", check=3)
    assert "Traceback" in r.stderr and r.stderr.strip().splitlines()[-1].endswith("missing.parquet: file not found")


def test_an_output_through_a_dangling_symlink_names_the_missing_folder(tmp_path):
    os.symlink(tmp_path / "nowhere" / "key", tmp_path / "k")
    r = run_cli("keygen", "-o", tmp_path / "k", check=2)
    one_line_error(r, f"output folder {tmp_path / 'nowhere'}")


def test_an_unreachable_dask_scheduler_is_named_not_the_table(monkeypatch):
    import dask.distributed

    from payloadctl.errors import DataError
    from payloadctl.models.search import executors

    def refuse(address, timeout):
        raise OSError(f"Timed out trying to connect to {address}")

    monkeypatch.setattr(dask.distributed, "Client", refuse)
    with pytest.raises(DataError) as info:
        executors.execute(None, [], 1, "tcp://127.0.0.1:1")
    assert info.value.path == "tcp://127.0.0.1:1" and "Dask scheduler" in info.value.message


def test_codegen_needs_its_parent_folder_like_o(work, tmp_path):
    r = run_cli("export-mpc", work / "m.json", "--stabilise", "--control-model", "identified", "-o", tmp_path / "c.json",
                "--codegen", tmp_path / "missing" / "gen", check=2)
    one_line_error(r, "--codegen", "does not exist")
    assert os.listdir(tmp_path) == []


def test_a_failed_codegen_removes_the_folder_it_created(work, tmp_path, monkeypatch, capsys):
    """A full disk while OSQP copies its sources: one line (not Python tuples), exit 3, and neither
    the controller file nor the folder --codegen created is left."""
    import osqp

    from payloadctl import cli

    def full_disk(self, folder, **kw):
        raise shutil.Error([("src/a.c", f"{folder}/a.c", "[Errno 28] No space left on device")])

    monkeypatch.setattr(osqp.OSQP, "codegen", full_disk)
    with pytest.raises(SystemExit) as exit_info:
        cli.main(["export-mpc", str(work / "m.json"), "--stabilise", "--control-model", "identified",
                  "-o", str(tmp_path / "c.json"), "--codegen", str(tmp_path / "gen")])
    err = capsys.readouterr().err
    assert exit_info.value.code == 3 and "No space left on device" in err and "('src" not in err
    assert os.listdir(tmp_path) == []


def test_a_real_thesis_csv_keeps_its_gap_count(tmp_path):
    """One missing row is a gap only for the CSV's own columns: the ulog2csv topics beside a real
    processed.csv (their own, jittery rates) gain none (50 spurious gaps when they were held to
    the grid's 1.5 steps)."""
    from conftest import real_flight

    folder = real_flight("dp-l1.0-0.6-w0.5")
    r = run_cli("ingest", folder / "processed.csv", "--format", "thesis-csv", "-o", tmp_path / "f.parquet", "--json")
    assert r.json()["gaps"] == [] and r.json()["rows"] == 5342
