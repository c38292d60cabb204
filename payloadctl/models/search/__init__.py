"""Exhaustive hyperparameter search for DMDc and HAVOK (thesis sec. 4.6.2-4.6.3, 4.6.8), without refitting.

One QR factorisation per training length serves every delay count q and rank p:
- with the regressor x_k = [u_k, y_k, ..., y_{k-Q+1}] for the largest Q, every smaller q uses a column
  prefix; the few early rows only a smaller q can use are added by a small QR of [R_prefix; extra rows];
- the SVD of the data matrix Omega (DMDc, eq. 4.9) or [H; u] (HAVOK, eq. 4.14) equals, up to a row
  permutation of U, the SVD of the small triangular factor R (Omega^T = Q R => Omega = V_R S (Q U_R)^T);
- DMDc's rank-p solution (eq. 4.10) is the rank-(p-1) one plus a rank-one term;
- HAVOK's V2^T V1 over all modes is U_R^T (Q[1:]^T Q[:-1]) U_R; each rank takes its leading block.
The rollouts, scores and spectral radii run in compiled kernels (kernels.py); the radius of
each rank starts from the previous rank's eigenvalues (Aberth iteration on the characteristic
polynomial), within segments of consecutive ranks. A core package: no files.

Modules: `grid` (the spec, training lengths, windows, units of work), `factors` (the shared
factorisations), `kernels` (compiled rollouts, scores and radii), `scoring` (one training length),
`select` (best, elbow, ensemble, the default rule), `result` (SearchResult; `Search`, the select-then-refit object),
`executors` (in-process, processes, Dask; `run` and `search`).
"""

from ..methods import METHODS
from .executors import execute, run, search
from .grid import SELECT_ON, RankRange, ScoringWindow, SearchSpec, model_dimension, scoring_window
from .result import Search, SearchResult, Selection, assemble
from .scoring import score_training_length, warm_up
from .select import (ENSEMBLE_BANDS, MARGINAL, Ensemble, ensemble, ensemble_members,
                     folds_cover_lengths, lazy_radius, select)

__all__ = ["ENSEMBLE_BANDS", "MARGINAL", "METHODS", "SELECT_ON", "Ensemble", "RankRange", "ScoringWindow", "Search",
           "SearchResult", "SearchSpec", "Selection", "assemble", "ensemble",
           "ensemble_members", "execute", "folds_cover_lengths", "lazy_radius", "model_dimension", "run", "score_training_length", "scoring_window", "search",
           "select", "warm_up"]
