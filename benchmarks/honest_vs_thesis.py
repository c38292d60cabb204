"""Honest (out-of-sample) against thesis-protocol (in-sample) NMAE on the real flights.

For every flight in ../shared/real-flights with a processed.csv: DMDc and HAVOK at a few
settings, each scored under both protocols on the same smoothed table (loess 20 / gaussian 6,
as the thesis rows): `thesis` trains from t = 0 over the 50 s test window; `honest` trains on
the samples after it (plus half the smoothing window) and normalises by the test window's range.
The middle column scores the thesis-protocol model the honest way (the test window's range as
normaliser, the honest starts), so the step from it to the honest column is the in-sample vs
out-of-sample gap alone. The thesis table's best row per flight is scored all three ways too
(honest training clipped to what follows the test window). Prints a Markdown table.
Skips where ../shared is absent.
"""

from __future__ import annotations

import csv
import os
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
SHARED = Path(os.environ.get("PAYLOADCTL_SHARED", ROOT.parent / "shared"))
SETTINGS = [("dmdc", 20, 15), ("dmdc", 40, 30), ("dmdc", 60, 40), ("havok", 20, 15), ("havok", 40, 30), ("havok", 60, 40)]
TRAIN_SECONDS = (30.0, 60.0)


def thesis_best_rows() -> dict:
    path = SHARED / "reference" / "thesis-table.csv"
    best = {}
    with open(path) as fh:
        for row in csv.DictReader(fh):
            if row["flight"] not in best or float(row["nmae_mean"]) < float(best[row["flight"]]["nmae_mean"]):
                best[row["flight"]] = row
    return best


def three_ways(flight, method, q, p, outputs, inputs, train_samples):
    """(thesis as published, thesis model scored honestly, honest model) mean NMAE, and the honest training length."""
    from payloadctl.models import protocol as P
    from payloadctl.models.fitting import identify
    from payloadctl.models.prediction import score

    insample = identify(flight, method, q, p, outputs=outputs, inputs=inputs, protocol="thesis", train_samples=train_samples)
    guard = P.smoothing_guard(flight.meta["history"])
    available = len(flight.data) - P.samples_before(P.TEST_SECONDS, flight.ts) - guard
    n = min(train_samples, available)
    honest = identify(flight, method, q, p, outputs=outputs, inputs=inputs, protocol="honest", train_samples=n)
    return (score(insample, flight).nmae_mean, score(insample, flight, "honest").nmae_mean,
            score(honest, flight).nmae_mean, n)


def main() -> None:
    folder = SHARED / "real-flights"
    if not folder.is_dir():
        print(f"skipped: {folder} is absent")
        return
    from payloadctl.logs import read_log
    from payloadctl.models.fitting import AXES
    from payloadctl.smoothing import smooth_flight

    best = thesis_best_rows()
    print("| flight | method | q | p | train [s] | thesis protocol (in-sample, as published) | same model, honest scoring | honest (out-of-sample) |")
    print("|---|---|---|---|---|---|---|---|")
    for csv_path in sorted(folder.glob("*/processed.csv")):
        name = csv_path.parent.name
        flight = smooth_flight(read_log(csv_path, fmt="thesis-csv"), "loess", 20, "gaussian", 6)
        outputs, inputs = AXES["ne" if name.endswith("-xy") else "n"]
        seconds = len(flight.data) * flight.ts
        if seconds < 50.0 + 10.0:
            print(f"| {name} | - | - | - | - | record {seconds:.1f} s: too short for a 50 s test window and training | | |")
            continue
        rows = []
        if name in best:
            r = best[name]
            rows.append((r["method"] + " (thesis best)", r["method"], int(r["delays"]), int(r["rank"]), int(r["train_samples"]),
                         f" (table {float(r['nmae_mean']):.4f})"))
        for method, q, p in SETTINGS:
            for t in TRAIN_SECONDS:
                rows.append((method, method, q, p, int(t / flight.ts), ""))
        for label, method, q, p, n, note in rows:
            thesis, rescored, honest, n_honest = three_ways(flight, method, q, p, outputs, inputs, n)
            clipped = f" (trained {n_honest * flight.ts:.1f} s)" if n_honest < n else ""
            print(f"| {name} | {label} | {q} | {p} | {n * flight.ts:.1f} | {thesis:.4f}{note} | {rescored:.4f} | {honest:.4f}{clipped} |")
        sys.stdout.flush()


if __name__ == "__main__":
    main()
