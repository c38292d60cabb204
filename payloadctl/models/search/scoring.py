"""Scoring one training length: every (delays, rank) combination's NMAE and spectral radius, in
the compiled kernels, work split into segments of consecutive ranks over the kernels' threads."""

from __future__ import annotations

import time
from dataclasses import dataclass

import numpy as np

from ...errors import WindowError
from ...numerics import single_threaded_blas
from ..methods import METHODS, method_of
from .. import native
from . import kernels
from .factors import _ranks_for
from .grid import ScoringWindow, SearchSpec, Unit

@dataclass
class Scores:
    """Scores of every (delays, rank) combination for one training length (rows in grid order)."""

    delays: np.ndarray  # (n,) int
    rank: np.ndarray  # (n,) int
    nmae: np.ndarray  # (n, ny)
    second: np.ndarray  # (n,) mean over rollouts of the squared per-rollout NMAE (mean over outputs)
    radius: np.ndarray  # (n,) largest eigenvalue magnitude of the delay-embedded state matrix
    seconds: float = 0.0


SEGMENT = 64  # most consecutive ranks of one delay count in a segment (one warm-started chain)


def segments(delays: list[int], ranks_by_q: dict[int, list[int]], ny: int, samples: int, rollouts: int, bins: int,
             eigenvalues: bool = True):
    """Split each delay count's ranks into segments of at most SEGMENT consecutive ranks, as equal as
    possible (boundaries depend only on the rank list, so results do not depend on the split), and
    spread them over `bins` threads, longest first onto the least loaded bin (by a cost model that
    counts the eigenvalues only where they are computed).

    Returns (first, last, bin_start): segment h covers combinations first[h]..last[h] (of one delay
    count); segments are ordered by bin, bin b holding bin_start[b]..bin_start[b + 1].
    """
    # measured cost per combination [ns]: rollout steps (a fixed part, then the delay window) and,
    # where computed, the eigenvalues (Aberth sweeps, ~ (ny q)^2)
    cost = {q: samples * rollouts * (7.9 + 0.085 * ny * ny * q) + eigenvalues * 24.0 * (ny * q) ** 2 for q in delays}
    pieces, offset = [], 0
    for q in delays:
        n = len(ranks_by_q[q])
        parts = -(-n // SEGMENT)
        size, longer = divmod(n, parts)  # the first `longer` parts are one longer (as np.array_split)
        for i in range(parts):
            first = offset + i * size + min(i, longer)
            length = size + (i < longer)
            pieces.append((cost[q] * length, first, first + length))
        offset += n
    load, assigned = [0.0] * max(bins, 1), [[] for _ in range(max(bins, 1))]
    for k in sorted(range(len(pieces)), key=lambda k: (-pieces[k][0], k)):
        b = load.index(min(load))
        load[b] += pieces[k][0]
        assigned[b].append(k)
    order = [k for b in assigned for k in sorted(b)]
    as_int = lambda v: np.asarray(v, dtype=np.int64)  # noqa: E731
    bin_start = as_int(np.cumsum([0] + [len(b) for b in assigned]))
    return as_int([pieces[k][1] for k in order]), as_int([pieces[k][2] for k in order]), bin_start


def score_training_length(method: str, window: ScoringWindow, delays: list[int], ranks, stabilise: bool = True,
                          largest: int | None = None, eigenvalues: bool = True, bins: int | None = None,
                          threads: int | None = None) -> Scores:
    """Score every (delays, rank) combination on one training length.

    `ranks(q)` gives the candidate ranks for q as a range (clipped here to what the data matrix allows); `largest`
    the Q of the shared factorisation (pass the grid's largest q when `delays` is part of a grid, so
    every split of the grid gives the same bits). Rows come out ordered by delays, then rank. Without
    `eigenvalues` the spectral radius is left NaN (see `select`, which can evaluate it
    lazily). `bins`: how many pieces the work is split into (default native.cores()), `threads`: the
    kernel's threads (default native.threads()); the results depend on neither. Scores equal fit + rollouts + NMAE of payloadctl.models up to rounding.
    """
    method = method_of(method)
    t0 = time.perf_counter()
    delays = sorted(set(int(q) for q in delays))
    y = np.ascontiguousarray(window.y_train, dtype=float)
    u = np.ascontiguousarray(window.u_train, dtype=float)
    N, ny = y.shape
    nu = u.shape[1]
    found = {}

    def kernel_args(numerical: dict):
        ranks_by_q = {q: _ranks_for(q, ranks, ny, nu, N, method, numerical[q]) for q in delays}
        kept = [q for q in delays if ranks_by_q[q]]
        n = sum(len(ranks_by_q[q]) for q in kept)
        found.update(q=np.concatenate([[q] * len(ranks_by_q[q]) for q in kept]).astype(np.int64) if n else np.empty(0, np.int64),
                     p=np.concatenate([ranks_by_q[q] for q in kept]).astype(np.int64) if n else np.empty(0, np.int64),
                     nmae=np.zeros((n, ny)), second=np.zeros(n), radius=np.zeros(n))
        if not n:
            return None
        starts = np.array([np.asarray(window.starts[q], dtype=np.int64) for q in kept], dtype=np.int64)
        n_bins = native.cores() if bins is None else bins
        first, last, bin_start = segments(kept, ranks_by_q, ny, window.samples, starts.shape[1], n_bins,
                                          bool(eigenvalues))
        yt = np.ascontiguousarray(window.y_test, dtype=float)
        ut = np.ascontiguousarray(window.u_test, dtype=float)
        weights = np.ascontiguousarray(window.weights, dtype=float)
        low = starts.min(axis=1) - (np.array(kept) - 1)
        if starts.size and (low.min() < 0 or starts.max() + window.samples > len(yt)):
            raise WindowError("the rollouts do not fit the test window for these delays", "horizon")
        start_row = np.repeat(np.arange(len(kept), dtype=np.int64), [len(ranks_by_q[q]) for q in kept])
        segs = kernels.Segments(first, last, bin_start)
        test = kernels.TestData(yt, ut, starts, int(window.samples), weights)
        out = kernels.Outputs(found["nmae"], found["second"], found["radius"])

        def score(Gs, offset):
            models = kernels.Models(Gs, offset, found["q"], start_row)
            kernels.score_rows(models, ny, nu, segs, test, bool(eigenvalues), out, threads)

        return found["q"], found["p"], bool(stabilise), score

    method.run_score_kernel(y, u, delays, largest, kernel_args)
    q_col, p_col, nmae, second, radius = (found[k] for k in ("q", "p", "nmae", "second", "radius"))
    return Scores(q_col, p_col, nmae, second, radius, time.perf_counter() - t0)


def run_unit(spec: SearchSpec, unit: Unit, threads: int | None = None) -> Scores:
    """Score one unit with BLAS single-threaded; the kernels parallelise over combinations on
    `threads` OpenMP threads (default native.threads()).
    Validation units skip the spectral radius: a row's stability is that of its training-span fit."""
    with single_threaded_blas():
        return score_training_length(spec.method, unit.window, unit.delays, spec.ranks, spec.stabilise, unit.largest,
                                     spec.eigenvalues and unit.fold < 0, threads=threads)


#: the one announcement of the first run's compile (docs/api.md)
FIRST_COMPILE = native.FIRST_BUILD


def kernels_cached() -> bool:
    """Whether the compiled kernels of the current source are built (a first run, or a run after
    the kernels changed, compiles them)."""
    return native.library_path() is not None


_WARM: set[str] = set()  # methods whose kernels this process has loaded


def warm_up(methods=METHODS, announce=None) -> float:
    """Load (or compile, the first time) the kernels of `methods`; returns the seconds it took
    (0 for methods already loaded in this process). Before a compile, FIRST_COMPILE goes to
    `announce` (the CLI: one line on stderr), else to the "payloadctl" logger as a warning (shown on
    stderr without any logging set up)."""
    methods = [m for m in ([methods] if isinstance(methods, str) else methods) if m not in _WARM]
    if not methods:
        return 0.0
    seconds = native.build_seconds(announce)
    _WARM.update(methods)
    return seconds
