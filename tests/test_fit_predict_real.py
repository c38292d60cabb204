"""Every model fit-dmdc and fit-havok write on a real flight is read and scored by predict (issue 23,
regression 1); the direction check refuses only where a controller is made (export-mpc)."""

import json
import math

import pytest

from conftest import real_flight

#: (command, q, p): a spread of delays and ranks over the default split's range (q 10-40, p 5-30)
FITS = [("fit-dmdc", 10, 5), ("fit-dmdc", 25, 12), ("fit-dmdc", 40, 30), ("fit-havok", 15, 8), ("fit-havok", 40, 30)]
FLIGHTS = ["noload-w0.5", "l1.0-mp0.2-w0.5", "dp-l1.0-0.6-w0.5"]


def invoke(capsys, *args):
    """(exit code, stdout, stderr) of `payloadctl ARGS` run in this process."""
    from payloadctl.cli import main

    capsys.readouterr()
    try:
        main([str(a) for a in args])
        code = 0
    except SystemExit as exc:
        code = exc.code or 0
    out, err = capsys.readouterr()
    return code, out, err


@pytest.fixture(scope="module")
def tables(tmp_path_factory):
    """name -> the smoothed table of each real flight (processed.csv through the thesis preset)."""
    from payloadctl.cli import main

    found = {}
    for name in FLIGHTS:
        folder = real_flight(name)
        work = tmp_path_factory.mktemp(name)
        for args in (["ingest", folder / "processed.csv", "--format", "thesis-csv", "-o", work / "raw.parquet"],
                     ["smooth", work / "raw.parquet", "-o", work / "smooth.parquet"]):
            try:
                main([str(a) for a in args])
            except SystemExit as exc:
                assert not exc.code, args
        found[name] = work / "smooth.parquet"
    return found


@pytest.mark.parametrize("name", FLIGHTS)
def test_predict_scores_every_model_fit_writes(tables, tmp_path, capsys, name):
    wrong_way = []
    for command, q, p in FITS:
        model = tmp_path / f"{command}-{q}-{p}.json"
        split = ["--test-seconds", "50"] if name == "noload-w0.5" else []  # main's split of issue 23: 8.9 s to train on
        code, out, err = invoke(capsys, command, tables[name], "-q", q, "-p", p, *split, "-o", model, "--json")
        assert code == 0, err
        fit = json.loads(out)
        code, out, err = invoke(capsys, "predict", model, tables[name], "--json")
        assert code == 0, f"{name} {command} q = {q}, p = {p}: {err}"
        scored = json.loads(out)
        assert all(math.isfinite(v) and v >= 0 for v in scored["nmae"].values())
        assert scored["warnings"] == fit["warnings"]
        assert all("wrong way" in w for w in fit["warnings"])
        if fit["warnings"]:
            wrong_way.append(model)
    if name == "noload-w0.5":  # 8.9 s to train on: every such fit ran the wrong way on bdb215d, and was refused
        assert wrong_way
    for model in wrong_way[:1]:  # ...and no controller is made from such a model, with the same message
        code, _, err = invoke(capsys, "export-mpc", model, "-o", tmp_path / "c.json")
        assert code == 3 and "wrong way" in err and not (tmp_path / "c.json").exists()


def test_fit_refuses_a_model_no_stage_could_read_before_fitting(tables, tmp_path, capsys):
    for option, value in (("--outputs", "vn,vn"), ("--inputs", "vn"), ("--outputs", "time,vn")):
        code, _, err = invoke(capsys, "fit-dmdc", tables["noload-w0.5"], "-q", 10, "-p", 5, option, value,
                              "-o", tmp_path / "m.json")
        assert code == 2 and option in err and len(err.strip().splitlines()) == 1, err
        assert not (tmp_path / "m.json").exists()
