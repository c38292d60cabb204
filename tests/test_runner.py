"""The controller file and the onboard runner: round trip, refusals, light imports."""

from __future__ import annotations

import json
import subprocess
import sys

import numpy as np
import pytest

from payloadctl.errors import DataError
from payloadctl.runner import Runner
from payloadctl.canonical import checksum, dumps_json
from payloadctl.store.controller import read_controller, seal, write_controller

from mpc_helpers import controller_document


@pytest.fixture(scope="module")
def sealed():
    return controller_document()[0]


@pytest.fixture
def written(tmp_path, sealed):
    path = tmp_path / "controller.json"
    write_controller(path, sealed)
    return path


def test_round_trip_is_byte_identical_and_self_tests_pass(written, tmp_path, sealed):
    doc = read_controller(written)
    again = tmp_path / "again.json"
    write_controller(again, doc)
    assert again.read_bytes() == written.read_bytes()
    runner = Runner.load(written)
    # the self-test cases replay to their expected commands, and they are not all the same
    expected = [c["expected_command"][0] for c in doc["self_tests"]]
    assert len(set(np.round(expected, 6))) == len(expected)
    assert runner.ts == 0.03 and runner.inputs == ["an_sp"] and runner.references == ["vn_sp"]


@pytest.mark.parametrize("edit", ["digit", "whitespace", "checksum"])
def test_any_changed_byte_is_refused(written, edit):
    raw = written.read_bytes()
    if edit == "digit":  # change one digit inside the model
        i = raw.index(b'"A": [') + 12
        while not chr(raw[i]).isdigit():
            i += 1
        raw = raw[:i] + (b"1" if raw[i:i + 1] != b"1" else b"2") + raw[i + 1:]
        message = "checksum mismatch"
    elif edit == "whitespace":
        raw = raw.replace(b"\n", b"\n ", 1)
        message = "canonical form"
    else:
        i = raw.index(b'"value": "') + 10
        raw = raw[:i] + (b"0" if raw[i:i + 1] != b"0" else b"1") + raw[i + 1:]
        message = "checksum mismatch"
    written.write_bytes(raw)
    with pytest.raises(DataError, match=message) as err:
        Runner.load(written)
    assert err.value.path == str(written)


def test_wrong_version_and_failing_self_test_are_refused(tmp_path, sealed):
    doc = json.loads(dumps_json(sealed))
    doc["schema_version"] = 3
    path = tmp_path / "v3.json"
    path.write_text(dumps_json(doc))
    with pytest.raises(DataError, match="version 3 is not supported"):
        Runner.load(path)
    doc = json.loads(dumps_json(sealed))
    doc["self_tests"][1]["expected_command"][0] += 0.01  # re-sealed: the checksum is fine, the test is not
    write_controller(path, doc)
    with pytest.raises(DataError, match="self-test 1 failed"):
        Runner.load(path)


def test_the_shortcut_setting_makes_a_version_2_file_and_both_versions_load(tmp_path, sealed):
    """A controller with the solver setting unconstrained_shortcut (the in-flight ones) is sealed as
    version 2, so a payloadctl reading version 1 only refuses it by its version; one without stays
    version 1; both load, and so does a version-1 file carrying the setting (written before version 2)."""
    from payloadctl.control.inflight import INFLIGHT_DESIGN

    assert sealed["schema_version"] == 1 and "unconstrained_shortcut" not in sealed["solver"]["settings"]
    fast = controller_document(solver=INFLIGHT_DESIGN["solver"])[0]
    assert fast["schema_version"] == 2 and fast["solver"]["settings"]["unconstrained_shortcut"] is True
    for name, doc in (("v1", sealed), ("v2", fast)):
        write_controller(tmp_path / f"{name}.json", doc)
        assert Runner.load(tmp_path / f"{name}.json").document["schema_version"] == doc["schema_version"]
    assert Runner.load(tmp_path / "v2.json").mpc.unconstrained_shortcut
    older = {k: v for k, v in fast.items() if k != "checksum"} | {"schema_version": 1}
    older["checksum"] = {"algorithm": "sha256", "value": checksum(older)}
    (tmp_path / "older.json").write_text(dumps_json(older))
    assert Runner.load(tmp_path / "older.json").mpc.unconstrained_shortcut


@pytest.mark.parametrize("key, value, message", [
    ("u_bar", [0.0, 0.0], "u_bar has shape"),
    ("bounds", {"accel_min": -30.0, "accel_max": 30.0, "rate_limit": 20.0, "swing_limit": 0.2}, "hard limit"),
    ("ts", 5.0, "sample time"),
    ("horizon", 0, "horizon"),
])
def test_bad_content_is_refused_even_with_a_valid_checksum(tmp_path, sealed, key, value, message):
    doc = json.loads(dumps_json(sealed))
    doc[key] = value
    path = tmp_path / "bad.json"
    with pytest.raises(DataError, match=f"{message}.*not written"):  # the writer refuses what the loader would
        write_controller(path, doc)
    assert not path.exists()
    path.write_text(dumps_json(seal(doc)))  # re-sealed by hand
    with pytest.raises(DataError, match=message):
        Runner.load(path)


def test_cli_error_is_one_line_naming_the_file(cli, written):
    written.write_bytes(written.read_bytes().replace(b'"horizon": ', b'"horizon":  '))
    result = cli("run-controller", written, "--connect", "udp:127.0.0.1:1", "--connect-timeout", "0.1", check=3)
    assert result.stderr.strip().startswith(f"payloadctl: error: {written}:")
    assert "canonical form" in result.stderr and "Traceback" not in result.stderr


def test_runner_imports_without_the_heavy_dependencies(written):
    """numpy and osqp only (osqp itself pulls scipy.sparse and jinja2): pandas, typer, rich,
    pyarrow, matplotlib, numba and the rest of scipy are blocked."""
    blocked = ["pandas", "typer", "rich", "pyarrow", "matplotlib", "numba", "pyulog", "pymavlink",
               "scipy.linalg", "scipy.signal", "scipy.optimize", "scipy.interpolate", "threadpoolctl"]
    code = (
        "import sys\n"
        f"for name in {blocked!r}: sys.modules[name] = None\n"
        "from payloadctl.runner import Runner\n"
        f"r = Runner.load({str(written)!r})\n"
        "print(r.command({'vn': 0.0, 'swing_n': 0.0, 'vn_sp': 1.0})['an_sp'])\n"
    )
    proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True)
    assert proc.returncode == 0, proc.stderr
    assert 0.0 < float(proc.stdout) <= 3.0


def test_tick_respects_bounds_and_tracks(sealed):
    runner = Runner(sealed)
    from mpc_helpers import cart_pendulum

    A, B = cart_pendulum()
    x = np.zeros(3)
    commands = []
    for _ in range(300):
        u = runner.tick({"vn": x[0], "swing_n": x[1]}, [2.0])
        commands.append(u[0])
        x = A @ x + B @ (u + 0.3)  # the plant sees an offset 0.2 m/s^2 beyond what u_bar = -0.1 compensates
    commands = np.array(commands)
    step = sealed["bounds"]["rate_limit"] * sealed["ts"]
    assert np.all(np.abs(commands) <= 3.0 + 1e-12)
    assert np.all(np.abs(np.diff(commands)) <= step + 1e-12)
    assert abs(x[0] - 2.0) < 0.05  # offset-free: the input disturbance state absorbs the IMU offset
