"""The identification methods as objects: DMDc (thesis sec. 4.4) and HAVOK (sec. 4.5), each with
its fit, its rank limit, its own matrices, its shared factors for the search and its score kernel (run_score_kernel).
The estimators (models.estimators) and the search (models.search) ask the same object, as
pysindy's SINDy asks its optimizer; nothing else branches on the method's name.

The search's factors and kernels (models.native, compiled C) are imported where first used, so
that fitting one model, and `--help`, load none of them.
"""

from __future__ import annotations

import numpy as np

from ..errors import SettingError
from .rollout import oldest_first


class DelayMethod:
    """What every method of a delay model x_k = [y_k; ...; y_{k-q+1}] provides (see DMDcMethod)."""

    #: the name in model files, tables and on the command line
    name = ""
    #: columns of the data matrix beyond N - q on N training samples (HAVOK's Pi has one more than Omega)
    extra_columns = 0

    def rank_limit(self, delays: int, n_outputs: int, n_inputs: int, n_train: int) -> int:
        """The largest rank the data matrix of (q = `delays`, N = `n_train`) can have (its smaller size)."""
        return max(0, min(n_inputs + n_outputs * delays, n_train - delays + self.extra_columns))

    def fit(self, y: np.ndarray, u: np.ndarray, delays: int, rank: int, stabilise: bool = True):
        """(A, B) of the delay layout, every singular value and the method's fit options, from
        training outputs y (N, ny) and centred inputs u (N, nu)."""
        raise NotImplementedError

    def matrices(self, a: np.ndarray, b: np.ndarray, n_outputs: int, delays: int) -> dict:
        """The method's own matrices from the delay-layout (A, B)."""
        raise NotImplementedError

    def factors(self, y: np.ndarray, u: np.ndarray, delays: list[int], largest: int | None = None) -> dict:
        """The shared factorisation of one training window for every q in `delays` (search.factors)."""
        raise NotImplementedError

    def output_rows(self, factors: dict, delays: int, rank: int, n_outputs: int, n_inputs: int,
                    stabilise: bool = True) -> np.ndarray:
        """G = [B, A, A_d] (ny, nu + ny q) of one combination from `factors`, as the kernels build it."""
        raise NotImplementedError

    def run_score_kernel(self, y, u, delays: list[int], largest: int | None, kernel_args) -> None:
        """Score one training window's combinations: `kernel_args(numerical)` gets {q: numerical rank}
        and returns None when no combination is left, else (q, p, stabilise, score): the combinations'
        delays and ranks (int arrays, in order) and score(Gs, offset), which scores combination i's
        output rows G (ny, nu + ny q) at Gs[offset[i]:] (search.kernels.score_rows)."""
        raise NotImplementedError


class DMDcMethod(DelayMethod):
    """DMDc with delay coordinates: Omega's truncated SVD gives G = Y' V_p S_p^-1 U_p^T (eqs. 4.8-4.10)."""

    name = "dmdc"
    extra_columns = 0

    def fit(self, y, u, delays, rank, stabilise=True):
        from .dmdc import fit_dmdc

        return (*fit_dmdc(y, u, delays, rank), {})

    def matrices(self, a, b, n_outputs, delays):
        """A, A_d, B of eq. 4.5."""
        return {"A": a[:n_outputs, :n_outputs], "A_d": a[:n_outputs, n_outputs:], "B": b[:n_outputs]}

    def factors(self, y, u, delays, largest=None):
        from .search.factors import dmdc_factors

        return dmdc_factors(y, u, delays, largest)

    def output_rows(self, factors, delays, rank, n_outputs, n_inputs, stabilise=True):
        """The sum of the first p rank-one terms of G (eq. 4.10)."""
        G = np.zeros(factors[delays][0].shape[1:])
        for term in factors[delays][0][:rank]:
            G += term
        return G

    def run_score_kernel(self, y, u, delays, largest, kernel_args):
        """G_p of every rank at once: the running sum of the rank-one terms (the sum of output_rows, in
        its order)."""
        from .search.factors import dmdc_blocks

        order, terms, term_offsets, _, _, pmax = dmdc_blocks(y, u, delays, largest)
        args = kernel_args(dict(zip(order.tolist(), pmax.tolist())))
        if args is None:
            return
        q_col, p_col, _, score = args
        ny, nu = y.shape[1], u.shape[1]
        Gs = np.empty_like(terms)
        for j in range(len(order)):
            size = ny * (nu + ny * int(order[j]))
            block = slice(term_offsets[j], term_offsets[j] + pmax[j] * size)
            np.cumsum(terms[block].reshape(pmax[j], size), axis=0, out=Gs[block].reshape(pmax[j], size))
        at = dict(zip(order.tolist(), term_offsets.tolist()))
        offset = np.array([at[q] for q in q_col.tolist()], dtype=np.int64) + (p_col - 1) * ny * (nu + ny * q_col)
        score(Gs, offset)


class HAVOKMethod(DelayMethod):
    """HAVOK with control: Lambda = V2 pinv(V1) of the Hankel matrix Pi's truncated SVD, optionally
    stabilised, gives the newest-output rows (eqs. 4.11-4.18)."""

    name = "havok"
    extra_columns = 1

    def fit(self, y, u, delays, rank, stabilise=True):
        from .havok import fit_havok

        a, b, singular_values, _, passes = fit_havok(y, u, delays, rank, stabilise_eigenvalues=stabilise)
        return a, b, singular_values, {"stabilise": bool(stabilise), "stabilise_passes": passes}

    def matrices(self, a, b, n_outputs, delays):
        """A_tilde, B_tilde of eq. 4.12 in the thesis's oldest-first order a_k."""
        order = oldest_first(n_outputs, delays)
        return {"A_tilde": a[np.ix_(order, order)], "B_tilde": b[order]}

    def factors(self, y, u, delays, largest=None):
        from .search.factors import havok_factors

        return havok_factors(y, u, delays, largest)

    def output_rows(self, factors, delays, rank, n_outputs, n_inputs, stabilise=True):
        """(U_p S_p) Lambda pinv(U_p S_p) of eq. 4.18, newest-output rows, Lambda corrected as the fit does."""
        from .eigen import correct_eigenvalues
        from .search.kernels import havok_lambda

        M, last, U, s, _ = factors[delays]
        L = havok_lambda(M, last, rank)
        if stabilise:
            L, _ = correct_eigenvalues(L)
        return _havok_rows(U, s, L, n_outputs, n_inputs)

    def run_score_kernel(self, y, u, delays, largest, kernel_args):
        """Every combination's G as output_rows builds it, the correction's eigenvalue check batched per rank."""
        from .eigen import correct_eigenvalues, lambda_radii
        from .search.kernels import havok_lambda

        factors = self.factors(y, u, delays, largest)
        args = kernel_args({q: factors[q][4] for q in delays})
        if args is None:
            return
        q_col, p_col, stabilise, score = args
        ny, nu = y.shape[1], u.shape[1]
        combos = list(zip(q_col.tolist(), p_col.tolist()))
        Ls = [havok_lambda(*factors[q][:2], p) for q, p in combos]
        if stabilise:
            by_rank = {}
            for i, (_, p) in enumerate(combos):
                by_rank.setdefault(p, []).append(i)
            for at in by_rank.values():
                for i, radius in zip(at, lambda_radii([Ls[i] for i in at])):
                    Ls[i] = correct_eigenvalues(Ls[i], radius)[0]
        rows = [_havok_rows(factors[q][2], factors[q][3], L, ny, nu).ravel() for (q, _), L in zip(combos, Ls)]
        sizes = ny * (nu + ny * q_col)
        score(np.concatenate(rows) if rows else np.empty(0), np.concatenate([[0], np.cumsum(sizes)[:-1]]).astype(np.int64))


def _havok_rows(U: np.ndarray, s: np.ndarray, L: np.ndarray, n_outputs: int, n_inputs: int) -> np.ndarray:
    """The newest-output rows (U_p S_p) L pinv(U_p S_p) (eq. 4.18) of a p x p Lambda L."""
    p = len(L)
    return (U[n_inputs:n_inputs + n_outputs, :p] * s[:p]) @ L @ (U[:, :p] / s[:p]).T


#: the methods by name
METHODS = {m.name: m for m in (DMDcMethod(), HAVOKMethod())}


def method_of(name: str) -> DelayMethod:
    """The method object of `name`; SettingError (setting "method") for an unknown one."""
    try:
        return METHODS[name]
    except (KeyError, TypeError):
        raise SettingError(f"unknown method {name!r} (choose from {', '.join(METHODS)})", setting="method") from None
