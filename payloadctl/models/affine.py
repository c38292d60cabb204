"""Disturbance-aware DMDc: an affine term fitted inside the least squares (issue 24).

DMDc's eq. 4.5 with a constant disturbance c (ny,) on the newest outputs,

    y_{k+1} = A y_k + A_d d_k + B u_k + c,

is the regression of eq. 4.8 with a row of ones appended to Omega. The constant is fitted exactly
(never truncated): with means taken over the columns k = q-1 .. N-2, the rank-p fit of eqs. 4.9-4.10
is made on the deviations, Y' - mean(Y') = G (Omega - mean(Omega)), and c = mean(Y') - G mean(Omega)
(the least-squares constant of a regression whose other coefficients are G). A steady wind, a
payload blown aside, an acceleration-setpoint bias: each shifts the operating point and is what the
post-hoc offset (refinement.offset_correction) otherwise absorbs after the fit.

A delay model stores one input offset u_bar; `as_input_offset` carries c by the offset delta that
reproduces it best, B_y delta = -c in least squares (exact when c lies in the span of B's output rows,
as a disturbance entering as an acceleration does), and reports what it cannot carry.
"""

from __future__ import annotations

import numpy as np

from ..errors import DataError
from ..linear import delay_shift
from .dmdc import check_data, truncated_svd
from .rollout import delay_embedding

#: the --disturbance choices of fit-dmdc: none (eq. 4.5) or affine (a constant fitted with the model)
DISTURBANCES = ("none", "affine")


def fit_dmdc_affine(y: np.ndarray, u: np.ndarray, delays: int, rank: int):
    """(A, B, singular values, c) of y_{k+1} = A y_k + A_d d_k + B u_k + c fitted to outputs y (N, ny)
    and inputs u (N, nu) with q = `delays`, p = `rank`: the rank-p truncated SVD (eq. 4.9) of the
    column-centred Omega of eq. 4.8, G from eq. 4.10 on the centred targets, then c (ny,), the
    constant added to every predicted y_{k+1} (units of y), exactly from the means. A, B and the
    singular values as fit_dmdc's (the delay layout)."""
    y, u = check_data(y, u, delays, rank)
    n, ny = y.shape
    if n - delays < 2:
        raise DataError(f"{n} training samples are too few for {delays} delays and a constant (need {delays + 2})")
    omega = np.hstack([delay_embedding(y[:-1], delays), u[delays - 1:n - 1]]).T
    target = y[delays:].T
    omega_mean, target_mean = omega.mean(axis=1), target.mean(axis=1)
    u_p, s_p, vt_p, s_all = truncated_svd(omega - omega_mean[:, None], rank, "centred DMDc data matrix Omega")
    g = (((target - target_mean[:, None]) @ vt_p.T) / s_p) @ u_p.T
    return (*delay_shift(g[:, :ny * delays], g[:, ny * delays:], delays), s_all, target_mean - g @ omega_mean)


def as_input_offset(b_outputs: np.ndarray, c: np.ndarray, weights: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(delta (nu,), residual (ny,)): the input-offset change with B_y (u - delta) carrying the
    constant c best, B_y delta = -c in least squares weighted per output by `weights` (e.g. 1 / range),
    and c + B_y delta, the part of c no input offset carries. B_y = B's output rows (ny, nu)."""
    w = np.asarray(weights, dtype=float)
    delta = np.linalg.lstsq(b_outputs * w[:, None], -c * w, rcond=None)[0]
    return delta, c + b_outputs @ delta


def with_affine_term(model, flight):
    """`model` (an identified DMDc linear.LinearModel) refitted on its training window of `flight` with
    the affine term (fit_dmdc_affine, same q, p and output scaling); the constant carried by the input
    offset (as_input_offset, outputs weighted by 1 / their training range), recorded in
    options.disturbance {kind, c (table units per step), offset_change, uncarried}."""
    from dataclasses import replace

    from ..numerics import single_threaded_blas
    from .fitting import unscale
    from .methods import method_of
    from .metrics import output_range
    from .refinement import training_arrays

    if model.method != "dmdc":
        raise DataError(f"the affine term is a DMDc fit's, not {model.method}'s")
    y, u = training_arrays(model, flight, "the affine DMDc fit")
    factors = np.asarray(model.options["output_factors"], dtype=float)
    with single_threaded_blas():
        a_scaled, b_scaled, singular_values, c_scaled = fit_dmdc_affine(y * factors, u, model.delays, model.rank)
    a, b = unscale(a_scaled, b_scaled, factors)
    c = c_scaled / factors
    ny = model.n_outputs
    delta, uncarried = as_input_offset(b[:ny], c, 1.0 / output_range(y, (0, len(y))))
    disturbance = {"kind": "affine", "c": c.tolist(), "offset_change": delta.tolist(), "uncarried": uncarried.tolist()}
    identification = replace(model.identification, singular_values=singular_values,
                             matrices=method_of("dmdc").matrices(a, b, ny, model.delays),
                             options={**model.options, "disturbance": disturbance})
    return replace(model, A=a, B=b, u_bar=model.u_bar + delta, identification=identification)
