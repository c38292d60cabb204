"""The artifact store: flight tables round-trip, deterministic bytes, atomic writes, validation."""

import numpy as np
import pandas as pd
import pytest

from payloadctl.errors import DataError
from payloadctl.store.atomic import atomic_path, read_json, write_json
from payloadctl.store.flight import read_flight, write_flight
from payloadctl.store.profile import read_profile
from payloadctl.table import Flight, new_meta

from conftest import EXAMPLES


def _flight(n=100, ts=0.03):
    t = np.arange(n) * ts + 12.5
    data = pd.DataFrame({"time": t, "vn": np.sin(t), "swing_n": 0.1 * np.cos(t)})
    return Flight(data, new_meta(ts, {"name": "x.ulg", "sha256": "0" * 64, "format": "ulog"}))


def test_flight_round_trip_and_bytes_are_deterministic(tmp_path):
    f = _flight().with_stage("ingest", {"ts": 0.03})
    write_flight(tmp_path / "a.parquet", f)
    write_flight(tmp_path / "b.parquet", f)
    assert (tmp_path / "a.parquet").read_bytes() == (tmp_path / "b.parquet").read_bytes()
    back = read_flight(tmp_path / "a.parquet")
    np.testing.assert_array_equal(back.data["vn"].to_numpy(), f.data["vn"].to_numpy())
    assert back.ts == 0.03
    assert back.meta["history"][0]["stage"] == "ingest"
    assert len(back.meta["sha256"]) == 64
    # re-writing what was read gives the same bytes again (path and sha256 are not table content)
    write_flight(tmp_path / "c.parquet", back)
    assert (tmp_path / "c.parquet").read_bytes() == (tmp_path / "a.parquet").read_bytes()


def test_missing_column_names_column_and_stage():
    with pytest.raises(DataError, match=r"smooth needs column\(s\) hover_thrust.*ingest"):
        _flight().column("hover_thrust", "smooth")


def test_read_rejects_non_tables(tmp_path):
    bad = tmp_path / "bad.parquet"
    bad.write_bytes(b"not parquet at all")
    with pytest.raises(DataError, match="not a Parquet flight table"):
        read_flight(bad)
    with pytest.raises(DataError, match="file not found"):
        read_flight(tmp_path / "absent.parquet")


def test_non_uniform_time_is_refused_on_write_and_on_load(tmp_path, monkeypatch):
    from payloadctl.store import flight as flight_store

    f = _flight()
    f.data.loc[50, "time"] += 0.01
    with pytest.raises(DataError, match="not a uniform grid.*not written"):
        write_flight(tmp_path / "t.parquet", f)
    assert not (tmp_path / "t.parquet").exists()
    with monkeypatch.context() as m:  # a file some other writer made: the loader refuses it
        m.setattr(flight_store, "validate_flight", lambda data, meta: None)
        write_flight(tmp_path / "t.parquet", f)
    with pytest.raises(DataError, match="not a uniform grid"):
        read_flight(tmp_path / "t.parquet")


def test_atomic_write_leaves_nothing_on_failure(tmp_path):
    target = tmp_path / "out.json"
    with pytest.raises(RuntimeError):
        with atomic_path(target) as tmp:
            tmp.write_text("partial")
            raise RuntimeError("stage failed")
    assert list(tmp_path.iterdir()) == []
    with pytest.raises(DataError, match="non-finite"):
        write_json(target, {"x": float("nan")})
    assert list(tmp_path.iterdir()) == []
    write_json(target, {"b": 1, "a": [1.5, 2]})
    assert target.read_text() == '{\n  "a": [\n    1.5,\n    2\n  ],\n  "b": 1\n}\n'
    assert read_json(target) == {"a": [1.5, 2], "b": 1}


def test_honeybee_profile_matches_the_real_flights_readme():
    p = read_profile(EXAMPLES / "honeybee.toml")
    assert p.vehicle_mass_kg == 0.796 and p.ts == 0.03
    assert (p.about_y.channel_id, p.about_y.scale_deg, p.about_y.offset_deg, p.about_y.offset_rad) == (
        4, 0.038980944549164, -37.789860132384199, -0.0685)
    assert (p.about_x.channel_id, p.about_x.scale_deg, p.about_x.offset_deg, p.about_x.offset_rad) == (
        14, 0.018768173769117, -37.181837589261562, -0.013)
    assert p.compose_with_attitude and p.remove_mean


def test_bad_profile_names_the_key(tmp_path):
    bad = tmp_path / "p.toml"
    bad.write_text('vehicle_mass_kg = "heavy"\n')
    with pytest.raises(DataError, match="vehicle_mass_kg must be float"):
        read_profile(bad)
    bad.write_text("vehicle_mass_kg = = 1\n")
    with pytest.raises(DataError, match="does not parse"):
        read_profile(bad)
