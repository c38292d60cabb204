"""Closed-loop table: MPC (identified from a simulated training flight) vs PID alone.

For each payload (single pendulum l = 0.5, 1, 2 m; the double pendulum l1 = 0.5, l2 = 0.6 m)
the full pipeline runs as a user would, through the CLI: simulate a 300 s training flight
(random steps, thesis Table 4.1, the simulator's default sensor noise: swing 0.3 deg std
band-limited to 5 Hz, velocity 0.01 m/s), ingest the ULog, smooth (thesis defaults), search
DMDc hyperparameters (best mean NMAE), export-mpc with the defaults, then fly a different
schedule (north steps of 2-3 m/s) with `simulate --controller --compare-pid --json`, and
checks issue 7's targets (swing RMS and peak <= 0.5 x PID's on every link, rise <= 1.4 x PID's).

    python benchmarks/bench_closed_loop.py [--export "--swing-limit 11 --weights swing_rate=3"] [--keep DIR]
"""

from __future__ import annotations

import argparse
import json
import math
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
PAYLOADS = [("single l=0.5", ["--length", "0.5"]), ("single l=1", ["--length", "1.0"]),
            ("single l=2", ["--length", "2.0"]), ("double 0.5+0.6", ["--payload", "double", "--length", "0.5"])]


def cli(*args, cwd):
    proc = subprocess.run([sys.executable, "-m", "payloadctl", *map(str, args)], capture_output=True, text=True, cwd=cwd)
    if proc.returncode:
        raise SystemExit(f"payloadctl {' '.join(map(str, args))} failed:\n{proc.stderr}")
    return json.loads(proc.stdout) if "--json" in args else None


def run(name, plant, folder: Path, export_args, steps: int, seed: int) -> dict:
    from payloadctl.control.closed_loop import step_test_schedule

    folder.mkdir(parents=True, exist_ok=True)
    schedule, duration = step_test_schedule(steps, seed)
    (folder / "steps.csv").write_text("time_s,vn_sp\n" + "".join(f"{t},{v}\n" for t, v in zip(schedule.time_s, schedule.vn_sp)))
    cli("simulate", "-o", "train.ulg", "--duration", 300, "--seed", 1, *plant, cwd=folder)
    cli("ingest", "train.ulg", "--profile", ROOT / "examples" / "honeybee.toml", "-o", "train.parquet", cwd=folder)
    cli("smooth", "train.parquet", "-o", "smooth.parquet", cwd=folder)
    found = cli("search", "smooth.parquet", "-o", "search.parquet", "--method", "dmdc", "--delays", "4:24:2",
                "--rank", "2:24", "--train-seconds", "120,240", "--model", "model.json", "--json", cwd=folder)
    exported = cli("export-mpc", "model.json", "-o", "controller.json", *export_args, "--json", cwd=folder)
    flown = cli("simulate", "-o", "test.parquet", "--schedule", "steps.csv", "--duration", f"{duration:.3f}",
                "--seed", 7, *plant, "--controller", "controller.json", "--compare-pid", "--json", cwd=folder)
    sel = found["selected"]
    return {"name": name, "q": sel["delays"], "p": sel["rank"], "horizon": exported["horizon"], **flown["closed_loop"]}


def verdict(r: dict) -> str:
    """Issue 7's targets per link: swing RMS and peak <= 0.5 x PID's, 10-90% rise <= 1.4 x PID's."""
    mpc, pid = r["mpc"], r["pid"]
    links = mpc.get("links", {"swing_n": mpc})
    misses = [f"{name} {key.split('_')[1]} {v[key] / pid.get('links', {'swing_n': pid})[name][key]:.3f}"
              for name, v in links.items() for key in ("swing_rms_rad", "swing_peak_rad")
              if v[key] > 0.5 * pid.get("links", {"swing_n": pid})[name][key]]
    if mpc["rise_time_s"] > 1.4 * pid["rise_time_s"]:
        misses.append(f"rise {r['ratio']['rise_time_s']:.3f}")
    return "met" if not misses else "missed: " + ", ".join(misses)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--export", default="", help="extra export-mpc options, e.g. '--swing-limit 11 --weights swing_rate=3'")
    ap.add_argument("--steps", type=int, default=5)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--only", help="comma list of payload indices 0-3")
    ap.add_argument("--keep", type=Path, help="keep the work folders here")
    args = ap.parse_args()
    export_args = args.export.split()
    chosen = [PAYLOADS[int(i)] for i in args.only.split(",")] if args.only else PAYLOADS
    base = args.keep or Path(tempfile.mkdtemp(prefix="bench_closed_loop_"))
    deg = math.degrees
    print(f"{'payload':16} {'q':>3} {'p':>3} {'N':>3} | {'ctrl':4} {'RMS deg':>8} {'peak deg':>8} {'rise s':>7} {'settle s':>8} "
          f"| {'RMS x':>6} {'peak x':>6} {'rise x':>6} | links (RMS/peak deg)")
    for name, plant in chosen:
        t0 = time.perf_counter()
        r = run(name, plant, base / name.replace(" ", "_").replace("=", ""), export_args, args.steps, args.seed)
        for ctrl in ("mpc", "pid"):
            m = r[ctrl]
            links = " ".join(f"{k} {deg(v['swing_rms_rad']):.2f}/{deg(v['swing_peak_rad']):.2f}" for k, v in m.get("links", {}).items())
            ratio = r["ratio"] if ctrl == "mpc" else None
            ratios = f"{ratio['swing_rms_rad']:6.3f} {ratio['swing_peak_rad']:6.3f} {ratio['rise_time_s']:6.3f}" if ratio else " " * 20
            print(f"{name if ctrl == 'mpc' else '':16} {r['q'] if ctrl == 'mpc' else '':>3} {r['p'] if ctrl == 'mpc' else '':>3} "
                  f"{r['horizon'] if ctrl == 'mpc' else '':>3} | {ctrl:4} {deg(m['swing_rms_rad']):8.2f} {deg(m['swing_peak_rad']):8.2f} "
                  f"{m['rise_time_s']:7.2f} {m['settling_time_s']:8.2f} | {ratios} | {links}", flush=True)
        print(f"{'':16} targets: {verdict(r)} ({time.perf_counter() - t0:.0f} s)", flush=True)


if __name__ == "__main__":
    main()
