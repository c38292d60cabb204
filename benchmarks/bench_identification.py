"""payloadctl's default (honest) pick against standard identification methods (issue 13).

Every method is scored with payloadctl's own rollouts (models.rollout) and NMAE (models.metrics) on
the same smoothed tables and the same honest split: hyperparameters chosen on the validation folds
inside the training span (models.protocol.validation_folds, the folds `payloadctl search` uses),
the choice refitted on the training length it was validated for and scored once on the 50 s test
window. The test window is read only for that final score.

- payloadctl: `search`'s default pick (Search.select's "auto": models.search.select.auto_pick, the
  ensemble of models.search.ensemble unless the single best validated combination validates more than
  AUTO_MARGIN better; either with its input offset and output rows refined on its training data,
  refinement.offset_correction and refinement.rows_refinement; since issue 24's online estimate its test
  rollouts each start with the input disturbance estimated from the samples before them,
  models.disturbance: results cached before it lack it, --online-offset weighs it on the cached picks), and
  its single best combination on validation (`--select best`, the mean training input as offset);
- ARX: least squares y_{k+1} = sum_i A_i y_{k-i} + sum_j B_j u_{k-j} (numpy), na output and nb input lags;
- PyDMD DMDc (pip install pydmd): on the delay-embedded state, operator U Atilde U^T and B rolled out
  from each test state;
- N4SID (pip install nfoursid): the initial state of each rollout from the preceding samples (least
  squares through the observability matrix), then simulated;
- oracle: payloadctl's best single combination on the test window (`--select-on test`, optimistic).

Every method may pick a marginally unstable model (largest eigenvalue magnitude below 1.003), as the
ensemble may. Prints one Markdown table per flight and the mean. Peers not installed are skipped
(`pip install '.[bench]'`). Also the nine simulated windy flights of SIMULATED (240 s, `payloadctl
simulate`, cached under CACHE), scored the same way, and the leave-one-flight-out tables over all of
them: the auto rule's margin, the DMDc variants, and with --families the auto rule's candidate
families (FAMILIES), with --online-offset the online input-disturbance estimates of the default pick
(ONLINE_GRID, models.disturbance). Each flight's search and scores are cached (CACHE/searches, results,
families, online): --reuse / --cached-only print the tables from them.

    python benchmarks/bench_identification.py [--flights NAME,...] [--simulated NAME,...] [--reuse] [--families] [--online-offset]
"""

from __future__ import annotations

import argparse
import os
import sys
import tempfile
import time
import warnings
from dataclasses import replace
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
FLIGHTS = Path(os.environ.get("PAYLOADCTL_SHARED", ROOT.parent / "shared")) / "real-flights"
DEFAULT = ("l1.0-mp0.2-w0.5", "l1.0-mp0.1-w0.5", "l0.5-mp0.2-w0.5", "dp-l1.0-0.6-w0.5", "l0.5-mp0.2-w0.5-xy")
LIMIT = 1.003
ARX_LAGS = [(na, nb) for na in (2, 5, 10, 20, 30, 40, 60) for nb in (1, 5, 10, 20)]
DMD_GRID = [(q, r) for q in (10, 20, 40, 60) for r in (4, 8, 12, 16, 24)]
N4SID_GRID = [(rows, n) for rows in (10, 20) for n in (2, 4, 6, 8, 12)]


class Split:
    """A flight's arrays and the honest windows: the test split of every training length, the folds."""

    def __init__(self, flight, spec, lengths):
        from payloadctl.models import protocol as P
        from payloadctl.models.search.grid import _arrays, _split

        self.y, self.u = _arrays(flight, spec)
        self.horizon = P.samples_for(spec.horizon_seconds, flight.ts)
        span = _split(flight, spec, None)
        n_val = P.samples_for(spec.validation_seconds, flight.ts)
        self.lengths = lengths
        self.test = {n: _split(flight, spec, n) for n in lengths}
        self.folds = {n: P.validation_folds(span, n, n_val, spec.folds) for n in lengths}
        self.rollouts, self.val_rollouts = spec.rollouts, spec.validation_rollouts


def _nmae(split, windows, rollouts, simulate, history: int) -> float:
    """Mean NMAE over outputs of `simulate(starts)` -> predicted (runs, R, ny) on windows.test."""
    from payloadctl.models import protocol as P
    from payloadctl.models.metrics import nmae, output_range
    from payloadctl.models.rollout import output_windows

    starts = P.rollout_starts(windows, history, split.horizon, rollouts)
    predicted = simulate(starts)
    measured = output_windows(split.y, starts, split.horizon)
    return float(np.mean(nmae(predicted, measured, output_range(split.y, windows.scale))))


def pick(split, grid, fit, evaluate) -> tuple[float, float, tuple]:
    """Hyperparameters with the lowest mean validation NMAE over the folds (models below LIMIT
    only); refitted on the test split of its training length and scored once on the test window.
    `fit(windows, h)` -> model or None; `evaluate(model, windows, rollouts)` -> NMAE."""
    best = (np.inf, None)
    for n in split.lengths:
        for h in grid:
            scores = []
            for w in split.folds[n]:
                m = fit(w, h)
                if m is None:
                    break
                scores.append(evaluate(m, w, split.val_rollouts))
            else:
                v = float(np.mean(scores))
                if np.isfinite(v) and v < best[0]:
                    best = (v, (n, h))
    if best[1] is None:
        return np.nan, np.nan, None
    n, h = best[1]
    m = fit(split.test[n], h)
    return best[0], (evaluate(m, split.test[n], split.rollouts) if m is not None else np.nan), (n, h)


def _radius(a) -> float:
    return float(np.max(np.abs(np.linalg.eigvals(a)))) if a.size else 0.0


# --- ARX ----------------------------------------------------------------------------------------

def arx_fit(split, w, h):
    """Least-squares ARX on windows.train: state [y_k..y_{k-na+1}, u_{k-1}..u_{k-nb+1}]."""
    na, nb = h
    a0, a1 = w.train
    y, u = split.y[a0:a1], split.u[a0:a1] - split.u[a0:a1].mean(axis=0)
    ny, nu = y.shape[1], u.shape[1]
    lag = max(na, nb)
    k = np.arange(lag - 1, len(y) - 1)
    X = np.hstack([y[k - i] for i in range(na)] + [u[k - j] for j in range(nb)])
    theta = np.linalg.lstsq(X, y[k + 1], rcond=None)[0].T  # (ny, ny na + nu nb)
    n = ny * na + nu * (nb - 1)
    A, B = np.zeros((n, n)), np.zeros((n, nu))
    A[:ny, :ny * na] = theta[:, :ny * na]
    A[:ny, ny * na:] = theta[:, ny * na + nu:]
    B[:ny] = theta[:, ny * na:ny * na + nu]
    A[ny:ny * na, :ny * (na - 1)] = np.eye(ny * (na - 1))
    if nb > 1:
        B[ny * na:ny * na + nu] = np.eye(nu)
        A[ny * na + nu:, ny * na:n - nu] = np.eye(nu * (nb - 2))
    if _radius(A) >= LIMIT:
        return None
    return A, B, h, split.u[a0:a1].mean(axis=0)


def arx_evaluate(split, m, w, rollouts):
    from payloadctl.models.rollout import input_windows, rollout

    A, B, (na, nb), u_bar = m
    uc = split.u - u_bar

    def simulate(starts):
        x0 = np.stack([np.concatenate([split.y[s - i] for i in range(na)] + [uc[s - j] for j in range(1, nb)])
                       for s in starts])
        return rollout(A, B, x0, input_windows(uc, starts, split.horizon), split.y.shape[1])

    return _nmae(split, w, rollouts, simulate, max(na, nb))


# --- PyDMD DMDc ----------------------------------------------------------------------------------

def dmd_fit(split, w, h):
    from pydmd import DMDc

    from payloadctl.models.rollout import delay_embedding

    q, r = h
    a0, a1 = w.train
    y, u = split.y[a0:a1], split.u[a0:a1] - split.u[a0:a1].mean(axis=0)
    if r > split.y.shape[1] * q:
        return None
    X = delay_embedding(y, q).T  # columns x_k, k = q-1..N-1
    dmd = DMDc(svd_rank=r)
    dmd.fit(X, u[q - 1:-1].T)
    U = np.asarray(dmd.basis)
    A = np.real(U @ dmd.operator.as_numpy_array @ U.T)
    B = np.real(np.asarray(dmd.B)).reshape(X.shape[0], -1)
    if not np.all(np.isfinite(A)) or _radius(A) >= LIMIT:
        return None
    return A, B, q, split.u[a0:a1].mean(axis=0)


def dmd_evaluate(split, m, w, rollouts):
    from payloadctl.models.rollout import delay_states, input_windows, rollout

    A, B, q, u_bar = m
    uc = split.u - u_bar
    return _nmae(split, w, rollouts, lambda starts: rollout(A, B, delay_states(split.y, starts, q),
                                                               input_windows(uc, starts, split.horizon),
                                                               split.y.shape[1]), q)


# --- N4SID ---------------------------------------------------------------------------------------

def n4sid_fit(split, w, h):
    import pandas as pd
    from nfoursid.nfoursid import NFourSID

    rows, n = h
    a0, a1 = w.train
    y, u = split.y[a0:a1], split.u[a0:a1] - split.u[a0:a1].mean(axis=0)
    ny, nu = y.shape[1], u.shape[1]
    if n > ny * rows:
        return None
    sids = split.__dict__.setdefault("n4sid", {})  # the subspace step serves every order n
    if (w.train, rows) not in sids:
        df = pd.DataFrame(np.hstack([y, u]), columns=[f"y{i}" for i in range(ny)] + [f"u{i}" for i in range(nu)])
        sids[w.train, rows] = NFourSID(df, output_columns=[f"y{i}" for i in range(ny)],
                                       input_columns=[f"u{i}" for i in range(nu)], num_block_rows=rows)
        sids[w.train, rows].subspace_identification()
    sid = sids[w.train, rows]
    ss, _ = sid.system_identification(rank=n)
    A, B, C, D = (np.asarray(m, dtype=float) for m in (ss.a, ss.b, ss.c, ss.d))
    if not np.all(np.isfinite(A)) or _radius(A) >= LIMIT:
        return None
    return A, B, C, D, split.u[a0:a1].mean(axis=0)


def n4sid_evaluate(split, m, w, rollouts):
    """Initial state at each start from the 30 preceding samples (least squares), then simulated."""
    A, B, C, D, u_bar = m
    uc = split.u - u_bar
    past = 30
    n, ny = A.shape[0], C.shape[0]
    O = np.vstack([C @ np.linalg.matrix_power(A, j) for j in range(past)])

    def simulate(starts):  # every rollout at once: states are columns
        t0 = np.asarray(starts) - past + 1
        free = np.empty((past, ny, len(starts)))
        x = np.zeros((n, len(starts)))
        for j in range(past):  # the input-driven part from x = 0
            free[j] = C @ x + D @ uc[t0 + j].T
            x = A @ x + B @ uc[t0 + j].T
        measured = np.stack([split.y[t0 + j].T for j in range(past)])  # (past, ny, runs)
        x = np.linalg.lstsq(O, (measured - free).reshape(past * ny, -1), rcond=None)[0]
        for j in range(past - 1):
            x = A @ x + B @ uc[t0 + j].T
        out = np.empty((len(starts), split.horizon, ny))
        for k in range(split.horizon):  # x is the state at s + k
            uk = uc[np.asarray(starts) + k].T
            out[:, k] = (C @ x + D @ uk).T
            x = A @ x + B @ uk
        return out

    return _nmae(split, w, rollouts, simulate, past)


# --- payloadctl's DMDc with and without the affine term, on one grid beside the peers --------------

def dmdc_fit(split, w, h, disturbance="none"):
    """DMDc (eq. 4.5) or its affine variant (models.affine) on windows.train, u centred with its mean:
    (A, B, q, u_bar, c) in the fit's units, c the constant on the newest outputs (zeros for "none")."""

    key = (w.train, h, disturbance)
    fits = split.__dict__.setdefault("dmdc_fits", {})  # the affine fits serve both of its evaluations
    if key not in fits:
        fits[key] = _dmdc_fit(split, w, h, disturbance)
    return fits[key]


def _dmdc_fit(split, w, h, disturbance):
    from payloadctl.errors import DataError
    from payloadctl.models.affine import fit_dmdc_affine
    from payloadctl.models.dmdc import fit_dmdc

    q, p = h
    a0, a1 = w.train
    y, u = split.y[a0:a1], split.u[a0:a1] - split.u[a0:a1].mean(axis=0)
    ny = y.shape[1]
    try:
        if disturbance == "affine":
            A, B, _, c = fit_dmdc_affine(y, u, q, p)
        else:
            (A, B, _), c = fit_dmdc(y, u, q, p), np.zeros(ny)
    except DataError:
        return None
    if not np.all(np.isfinite(A)) or _radius(A) >= LIMIT:
        return None
    return A, B, q, split.u[a0:a1].mean(axis=0), c


def dmdc_evaluate(split, m, w, rollouts, as_offset=False):
    """Rollouts of a dmdc_fit model; the constant c enters as a column of B driven by a constant 1
    (exact), or with `as_offset` as the input offset that carries it (models.affine.as_input_offset,
    what a model file stores), the rest of c dropped."""
    from payloadctl.models.affine import as_input_offset
    from payloadctl.models.metrics import output_range
    from payloadctl.models.rollout import delay_states, input_windows, rollout

    A, B, q, u_bar, c = m
    ny = split.y.shape[1]
    if as_offset:
        delta, _ = as_input_offset(B[:ny], c, 1.0 / output_range(split.y, w.scale))
        uc = split.u - u_bar - delta
        Bx = B
    else:
        uc = np.hstack([split.u - u_bar, np.ones((len(split.u), 1))])
        Bx = np.hstack([B, np.concatenate([c, np.zeros(len(A) - ny)])[:, None]])
    return _nmae(split, w, rollouts, lambda starts: rollout(A, Bx, delay_states(split.y, starts, q),
                                                               input_windows(uc, starts, split.horizon), ny), q)


#: the grid the with/without-affine comparison shares (q delays, p rank; p above ny q + nu skipped)
AFFINE_GRID = [(q, p) for q in (5, 10, 20, 30, 45, 60) for p in (4, 6, 8, 12, 16, 24, 32)]
DMDC_VARIANTS = {
    "DMDc grid, no term": (lambda s, w, h: dmdc_fit(s, w, h, "none"), lambda s, m, w, r: dmdc_evaluate(s, m, w, r)),
    "DMDc grid, affine": (lambda s, w, h: dmdc_fit(s, w, h, "affine"), lambda s, m, w, r: dmdc_evaluate(s, m, w, r)),
    "DMDc grid, affine as offset": (lambda s, w, h: dmdc_fit(s, w, h, "affine"),
                                    lambda s, m, w, r: dmdc_evaluate(s, m, w, r, as_offset=True)),
}
PEER_NAMES = ("ARX", "PyDMD DMDc", "N4SID")
#: validation folds tried (count, seconds each): the search's default first, then more and shorter ones
#: (no shorter than the 20 s rollout horizon they are scored with)
FOLDS = ((2, 30.0), (4, 30.0), (4, 22.0))


def available_peers() -> dict:
    """name -> (fit, evaluate, grid): ARX always, PyDMD and N4SID where installed."""
    peers = {"ARX": (arx_fit, arx_evaluate, ARX_LAGS)}
    for name, module, fns, grid in (("PyDMD DMDc", "pydmd", (dmd_fit, dmd_evaluate), DMD_GRID),
                                    ("N4SID", "nfoursid", (n4sid_fit, n4sid_evaluate), N4SID_GRID)):
        try:
            __import__(module)
            peers[name] = (*fns, grid)
        except ImportError:
            print(f"{name}: skipped ({module} is not installed: pip install '.[bench]')")
    return peers


def score_flight(name: str, flight, outputs, inputs, peers: dict, quick: bool, folds=FOLDS) -> tuple[dict, dict, tuple]:
    """One flight on one footing: payloadctl's default and --select best, the DMDc variants on
    AFFINE_GRID, every peer, the oracle; (rows {method: (validation, test, pick)}, the auto rule's
    candidates, the validation-test rank correlation). Prints the flight's table."""
    from payloadctl.errors import WindowError
    from payloadctl.models.search import Search, run, select
    from payloadctl.numerics import single_threaded_blas

    spec = search_spec(outputs, inputs, quick)
    t0 = time.perf_counter()
    result = searched(name, flight, spec)
    best, oracle = select(result, "best", allow_unstable=False), select(result, "best", on="test")
    pick_ = Search(result, [flight]).select()  # the search's default, "auto"
    seconds = time.perf_counter() - t0
    c, rule = result.columns, pick_.how
    rows = {"payloadctl default": (pick_.summary["validation_nmae"], pick_.summary["test_nmae"],
                                   f"{rule}: {len(pick_.rows)} member(s), q <= {pick_.model.delays}, offset and rows refined"),
            "payloadctl --select best": (c["validation_nmae"][best], c["nmae_mean"][best],
                                         f"q {c['delays'][best]}, p {c['rank'][best]}, {c['train_seconds'][best]:g} s")}
    candidates = candidate_scores(result, flight, best)
    rho = validation_rank_correlation(result)
    candidates["folds"] = {FOLDS[0]: (pick_.summary["test_nmae"], rho[0])}
    for folds, seconds in folds[1:]:  # the same search and default pick on other validation folds
        try:
            other = run([flight], [name], replace(spec, folds=folds, validation_seconds=seconds))
        except WindowError:  # the training span holds too few samples for these folds
            candidates["folds"][(folds, seconds)] = (np.nan, np.nan)
            continue
        candidates["folds"][(folds, seconds)] = (Search(other, [flight]).select().summary["test_nmae"],
                                                 validation_rank_correlation(other)[0])
    split = Split(flight, spec, result.lengths)
    t1 = time.perf_counter()
    with single_threaded_blas():
        for method, (fit, evaluate, grid) in {**{k: (*v, AFFINE_GRID) for k, v in DMDC_VARIANTS.items()},
                                              **peers}.items():
            t2 = time.perf_counter()
            v, t, h = pick(split, grid, lambda w, hh: fit(split, w, hh), lambda m, w, r: evaluate(split, m, w, r))
            described = "-" if h is None else f"{h[1]}, {h[0] * flight.ts:.4g} s"
            rows[method] = (v, t, f"{described} ({time.perf_counter() - t2:.0f} s)")
    rows["oracle (--select-on test)"] = (np.nan, c["nmae_mean"][oracle],
                                         f"q {c['delays'][oracle]}, p {c['rank'][oracle]}, {c['train_seconds'][oracle]:g} s")
    print(f"\n{name} (search + {rule} {seconds:.1f} s, grid variants and peers {time.perf_counter() - t1:.1f} s)\n")
    print("| method | validation NMAE | test NMAE | pick |")
    print("|---|---|---|---|")
    for method, (v, t, h) in rows.items():
        print(f"| {method} | {v:.4f} | {t:.4f} | {h} |")
    print(f"\nauto candidates: {candidates}; validation-test Spearman rho {rho[0]:.3f}")
    sys.stdout.flush()
    return rows, candidates, rho


#: bumped whenever what score_flight measures changes (it keys the --reuse cache)
RESULTS_VERSION = 1
#: bumped whenever the search's scores of a grid change (it keys the searches' cache)
SEARCH_VERSION = 1


def search_spec(outputs, inputs, quick: bool):
    """The search every flight is scored with: the default grid (every third delay count with --quick)."""
    from payloadctl.models.search import RankRange, SearchSpec

    delays = tuple(range(2, 61, 3)) if quick else tuple(range(2, 61))
    return SearchSpec("dmdc", delays, RankRange(2, 60), (30.0, 60.0, 90.0, 120.0), tuple(outputs), tuple(inputs))


def searched(name: str, flight, spec):
    """models.search.run on one flight, cached under CACHE/searches by (SEARCH_VERSION, name, spec):
    the grid's scores serve later runs that weigh other candidates of the auto rule (candidate_scores)."""
    import hashlib
    import pickle

    from payloadctl.models.search import run

    key = hashlib.sha256(repr((SEARCH_VERSION, name, spec)).encode()).hexdigest()[:12]
    stored = CACHE / "searches" / f"{name}-{key}.pkl"
    if stored.is_file():
        return pickle.loads(stored.read_bytes())
    result = run([flight], [name], spec)
    stored.parent.mkdir(parents=True, exist_ok=True)
    stored.write_bytes(pickle.dumps(result))
    return result


def scored(name: str, flight_of, outputs, inputs, peers: dict, quick: bool, reuse: bool, folds=FOLDS,
           cached_only: bool = False) -> tuple | None:
    """score_flight's result for flight `name` (`flight_of()` reads it); with `reuse` from CACHE
    where a run of the same RESULTS_VERSION, flight and --quick stored it (results/*.pkl); with
    `cached_only` None where none did."""
    import hashlib
    import pickle

    key = hashlib.sha256(repr((RESULTS_VERSION, name, quick, sorted(peers))).encode()).hexdigest()[:12]
    stored = CACHE / "results" / f"{name}-{key}.pkl"
    if reuse and stored.is_file():
        return pickle.loads(stored.read_bytes())
    if cached_only:
        return None
    out = score_flight(name, flight_of(), outputs, inputs, peers, quick, folds)
    stored.parent.mkdir(parents=True, exist_ok=True)
    stored.write_bytes(pickle.dumps(out))
    return out


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--flights", default=",".join(DEFAULT), help="shared real flights (comma-separated; '' none)")
    parser.add_argument("--simulated", default=",".join(s[0] for s in SIMULATED),
                        help="simulated windy flights by name (comma-separated; '' none)")
    parser.add_argument("--quick", action="store_true",
                        help="every third delay count in the search, two real and three simulated flights (iterating)")
    parser.add_argument("--reuse", action="store_true",
                        help="take each flight's scores from an earlier run of the same RESULTS_VERSION (cached)")
    parser.add_argument("--cached-only", action="store_true",
                        help="the tables from the flights an earlier run cached only (skip the others)")
    parser.add_argument("--default-folds-only", action="store_true",
                        help="score the search's own folds only, not the other FOLDS settings (a third of the time)")
    parser.add_argument("--families", action="store_true",
                        help="also weigh the auto rule's candidate families leave-one-flight-out (FAMILIES; cached)")
    parser.add_argument("--online-offset", action="store_true",
                        help="also weigh the online input-disturbance estimates leave-one-flight-out (ONLINE_GRID; cached)")
    args = parser.parse_args()
    folds = FOLDS[:1] if args.default_folds_only else FOLDS
    if args.cached_only:
        args.reuse = True
    warnings.filterwarnings("ignore", module="pydmd")  # its condition-number warning on every delay-embedded fit
    from payloadctl.logs import read_log
    from payloadctl.models.fitting import AXES
    from payloadctl.models.search import warm_up
    from payloadctl.smoothing import smooth_flight

    real = [n for n in args.flights.split(",") if n]
    sims = [n for n in args.simulated.split(",") if n]
    if args.quick:
        real, sims = real[:2], sims[:3]
    peers = available_peers()
    warm_up("dmdc")
    table, candidates, rho, group = {}, {}, {}, {}
    if real and not FLIGHTS.is_dir():
        print(f"real flights skipped: {FLIGHTS} is absent (../shared is not beside this clone)")
        real = []
    flight_of, axes = {}, {}
    for name in real:
        csv = FLIGHTS / name / "processed.csv"
        if not csv.is_file():
            print(f"{name}: skipped (no processed.csv)")
            continue
        flight_of[name] = lambda csv=csv: smooth_flight(read_log(csv, fmt="thesis-csv"), "loess", 20, "gaussian", 6)
        axes[name], group[name] = AXES["ne" if name.endswith("-xy") else "n"], "shared"
    settings = dict(SIMULATED)
    for name in sims:
        flight_of[name] = lambda name=name: simulated_flight(name, settings[name])
        axes[name], group[name] = AXES["n"], "simulated"
    for name in flight_of:
        got = scored(name, flight_of[name], *axes[name], peers, args.quick, args.reuse, folds, args.cached_only)
        if got is not None:
            table[name], candidates[name], rho[name] = got
    if table:
        print("\nmean test NMAE over the flights above\n")
        print("| method | " + " | ".join(table) + " | mean |")
        print("|---|" + "---|" * (len(table) + 1))
        for method in next(iter(table.values())):
            values = [table[f][method][1] for f in table]
            print(f"| {method} | " + " | ".join(f"{v:.4f}" for v in values) + f" | {np.mean(values):.4f} |")
        print_rank_correlation(rho)
        print_folds(candidates)
        print_leave_one_flight_out(candidates, {f: {m: r[1] for m, r in rows.items()} for f, rows in table.items()},
                                   group)
        if args.families:
            scores = {}
            for name in table:
                flight = flight_of[name]()
                scores[name] = family_scores(name, flight, searched(name, flight, search_spec(*axes[name], args.quick)))
            print_families(scores, {f: {m: r[1] for m, r in rows.items()} for f, rows in table.items()}, group)
        if args.online_offset:
            online = {}
            for name in table:
                flight = flight_of[name]()
                online[name] = online_scores(name, flight, searched(name, flight, search_spec(*axes[name], args.quick)))
            print_online(online, {f: {m: r[1] for m, r in rows.items()} for f, rows in table.items()}, group)


# --- the auto rule, leave one flight out ----------------------------------------------------------

# Margins of the auto rule on short records: the ensemble unless its validation NMAE exceeds the single
# best's by more than the margin (relative); inf is the rule by lengths alone (always the ensemble).
MARGINS = (np.inf, 0.5, 0.3, 0.2, 0.1, 0.05, 0.0)


def candidate_scores(result, flight, best) -> dict:
    """What the auto rule could pick on `flight`: the ensemble and the single best (both refined, as
    Search.select fits them), each with its validation NMAE, spread and test NMAE, and whether the folds
    cover every training length (where the search's rule before issue 24's LOFO took the single best
    whatever the margin)."""
    from payloadctl.models.search import ensemble
    from payloadctl.models.search.select import folds_cover_lengths

    out = {"covered": folds_cover_lengths([flight], result.spec, result.lengths)}
    for key, members in (("ensemble", None), ("best", [best])):
        e = ensemble(result, [flight], members=members)
        out[key] = (e.validation_nmae, e.validation_spread, e.test_nmae, len(e.rows))
    return out


def rule_pick(c: dict, margin: float, coverage: bool = True) -> str:
    """The auto rule with `margin` on one flight's candidates: "best" or "ensemble"; with `coverage`
    (the search's rule before issue 24's LOFO chose to compare on every record) the single best
    wherever the folds cover every training length."""
    if coverage and c["covered"]:
        return "best"
    return "ensemble" if c["ensemble"][0] <= c["best"][0] * (1.0 + margin) else "best"


def validation_rank_correlation(result) -> tuple[float, int]:
    """Spearman rank correlation of validation NMAE against test NMAE over the grid's rows (finite
    both), and the number of rows: how well validation orders the grid as the test window would."""
    from scipy.stats import spearmanr

    c = result.columns
    v, t = np.asarray(c["validation_nmae"], float), np.asarray(c["nmae_mean"], float)
    ok = np.isfinite(v) & np.isfinite(t)
    return float(spearmanr(v[ok], t[ok]).statistic), int(ok.sum())


def print_rank_correlation(rho: dict) -> None:
    print("\nrank correlation (Spearman) of validation NMAE against test NMAE over the grid\n")
    print("| flight | Spearman rho | grid rows |")
    print("|---|---|---|")
    for name, (r, n) in rho.items():
        print(f"| {name} | {r:.3f} | {n} |")


def print_folds(candidates: dict) -> None:
    """Per flight and fold setting (FOLDS): the rank correlation of validation against test over the
    grid and the default pick's test NMAE; then each flight's test NMAE with the fold setting chosen on
    the other flights (lowest mean test NMAE of the default pick there, ties to the search's default);
    over the flights scored with every setting (not --default-folds-only)."""
    names = [f for f in candidates if len(candidates[f]["folds"]) == len(FOLDS)] or list(candidates)
    print("\nvalidation folds: Spearman rho / default pick's test NMAE per fold setting (count x seconds)\n")
    print("| flight | " + " | ".join(f"{n} x {s:g} s" for n, s in FOLDS) + " | LOFO setting | LOFO test NMAE |")
    print("|---|" + "---|" * (len(FOLDS) + 2))
    for name in names:
        others = [f for f in names if f != name] or [name]
        got = lambda f, k: candidates[f]["folds"].get(k, (np.nan, np.nan))  # noqa: E731
        usable = [k for k in FOLDS if all(np.isfinite(got(f, k)[0]) for f in others + [name])]
        chosen = min(usable, key=lambda k: np.mean([got(f, k)[0] for f in others]))
        print(f"| {name} | " + " | ".join(f"{got(name, k)[1]:.3f} / {got(name, k)[0]:.4f}" for k in FOLDS)
              + f" | {chosen[0]} x {chosen[1]:g} s | {candidates[name]['folds'][chosen][0]:.4f} |")
    mean = lambda k, i: np.mean([candidates[f]["folds"].get(k, (np.nan, np.nan))[i] for f in names])  # noqa: E731
    print("| mean | " + " | ".join(f"{mean(k, 1):.3f} / {mean(k, 0):.4f}" for k in FOLDS)
          + " | | |")


def print_leave_one_flight_out(candidates: dict, tests: dict, group: dict) -> None:
    """Each flight scored by rules chosen on the other flights only (shared and simulated together;
    lowest mean test NMAE there, ties to the earlier candidate): the auto rule's margin (MARGINS), and
    which of the auto rule (at that margin) and the DMDc grid variants (affine term or not) to take.
    Per group (shared, simulated): beside the peers, the ratio to each flight's best peer, and the
    issue's test: mean <= 0.85x the best peer's mean, no flight above 1.1x its best peer."""
    from payloadctl.models.search.select import AUTO_MARGIN

    test = lambda name, margin: candidates[name][rule_pick(candidates[name], margin)][2]  # noqa: E731
    print("\ncandidates of the auto rule (validation NMAE +- spread / test NMAE)\n")
    print("| flight | folds cover lengths | ensemble | single best | validation tells apart |")
    print("|---|---|---|---|---|")
    for name, c in candidates.items():
        (ve, se, te, ne), (vb, sb, tb, _) = c["ensemble"], c["best"]
        apart = abs(ve - vb) > max(se, sb)
        print(f"| {name} | {c['covered']} | {ve:.4f} +- {se:.4f} / {te:.4f} ({ne} members) | "
              f"{vb:.4f} +- {sb:.4f} / {tb:.4f} | {'yes' if apart else 'no'} |")
    names = list(candidates)
    peers = [m for m in PEER_NAMES if m in next(iter(tests.values()))]
    variants = [m for m in DMDC_VARIANTS if m in next(iter(tests.values()))]
    chosen = {}
    for name in names:
        others = [f for f in names if f != name] or [name]
        margin = min(MARGINS, key=lambda m: np.mean([test(f, m) for f in others]))
        uncovered = min(MARGINS, key=lambda m: np.mean([candidates[f][rule_pick(candidates[f], m, False)][2]
                                                        for f in others]))
        options = {"auto": lambda f: test(f, margin),
                   f"margin {uncovered:g} on every flight": lambda f: candidates[f][rule_pick(candidates[f], uncovered, False)][2],
                   **{v: (lambda f, v=v: tests[f][v]) for v in variants}}
        rule = min(options, key=lambda o: np.mean([options[o](f) for f in others]))
        chosen[name] = (margin, rule, options[rule](name), test(name, margin), test(name, np.inf),
                        candidates[name][rule_pick(candidates[name], AUTO_MARGIN, False)][2])
    for which in ("shared", "simulated"):
        flights = [n for n in names if group[n] == which]
        if not flights:
            continue
        print(f"\nleave-one-flight-out, {which} flights: test NMAE of the rules chosen without the flight\n")
        print("| flight | default | margin | rule | LOFO pick | auto (margin) | old rule | " + " | ".join(variants + peers)
              + " | best peer | default / best peer | LOFO / best peer |")
        print("|---|---|---|---|---|---|---|" + "---|" * (len(variants) + len(peers) + 3))
        ratios = []
        for n in flights:
            margin, rule, value, auto, old, today = chosen[n]
            best_peer = min(tests[n][p] for p in peers)
            ratios.append(value / best_peer)
            print(f"| {n} | {today:.4f} | {margin:g} | {rule} | {value:.4f} | {auto:.4f} | {old:.4f} | "
                  + " | ".join(f"{tests[n][m]:.4f}" for m in variants + peers)
                  + f" | {best_peer:.4f} | {today / best_peer:.2f} | {ratios[-1]:.2f} |")
        means = {p: np.mean([tests[n][p] for n in flights]) for p in peers}
        lofo = np.mean([chosen[n][2] for n in flights])
        best = min(means, key=means.get)
        print(f"| mean | {np.mean([chosen[n][5] for n in flights]):.4f} | | | {lofo:.4f} | {np.mean([chosen[n][3] for n in flights]):.4f} | "
              f"{np.mean([chosen[n][4] for n in flights]):.4f} | "
              + " | ".join(f"{np.mean([tests[n][m] for n in flights]):.4f}" for m in variants)
              + " | " + " | ".join(f"{means[p]:.4f}" for p in peers) + f" | {best} {means[best]:.4f} | "
              f"{np.mean([chosen[n][5] for n in flights]) / means[best]:.2f} | {lofo / means[best]:.2f} |")
        worst = max(range(len(flights)), key=lambda i: ratios[i])
        print(f"\ndone when (issue 24): mean {lofo / means[best]:.2f}x the best peer's (<= 0.85: "
              f"{'met' if lofo <= 0.85 * means[best] else 'not met'}); worst flight {flights[worst]} "
              f"{ratios[worst]:.2f}x its best peer (<= 1.1: {'met' if ratios[worst] <= 1.1 else 'not met'})")
    sys.stdout.flush()


# --- the auto rule's candidate families, leave one flight out (--families) ---------------------------

#: what the auto rule could compare on validation besides the refined ensemble (E, the default's
#: first choice): the single best row (S) and the best full-rank row (F: least-squares ARX on the delay
#: state, rank ny q + nu), each with every select.REFINEMENTS, the ensemble with lighter refinements
#: or of 3 or 10 delay bands (E3, E10; select.ENSEMBLE_BANDS is 5), and the single best as the grid
#: scored it (R: its own window's mean input as offset, unrefined)
FAMILIES = (("E", "offset"), ("E", "none"), ("S", "rows"), ("S", "offset"), ("S", "none"), ("F", "rows"),
            ("F", "offset"), ("F", "none"), ("R", "none"), ("E3", "rows"), ("E10", "rows"))
#: the rules weighed: (alternatives, margin): the refined ensemble unless the alternative validating
#: best does so by more than the margin (relative); ((S, rows),), 0.1 is the search's default
FAMILY_RULES = ([((), np.inf)] + [((a,), m) for a in FAMILIES for m in (0.3, 0.1, 0.0)]
                + [((("S", "rows"), a), m) for a in FAMILIES[3:] for m in (0.3, 0.1, 0.0)]
                + [(FAMILIES, m) for m in (0.3, 0.1, 0.0)])


def full_rank_best(result) -> int | None:
    """The stable full-rank row (rank ny q + nu: DMDc untruncated is least-squares ARX on the delay
    state) with the lowest validation NMAE; None if the grid holds none."""
    c, spec = result.columns, result.spec
    ny, nu = len(spec.outputs), len(spec.inputs)
    rows = np.flatnonzero((c["rank"] == ny * c["delays"] + nu) & np.isfinite(c["validation_nmae"])
                          & (c["max_eigenvalue_magnitude"] < 1.0))
    return int(rows[np.argmin(c["validation_nmae"][rows])]) if len(rows) else None


def family_scores(name: str, flight, result) -> dict:
    """(validation NMAE, test NMAE) of every candidate family (FAMILIES and the default's (E, rows)) on
    one flight's search, cached under CACHE/families by the search's cache key."""
    import hashlib
    import pickle

    from payloadctl.models.search import ensemble, select

    key = hashlib.sha256(repr((SEARCH_VERSION, name, result.spec, FAMILIES)).encode()).hexdigest()[:12]
    stored = CACHE / "families" / f"{name}-{key}.pkl"
    if stored.is_file():
        return pickle.loads(stored.read_bytes())
    best = select(result, "best", allow_unstable=False)
    members = {"S": [best], "F": None if full_rank_best(result) is None else [full_rank_best(result)]}
    out = {}
    for family, refine in (("E", "rows"),) + FAMILIES:
        if family == "R":
            out[family, refine] = (float(result.columns["validation_nmae"][best]), float(result.columns["nmae_mean"][best]))
        elif family.startswith("E"):
            e = ensemble(result, [flight], refine=refine, **({"bands": int(family[1:])} if family[1:] else {}))
            out[family, refine] = (e.validation_nmae, e.test_nmae)
        elif members[family] is not None:
            e = ensemble(result, [flight], members=members[family], refine=refine)
            out[family, refine] = (e.validation_nmae, e.test_nmae)
    stored.parent.mkdir(parents=True, exist_ok=True)
    stored.write_bytes(pickle.dumps(out))
    return out


def family_pick(scores: dict, alternatives, margin: float) -> tuple:
    """The family a FAMILY_RULES rule takes on one flight's `scores`."""
    there = [a for a in alternatives if a in scores]
    if not there:
        return ("E", "rows")
    a = min(there, key=lambda k: scores[k][0])
    return a if scores[a][0] * (1.0 + margin) < scores["E", "rows"][0] else ("E", "rows")


def print_families(scores: dict, tests: dict, group: dict) -> None:
    """Each flight's test NMAE under the FAMILY_RULES rule chosen on the other flights (lowest mean test
    NMAE there, ties to the earlier rule), beside the search's default and the best peer."""
    test = lambda f, rule: scores[f][family_pick(scores[f], *rule)][1]  # noqa: E731
    default = ((("S", "rows"),), 0.1)
    names = list(scores)
    print("\ncandidate families: validation / test NMAE\n")
    keys = [("E", "rows"), *FAMILIES]
    print("| flight | " + " | ".join(f"{f} {r}" for f, r in keys) + " |")
    print("|---|" + "---|" * len(keys))
    for n in names:
        print(f"| {n} | " + " | ".join("-" if k not in scores[n] else f"{scores[n][k][0]:.4f} / {scores[n][k][1]:.4f}"
                                       for k in keys) + " |")
    peers = [m for m in PEER_NAMES if m in next(iter(tests.values()))]
    for which in ("shared", "simulated"):
        flights = [n for n in names if group[n] == which]
        if not flights:
            continue
        print(f"\nleave-one-flight-out over the candidate families, {which} flights\n")
        print("| flight | default | rule chosen without it | LOFO test NMAE | best peer | default / peer | LOFO / peer |")
        print("|---|---|---|---|---|---|---|")
        got = {}
        for n in flights:
            others = [f for f in names if f != n] or [n]
            rule = min(FAMILY_RULES, key=lambda r: np.mean([test(f, r) for f in others]))
            peer = min(tests[n][p] for p in peers)
            got[n] = (test(n, default), test(n, rule), peer)
            alternatives = ", ".join(f"{f} {r}" for f, r in rule[0]) or "ensemble only"
            print(f"| {n} | {got[n][0]:.4f} | {alternatives}, margin {rule[1]:g} | {got[n][1]:.4f} | {peer:.4f} | "
                  f"{got[n][0] / peer:.2f} | {got[n][1] / peer:.2f} |")
        means = {p: np.mean([tests[n][p] for n in flights]) for p in peers}
        best = min(means.values())
        d, lofo = (np.mean([got[n][i] for n in flights]) for i in (0, 1))
        print(f"| mean | {d:.4f} | | {lofo:.4f} | {best:.4f} | {d / best:.2f} | {lofo / best:.2f} |")
    sys.stdout.flush()


# --- the input disturbance estimated online, leave one flight out (--online-offset) ------------------

#: the online estimates weighed (models.disturbance): (past rollouts' seconds P, shrink kappa); (0, 0) is none
ONLINE_GRID = ((0.0, 0.0),) + tuple((p, g) for p in (2.0, 3.0, 6.0) for g in (0.25, 1.0 / 3.0, 0.5, 2.0 / 3.0, 1.0))


def online_scores(name: str, flight, result) -> dict:
    """Test NMAE of the search's default pick (Search.select, "auto") with each ONLINE_GRID estimate of
    its input disturbance (models.disturbance.with_online_offset; kappa 0: none), cached under CACHE/online."""
    import hashlib
    import pickle

    from payloadctl.models.disturbance import with_online_offset
    from payloadctl.models.prediction import score
    from payloadctl.models.search import Search

    key = hashlib.sha256(repr((SEARCH_VERSION, name, result.spec, ONLINE_GRID)).encode()).hexdigest()[:12]
    stored = CACHE / "online" / f"{name}-{key}.pkl"
    if stored.is_file():
        return pickle.loads(stored.read_bytes())
    model, spec = Search(result, [flight]).select().model, result.spec
    out = {(p, g): score(with_online_offset(model, flight, p, g), flight, n_rollouts=spec.rollouts,
                         horizon_seconds=spec.horizon_seconds).nmae_mean for p, g in ONLINE_GRID}
    stored.parent.mkdir(parents=True, exist_ok=True)
    stored.write_bytes(pickle.dumps(out))
    return out


def print_online(scores: dict, tests: dict, group: dict) -> None:
    """Each flight's test NMAE with the ONLINE_GRID estimate chosen on the other flights (lowest mean
    ratio of test NMAE to each flight's best peer there, the issue's measure; ties to the earlier
    setting), beside no estimate and the peers; then each setting over all flights, and the choice by
    mean test NMAE instead."""
    peers = [m for m in PEER_NAMES if m in next(iter(tests.values()))]
    names = list(scores)
    best = {n: min(tests[n][p] for p in peers) for n in names}
    label = lambda k: "none" if k[1] == 0 else f"{k[0]:g} s, {k[1]:.2f}"  # noqa: E731
    criteria = {"mean ratio to the best peer": lambda f, k: scores[f][k] / best[f],
                "mean test NMAE": lambda f, k: scores[f][k]}
    for criterion, value in criteria.items():
        for which in ("shared", "simulated"):
            flights = [n for n in names if group[n] == which]
            if not flights:
                continue
            print(f"\nonline input-disturbance estimate, leave one flight out by {criterion}, {which} flights\n")
            print("| flight | no estimate | estimate chosen without it | LOFO test NMAE | " + " | ".join(peers)
                  + " | best peer | none / peer | LOFO / peer |")
            print("|---|---|---|---|" + "---|" * (len(peers) + 3))
            got = []
            for n in flights:
                others = [f for f in names if f != n] or [n]
                k = min(ONLINE_GRID, key=lambda k: np.mean([value(f, k) for f in others]))
                got.append((scores[n][ONLINE_GRID[0]], scores[n][k]))
                print(f"| {n} | {got[-1][0]:.4f} | {label(k)} | {got[-1][1]:.4f} | "
                      + " | ".join(f"{tests[n][p]:.4f}" for p in peers)
                      + f" | {best[n]:.4f} | {got[-1][0] / best[n]:.2f} | {got[-1][1] / best[n]:.2f} |")
            means = {p: np.mean([tests[n][p] for n in flights]) for p in peers}
            peer = min(means.values())
            none, lofo = (np.mean([g[i] for g in got]) for i in (0, 1))
            worst = max(g[1] / best[n] for g, n in zip(got, flights))
            print(f"| mean | {none:.4f} | | {lofo:.4f} | " + " | ".join(f"{means[p]:.4f}" for p in peers)
                  + f" | {peer:.4f} | {none / peer:.2f} | {lofo / peer:.2f} |")
            print(f"\ndone when (issue 24): mean {lofo / peer:.2f}x the best peer's (<= 0.85: "
                  f"{'met' if lofo <= 0.85 * peer else 'not met'}); worst flight {worst:.2f}x its best peer, "
                  f"{sum(g[1] / best[n] > 1.1 for g, n in zip(got, flights))} of {len(flights)} above 1.1x")
    print("\nonline estimate settings over every flight: mean test NMAE, mean and worst ratio to the best peer, flights above 1.1x\n")
    print("| setting | mean test NMAE | mean ratio | worst ratio | above 1.1x |")
    print("|---|---|---|---|---|")
    for k in ONLINE_GRID:
        r = [scores[n][k] / best[n] for n in names]
        print(f"| {label(k)} | {np.mean([scores[n][k] for n in names]):.4f} | {np.mean(r):.3f} | {max(r):.2f} | "
              f"{sum(x > 1.1 for x in r)} |")
    sys.stdout.flush()


# --- simulated windy flights ---------------------------------------------------------------------

#: simulated flights (240 s, random steps): name -> `payloadctl simulate` options; varied payload,
#: cable (single 0.5-2 m, double) and mean wind 0.5-6 m/s (gusts 30 % of it), a gust seed each
SIMULATED = (
    ("sim-l0.5-mp0.2-w0.5", {"payload": "single", "length": 0.5, "mass": 0.2, "wind": 0.5, "seed": 11}),
    ("sim-l1.0-mp0.1-w1", {"payload": "single", "length": 1.0, "mass": 0.1, "wind": 1.0, "seed": 12}),
    ("sim-l2.0-mp0.3-w0.5", {"payload": "single", "length": 2.0, "mass": 0.3, "wind": 0.5, "seed": 13}),
    ("sim-l1.0-mp0.2-w6", {"payload": "single", "length": 1.0, "mass": 0.2, "wind": 6.0, "seed": 14}),
    ("sim-dp-l1.0-0.6-w2", {"payload": "double", "length": 1.0, "length2": 0.6, "mass": 0.2, "mass2": 0.1,
                            "wind": 2.0, "seed": 15}),
    ("sim-l1.5-mp0.25-w3-45deg", {"payload": "single", "length": 1.5, "mass": 0.25, "wind": 3.0,
                                  "wind-direction": 45.0, "seed": 16}),
    ("sim-dp-l0.5-0.62-w0.5", {"payload": "double", "length": 0.5, "length2": 0.62, "mass": 0.2, "mass2": 0.1,
                               "wind": 0.5, "seed": 17}),
    ("sim-l2.0-mp0.2-w4", {"payload": "single", "length": 2.0, "mass": 0.2, "wind": 4.0, "seed": 18}),
    ("sim-l0.5-mp0.3-w5-45deg", {"payload": "single", "length": 0.5, "mass": 0.3, "wind": 5.0,
                                 "wind-direction": 45.0, "seed": 19}),
)
SIM_SECONDS = 240
#: where the simulated tables are kept between runs (never in the repository)
CACHE = Path(os.environ.get("PAYLOADCTL_BENCH_CACHE", Path(tempfile.gettempdir()) / "payloadctl-bench-identification"))


def simulated_flight(name: str, options: dict):
    """`simulate` (SIM_SECONDS, `options`), `ingest --profile examples/honeybee.toml`, `smooth` with
    its defaults; the smoothed table cached under CACHE by the options (same options, same bytes)."""
    import hashlib
    import json
    import subprocess

    from payloadctl.store.flight import read_flight

    key = hashlib.sha256(json.dumps([SIM_SECONDS, options], sort_keys=True).encode()).hexdigest()[:12]
    f = CACHE / f"{name}-{key}"
    table = f / "s.parquet"
    if not table.is_file():
        f.mkdir(parents=True, exist_ok=True)

        def cli(*args):
            subprocess.run([sys.executable, "-m", "payloadctl", *map(str, args)], check=True, capture_output=True,
                           env={**os.environ, "PYTHONPATH": str(ROOT)})

        flags = [x for k, v in options.items() for x in (f"--{k}", v)]
        cli("simulate", "-o", f / "sim.ulg", "--duration", SIM_SECONDS, *flags)
        cli("ingest", f / "sim.ulg", "--profile", ROOT / "examples" / "honeybee.toml", "-o", f / "t.parquet")
        cli("smooth", f / "t.parquet", "-o", f / "s.tmp.parquet")
        (f / "s.tmp.parquet").replace(table)
    return read_flight(table)


if __name__ == "__main__":
    main()
