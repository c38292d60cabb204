"""The windows rule (models.protocol.flight_windows): the thesis's windows on long flights, scaled
on short ones, kept in the model file and reused by predict; window errors naming their option."""

from __future__ import annotations

import json
import sys
from pathlib import Path

import pytest

from payloadctl.errors import WindowError
from payloadctl.models import protocol as P
from payloadctl.store.flight import write_flight

sys.path.insert(0, str(Path(__file__).parent))
from conftest import EXAMPLES, run_cli_here  # noqa: E402
from test_search import delay_system_flight  # noqa: E402

EXAMPLES_PROFILE = EXAMPLES / "honeybee.toml"


def test_long_flights_get_the_thesis_windows_and_short_ones_scaled():
    for n in (8000, 3000):  # 240 s and 90 s at 0.03 s: today's defaults exactly
        w = P.flight_windows(n, 0.03)
        assert (w.test_seconds, w.horizon_seconds, w.validation_seconds) == (50.0, 20.0, 30.0)
        assert w.train_seconds == (30.0, 60.0, 90.0, 120.0) and w.delays == (2, 60) and w.scale == 1.0
    w = P.flight_windows(1500, 0.03)  # 45 s: everything halved
    assert (w.test_seconds, w.horizon_seconds, w.validation_seconds) == (25.0, 10.0, 15.0)
    assert w.train_seconds == (15.0, 30.0, 45.0, 60.0) and w.delays == (2, 30) and "0.500" in w.reason
    with pytest.raises(WindowError, match="too short for any model") as caught:
        P.flight_windows(800, 0.03)  # 24 s
    assert caught.value.window == "flight" and caught.value.suggestion.test_seconds == 13.3


def test_a_short_flight_goes_through_search_and_predict_with_defaults(tmp_path):
    table = tmp_path / "short.parquet"
    write_flight(table, delay_system_flight(45.0, seed=7))
    out = run_cli_here("search", table, "--method", "dmdc", "--rank", "2:8", "-o", tmp_path / "s.parquet",
                       "--model", tmp_path / "m.json", "--json")
    windows = out.json()["windows"]
    assert windows["test_seconds"] == 25.0 and windows["horizon_seconds"] == 10.0 and windows["delays"] == [2, 30]
    assert windows["given"] == [] and windows["rule"]["scale"] == 0.5 and "scaled by 0.500" in out.stderr
    doc = json.loads((tmp_path / "m.json").read_text())
    assert doc["schema_version"] == 3 and doc["windows"]["horizon_seconds"] == 10.0 and doc["windows"]["rollouts"] == 10
    assert doc["windows"]["test_seconds"] == 25.0 and doc["windows"]["rule"]["usable_seconds"] == 45.0
    pred = run_cli_here("predict", tmp_path / "m.json", table, "--json").json()
    assert pred["horizon_samples"] == 333 and len(pred["starts_s"]) == 10 and pred["nmae_mean"] < 0.2
    assert pred["starts_s"][-1] == pytest.approx(25.0 - 10.0, abs=0.04)  # the last rollout ends the 25 s test window
    again = run_cli_here("predict", tmp_path / "m.json", table, "--horizon-seconds", "5", "--rollouts", "3", "--json").json()
    assert again["horizon_samples"] == 166 and len(again["starts_s"]) == 3


def test_window_errors_name_the_window_and_its_option(tmp_path):
    table = tmp_path / "short.parquet"
    write_flight(table, delay_system_flight(45.0, seed=8))
    base = ["search", table, "--method", "dmdc", "--rank", "2:4", "--delays", "2:4", "-o", tmp_path / "s.parquet"]
    bad = run_cli_here(*base, "--validation-seconds", "24", check=3).stderr
    assert "validation windows" in bad and "--validation-seconds" in bad and "test window" not in bad.split("(")[0]
    bad = run_cli_here(*base, "--test-seconds", "20", "--horizon-seconds", "21", "--validation-seconds", "21", check=3).stderr
    assert "test window is too short for 700-sample rollouts" in bad and "--horizon-seconds" in bad
    bad = run_cli_here(*base, "--test-seconds", "46", check=3).stderr
    assert "test window" in bad and "--test-seconds" in bad
    tiny = tmp_path / "tiny.parquet"
    write_flight(tiny, delay_system_flight(20.0, seed=9))
    bad = run_cli_here("search", tiny, "--method", "dmdc", "-o", tmp_path / "t.parquet", check=3).stderr
    assert "too short for any model" in bad and "--test-seconds 11.1 --horizon-seconds 4.4 --delays 2:13 --select-on test" in bad
    assert len(bad.strip().splitlines()) == 1 and not (tmp_path / "t.parquet").exists()
    fit = run_cli_here("fit-dmdc", tiny, "-q", "3", "-p", "4", "-o", tmp_path / "f.json", check=3).stderr
    assert "too short for any model" in fit and "--test-seconds" in fit


def test_version_2_model_files_still_load_and_bad_windows_are_refused(tmp_path):
    from payloadctl.errors import DataError
    from payloadctl.models.fitting import identify
    from payloadctl.models.prediction import score, with_scoring
    from payloadctl.canonical import checksum
    from payloadctl.store.model import model_document, read_model

    flight = delay_system_flight(45.0, seed=10)
    model = with_scoring(identify(flight, "dmdc", 3, 4, test_seconds=25.0), 10.0, 4)

    def write(edit):
        doc = json.loads(json.dumps(model_document(model)))
        edit(doc)
        doc.pop("checksum")
        doc["checksum"] = {"algorithm": "sha256", "value": checksum(doc)}
        path = tmp_path / "m.json"
        path.write_text(json.dumps(doc))
        return path

    def old(doc):
        doc["schema_version"] = 2
        for key in ("horizon_seconds", "rollouts", "rule"):
            doc["windows"].pop(key, None)

    assert score(read_model(write(lambda d: None)), flight).predicted.shape[:2] == (4, 333)
    assert score(read_model(write(old)), flight, horizon_seconds=10.0).predicted.shape[:2] == (10, 333)
    with pytest.raises(DataError, match="horizon_seconds must be a positive"):
        read_model(write(lambda d: d["windows"].update(horizon_seconds=-1.0)))
    with pytest.raises(DataError, match="rollouts must be a positive integer"):
        read_model(write(lambda d: d["windows"].update(rollouts=2.5)))


def test_every_stage_cuts_its_table_with_start_and_end(tmp_path):
    from payloadctl.store.flight import read_flight

    fixture = EXAMPLES.parent / "fixtures" / "single-l1.0-mp0.2.parquet"  # 10..40 s at 0.03 s
    run_cli_here("smooth", fixture, "--start", "15", "--end", "30.5", "-o", tmp_path / "s.parquet")
    cut = read_flight(tmp_path / "s.parquet")  # the content checksum holds
    time = cut.data["time"].to_numpy()
    assert time[0] == pytest.approx(15.01, abs=1e-9) and time[-1] == pytest.approx(30.49, abs=1e-9) and len(cut) == 517
    stages = [h["stage"] for h in cut.meta["history"]]
    assert stages == ["simulate", "cut", "smooth"] and cut.meta["history"][1]["params"]["of_rows"] == 1001
    assert cut.meta["source"]["name"] == "payloadctl simulate" and "ground_truth" in cut.meta
    table = tmp_path / "flight.parquet"
    write_flight(table, delay_system_flight(60.0, seed=11))
    fit = run_cli_here("fit-dmdc", table, "-q", "3", "-p", "5", "--start", "10", "-o", tmp_path / "m.json", "--json").json()
    assert fit["test"]["stop_s"] == pytest.approx(27.72, abs=1e-6)  # 27.7 s: 5/9 of the 50 s kept, from its first row
    pred = run_cli_here("predict", tmp_path / "m.json", table, "--start", "10", "--json").json()
    assert pred["starts_s"][0] == pytest.approx(0.06, abs=1e-9)  # seconds since the cut's first row (q - 1 = 2 samples)
    for command in (["search", table, "--method", "dmdc", "-o", tmp_path / "x.parquet"],
                    ["estimate-length", table, "--profile", EXAMPLES_PROFILE, "-o", tmp_path / "l.json"]):
        bad = run_cli_here(*command, "--start", "70", check=3).stderr
        assert "holds 0 rows of the table's 0.000..59.970 s (change --start/--end)" in bad and "flight.parquet" in bad
    assert run_cli_here("smooth", table, "--start", "9", "--end", "8", "-o", tmp_path / "y.parquet", check=2).code == 2
