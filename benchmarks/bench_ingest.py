"""Benchmark `payloadctl ingest` on PX4 ULogs: wall time and peak memory, beside pyulog's own
parse of the same topics in the same run.

    python benchmarks/bench_ingest.py [--synthetic-seconds 2400] [--keep DIR]

Logs: the 4 MB real Honeybee ULog (../shared/real-flights/noload-w0.5, skipped where absent)
and a synthetic ~100 MB ULog written by `payloadctl simulate` (skipped if simulate is
missing). Each measurement runs in a fresh child process that reports its own wall time and
peak resident memory (resource.getrusage ru_maxrss). Targets: ingest within 1.5x of pyulog's
parse of the same topics; under 1 GB peak for the 100 MB log.
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import tempfile
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
REAL = ROOT.parent / "shared" / "real-flights" / "noload-w0.5" / "log_120_2021-8-20-09-13-54.ulg"
PROFILE = ROOT / "examples" / "honeybee.toml"

CHILD = r"""
import json, resource, sys, time
kind, path, profile_path, out = sys.argv[1:5]
t0 = time.perf_counter()
if kind == "pyulog":
    from payloadctl.logs.px4 import topics_needed
    from payloadctl.logs.raw import GROUPS
    from payloadctl.store.profile import read_profile
    from pyulog import ULog
    names = topics_needed(GROUPS, read_profile(profile_path), False)
    t0 = time.perf_counter()  # the parse alone
    ULog(path, names)
else:
    from payloadctl.logs import read_log
    from payloadctl.store.flight import write_flight
    from payloadctl.store.profile import read_profile
    profile = read_profile(profile_path)
    t0 = time.perf_counter()  # read, extract, resample, compose, write
    write_flight(out, read_log(path, profile))
wall = time.perf_counter() - t0
print(json.dumps({"wall_s": wall, "peak_mb": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024}))
"""


def child(kind: str, log: Path, out: Path) -> dict:
    proc = subprocess.run([sys.executable, "-c", CHILD, kind, str(log), str(PROFILE), str(out)], capture_output=True, text=True)
    if proc.returncode:
        raise SystemExit(f"{kind} on {log} failed:\n{proc.stderr}")
    return json.loads(proc.stdout.strip().splitlines()[-1])


def cli_wall(log: Path, out: Path) -> float:
    import time

    t0 = time.perf_counter()
    subprocess.run([sys.executable, "-m", "payloadctl", "ingest", str(log), "--profile", str(PROFILE), "-o", str(out)], check=True, capture_output=True)
    return time.perf_counter() - t0


def synthetic(folder: Path, seconds: float) -> Path | None:
    path = folder / f"synthetic-{int(seconds)}s.ulg"
    if path.is_file():
        return path
    proc = subprocess.run(
        [sys.executable, "-m", "payloadctl", "simulate", "--duration", str(seconds), "--seed", "7", "--payload", "single", "-o", str(path)],
        capture_output=True, text=True,
    )
    if proc.returncode:
        print(f"synthetic log skipped: payloadctl simulate failed ({proc.stderr.strip().splitlines()[-1] if proc.stderr.strip() else proc.returncode})")
        return None
    return path


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--synthetic-seconds", type=float, default=2400.0, help="simulated flight length [s] (2400 s is about 100 MB)")
    ap.add_argument("--keep", type=Path, help="folder to keep (and reuse) the synthetic log in")
    ap.add_argument("--repeat", type=int, default=2, help="runs per measurement; the fastest is reported")
    args = ap.parse_args()
    work = args.keep or Path(tempfile.mkdtemp(prefix="bench_ingest_"))
    work.mkdir(parents=True, exist_ok=True)
    logs = []
    if REAL.is_file():
        logs.append(("real noload-w0.5", REAL))
    else:
        print(f"real log skipped: {REAL} is absent")
    syn = synthetic(work, args.synthetic_seconds)
    if syn is not None:
        logs.append(("synthetic (payloadctl simulate)", syn))
    print(f"{'log':<34} {'MB':>7} {'pyulog s':>9} {'ingest s':>9} {'ratio':>6} {'pyulog MB':>10} {'ingest MB':>10} {'CLI s':>7}")
    for label, log in logs:
        out = work / "out.parquet"
        py = min((child("pyulog", log, out) for _ in range(args.repeat)), key=lambda r: r["wall_s"])
        ing = min((child("ingest", log, out) for _ in range(args.repeat)), key=lambda r: r["wall_s"])
        cli = cli_wall(log, out)
        size = log.stat().st_size / 1e6
        print(
            f"{label:<34} {size:7.1f} {py['wall_s']:9.2f} {ing['wall_s']:9.2f} {ing['wall_s'] / py['wall_s']:6.2f} "
            f"{py['peak_mb']:10.0f} {ing['peak_mb']:10.0f} {cli:7.2f}"
        )
    print("targets: ratio <= 1.5 (ingest vs pyulog parse of the same topics); ingest peak < 1024 MB on the 100 MB log")


if __name__ == "__main__":
    main()
