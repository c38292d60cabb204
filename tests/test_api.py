"""The public API: the tour in docs/api.md runs, its values are the CLI's, and the estimators,
errors and imports behave as documented."""

from __future__ import annotations

import ast
import re
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

import payloadctl as pc

ROOT = Path(__file__).resolve().parent.parent
DOC = ROOT / "docs" / "api.md"
FIXTURE = ROOT / "fixtures" / "single-l1.0-mp0.2.parquet"


def _blocks() -> list[str]:
    return re.findall(r"```python\n(.*?)```", DOC.read_text(), re.S)


@pytest.fixture(scope="module")
def tour(tmp_path_factory):
    import os

    here = os.getcwd()
    os.chdir(ROOT)
    try:
        namespace: dict = {}
        exec(compile(_blocks()[0], str(DOC), "exec"), namespace)
    finally:
        os.chdir(here)
    return namespace


def test_the_tour_is_short_and_imports_only_the_public_api():
    code = _blocks()[0]
    lines = [line for line in code.splitlines() if line.strip()]
    assert len(lines) < 15
    for block in _blocks():
        for node in ast.walk(ast.parse(block)):
            if isinstance(node, ast.ImportFrom):
                assert node.module == "payloadctl"
            elif isinstance(node, ast.Import):
                assert all(a.name in ("payloadctl", "numpy") for a in node.names)
            elif isinstance(node, ast.Attribute) and isinstance(node.value, ast.Name) and node.value.id == "pc":
                assert node.attr in pc.__all__, node.attr


def test_the_tour_gives_the_search_commands_values(tour, tmp_path):
    """The tour's pick, refit and score are what `search --select best` reports and writes."""
    from payloadctl.cli import main

    pick, model, table = tour["pick"], tour["model"], tour["table"]
    assert len(table) == len(tour["found"].result.columns["delays"]) and set(table["flight"]) == {"flight0"}
    assert tour["error"] == pytest.approx(pick.summary["test_nmae"], rel=1e-9)
    assert 0.0 < tour["error"] < 0.5
    pc.write_flight(tmp_path / "s.parquet", tour["flight"])
    try:
        main(["search", str(tmp_path / "s.parquet"), "--method", "dmdc", "--delays", "2:20", "--rank", "2:30",
              "--train-seconds", "10,15", "--test-seconds", "15", "--horizon-seconds", "5",
              "--validation-seconds", "6", "--select", "best", "-o", str(tmp_path / "t.parquet"),
              "--model", str(tmp_path / "m.json")])
    except SystemExit as done:
        assert done.code in (0, None)
    written = pc.read_model(tmp_path / "m.json")
    assert (written.delays, written.rank) == (pick.summary["delays"], pick.summary["rank"])
    np.testing.assert_array_equal(written.A, model.A_)
    rows, _ = pc.read_search(tmp_path / "t.parquet")
    np.testing.assert_array_equal(rows["nmae_mean"].to_numpy(), table["nmae_mean"].to_numpy())


def test_the_tour_predicts_and_commands(tour):
    model, predicted, history, inputs = tour["model"], tour["predicted"], tour["history"], tour["inputs"]
    assert predicted.shape == (len(inputs) + 1, 2)
    np.testing.assert_array_equal(predicted[0], history[-1])
    # one step by hand: y_{k+1} = first rows of A x_k + B (u_k - u_bar)
    x = history[::-1].reshape(-1)
    step = model.A_[:2] @ x + model.B_[:2] @ (inputs[0] - model.u_bar_)
    np.testing.assert_allclose(predicted[1], step, rtol=1e-12, atol=1e-12)
    command = tour["command"]
    assert set(command) == {"an_sp", "ae_sp"}
    assert 0.0 < command["an_sp"] <= 3.0  # toward the 1 m/s reference, inside the bound
    assert abs(command["ae_sp"]) < 1e-6


def test_estimators_fit_flights_and_arrays_alike():
    from payloadctl.models.fitting import identify

    flight = pc.smooth(pc.read_flight(FIXTURE))
    for cls in (pc.DMDc, pc.HAVOK):
        est = cls(delays=6, rank=5, test_seconds=15).fit(flight)
        assert est is not None and est.spectral_radius_ > 0
        ref = identify(flight, cls.method, 6, 5, test_seconds=15)
        np.testing.assert_array_equal(est.A_, ref.A)
        t0, t1 = ref.windows["train"]["start_sample"], ref.windows["train"]["stop_sample"]
        y = flight.data[["vn", "swing_n"]].to_numpy()[t0:t1]
        u = flight.data[["an_sp"]].to_numpy()[t0:t1]
        arrays = cls(delays=6, rank=5, ts=flight.ts).fit(y, u)
        np.testing.assert_allclose(arrays.A_, ref.A, rtol=1e-9, atol=1e-12)
        np.testing.assert_allclose(arrays.u_bar_, ref.u_bar)
        held_out = flight.data[["vn", "swing_n"]].to_numpy()[:375], flight.data[["an_sp"]].to_numpy()[:375]
        assert 0.0 < arrays.nmae(*held_out, horizon_seconds=5) < 1.0


def test_errors_are_value_errors_and_unfitted_estimators_refuse():
    assert issubclass(pc.DataError, ValueError) and issubclass(pc.SettingError, ValueError)
    with pytest.raises(ValueError, match="not fitted"):
        pc.DMDc(delays=3, rank=2).predict(np.zeros((5, 1)), np.zeros((3, 2)))
    with pytest.raises(pc.SettingError, match="method"):
        pc.search(pc.read_flight(FIXTURE), "sindy")


def test_the_package_loads_lazily():
    """`import payloadctl` loads none of the heavy dependencies; the runner stays numpy + osqp."""
    code = ("import sys, payloadctl; assert 'DMDc' in payloadctl.__all__; "
            "heavy = [m for m in ('pandas', 'numba', 'scipy', 'typer', 'pyarrow') if m in sys.modules]; "
            "assert not heavy, heavy")
    subprocess.run([sys.executable, "-c", code], check=True, cwd=ROOT)


def test_core_modules_do_not_reach_into_the_cli():
    """No module outside cli/ imports it or its UsageError, and no core error message names a flag."""
    flag = re.compile(r"""(?:Error|warn)\([^)]*?["'][^"']*?\s--[a-z]""")
    for path in (ROOT / "payloadctl").rglob("*.py"):
        rel = path.relative_to(ROOT / "payloadctl")
        if rel.parts[0] in ("cli", "__main__.py"):
            continue
        text = path.read_text()
        assert "UsageError" not in text, rel
        assert not re.search(r"from \.+cli\b|import payloadctl\.cli|from payloadctl\.cli", text), rel
        assert not flag.search(text), rel


def test_control_does_not_import_the_runner_and_one_shift_exists():
    """control/ never imports payloadctl.runner (the runner imports control.condensed and
    control.solver); the delay shift, the spectral radius and the unit-circle projection are
    written once, in payloadctl/linear.py."""
    for path in (ROOT / "payloadctl" / "control").glob("*.py"):
        assert not re.search(r"from \.\.runner|import payloadctl\.runner|from payloadctl\.runner", path.read_text()), path
    shift = re.compile(r"\[ny:, : ?n - ny\] = np\.eye\(n - ny\)")
    radius = re.compile(r"np\.abs\(np\.linalg\.eigvals\(")
    for path in (ROOT / "payloadctl").rglob("*.py"):
        if path.name == "linear.py":
            continue
        text = path.read_text()
        assert not shift.search(text), path
        assert not radius.search(text), path


def test_a_search_read_from_its_file_selects_as_the_fresh_one(tour, tmp_path):
    """read_search_object gives the object `search` returns: the same table, the same best and elbow
    picks (no flights needed), the same refit once given the flight."""
    from payloadctl.store.search import write_search

    found = tour["found"]
    write_search(tmp_path / "t.parquet", found.result, {}, [])
    again = pc.read_search_object(tmp_path / "t.parquet")
    fresh, read = found.to_pandas(), again.to_pandas()
    assert list(read.columns) == list(fresh.columns)
    for name in fresh.columns:
        np.testing.assert_array_equal(read[name].to_numpy(), fresh[name].to_numpy())
    for how in ("best", "elbow"):
        a, b = found.select(how), again.select(how)
        assert a.rows == b.rows and a.summary == b.summary and a.per_flight == b.per_flight
    refit = pc.read_search_object(tmp_path / "t.parquet", [tour["flight"]]).fit_selected(again.select("best"))
    np.testing.assert_array_equal(refit.A_, tour["model"].A_)


def test_the_whitebox_calls_write_what_the_cli_writes(tmp_path):
    """The white-box block of docs/api.md gives estimate-mass's and estimate-length's documents."""
    import os

    from payloadctl.cli import main

    block = next(b for b in _blocks() if "estimate_mass" in b)
    here, namespace = os.getcwd(), {}
    os.chdir(ROOT)
    try:
        exec(compile(block, str(DOC), "exec"), namespace)
        for args in (["estimate-mass", "fixtures/single-l1.0-mp0.2.parquet", "--profile", "examples/honeybee.toml",
                      "--reference", "fixtures/noload.parquet", "--true-mass", "0.2", "-o", str(tmp_path / "m.json")],
                     ["estimate-length", "fixtures/single-l1.0-mp0.2.parquet", "--profile", "examples/honeybee.toml",
                      "--method", "fft", "--mass-estimate", str(tmp_path / "m.json"), "-o", str(tmp_path / "l.json")]):
            try:
                main(args)
            except SystemExit as done:
                assert done.code in (0, None)
    finally:
        os.chdir(here)
    flight, profile, table = namespace["flight"], namespace["profile"], "fixtures/single-l1.0-mp0.2.parquet"
    named = pc.estimate_mass(flight, profile, pc.read_flight(ROOT / "fixtures" / "noload.parquet"), true_mass_kg=0.2,
                             names=(table, "fixtures/noload.parquet", "examples/honeybee.toml"))
    assert named.to_dict() == {**namespace["mass"].to_dict(), "table": named.table, "reference": named.reference,
                               "voltage_compensation": named.voltage_compensation}
    length = pc.estimate_length(flight, profile, "fft", payload_mass_kg=namespace["mass"].estimate.payload_mass_kg, name=table)
    assert length.to_dict() == {**namespace["length"].to_dict(), "table": length.table}
    for report, written in ((named, pc.read_mass_estimate(tmp_path / "m.json")),
                            (length, pc.read_length_estimate(tmp_path / "l.json"))):
        assert {"schema": written["schema"], "schema_version": 1, **report.to_dict()} == written
    assert namespace["mass"].estimate.payload_mass_kg == pytest.approx(0.2, abs=0.01)
    assert namespace["length"].cable_length_m == pytest.approx(1.0, rel=0.1)
    rigged = namespace["rigged"]
    assert rigged.cable_length_m == pytest.approx(1.0, abs=1e-12)
    assert rigged.calibrated_profile["rigging"]["length_offset_m"] == rigged.length_offset_m
    with pytest.raises(pc.SettingError, match="unknown length method"):
        pc.estimate_length(namespace["flight"], namespace["profile"], "spline")


def test_without_a_c_compiler_the_kernels_fall_back_to_numpy(tmp_path, monkeypatch):
    """A build that cannot run (no such compiler) leaves models.native.load() None, says why, and the
    kernels' callers run their numpy references (tests/test_search.py checks they agree)."""
    from payloadctl.models import native
    from payloadctl.models.search import kernels

    monkeypatch.setenv("PAYLOADCTL_NATIVE_DIR", str(tmp_path))
    monkeypatch.setenv("CC", str(tmp_path / "no-such-cc"))
    monkeypatch.setattr(native, "_state", {})
    assert native.load(lambda line: None) is None and "no-such-cc" in native._state["error"][0]
    y, u = np.ones((40, 1)), np.zeros((40, 1))
    err, second = kernels.rollout_score(np.array([[0.0, 1.0, 0.0]]), 2, y, u, np.array([3, 9]), 10, np.ones(1))
    assert err.tolist() == [0.0] and second == 0.0  # y_{k+1} = y_k on a constant record: exact


def test_first_run_compile_is_announced(tmp_path, monkeypatch, caplog):
    """Issue 21: before the compiled kernels are built (first run, a few seconds) one line says so:
    to the CLI's callback, else as a "payloadctl" log warning; a built library says nothing, and a
    changed source (another key) builds anew."""
    from payloadctl.models import native
    from payloadctl.models.search import scoring

    monkeypatch.setenv("PAYLOADCTL_NATIVE_DIR", str(tmp_path / "a"))
    monkeypatch.setattr(native, "_state", {})  # as in a fresh process
    monkeypatch.setattr(scoring, "_WARM", set())
    assert not scoring.kernels_cached()  # an empty cache: the next search compiles
    said = []
    scoring.warm_up("dmdc", said.append)
    assert said == [scoring.FIRST_COMPILE] and "first run only" in said[0]
    assert scoring.kernels_cached() and len(list((tmp_path / "a").glob("native-*.so"))) == 1
    assert scoring.warm_up("dmdc", said.append) == 0.0 and len(said) == 1  # loaded in this process: nothing to do
    monkeypatch.setattr(native, "_state", {})
    scoring._WARM.clear()
    scoring.warm_up("dmdc", said.append)
    assert len(said) == 1 and native.load() is not None  # built by an earlier process: loaded, nothing said
    monkeypatch.setattr(native, "_key", lambda compiler: "changed-source")
    assert not scoring.kernels_cached()
    monkeypatch.setattr(native, "_state", {})
    scoring._WARM.clear()
    with caplog.at_level("WARNING", logger="payloadctl"):
        scoring.warm_up("dmdc")
    assert scoring.FIRST_COMPILE in caplog.text and (tmp_path / "a" / "native-changed-source.so").is_file()
