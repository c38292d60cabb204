"""Disturbance-aware DMDc (models.affine, issue 24): a known constant disturbance recovered."""

import numpy as np

from payloadctl.models.affine import as_input_offset, fit_dmdc_affine
from payloadctl.models.dmdc import fit_dmdc

A = np.array([[1.2, 0.1], [-0.2, 0.9]])
A1 = np.array([[-0.4, 0.05], [0.1, -0.3]])
B = np.array([[0.5], [-0.3]])
C = np.array([0.08, 0.05])  # not along B: no input offset carries all of it


def disturbed_system(n=400, seed=3):
    """y_{k+1} = A y_k + A1 y_{k-1} + B u_k + C driven by noise (stable, settles near a non-zero point)."""
    rng = np.random.default_rng(seed)
    u = rng.standard_normal((n, 1))
    y = np.zeros((n, 2))
    for k in range(1, n - 1):
        y[k + 1] = A @ y[k] + A1 @ y[k - 1] + B @ u[k] + C
    return y, u


def test_affine_fit_recovers_the_matrices_and_the_constant():
    y, u = disturbed_system()
    a_ss, b_ss, _, c = fit_dmdc_affine(y, u, delays=2, rank=5)
    np.testing.assert_allclose(c, C, atol=1e-9)
    np.testing.assert_allclose(a_ss[:2, :2], A, atol=1e-9)
    np.testing.assert_allclose(a_ss[:2, 2:], A1, atol=1e-9)
    np.testing.assert_allclose(b_ss[:2], B, atol=1e-9)
    # without the term the same data give a biased model: the constant is not in DMDc's eq. 4.5
    plain_a, plain_b, _ = fit_dmdc(y, u, delays=2, rank=5)
    assert np.max(np.abs(plain_b[:2] - B)) > 1e-3 or np.max(np.abs(plain_a[:2, :2] - A)) > 1e-3


def test_the_input_offset_carries_the_part_of_c_along_b():
    delta, residual = as_input_offset(B, -B[:, 0] * 0.2, np.ones(2))
    np.testing.assert_allclose(delta, [0.2], atol=1e-12)
    np.testing.assert_allclose(residual, 0.0, atol=1e-12)
    delta, residual = as_input_offset(B, C, np.ones(2))
    assert abs(residual @ B[:, 0]) < 1e-12 and np.linalg.norm(residual) > 0.01


def test_fit_dmdc_disturbance_affine_writes_the_offset_that_carries_it(tmp_path, capsys):
    """fit-dmdc --disturbance affine on a windy simulated flight: the model file records c, the offset
    change and what it leaves, consistent with the stored B; u_bar moved by the change; a bad choice
    is one usage error (exit 2)."""
    from payloadctl.cli import main
    from payloadctl.sim import SimParams, random_step_schedule, simulate
    from payloadctl.smoothing import smooth_flight
    from payloadctl.store.flight import write_flight
    from payloadctl.store.model import read_model

    result = simulate(SimParams(payload="single", length=1.0, mass=0.2, wind_mean=4.0),
                      random_step_schedule(110, seed=7), duration=110.0, seed=7)
    table = tmp_path / "s.parquet"
    write_flight(table, smooth_flight(result.to_flight(ts=0.03), "loess", 20, "gaussian", 8))

    def run(*args):
        try:
            main([str(a) for a in args])
            return 0
        except SystemExit as exc:
            return exc.code or 0

    assert run("fit-dmdc", table, "-q", 10, "-p", 12, "-o", tmp_path / "none.json") == 0
    assert run("fit-dmdc", table, "-q", 10, "-p", 12, "--disturbance", "affine", "-o", tmp_path / "a.json") == 0
    plain, affine = read_model(tmp_path / "none.json"), read_model(tmp_path / "a.json")
    d = affine.options["disturbance"]
    assert d["kind"] == "affine" and "disturbance" not in plain.options
    np.testing.assert_allclose(affine.u_bar, plain.u_bar + d["offset_change"], atol=1e-12)
    np.testing.assert_allclose(affine.B[:2] @ d["offset_change"] + d["c"], d["uncarried"], atol=1e-12)
    assert abs(d["offset_change"][0]) > 1e-3 and not np.allclose(affine.A, plain.A)
    # on its training data the stored model's mean one-step error is what the offset leaves of c
    from payloadctl.models.refinement import training_arrays
    from payloadctl.models.rollout import delay_embedding
    from payloadctl.store.flight import read_flight

    y, u = training_arrays(affine, read_flight(table), "the test")
    x = delay_embedding(y[:-1], affine.delays)
    error = y[affine.delays:] - x @ affine.A[:2].T - u[affine.delays - 1:-1] @ affine.B[:2].T
    np.testing.assert_allclose(error.mean(axis=0), d["uncarried"], rtol=1e-6, atol=1e-12)
    capsys.readouterr()
    assert run("fit-dmdc", table, "-q", 10, "-p", 12, "--disturbance", "wind", "-o", tmp_path / "x.json") == 2
    assert "--disturbance" in capsys.readouterr().err and not (tmp_path / "x.json").exists()
