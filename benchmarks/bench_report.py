"""Benchmark of `payloadctl report` (issue 22), in one run:

1. The bundled example's report (examples/flight-l1.0-mp0.2.ulg with fixtures/noload.ulg, every
   stage at its defaults, the default -j: this machine's cores) with numba's cache warm (goal: at
   most 30 s on a 2-core machine), and once more with an empty numba cache (cold: NUMBA_CACHE_DIR
   in a fresh folder).
2. The seven shared real flights (the five processed.csv, detected as thesis-csv, log_124's ULog and
   the no-load ULog itself, against the no-load ULog), where ../shared/real-flights is present:
   with -j 1 (one process, one stage after another) and with -j 2 in the same run (goal: -j 2 at
   most 0.6 of -j 1); and, for comparison, the seven run singly one after another with -j 2 (each
   flight's closed-loop stages in a 2-worker stage pool).
3. With --fleet: seven simulated 200 s flights (payloads 0.1-0.3 kg on 0.5-1.5 m cables, seeds
   1-7) with -j 1 and -j 2; then the first once more through a profile without a swing sensor.

Every timing is printed with the load average over it (`os.getloadavg`) and `uptime` at the
start and end: the machine may be shared.

    python benchmarks/bench_report.py [--no-cold] [--no-real] [--fleet] [--no-example] [--keep DIR]
"""

from __future__ import annotations

import argparse
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
PROFILE = ROOT / "examples" / "honeybee.toml"
NOLOAD = ROOT / "fixtures" / "noload.ulg"
#: (cable length [m], payload mass [kg], seed) of the fleet's flights
FLEET = [(0.5, 0.2, 1), (0.75, 0.1, 2), (1.0, 0.2, 3), (1.25, 0.3, 4), (1.5, 0.2, 5), (1.0, 0.3, 6), (0.8, 0.15, 7)]


REAL = ROOT.parent / "shared" / "real-flights"


def payloadctl(*args, env=None, check=True) -> float:
    """Seconds one `payloadctl ARGS` call takes (a subprocess, as a user runs it); prints the
    1-minute load average at its start and end."""
    t0, load0 = time.perf_counter(), os.getloadavg()[0]
    proc = subprocess.run([sys.executable, "-m", "payloadctl", *map(str, args)], capture_output=True, text=True,
                          env={**os.environ, **(env or {})})
    seconds = time.perf_counter() - t0
    print(f"  payloadctl {args[0]} ... {seconds:.1f} s, load {load0:.1f} -> {os.getloadavg()[0]:.1f}", flush=True)
    if check and proc.returncode not in (0, 3):
        raise SystemExit(f"payloadctl {' '.join(map(str, args))} exited {proc.returncode}:\n{proc.stderr[-2000:]}")
    return seconds


def example(out: Path, env=None) -> float:
    return payloadctl("report", ROOT / "examples" / "flight-l1.0-mp0.2.ulg", "--profile", PROFILE, "--reference", NOLOAD,
                      "--known-mass", "0.2", "-o", out, "--json", env=env)


def fleet(work: Path) -> tuple[float, float]:
    """(-j 1 seconds, -j 2 seconds) of the seven simulated flights' report."""
    blind = work / "no-sensor.toml"
    blind.write_text(PROFILE.read_text().replace('source = "adc_report"', 'source = "none"'))
    logs = []
    for length, mass, seed in FLEET:
        log = work / f"flight-l{length}-mp{mass}-s{seed}.ulg"
        payloadctl("simulate", "--payload", "single", "--length", length, "--mass", mass, "--wind", 0.5, "--duration", 200,
                   "--seed", seed, "--log-rate", 50, "--profile", PROFILE, "-o", log)
        logs.append(log)
    serial = payloadctl("report", *logs, "--profile", PROFILE, "--reference", NOLOAD, "-o", work / "serial", "-j", 1, "--json")
    parallel = payloadctl("report", *logs, "--profile", PROFILE, "--reference", NOLOAD, "-o", work / "parallel", "-j", 2,
                          "--json")
    blind_s = payloadctl("report", logs[0], "--profile", blind, "--reference", NOLOAD, "-o", work / "no-sensor", "--json")
    print(f"first flight without a swing sensor: {blind_s:6.1f} s")
    return serial, parallel


def real_logs() -> tuple[list[Path], Path]:
    """The seven shared real flights' logs and the no-load ULog."""
    noload = next((REAL / "noload-w0.5").glob("*.ulg"))
    logs = [next(f for f in sorted((REAL / name).iterdir()) if f.name == "processed.csv" or f.suffix == ".ulg")
            for name in ("l0.5-mp0.2-w0.5", "l0.5-mp0.2-w0.5-xy", "l1.0-mp0.1-w0.5", "l1.0-mp0.2-w0.5", "dp-l1.0-0.6-w0.5",
                         "dp-l0.5-0.62-w0.5-random", "noload-w0.5")]
    return logs, noload


def real(work: Path) -> tuple[float, float, float]:
    """(-j 1 seconds, -j 2 seconds, seconds of the seven run singly with -j 2) of the seven shared real flights."""
    logs, noload = real_logs()
    common = ["--profile", PROFILE, "--reference", noload, "--json"]
    serial = payloadctl("report", *logs, *common, "-o", work / "real-j1", "-j", 1)
    parallel = payloadctl("report", *logs, *common, "-o", work / "real-j2", "-j", 2)
    singly = sum(payloadctl("report", log, *common, "-o", work / "real-singly", "-j", 2) for log in logs)
    return serial, parallel, singly


def uptime() -> str:
    return subprocess.run(["uptime"], capture_output=True, text=True).stdout.strip()


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--no-cold", action="store_true", help="skip the example with an empty numba cache")
    parser.add_argument("--no-real", action="store_true", help="skip the seven shared real flights")
    parser.add_argument("--fleet", action="store_true", help="also time seven simulated flights with -j 1 and -j 2")
    parser.add_argument("--no-example", action="store_true", help="skip the example's timings")
    parser.add_argument("--keep", type=Path, help="work in this folder and keep the reports (default: a temporary one)")
    args = parser.parse_args()
    print(f"start: {uptime()}; {len(os.sched_getaffinity(0))} cores", flush=True)
    results = []
    with tempfile.TemporaryDirectory() as tmp:
        work = args.keep or Path(tmp)
        work.mkdir(parents=True, exist_ok=True)
        if not args.no_example:
            example(work / "warm-up")
            warm = example(work / "warm")
            results.append(f"example report, default -j, numba cache warm: {warm:6.1f} s (goal 30 s)")
            print(results[-1], flush=True)
            if not args.no_cold:
                cold = example(work / "cold", env={"NUMBA_CACHE_DIR": str(work / "numba-cache")})
                results.append(f"example report, default -j, numba cache cold: {cold:6.1f} s")
                print(results[-1], flush=True)
        if not args.no_real and REAL.is_dir():
            serial, parallel, singly = real(work)
            results.append(f"seven real flights: -j 1 {serial:6.1f} s; -j 2 {parallel:6.1f} s ({parallel / serial:.2f}x, "
                           f"goal 0.6x); singly one after another with -j 2 (a stage pool each) {singly:6.1f} s "
                           f"(-j 2 is {parallel / singly:.2f}x of it)")
            print(results[-1], flush=True)
        if args.fleet:
            serial, parallel = fleet(work)
            results.append(f"seven simulated flights: -j 1 {serial:6.1f} s; -j 2 {parallel:6.1f} s ({parallel / serial:.2f}x, goal 0.6x)")
            print(results[-1], flush=True)
    print(f"end: {uptime()}")
    print("\n".join(results))


if __name__ == "__main__":
    main()
