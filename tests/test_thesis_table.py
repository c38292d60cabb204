"""The thesis's own practical-flight scores (../shared/reference/thesis-table.csv) reproduced
under --protocol thesis with the input smoothed by a 6-sample gaussian (thesis-protocol.md)."""

import csv

import numpy as np
import pytest

from conftest import real_flight, reference_file, run_cli

RTOL = 1e-6
#: our output order (vn, ve, swing_n, swing_e) -> the table's (vel.x, vel.y, angle.x, angle.y); angle.x = -swing_e
XY_ORDER = [0, 1, 3, 2]


def table_rows():
    with open(reference_file("thesis-table.csv")) as fh:
        return list(csv.DictReader(fh))


def reference(row):
    return float(row["nmae_mean"]), np.array([float(v) for v in row["nmae_per_output"].split(";")])


def axes_of(row):
    return "ne" if row["flight"].endswith("-xy") else "n"


def ours_in_table_order(row, nmae):
    return nmae[XY_ORDER] if axes_of(row) == "ne" else nmae


@pytest.mark.real
def test_every_row_reproduces_in_process():
    from payloadctl.logs import read_log
    from payloadctl.models.fitting import AXES, identify
    from payloadctl.models.prediction import score
    from payloadctl.smoothing import smooth_flight

    rows = table_rows()
    flights = {}
    worst = 0.0
    for row in rows:
        name = row["flight"]
        if name not in flights:
            raw = read_log(real_flight(name) / "processed.csv", fmt="thesis-csv")
            flights[name] = smooth_flight(raw, "loess", 20, "gaussian", 6)
        outputs, inputs = AXES[axes_of(row)]
        model = identify(flights[name], row["method"], int(row["delays"]), int(row["rank"]), outputs=outputs,
                         inputs=inputs, protocol="thesis", train_samples=int(row["train_samples"]))
        pred = score(model, flights[name])
        mean, per_output = reference(row)
        got = ours_in_table_order(row, pred.nmae)
        rel = max(np.max(np.abs(got - per_output) / per_output), abs(pred.nmae_mean - mean) / mean)
        assert rel < RTOL, f"{row}: got {got.tolist()} (mean {pred.nmae_mean}), relative error {rel:.2e}"
        worst = max(worst, rel)
    assert len(rows) >= 70  # 77 rows when written
    print(f"thesis table: {len(rows)} rows, max relative error {worst:.2e}")


@pytest.mark.real
def test_one_row_end_to_end_through_the_cli(tmp_path):
    """ingest --format thesis-csv -> smooth --input-window 6 -> fit-dmdc --protocol thesis -> predict."""
    row = next(r for r in table_rows() if r["flight"] == "l0.5-mp0.2-w0.5-xy" and r["train_samples"] == "5333")
    folder = real_flight(row["flight"])
    run_cli("ingest", folder / "processed.csv", "--format", "thesis-csv", "-o", tmp_path / "raw.parquet")
    run_cli("smooth", tmp_path / "raw.parquet", "--input-window", "6", "-o", tmp_path / "smooth.parquet")
    run_cli("fit-dmdc", tmp_path / "smooth.parquet", "--axes", "ne", "--protocol", "thesis",
            "--delays", row["delays"], "--rank", row["rank"], "--train-samples", row["train_samples"],
            "-o", tmp_path / "model.json")
    result = run_cli("predict", tmp_path / "model.json", tmp_path / "smooth.parquet", "--json").json()
    mean, per_output = reference(row)
    got = ours_in_table_order(row, np.array([result["nmae"][o] for o in ("vn", "ve", "swing_n", "swing_e")]))
    np.testing.assert_allclose(got, per_output, rtol=RTOL)
    np.testing.assert_allclose(result["nmae_mean"], mean, rtol=RTOL)
    assert result["protocol"] == "thesis"
