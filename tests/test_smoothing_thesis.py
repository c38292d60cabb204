"""The smoothers reproduce the thesis's stored scores (thesis-protocol.md): an end-to-end check of
the MATLAB semantics, since the NMAE of a DMDc rollout depends on every smoothed sample."""

import numpy as np
import pandas as pd
import pytest

from payloadctl.smoothing import smooth

from conftest import real_flight, reference_file


def _dmdc_thesis_score(y, u, q, p, n_train):
    """Protocol steps 3-7 written out independently as the test's oracle."""
    ny = y.shape[1]
    ks = np.arange(q - 1, n_train - 1)
    omega = np.stack([np.concatenate([y[k - j] for j in range(q)] + [u[k]]) for k in ks], axis=1)
    U, S, Vt = np.linalg.svd(omega, full_matrices=False)
    G = y[ks + 1].T @ (Vt[:p].T / S[:p]) @ U[:, :p].T
    A, B = G[:, : ny * q], G[:, ny * q :]
    weight = 1 / (y.max(0) - y.min(0))
    runs, interval = 666, (1667 - 666 - q) // 10
    scores = []
    for i in range(10):
        s = q + i * interval
        hist = np.concatenate([y[s - j] for j in range(q)])
        pred = [y[s]]
        for k in range(s, s + runs - 1):
            nxt = A @ hist + B @ u[k]
            pred.append(nxt)
            hist = np.concatenate([nxt, hist[:-ny]])
        scores.append(np.mean(np.abs(np.array(pred) - y[s : s + runs]), 0) * weight)
    return np.mean(scores, 0)


@pytest.mark.real
def test_loess20_gaussian6_reproduce_thesis_dmdc_row():
    table = pd.read_csv(reference_file("thesis-table.csv"))
    row = table[(table.flight == "l0.5-mp0.2-w0.5") & (table.method == "dmdc")].iloc[0]
    data = pd.read_csv(real_flight("l0.5-mp0.2-w0.5") / "processed.csv")
    y = smooth(data[["vel.x", "angle.y"]].to_numpy(), "loess", 20)
    u = smooth(data[["acc_sp.x"]].to_numpy(), "gaussian", 6)
    score = _dmdc_thesis_score(y, u - u.mean(0), int(row.delays), int(row["rank"]), int(row.train_samples))
    expected = [float(v) for v in row.nmae_per_output.split(";")]
    np.testing.assert_allclose(score, expected, rtol=1e-9)
