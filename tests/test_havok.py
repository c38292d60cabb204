"""HAVOK with control (thesis eqs. 4.11-4.18): forced shift structure, eigenvalue correction, recovery."""

import numpy as np

from payloadctl.models.eigen import correct_eigenvalues
from payloadctl.models.havok import fit_havok
from payloadctl.models.methods import HAVOKMethod
from payloadctl.models.rollout import oldest_first

from test_dmdc import delay_system


def test_full_rank_recovers_the_system_and_forces_the_shift_rows():
    y, u, a, a1, b = delay_system()
    a_ss, b_ss, *_ = fit_havok(y, u, delays=2, rank=5)
    np.testing.assert_allclose(a_ss[:2, :2], a, atol=1e-8)
    np.testing.assert_allclose(a_ss[:2, 2:], a1, atol=1e-8)
    np.testing.assert_allclose(b_ss[:2], b, atol=1e-8)
    np.testing.assert_array_equal(a_ss[2:], np.hstack([np.eye(2), np.zeros((2, 2))]))
    np.testing.assert_array_equal(b_ss[2:], 0)


def test_thesis_order_is_oldest_first():
    y, u, *_ = delay_system()
    a_ss, b_ss, *_ = fit_havok(y, u, delays=3, rank=6)
    thesis = HAVOKMethod().matrices(a_ss, b_ss, 2, 3)
    # a_k = [y_{k-2}; y_{k-1}; y_k]: the newest output's rows are the last ones, the shift is above them
    np.testing.assert_array_equal(thesis["A_tilde"][-2:], a_ss[:2][:, oldest_first(2, 3)])
    np.testing.assert_array_equal(thesis["A_tilde"][:4, 2:], np.eye(4))
    np.testing.assert_array_equal(thesis["B_tilde"][:4], 0)
    np.testing.assert_array_equal(thesis["B_tilde"][-2:], b_ss[:2])


def test_stabilise_pulls_eigenvalues_inside_the_unit_circle():
    rng = np.random.default_rng(3)
    w = rng.standard_normal((4, 4))
    lam = np.real(w @ np.diag([1.3, 0.5, 1.02, -0.2]) @ np.linalg.inv(w))
    fixed, passes = correct_eigenvalues(lam)
    mags = np.sort(np.abs(np.linalg.eigvals(fixed)))
    assert passes >= 1 and mags[-1] <= 1.0
    np.testing.assert_allclose(mags, [0.2, 0.5, 1 - 1e-14, 1 - 1e-14], atol=1e-9)
    same, none = correct_eigenvalues(np.diag([0.9, -0.5]))
    assert none == 0 and np.array_equal(same, np.diag([0.9, -0.5]))


def test_truncated_fit_is_stabilised_and_predicts():
    y, u, *_ = delay_system(n=600, seed=4)
    y = y + 1e-3 * np.random.default_rng(5).standard_normal(y.shape)
    a_ss, b_ss, singular_values, lam, _ = fit_havok(y, u, delays=6, rank=8)
    assert np.max(np.abs(np.linalg.eigvals(lam))) <= 1.0
    assert singular_values.shape == (13,)
