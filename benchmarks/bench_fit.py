"""Fit and predict times: DMDc and HAVOK at q = 60, p = 60 on 90 s of a simulated flight (ts 0.03 s),
and 10 rollouts of 20 s. Prints one line per figure (best of several repeats, BLAS single-threaded)."""

from __future__ import annotations

import tempfile
import time
from pathlib import Path

import numpy as np

from payloadctl.models.dmdc import fit_dmdc
from payloadctl.models.havok import fit_havok
from payloadctl.models.fitting import identify
from payloadctl.models.prediction import score
from payloadctl.numerics import single_threaded_blas
from payloadctl.sim import SimParams, random_step_schedule, simulate
from payloadctl.smoothing import smooth_flight
from payloadctl.store.model import read_model, write_model

REPEATS = 5


def best(fn, repeats=REPEATS) -> float:
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
    return min(times)


def main() -> None:
    result = simulate(SimParams(payload="single", length=1.0, mass=0.2), random_step_schedule(150, seed=1),
                      duration=150.0, seed=1)
    flight = smooth_flight(result.to_flight(ts=0.03), "loess", 20, "gaussian", 8)
    y = flight.data[["vn", "swing_n"]].to_numpy()[1677 : 1677 + 3000] * [1.0, np.degrees(1.0)]
    u = flight.data[["an_sp"]].to_numpy()[1677 : 1677 + 3000]
    u = u - u.mean(axis=0)
    q, p = 60, 60
    print(f"data: {len(y)} samples (90 s at 0.03 s), ny = 2, nu = 1; q = {q}, p = {p}")
    with single_threaded_blas():
        print(f"fit_dmdc              {best(lambda: fit_dmdc(y, u, q, p)) * 1e3:8.1f} ms")
        print(f"fit_havok (stabilise) {best(lambda: fit_havok(y, u, q, p)) * 1e3:8.1f} ms")
    for method in ("dmdc", "havok"):
        model = identify(flight, method, q, p, train_seconds=90.0)
        t_identify = best(lambda: identify(flight, method, q, p, train_seconds=90.0))
        t_score = best(lambda: score(model, flight))
        t_eig = best(lambda: np.linalg.eigvals(model.A), 3)
        with tempfile.TemporaryDirectory() as tmp:
            path = Path(tmp) / "m.json"
            t_write = best(lambda: write_model(path, identify(flight, method, q, p, train_seconds=90.0)), 3) - t_identify
            t_read = best(lambda: read_model(path), 3)
            size = path.stat().st_size
        nm = score(model, flight).summary()
        print(f"{method}: identify (windows, offset, fit) {t_identify * 1e3:7.1f} ms | predict 10 x 20 s rollouts "
              f"{t_score * 1e3:6.1f} ms | eigenvalues {t_eig * 1e3:6.1f} ms | write {max(t_write, 0) * 1e3:6.1f} ms, "
              f"read {t_read * 1e3:5.1f} ms ({size / 1e3:.0f} kB) | honest NMAE mean {nm['nmae_mean']:.4f}")


if __name__ == "__main__":
    main()
