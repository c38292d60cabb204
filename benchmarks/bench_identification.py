"""payloadctl's default (honest) pick against standard identification methods (issue 13).

Every method is scored with payloadctl's own rollouts (models.rollout) and NMAE (models.metrics) on
the same smoothed tables and the same honest split: hyperparameters chosen on the validation folds
inside the training span (models.protocol.validation_folds, the folds `payloadctl search` uses),
the choice refitted on the training length it was validated for and scored once on the 50 s test
window. The test window is read only for that final score.

- payloadctl: `search`'s default pick (Search.select's "auto": models.search.default_selection, the
  single best validated combination where the folds fit every training length at full length, else
  the ensemble of models.search.ensemble; either with its input offset and output rows refined on its
  training data, refinement.offset_correction and refinement.rows_refinement), and
  its single best combination on validation (`--select best`, the mean training input as offset);
- ARX: least squares y_{k+1} = sum_i A_i y_{k-i} + sum_j B_j u_{k-j} (numpy), na output and nb input lags;
- PyDMD DMDc (pip install pydmd): on the delay-embedded state, operator U Atilde U^T and B rolled out
  from each test state;
- N4SID (pip install nfoursid): the initial state of each rollout from the preceding samples (least
  squares through the observability matrix), then simulated;
- oracle: payloadctl's best single combination on the test window (`--select-on test`, optimistic).

Every method may pick a marginally unstable model (largest eigenvalue magnitude below 1.003), as the
ensemble may. Prints one Markdown table per flight and the mean. Peers not installed are skipped
(`pip install '.[bench]'`). With --sim-seeds, also simulated 240 s flights (`payloadctl simulate`,
single pendulum of 0.5, 1 and 2 m, double of 0.5 m, per seed): payloadctl's default pick, `--select
best` and the grid's best on the test window.

    python benchmarks/bench_identification.py [--flights NAME,...] [--sim-seeds 3,4]
"""

from __future__ import annotations

import argparse
import os
import sys
import time
import warnings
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
    df = pd.DataFrame(np.hstack([y, u]), columns=[f"y{i}" for i in range(ny)] + [f"u{i}" for i in range(nu)])
    sid = NFourSID(df, output_columns=[f"y{i}" for i in range(ny)], input_columns=[f"u{i}" for i in range(nu)],
                   num_block_rows=rows)
    sid.subspace_identification()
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

    def simulate(starts):
        out = np.empty((len(starts), split.horizon, ny))
        for r, s in enumerate(starts):
            t0 = s - past + 1
            free = np.zeros((past, ny))
            x = np.zeros(n)
            for j in range(past):  # the input-driven part from x = 0
                free[j] = C @ x + D @ uc[t0 + j]
                x = A @ x + B @ uc[t0 + j]
            x0 = np.linalg.lstsq(O, (split.y[t0:s + 1] - free).reshape(-1), rcond=None)[0]
            x = x0
            for j in range(past - 1):
                x = A @ x + B @ uc[t0 + j]
            for k in range(split.horizon):  # x is the state at s + k
                out[r, k] = C @ x + D @ uc[s + k]
                x = A @ x + B @ uc[s + k]
        return out

    return _nmae(split, w, rollouts, simulate, past)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--flights", default=",".join(DEFAULT))
    parser.add_argument("--sim-seeds", default="", help="comma-separated simulator seeds (none by default)")
    args = parser.parse_args()
    if args.sim_seeds:
        simulated([int(s) for s in args.sim_seeds.split(",")])
    warnings.filterwarnings("ignore", module="pydmd")  # its condition-number warning on every delay-embedded fit
    if not FLIGHTS.is_dir():
        print(f"skipped: {FLIGHTS} is absent (../shared is not beside this clone)")
        return
    from payloadctl.logs import read_log
    from payloadctl.models.fitting import AXES
    from payloadctl.models.search import RankRange, Search, SearchSpec, run, select, warm_up
    from payloadctl.numerics import single_threaded_blas
    from payloadctl.smoothing import smooth_flight

    peers = {"ARX": (arx_fit, arx_evaluate, ARX_LAGS, None)}
    for name, module, fns, grid in (("PyDMD DMDc", "pydmd", (dmd_fit, dmd_evaluate), DMD_GRID),
                                    ("N4SID", "nfoursid", (n4sid_fit, n4sid_evaluate), N4SID_GRID)):
        try:
            __import__(module)
            peers[name] = (*fns, grid, None)
        except ImportError:
            print(f"{name}: skipped ({module} is not installed: pip install '.[bench]')")
    warm_up("dmdc")
    table, candidates, rho = {}, {}, {}
    for name in args.flights.split(","):
        csv = FLIGHTS / name / "processed.csv"
        if not csv.is_file():
            print(f"{name}: skipped (no processed.csv)")
            continue
        flight = smooth_flight(read_log(csv, fmt="thesis-csv"), "loess", 20, "gaussian", 6)
        outputs, inputs = AXES["ne" if name.endswith("-xy") else "n"]
        spec = SearchSpec("dmdc", tuple(range(2, 61)), RankRange(2, 60), (30.0, 60.0, 90.0, 120.0), tuple(outputs),
                          tuple(inputs))
        t0 = time.perf_counter()
        result = run([flight], [name], spec)
        best, oracle = select(result, "best", allow_unstable=False), select(result, "best", on="test")
        pick_ = Search(result, [flight]).select()  # the search's default, "auto"
        seconds = time.perf_counter() - t0
        c, rule = result.columns, pick_.how
        rows = {"payloadctl default": (pick_.summary["validation_nmae"], pick_.summary["test_nmae"],
                                       f"{rule}: {len(pick_.rows)} member(s), q <= {pick_.model.delays}, offset and rows refined"),
                "payloadctl --select best": (c["validation_nmae"][best], c["nmae_mean"][best],
                                             f"q {c['delays'][best]}, p {c['rank'][best]}, {c['train_seconds'][best]:g} s")}
        candidates[name] = candidate_scores(result, flight, best)
        rho[name] = validation_rank_correlation(result)
        split = Split(flight, spec, result.lengths)
        with single_threaded_blas():
            for peer, (fit, evaluate, grid, _) in peers.items():
                v, t, h = pick(split, grid, lambda w, hh: fit(split, w, hh), lambda m, w, r: evaluate(split, m, w, r))
                rows[peer] = (v, t, "-" if h is None else f"{h[1]}, {h[0] * flight.ts:.4g} s")
        rows["oracle (--select-on test)"] = (np.nan, c["nmae_mean"][oracle],
                                             f"q {c['delays'][oracle]}, p {c['rank'][oracle]}, {c['train_seconds'][oracle]:g} s")
        table[name] = rows
        print(f"\n{name} (search + {rule} {seconds:.1f} s)\n")
        print("| method | validation NMAE | test NMAE | pick |")
        print("|---|---|---|---|")
        for method, (v, t, h) in rows.items():
            print(f"| {method} | {v:.4f} | {t:.4f} | {h} |")
        print(f"\nauto candidates: {candidates[name]}; validation-test Spearman rho {rho[name][0]:.3f}")
        sys.stdout.flush()
    if table:
        print("\nmean test NMAE over the flights above\n")
        print("| method | " + " | ".join(table) + " | mean |")
        print("|---|" + "---|" * (len(table) + 1))
        for method in next(iter(table.values())):
            values = [table[f][method][1] for f in table]
            print(f"| {method} | " + " | ".join(f"{v:.4f}" for v in values) + f" | {np.mean(values):.4f} |")
        print_rank_correlation(rho)
        print_leave_one_flight_out(candidates, {f: {m: r[1] for m, r in rows.items()} for f, rows in table.items()})


# --- the auto rule, leave one flight out ----------------------------------------------------------

# Margins of the auto rule on short records: the ensemble unless its validation NMAE exceeds the single
# best's by more than the margin (relative); inf is the rule by lengths alone (always the ensemble).
MARGINS = (np.inf, 0.5, 0.3, 0.2, 0.1, 0.05, 0.0)


def candidate_scores(result, flight, best) -> dict:
    """What the auto rule could pick on `flight`: the ensemble and the single best (both refined, as
    Search.select fits them), each with its validation NMAE, spread and test NMAE, and whether the folds
    cover every training length (then the rule takes the single best whatever the margin)."""
    from payloadctl.models.search import ensemble
    from payloadctl.models.search.select import folds_cover_lengths

    out = {"covered": folds_cover_lengths([flight], result.spec, result.lengths)}
    for key, members in (("ensemble", None), ("best", [best])):
        e = ensemble(result, [flight], members=members)
        out[key] = (e.validation_nmae, e.validation_spread, e.test_nmae, len(e.rows))
    return out


def rule_pick(c: dict, margin: float) -> str:
    """The auto rule with `margin` on one flight's candidates: "best" or "ensemble"."""
    if c["covered"]:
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


def print_leave_one_flight_out(candidates: dict, tests: dict) -> None:
    """Each flight scored by the auto rule whose margin was chosen on the other flights only (lowest
    mean test NMAE there; ties to the earlier margin in MARGINS), beside the old rule and the peers."""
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
    print("\nleave-one-flight-out: test NMAE, margin chosen on the other flights\n")
    peers = [m for m in next(iter(tests.values())) if not m.startswith("payloadctl") and not m.startswith("oracle")]
    print("| flight | margin (chosen without it) | new rule | old rule (lengths alone) | " + " | ".join(peers) + " |")
    print("|---|---|---|---|" + "---|" * len(peers))
    new, old = [], []
    for name in names:
        others = [f for f in names if f != name] or [name]
        margin = min(MARGINS, key=lambda m: np.mean([test(f, m) for f in others]))
        new.append(test(name, margin))
        old.append(test(name, np.inf))
        print(f"| {name} | {margin:g} ({rule_pick(candidates[name], margin)}) | {new[-1]:.4f} | {old[-1]:.4f} | "
              + " | ".join(f"{tests[name][p]:.4f}" for p in peers) + " |")
    print(f"| mean | | {np.mean(new):.4f} | {np.mean(old):.4f} | "
          + " | ".join(f"{np.mean([tests[n][p] for n in names]):.4f}" for p in peers) + " |")
    sys.stdout.flush()


def simulated(seeds: list[int]) -> None:
    """The sim table: per simulated 240 s flight, the default pick's test NMAE, --select best's, the
    grid's best on the test window and the default's ratio to it (issue 13: within 10 %)."""
    import subprocess
    import tempfile

    from payloadctl.models.search import RankRange, Search, SearchSpec, run, select, warm_up
    from payloadctl.store.flight import read_flight

    def cli(*args):
        subprocess.run([sys.executable, "-m", "payloadctl", *map(str, args)], check=True, capture_output=True,
                       env={**os.environ, "PYTHONPATH": str(ROOT)})

    def simulated_flight(seed, payload, length, folder):
        """`simulate` (240 s), `ingest --profile examples/honeybee.toml`, `smooth` with its defaults."""
        f = Path(folder)
        cli("simulate", "-o", f / "sim.ulg", "--duration", 240, "--seed", seed, "--payload", payload, "--length", length)
        cli("ingest", f / "sim.ulg", "--profile", ROOT / "examples" / "honeybee.toml", "-o", f / "t.parquet")
        cli("smooth", f / "t.parquet", "-o", f / "s.parquet")
        return read_flight(f / "s.parquet")

    warm_up("dmdc")
    print("\n| simulated flight | default pick | test NMAE | --select best | grid best (test) | default / grid |")
    print("|---|---|---|---|---|---|")
    for seed in seeds:
        for payload, length in (("single", 0.5), ("single", 1.0), ("single", 2.0), ("double", 0.5)):
            with tempfile.TemporaryDirectory() as folder:
                flight = simulated_flight(seed, payload, length, folder)
            spec = SearchSpec("dmdc", tuple(range(2, 61)), RankRange(2, 60), (30.0, 60.0, 90.0, 120.0), ("vn", "swing_n"),
                              ("an_sp",))
            result = run([flight], ["sim"], spec)
            c = result.columns
            best, oracle = select(result, "best"), select(result, "best", on="test")
            pick_ = Search(result, [flight]).select()  # the search's default, "auto"
            rule, test = pick_.how, pick_.summary["test_nmae"]
            print(f"| seed {seed}, {payload} {length:g} m | {rule} | {test:.4f} | {c['nmae_mean'][best]:.4f} | "
                  f"{c['nmae_mean'][oracle]:.4f} | {test / c['nmae_mean'][oracle]:.2f} |")
            sys.stdout.flush()


if __name__ == "__main__":
    main()
