"""A user's own real flight through the pipeline with the defaults alone (issue 21): every shared
real flight (the two ULogs, every processed.csv) goes ingest -> smooth -> estimate-mass (the
no-load flight as reference) / estimate-length -> search -> predict through the CLI's main(), in
this process (kernels loaded once), options given only for the profile, the reference and files.
Skips where ../shared is absent."""

from __future__ import annotations

import contextlib
import io
import json
import tomllib

import pytest

from conftest import EXAMPLES, REAL_FLIGHTS

pytestmark = pytest.mark.real

PROFILE = EXAMPLES / "honeybee.toml"
#: name -> (folder, log file or None for processed.csv)
FLIGHTS = {
    "dp-l0.5-0.62-ulog": ("dp-l0.5-0.62-w0.5-random", "log_124_2021-8-23-10-59-04.ulg"),
    "noload-ulog": ("noload-w0.5", "log_120_2021-8-20-09-13-54.ulg"),
    **{folder: (folder, None) for folder in ("dp-l1.0-0.6-w0.5", "l0.5-mp0.2-w0.5", "l0.5-mp0.2-w0.5-xy",
                                             "l1.0-mp0.1-w0.5", "l1.0-mp0.2-w0.5", "noload-w0.5")},
}


def cli(*args) -> dict:
    """`payloadctl ARGS --json` in this process; its JSON summary (AssertionError with the message on failure)."""
    from payloadctl.cli import main

    out, err = io.StringIO(), io.StringIO()
    with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
        try:
            main([str(a) for a in args] + ["--json"])
            code = 0
        except SystemExit as exc:
            code = exc.code
    assert code == 0, f"payloadctl {' '.join(map(str, args))} exited {code}: {err.getvalue().strip()[-600:]}"
    return json.loads(out.getvalue())


def ingest(name: str, out) -> None:
    folder, log = FLIGHTS[name]
    path = REAL_FLIGHTS / folder / (log or "processed.csv")
    if log is None:
        cli("ingest", path, "--format", "thesis-csv", "-o", out)
    else:
        cli("ingest", path, "--profile", PROFILE, "-o", out)


@pytest.fixture(scope="module")
def chain(tmp_path_factory):
    if not REAL_FLIGHTS.is_dir():
        pytest.skip(f"{REAL_FLIGHTS} is absent (../shared is not beside this clone)")
    work = tmp_path_factory.mktemp("own")
    references = {}
    for kind, name in (("ulog", "noload-ulog"), ("csv", "noload-w0.5")):
        references[kind] = work / f"reference-{kind}.parquet"
        ingest(name, references[kind])
    done = {}
    for name, (folder, log) in FLIGHTS.items():
        raw, table = work / f"{name}.raw.parquet", work / f"{name}.parquet"
        ingest(name, raw)
        out = {"smooth": cli("smooth", raw, "-o", table)}
        out["mass"] = cli("estimate-mass", table, "--profile", PROFILE, "--reference",
                          references["csv" if log is None else "ulog"], "-o", work / f"{name}.mass.json")
        out["length"] = cli("estimate-length", table, "--profile", PROFILE, "-o", work / f"{name}.length.json")
        model = work / f"{name}.model.json"
        out["search"] = cli("search", table, "--method", "dmdc", "-o", work / f"{name}.search.parquet", "--model", model)
        out["model"] = json.loads(model.read_text())
        out["predict"] = cli("predict", model, table)
        out["truth"] = tomllib.loads((REAL_FLIGHTS / folder / "flight.toml").read_text())
        done[name] = out
    return done


@pytest.mark.parametrize("name", list(FLIGHTS))
def test_the_defaults_take_a_real_flight_to_a_validated_model(chain, name):
    from payloadctl.models.protocol import flight_windows

    out = chain[name]
    samples = out["smooth"]["samples"]
    rule = flight_windows(samples, 0.03)
    windows = out["search"]["windows"]
    assert windows["given"] == [] and windows["rule"] == rule.to_dict()  # the rule chose every window
    assert (windows["test_seconds"], windows["horizon_seconds"]) == (rule.test_seconds, rule.horizon_seconds)
    if samples * 0.03 >= 90:
        assert (rule.test_seconds, rule.horizon_seconds, rule.delays) == (50.0, 20.0, (2, 60))  # the thesis's
    assert out["model"]["windows"]["horizon_seconds"] == rule.horizon_seconds
    assert out["model"]["windows"]["test_seconds"] == rule.test_seconds
    selected = out["search"]["selected"]
    assert 0 < selected["test_nmae"] < 0.25 and 0 < selected["validation_nmae"] < 0.25
    truth = out["truth"]
    assert abs(out["mass"]["payload_mass_kg"] - truth["mp"]) < 0.11  # linear, uncalibrated thrust curve: up to 30% low
    if truth["payload"] == "single":
        assert out["length"]["cable_length_m"] == pytest.approx(truth["l"], rel=0.15)
    # predict reuses the model file's windows: the same rollouts as the search's test score
    assert out["predict"]["nmae_mean"] == pytest.approx(selected["test_nmae"], rel=1e-9)
    assert out["predict"]["horizon_samples"] == int(rule.horizon_seconds / 0.03 + 1e-9)
