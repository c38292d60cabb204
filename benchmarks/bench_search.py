"""Benchmark of `payloadctl search` against a straightforward refit (issue 6).

Grid: delays 2..30, rank 2..min(2q+1, 50), training 30/60/90 s on the real flight
../shared/real-flights/l1.0-mp0.2-w0.5 (processed.csv through the thesis preset, smoothed with the
default windows), honest protocol: 2676 combinations, each 10 rollouts of 666 samples (20 s).
Prints, in one run: the refit's time (payloadctl.models.fitting.identify + prediction.score per
combination), the search's compute time once compiled, the speed-up, the whole `payloadctl search`
call with a warm compile cache (default selection and --select best), and the largest relative
score difference. --before TREE times the whole calls of that checkout too, interleaved (each
checkout run from its own root; the compute row is this checkout's only).

    python benchmarks/bench_search.py [--method dmdc|havok] [--thesis-grid] [--exact-reference] [--before TREE]

--real-flights prints the closing note's table instead: for the five single- and double-pendulum
flights with a processed.csv, the best and elbow picks of DMDc and HAVOK (honest protocol, delays
2..40, rank 2..50, training 30/60/90/120 s clipped to what each flight holds).

--exact-reference also refits every combination from an extended-precision (80-bit long double)
QR and SVD and compares both the search and the double-precision refit with it (a few minutes).

--thesis-grid also times the thesis's practical grid (delays 2..120, rank 2..q, 24 training
lengths from 5 s; about 150,000 combinations) through the CLI, with its progress bar.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
FLIGHTS = Path(os.environ.get("PAYLOADCTL_SHARED", ROOT.parent / "shared")) / "real-flights"
FLIGHT = FLIGHTS / "l1.0-mp0.2-w0.5"
REAL = ("l0.5-mp0.2-w0.5", "l0.5-mp0.2-w0.5-xy", "l1.0-mp0.1-w0.5", "l1.0-mp0.2-w0.5", "dp-l1.0-0.6-w0.5")


def cli(*args, **kw):
    return subprocess.run([sys.executable, "-m", "payloadctl", *map(str, args)], check=True, capture_output=True,
                          text=True, **kw)


def _with_path(tree: str | None) -> dict:
    """The arguments that run the CLI from `tree` (a checkout's root) instead of this one: its
    PYTHONPATH, and that folder as the working directory (`python -m` puts the working directory
    before PYTHONPATH: run from another checkout's root, it would time that one). Either way Python
    may cache its bytecode, as an installed copy does (an inherited PYTHONDONTWRITEBYTECODE would
    recompile every module on every call, tens of ms that no user pays)."""
    env = {k: v for k, v in os.environ.items() if k != "PYTHONDONTWRITEBYTECODE"}
    return {"env": env} if tree is None else {"env": {**env, "PYTHONPATH": tree}, "cwd": tree}


def refit_noise(flight, method, model, cols, i) -> float:
    """How much the straightforward refit itself moves when its SVD is taken of the transpose
    (mathematically the same model): the rounding floor of any comparison."""
    from payloadctl.models import dmdc
    from payloadctl.models.fitting import identify
    from payloadctl.models.prediction import score

    original = dmdc.np.linalg.svd

    def transposed(a, full_matrices=True, **kw):
        v, s, ut = original(a.T, full_matrices=full_matrices, **kw)
        return ut.T, s, v.T

    ref = score(model, flight).nmae
    dmdc.np.linalg.svd = transposed  # the module's numpy: patch only for this one refit
    try:
        other = identify(flight, method, int(cols["delays"][i]), int(cols["rank"][i]),
                         train_samples=int(cols["train_samples"][i]))
    finally:
        dmdc.np.linalg.svd = original
    return float(np.max(np.abs(score(other, flight).nmae - ref) / ref))


def _householder_r(a: np.ndarray) -> np.ndarray:
    """R of the QR factorisation of a (m >= n), in long double."""
    a = a.astype(np.longdouble)
    m, n = a.shape
    for j in range(n):
        x = a[j:, j]
        norm = np.sqrt(np.sum(x * x))
        if norm == 0:
            continue
        v = x.copy()
        v[0] += norm if x[0] >= 0 else -norm
        a[j:, j:] -= np.outer(v, (2 / np.sum(v * v)) * (v @ a[j:, j:]))
    return np.triu(a[:n])


def _jacobi_svd(r: np.ndarray):
    """(U, s descending, V) of a square matrix by one-sided Jacobi rotations, in long double."""
    a, n = r.astype(np.longdouble), r.shape[1]
    v = np.eye(n, dtype=np.longdouble)
    for _ in range(60):
        rotated = False
        for i in range(n - 1):
            for j in range(i + 1, n):
                aii, ajj, aij = a[:, i] @ a[:, i], a[:, j] @ a[:, j], a[:, i] @ a[:, j]
                if abs(aij) <= 1e-18 * np.sqrt(aii * ajj):  # ten times long double epsilon
                    continue
                rotated = True
                zeta = (ajj - aii) / (2 * aij)
                t = (1 if zeta >= 0 else -1) / (abs(zeta) + np.sqrt(1 + zeta * zeta))
                c = 1 / np.sqrt(1 + t * t)
                for m in (a, v):
                    mi = m[:, i].copy()
                    m[:, i] = c * mi - c * t * m[:, j]
                    m[:, j] = c * t * mi + c * m[:, j]
        if not rotated:
            break
    s = np.sqrt(np.sum(a * a, axis=0))
    order = np.argsort(-s.astype(float))
    return a[:, order] / s[order], s[order], v[:, order]


def exact_reference(flight, cols, searched: np.ndarray, refitted: np.ndarray) -> None:
    """Score every DMDc combination from an extended-precision fit (G rounded to double once, rolled
    out as the refit does) and print how far the search and the double refit are from it."""
    from payloadctl.models import dmdc, fitting, prediction

    factors, original = {}, dmdc.fit_dmdc

    def extended_fit(y, u, delays, rank):
        y, u = dmdc.check_data(y, u, delays, rank)
        n, ny = y.shape
        regressors = np.hstack([dmdc.delay_embedding(y[:-1], delays), u[delays - 1:n - 1]])
        c = regressors.shape[1]
        if (delays, n) not in factors:
            r = _householder_r(np.hstack([regressors, y[delays:]]))
            factors[delays, n] = (*_jacobi_svd(r[:c, :c]), r[:c, c:])
        u_r, s, v_r, z = factors[delays, n]
        g = (((z.T @ u_r[:, :rank]) / s[:rank]) @ v_r[:, :rank].T).astype(float)
        return (*dmdc.delay_shift(g[:, :ny * delays], g[:, ny * delays:], delays), s.astype(float))

    dmdc.fit_dmdc = extended_fit
    try:
        exact = np.array([prediction.score(fitting.identify(flight, "dmdc", int(cols["delays"][i]), int(cols["rank"][i]),
                                                             train_samples=int(cols["train_samples"][i])), flight).nmae
                          for i in range(len(cols["delays"]))])
    finally:
        dmdc.fit_dmdc = original
    for name, scores in (("search", searched), ("double-precision refit", refitted)):
        print(f"{name} vs the extended-precision refit: {_relative(scores, exact)}")


def _relative(scores: np.ndarray, reference: np.ndarray) -> str:
    """Largest relative differences of per-state NMAE (rows x states) and of mean NMAE."""
    per_state = np.max(np.abs(scores - reference) / np.abs(reference), axis=1)
    mean = np.abs(scores.mean(axis=1) - reference.mean(axis=1)) / reference.mean(axis=1)
    return (f"per state max {per_state.max():.2e} ({np.sum(per_state > 1e-9)} of {len(mean)} rows above 1e-9), "
            f"mean NMAE max {mean.max():.2e} ({np.sum(mean > 1e-9)} above 1e-9)")


def real_flight_table(work: Path) -> None:
    """Best and elbow picks per real flight and method (honest protocol), as Markdown."""
    for name in REAL:
        raw, table = work / f"{name}.raw.parquet", work / f"{name}.parquet"
        cli("ingest", FLIGHTS / name / "processed.csv", "--format", "thesis-csv", "-o", raw)
        cli("smooth", raw, "-o", table)
        axes = "ne" if name.endswith("-xy") else "n"
        print(f"\n{name} (--axes {axes})\n")
        print("| method | pick | delays q | rank p | train [s] | mean NMAE | model dim. | max abs eig. |")
        print("|---|---|---|---|---|---|---|---|")
        for method in ("dmdc", "havok"):
            d = json.loads(cli("search", table, "--method", method, "--axes", axes, "--delays", "2:40", "--rank", "2:50",
                               "--train-seconds", "30,60,90,120", "-o", work / f"{name}-{method}.parquet", "--json").stdout)
            for how in ("best", "elbow"):
                p = d[how]
                print(f"| {method} | {how} | {p['delays']} | {p['rank']} | {p['train_seconds']:g} | {p['nmae_mean']:.4f} | "
                      f"{p['model_dimension']} | {p['max_eigenvalue_magnitude']:.4f} |")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--method", default="dmdc", choices=["dmdc", "havok"])
    parser.add_argument("--thesis-grid", action="store_true")
    parser.add_argument("--real-flights", action="store_true", help="print the real-flight table instead")
    parser.add_argument("--exact-reference", action="store_true", help="compare with an extended-precision refit")
    parser.add_argument("--skip-refit", action="store_true", help="skip the (20-25 s) straightforward refit")
    parser.add_argument("--before", metavar="TREE", help="also time the whole calls of another checkout (e.g. "
                        "`git worktree add /tmp/before main`), interleaved with this one's: the before/after rows")
    args = parser.parse_args()
    if not (FLIGHT / "processed.csv").is_file():
        print(f"skipped: {FLIGHT} is absent (../shared is not beside this clone)")
        return

    from payloadctl.models.fitting import identify
    from payloadctl.models.prediction import score
    from payloadctl.models.protocol import samples_for
    from payloadctl.models.search import RankRange, SearchSpec, run, warm_up
    from payloadctl.store.flight import read_flight

    work = Path(tempfile.mkdtemp(prefix="bench_search."))
    if args.real_flights:
        real_flight_table(work)
        return
    raw, table = work / "raw.parquet", work / "flight.parquet"
    cli("ingest", FLIGHT / "processed.csv", "--format", "thesis-csv", "-o", raw)
    cli("smooth", raw, "-o", table)
    flight = read_flight(table)

    spec = SearchSpec(args.method, tuple(range(2, 31)), RankRange(2, 50), (30.0, 60.0, 90.0), ("vn", "swing_n"),
                      ("an_sp",))
    compile_s = warm_up()
    run([flight], ["f"], spec)  # first call: page in everything
    best = np.inf
    for _ in range(10):
        t0 = time.perf_counter()
        result = run([flight], ["f"], spec)
        best = min(best, time.perf_counter() - t0)
    cols = result.columns
    n = len(cols["delays"])
    print(f"grid: delays 2..30, rank 2..min(2q+1, 50), training 30/60/90 s, {args.method}: {n} combinations, "
          f"10 rollouts x {samples_for(20.0, flight.ts)} samples")
    print(f"search compute (compiled, best of 10):  {best:8.3f} s   (kernel load/compile {compile_s:.2f} s)")

    if not args.skip_refit:
        t0 = time.perf_counter()
        diffs, radius_diffs, flips, worst_at, refitted = [], [], 0, None, []
        for i in range(n):
            model = identify(flight, args.method, int(cols["delays"][i]), int(cols["rank"][i]),
                             train_samples=int(cols["train_samples"][i]))
            ref = score(model, flight)
            refitted.append(ref.nmae)
            mine = np.array([cols["nmae_vn"][i], cols["nmae_swing_n"][i]])
            d = float(np.max(np.abs(mine - ref.nmae) / np.abs(ref.nmae)))
            lapack = model.eigenvalue_magnitudes[0]
            radius_diffs.append(abs(cols["max_eigenvalue_magnitude"][i] - lapack) / lapack)
            flips += bool(cols["stable"][i]) != bool(lapack < 1.0)
            if not diffs or d > max(diffs):
                worst_at = (i, model)
            diffs.append(d)
        refit = time.perf_counter() - t0
        diffs, radius_diffs = np.array(diffs), np.array(radius_diffs)
        print(f"straightforward refit (identify+score): {refit:8.3f} s   speed-up {refit / best:7.0f}x")
        i, model = worst_at
        s = model.singular_values
        print(f"relative score difference: max {diffs.max():.2e} (q = {cols['delays'][i]}, p = {cols['rank'][i]}, "
              f"{cols['train_seconds'][i]:g} s, s_1/s_p = {s[0] / s[model.rank - 1]:.1e}), median {np.median(diffs):.1e}, "
              f"{np.sum(diffs > 1e-9)} of {n} above 1e-9")
        print(f"  as rows: {_relative(np.column_stack([cols['nmae_vn'], cols['nmae_swing_n']]), np.array(refitted))}")
        print(f"  the refit's own rounding noise there: {refit_noise(flight, args.method, model, cols, i):.2e} "
              f"(same refit with the SVD of Omega^T instead of Omega)")
        print(f"largest eigenvalue magnitude vs LAPACK on the refit: max relative difference {radius_diffs.max():.1e}, "
              f"median {np.median(radius_diffs):.1e}; stable flag differs on {flips} of {n}")
        if args.exact_reference and args.method == "dmdc":
            exact_reference(flight, cols, np.column_stack([cols["nmae_vn"], cols["nmae_swing_n"]]), np.array(refitted))

    out = work / "search.parquet"
    cmd = ["search", table, "--method", args.method, "--delays", "2:30", "--rank", "2:50",
           "--train-seconds", "30,60,90", "-o", out, "--json"]
    trees = {"": None} if args.before is None else {"before ": str(Path(args.before).resolve()), "after ": str(ROOT)}
    for select in ("", "best"):
        extra = ["--select", select] if select else []
        timed, walls = {}, {label: [] for label in trees}
        for tree in trees.values():
            cli(*cmd, *extra, **_with_path(tree))  # warm the compile cache
        for _ in range(5):  # interleaved, so that both trees see the same machine
            for label, tree in trees.items():
                t0 = time.perf_counter()
                summary = json.loads(cli(*cmd, *extra, **_with_path(tree)).stdout)
                walls[label].append(time.perf_counter() - t0)
                if walls[label][-1] <= min(walls[label]):
                    timed[label] = summary
        for label, summary in timed.items():
            print(f"{label}whole `payloadctl search{' --select ' + select if select else ''}` call (warm caches, 5 runs): "
                  f"best {min(walls[label]):6.3f} s, median {np.median(walls[label]):6.3f} s   (reported compute "
                  f"{summary['seconds']:.3f} s, compile/load {summary['compile_seconds']:.3f} s)")

    if args.thesis_grid:
        lengths = ",".join(str(5 * k) for k in range(1, 25))
        t0 = time.perf_counter()
        proc = subprocess.run([sys.executable, "-m", "payloadctl", "search", table, "--method", args.method,
                               "--delays", "2:120", "--rank", "2:q", "--train-seconds", lengths, "--protocol", "thesis",
                               "-o", work / "thesis-grid.parquet", "--json"], stdout=subprocess.PIPE, text=True, check=True)
        summary = json.loads(proc.stdout)
        print(f"thesis grid (delays 2..120, rank 2..q, 24 lengths 5..120 s, thesis protocol): "
              f"{summary['combinations']} combinations in {time.perf_counter() - t0:.1f} s")


if __name__ == "__main__":
    main()
