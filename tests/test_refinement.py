"""refinement.rows_refinement: Gauss-Newton on the simulation error of a delay model's output rows."""

import numpy as np
import pytest

from payloadctl.linear import delay_shift, eigenvalue_magnitudes
from payloadctl.models.refinement import rows_refinement
from payloadctl.models.rollout import delay_states, input_windows, output_windows, rollout

# a lightly damped swing (0.5 Hz at ts = 0.03 s) driven by the input, read by a leaky velocity:
# y = [v, theta], x = [v_k, theta_k, v_{k-1}, theta_{k-1}], rows G = [B, A, A_d]
TRUE = np.array([[0.03, 0.95, -0.05, 0.0, 0.0],
                 [-0.002, 0.0, 1.9613, 0.0, -0.9940]])


def simulated(G, n=3000, seed=0):
    rng = np.random.default_rng(seed)
    u = np.repeat(rng.normal(0.0, 1.0, n // 50 + 1), 50)[:n, None]  # steps held 1.5 s
    a, b = delay_shift(G[:, 1:], G[:, :1], 2)
    y = rollout(a, b, np.zeros((1, 4)), u[None, :-1], 2)[0]
    return y, u


def simulation_error(G, y, u, d=np.zeros(1), horizon=300, every=30):
    starts = np.arange(1, len(y) - horizon + 1, every)
    a, b = delay_shift(G[:, 1:], G[:, :1], 2)
    predicted = rollout(a, b, delay_states(y, starts, 2), input_windows(u - d, starts, horizon), 2)
    return float(np.sum((predicted - output_windows(y, starts, horizon)) ** 2))


def test_rows_refinement_recovers_the_swing_under_a_drifting_offset():
    """From rows whose swing is 2 % too fast, with the input offset drifting from 0 to 0.1 over the
    record (no constant offset fits it), the refinement recovers the true rows to 2e-4 (from 1.3e-3 off; each rollout's
    own offset is projected out) and returns about the mean offset, 0.05."""
    y, u = simulated(TRUE)
    start = TRUE.copy()
    start[1, 2] = 2 * np.cos(1.02 * np.arccos(TRUE[1, 2] / (2 * np.sqrt(0.994)))) * np.sqrt(0.994)
    drifting = u + np.linspace(0.0, 0.1, len(u))[:, None]
    G, d = rows_refinement(start, y, drifting, horizon=300, every=30, radius_limit=1.003)
    assert np.abs(start - TRUE).max() > 1e-3
    np.testing.assert_allclose(G, TRUE, atol=2e-4)
    np.testing.assert_allclose(d, [0.05], atol=2e-3)


def test_rows_refinement_keeps_the_radius_limit():
    """No step is taken that puts an eigenvalue magnitude at or above radius_limit: from a swing damped
    too fast, unlimited refinement reaches the true radius 0.997; with the limit 1e-3 above the start
    (0.995) the result stays below it, still with a lower error than the start."""
    y, u = simulated(TRUE)
    start = TRUE.copy()
    start[1, 4] = -0.99
    radius = lambda G: eigenvalue_magnitudes(delay_shift(G[:, 1:], G[:, :1], 2)[0])[0]  # noqa: E731
    free, _ = rows_refinement(start, y, u, horizon=300, every=30, radius_limit=1.5)
    limit = radius(start) + 1e-3
    G, _ = rows_refinement(start, y, u, horizon=300, every=30, radius_limit=limit)
    assert radius(free) > limit and radius(G) < limit
    assert simulation_error(G, y, u) < 0.1 * simulation_error(start, y, u)


def test_refine_rows_fixes_a_rank_truncated_fit_of_a_known_system():
    """DMDc of tests/test_search's known delay system at too low a rank (q 4, p 3) misses the swing:
    with its input offset refined (refine_offset) its test NMAE is 0.076; refine_rows brings it below
    a fifth of that, keeps the model's matrices consistent with A and B, and records the refinement."""
    import sys
    from pathlib import Path

    sys.path.insert(0, str(Path(__file__).parent))
    from test_search import delay_system_flight

    from payloadctl.models.fitting import identify
    from payloadctl.models.prediction import score
    from payloadctl.models.refinement import refine_offset, refine_rows

    flight = delay_system_flight(160.0, seed=12)
    model = refine_offset(identify(flight, "dmdc", 4, 3, train_seconds=90.0), flight)
    refined = refine_rows(model, flight, radius_limit=1.003)
    assert score(model, flight).nmae_mean > 0.07
    assert score(refined, flight).nmae_mean < score(model, flight).nmae_mean / 5
    assert eigenvalue_magnitudes(refined.A)[0] < 1.003
    np.testing.assert_array_equal(refined.matrices["A"], refined.A[:2, :2])
    np.testing.assert_array_equal(refined.matrices["B"], refined.B[:2])
    assert refined.options["rows_refinement"] == {"radius_limit": 1.003, "input_offset_before": model.u_bar.tolist()}


def test_rollouts_of_a_delay_model_numpy_compiled_and_the_plain_recursion_agree():
    """rollout.rollout's delay branch (a shift-free buffer) and its compiled copy fast_rollout, which
    the refinement uses, against the plain recursion x_{k+1} = A x_k + B u_k (q = 5, two inputs)."""
    from payloadctl.models.fast_rollout import fast_rollout

    rng = np.random.default_rng(4)
    ny, q, nu, runs, horizon = 2, 5, 2, 3, 400
    top = rng.normal(0.0, 0.3, (ny, ny * q))
    a, b = delay_shift(top, rng.normal(size=(ny, nu)), q)
    a[:ny] /= 1.05 * np.max(eigenvalue_magnitudes(a))  # stable: the rollouts stay bounded
    x0, u = rng.normal(size=(runs, ny * q)), rng.normal(size=(runs, horizon - 1, nu))
    plain = np.empty((runs, horizon, ny))
    x = x0.T.copy()
    plain[:, 0] = x[:ny].T
    for k in range(horizon - 1):
        x = a @ x + b @ u[:, k].T
        plain[:, k + 1] = x[:ny].T
    scale = np.max(np.abs(plain))
    assert np.max(np.abs(rollout(a, b, x0, u, ny) - plain)) < 1e-12 * scale
    assert np.max(np.abs(fast_rollout(a, b, x0, u, ny) - plain)) < 1e-12 * scale
    other = a.copy()
    other[ny, 0] = 0.5  # not a delay shift: the compiled copy hands it to the numpy recursion
    np.testing.assert_array_equal(fast_rollout(other, b, x0, u, ny), rollout(other, b, x0, u, ny))


@pytest.mark.parametrize("k", [5, 17])  # 10 and 34 columns: the compiled feedback's 8-, 32- and 1-column blocks
def test_the_rollout_jacobian_equals_the_impulse_response_convolution_and_gives_the_compiled_normal_equations(k, monkeypatch):
    """fast_rollout.row_jacobian, the refinement's Jacobian, against its definition in numpy: each
    rollout's predicted regressor along each direction convolved with the model's impulse response
    from each output row, weighted, each run's best input offset (its step response) projected out;
    then the compiled normal equations (J never stored) against J^T J and J^T r, and without the
    compiled library the same through row_jacobian."""
    from payloadctl.models import native
    from payloadctl.models.fast_rollout import row_jacobian, row_normal_equations

    rng = np.random.default_rng(7)
    ny, q, nu, runs, horizon = 2, 3, 1, 3, 60
    a, b = delay_shift(rng.normal(0.0, 0.3, (ny, ny * q)), rng.normal(size=(ny, nu)), q)
    a[:ny] /= 1.1 * np.max(eigenvalue_magnitudes(a))
    basis, u = rng.normal(size=(k, nu + ny * q)), rng.normal(size=(runs, horizon - 1, nu))
    history = rng.normal(size=(runs, q, ny))
    predicted = rollout(a, b, history[:, ::-1].reshape(runs, -1), u, ny)
    seq = np.concatenate([history, predicted[:, 1:]], axis=1)
    weights = np.array([2.0, 0.5])
    impulse = np.zeros((1, horizon - 1, 1))
    impulse[0, 0, 0] = 1.0
    h = np.stack([rollout(a, np.eye(ny * q, 1, -i), np.zeros((1, ny * q)), impulse, ny)[0] for i in range(ny)], axis=2)
    step = np.stack([rollout(a, b[:, [j]], np.zeros((1, ny * q)), np.ones((1, horizon - 1, 1)), ny)[0]
                     for j in range(nu)], axis=2)
    step = (step * weights[:, None]).reshape(horizon * ny, nu)
    expected = np.zeros((runs, horizon, ny, ny * k))
    for r in range(runs):
        regressor = np.hstack([u[r], np.hstack([seq[r, q - 1 - d:q - 1 - d + horizon - 1] for d in range(q)])])
        z = regressor @ basis.T
        for o in range(ny):
            for i in range(ny):
                for c in range(k):
                    expected[r, :, o, i * k + c] = weights[o] * np.convolve(h[:, o, i], z[:, c])[:horizon]
        flat = expected[r].reshape(horizon * ny, ny * k)
        expected[r] = (flat - step @ (np.linalg.pinv(step) @ flat)).reshape(horizon, ny, ny * k)
    got = row_jacobian(a[:ny], basis, u, seq, weights, step)
    assert np.max(np.abs(got - expected)) < 1e-12 * np.max(np.abs(expected))
    residual = rng.normal(size=(runs, horizon, ny))
    J = expected.reshape(-1, ny * k)
    normal, rhs = J.T @ J, J.T @ residual.reshape(-1)
    for compiled in (True, False):
        if not compiled:
            monkeypatch.setitem(native._state, "lib", None)
        assert (native.load() is not None) == compiled
        got_normal, got_rhs = row_normal_equations(a[:ny], basis, u, seq, weights, step, residual)
        assert np.max(np.abs(got_normal - normal)) < 1e-11 * np.max(np.abs(normal))
        assert np.max(np.abs(got_rhs - rhs)) < 1e-11 * np.max(np.abs(rhs))
