"""DMDc (thesis eqs. 4.4-4.10): known delay systems recovered, bad fits refused."""

import numpy as np
import pytest

from payloadctl.errors import DataError
from payloadctl.models.dmdc import fit_dmdc
from payloadctl.models.rollout import delay_states, rollout


def delay_system(n=400, seed=1):
    """A stable 2-output, 1-input system y_{k+1} = A y_k + A1 y_{k-1} + B u_k driven by noise."""
    rng = np.random.default_rng(seed)
    a = np.array([[1.2, 0.1], [-0.2, 0.9]])
    a1 = np.array([[-0.4, 0.05], [0.1, -0.3]])
    b = np.array([[0.5], [-0.3]])
    # stable: the companion matrix's spectral radius < 1
    comp = np.block([[a, a1], [np.eye(2), np.zeros((2, 2))]])
    assert np.max(np.abs(np.linalg.eigvals(comp))) < 0.95
    u = rng.standard_normal((n, 1))
    y = np.zeros((n, 2))
    y[:2] = rng.standard_normal((2, 2))
    for k in range(1, n - 1):
        y[k + 1] = a @ y[k] + a1 @ y[k - 1] + b @ u[k]
    return y, u, a, a1, b


def test_full_rank_recovers_the_matrices():
    y, u, a, a1, b = delay_system()
    a_ss, b_ss, singular_values = fit_dmdc(y, u, delays=2, rank=5)
    np.testing.assert_allclose(a_ss[:2, :2], a, atol=1e-8)
    np.testing.assert_allclose(a_ss[:2, 2:], a1, atol=1e-8)
    np.testing.assert_allclose(b_ss[:2], b, atol=1e-8)
    assert singular_values.shape == (5,) and np.all(np.diff(singular_values) <= 0)


def test_state_space_is_the_delay_embedding_and_rolls_out_exactly():
    y, u, a, a1, b = delay_system()
    # one delay more than the system has: Omega has rank 6 (y_k - A y_{k-1} - A1 y_{k-2} is along B)
    a_ss, b_ss, _ = fit_dmdc(y, u, delays=3, rank=6)
    assert a_ss.shape == (6, 6) and b_ss.shape == (6, 1)
    np.testing.assert_array_equal(a_ss[2:, :4], np.eye(4))
    np.testing.assert_array_equal(b_ss[2:], 0)
    starts = np.array([10, 200])
    x0 = delay_states(y, starts, 3)
    np.testing.assert_array_equal(x0[0], np.concatenate([y[10], y[9], y[8]]))
    pred = rollout(a_ss, b_ss, x0, np.stack([u[s : s + 99] for s in starts]), 2)
    meas = np.stack([y[s : s + 100] for s in starts])
    np.testing.assert_allclose(pred, meas, atol=1e-7)


def test_truncation_reduces_the_rank_of_G():
    y, u, *_ = delay_system()
    a_ss, b_ss, _ = fit_dmdc(y, u, delays=4, rank=3)
    g = np.hstack([a_ss[:2], b_ss[:2]])
    assert np.linalg.matrix_rank(g, tol=1e-10) <= 3


@pytest.mark.parametrize(
    "kwargs, message",
    [
        ({"delays": 2, "rank": 6}, "rank 6 exceeds what the data allow"),
        ({"delays": 400, "rank": 2}, "too few for 400 delays"),
        ({"delays": 0, "rank": 2}, "at least 1"),
    ],
)
def test_impossible_fits_say_why(kwargs, message):
    y, u, *_ = delay_system()
    with pytest.raises(DataError, match=message):
        fit_dmdc(y, u, **kwargs)


def test_nan_and_rank_deficient_data_are_refused():
    y, u, *_ = delay_system()
    y[5, 1] = np.nan
    with pytest.raises(DataError, match="NaN"):
        fit_dmdc(y, u, 2, 2)
    y, u, *_ = delay_system()
    with pytest.raises(DataError, match="numerical rank"):
        fit_dmdc(y, np.zeros_like(u), 2, 5)  # zero input: Omega has rank 4
