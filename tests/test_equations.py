"""Each equation once, its compiled copy tested against it: the spectral radius (linear.spectral_radius,
numpy; search.kernels.polynomial_radius, compiled), the NMAE of eq. 4.20 (models.metrics.nmae, numpy;
the search kernels' rollout score, compiled, and its numpy reference) and the output-rows convention
(linear.output_rows and its inverse from_output_rows)."""

from __future__ import annotations

import numpy as np
import pytest

from payloadctl.linear import delay_shift, from_output_rows, output_rows, spectral_radius
from payloadctl.models.metrics import nmae, nmae_per_run
from payloadctl.models.rollout import delay_states, input_windows, output_windows, rollout


def test_compiled_spectral_radius_equals_numpys():
    from payloadctl.models.search.kernels import polynomial_radius

    rng = np.random.default_rng(3)
    for ny in (1, 2):
        for q in (1, 2, 5, 20):
            for scale in (0.2, 1.0, 3.0):
                G = rng.standard_normal((ny, 1 + ny * q)) * scale / np.sqrt(ny * q)
                expected = spectral_radius(from_output_rows(G, 1)[0])
                if ny * q >= 2:
                    assert polynomial_radius(G, q, 1) == pytest.approx(expected, rel=1e-9)
    rotation = np.array([[0.5, 0.0, -1.21]])  # y_{k+1} = -1.21 y_{k-1}: roots +-1.1i
    assert polynomial_radius(rotation, 2, 1) == pytest.approx(1.1, rel=1e-14) == spectral_radius(
        from_output_rows(rotation, 1)[0])


def test_output_rows_round_trip_the_delay_layout():
    rng = np.random.default_rng(0)
    ny, nu, q = 2, 1, 4
    top_a, top_b = rng.standard_normal((ny, ny * q)), rng.standard_normal((ny, nu))
    a, b = delay_shift(top_a, top_b, q)
    G = output_rows(a, b, ny)
    np.testing.assert_array_equal(G, np.hstack([top_b, top_a]))  # [B, A, A_d]: input columns first
    a2, b2 = from_output_rows(G, nu)
    np.testing.assert_array_equal(a2, a)
    np.testing.assert_array_equal(b2, b)


@pytest.mark.parametrize("compiled", [True, False])
def test_compiled_rollout_score_equals_the_numpy_nmae(compiled, monkeypatch):
    """kernels.rollout_score (the search's score of a combination), compiled and without the compiled
    library (its numpy reference), against rollout + metrics.nmae."""
    from payloadctl.models import native
    from payloadctl.models.search import kernels

    if not compiled:
        monkeypatch.setitem(native._state, "lib", None)
    rng = np.random.default_rng(1)
    ny, nu, q, samples = 2, 1, 4, 30
    G = rng.standard_normal((ny, nu + ny * q)) * 0.3 / np.sqrt(ny * q)
    y = np.cumsum(rng.standard_normal((400, ny)), axis=0) * 0.1
    u = rng.standard_normal((400, nu))
    starts = np.array([10, 57, 120, 200, 251, 300, 333], dtype=np.int64)
    scale = y.max(axis=0) - y.min(axis=0)
    a, b = from_output_rows(G, nu)
    predicted = rollout(a, b, delay_states(y, starts, q), input_windows(u, starts, samples), ny)
    measured = output_windows(y, starts, samples)
    assert (native.load() is not None) == compiled
    err, second = kernels.rollout_score(G, q, y, u, starts, samples, 1.0 / scale)
    np.testing.assert_allclose(err, nmae(predicted, measured, scale), rtol=1e-10)
    per_run = np.mean(nmae_per_run(predicted, measured, scale), axis=1)
    assert second == pytest.approx(np.mean(per_run ** 2), rel=1e-10)
