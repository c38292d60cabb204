"""Closed-loop table of issue 12: the identified MPC against PID, ZV and ZVD (and the white-box MPC).

For each payload (single pendulum l = 0.5, 1, 2 m; the double pendulum l1 = 0.5, l2 = 0.6 m;
and l = 1 m on both axes) the pipeline runs as a user would, through the CLI: simulate a
240 s training flight (random steps, thesis Table 4.1, default sensor noise), ingest, smooth,
search (DMDc, honest validation, defaults: see SEARCH_SELECT), export-mpc (defaults). A no-load flight, estimate-mass and
estimate-length give the white-box MPC (`export-mpc --whitebox`) for context. Then every case
flies with `simulate --controller ... --compare pid,zv,zvd --json` (shapers tuned to the
closed-loop swing mode of the identified model; ratios to PID from the same schedule, seed
and noise):

- random: `--duration 120 --seed 22`; rise x RMS^2, swing peak, settling, hold velocity error;
- steps: 5 north steps of 2-3 m/s; the MPC over its knob (`--knob-option`, `--knob-values`)
  against the ZV and ZVD points (PNG plot of swing RMS vs rise time with `--plot`): the curve
  passes at or below a shaper's point when, interpolated at the shaper's rise time, its swing
  RMS is no higher, or when one of its points is both faster and swings less (a curve that
  does not reach the shaper's rise time otherwise misses);
- disturbance: `--scenario disturbance`;
- model error: the l = 1 m controller flown at l = 0.75 and 1.3 m (random schedule);
- accel-limit: `export-mpc --accel-limit 5` on every payload (random schedule);
- both axes: the two-axis MPC (`search --axes ne`) on an `--axes ne` random schedule, and the
  north-only l = 1 m MPC on the same schedule.

It ends with a PASS/MISS verdict per "Done when" criterion. Training and export are cached per
payload under `--cache` (keyed by their arguments); flights run in a pool of `--workers`.

    python benchmarks/bench_closed_loop.py [--quick] [--knob-option "--reference-accel" --knob-values 0.4,0.8,1.3,2.2]
        [--plot swing_vs_rise.png] [--cache DIR] [--workers 2] [--json results.json]

Sustained oscillation (model error, accel-limit): `hold_velocity_error_rms_mps` above
max(1.5 x PID's, 0.05 m/s) or `hold_swing_rms_rad` above max(PID's, 0.5 deg).
"""

from __future__ import annotations

import argparse
import hashlib
import json
import math
import os
import shlex
import subprocess
import sys
import time
from concurrent.futures import ProcessPoolExecutor, as_completed
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
from payloadctl.control.closed_loop import ratio  # noqa: E402 (the tree this benchmark runs)

PROFILE = ROOT / "examples" / "honeybee.toml"
PAYLOADS = {"l0.5": ["--length", "0.5"], "l1": ["--length", "1.0"], "l2": ["--length", "2.0"],
            "double": ["--payload", "double", "--length", "0.5"], "l1-ne": ["--length", "1.0", "--axes", "ne"]}
SINGLE = ("l0.5", "l1", "l2")
RANDOM = ["--duration", "120", "--seed", "22"]
TRAIN_SECONDS, TRAIN_SEED = 240, 1
#: the search's pick: its default (honest: it never reads the test window). On these 240 s flights the
#: folds fit every training length whole, so the default is the single validation-best combination
#: (the ensemble's smeared swing mode, whose structured control fit export-mpc refuses, is the
#: default only on shorter flights)
SEARCH_SELECT: list[str] = []
DEG = math.degrees
#: issue 12's "Done when" thresholds
RISE_RMS2_VS_SHAPER = 0.95
PEAK_VS_SHAPER = 0.95
SETTLING_VS_PID = 1.2
HOLD_VS_PID, HOLD_FLOOR = 1.5, 0.05
DISTURBANCE_RMS = {"single": 0.55, "double": 0.75}
MODEL_ERROR_RMS = 0.6
BOTH_AXES_RMS = 0.6
HOLD_SWING_FLOOR = math.radians(0.5)


def cli(*args, cwd):
    env = dict(os.environ, PYTHONPATH=str(ROOT), NUMBA_NUM_THREADS="1", OMP_NUM_THREADS="1")
    proc = subprocess.run([sys.executable, "-m", "payloadctl", *map(str, args)], capture_output=True, text=True,
                          cwd=cwd, env=env)
    if proc.returncode:
        raise RuntimeError(f"payloadctl {' '.join(map(str, args))} failed in {cwd}:\n{proc.stderr}")
    return json.loads(proc.stdout) if "--json" in args else None


def knob_args(option: str, value: str) -> list[str]:
    """export-mpc arguments of one knob setting: '--weights swing=' + '3' -> ['--weights', 'swing=3']."""
    tokens = shlex.split(option)
    if tokens[-1].endswith("="):
        return tokens[:-1] + [tokens[-1] + value]
    return tokens + [value]


def train(name: str, cache: Path, knob_option: str | None, knob_values: list[str]) -> dict:
    """Training flight -> model -> controllers (default, accel-limit 5, each knob value) and the
    white-box MPC; cached under cache/<name>-<hash of the arguments>."""
    plant = PAYLOADS[name]
    axes = ["--axes", "ne"] if "ne" in plant else []
    key = json.dumps([plant, TRAIN_SECONDS, TRAIN_SEED, knob_option, knob_values])
    folder = cache / f"{name}-{hashlib.sha256(key.encode()).hexdigest()[:10]}"
    done = folder / "done.json"
    if done.exists():
        return json.loads(done.read_text())
    folder.mkdir(parents=True, exist_ok=True)
    t0 = time.perf_counter()
    cli("simulate", "-o", "train.ulg", "--duration", TRAIN_SECONDS, "--seed", TRAIN_SEED, *plant, cwd=folder)
    cli("ingest", "train.ulg", "--profile", PROFILE, "-o", "train.parquet", cwd=folder)
    cli("smooth", "train.parquet", "-o", "smooth.parquet", cwd=folder)
    found = cli("search", "smooth.parquet", "-o", "search.parquet", "--method", "dmdc", *axes, *SEARCH_SELECT, "--model", "model.json",
                "--json", cwd=folder)
    out = {"name": name, "folder": str(folder), "delays": found["selected"]["delays"], "rank": found["selected"]["rank"]}
    exported = cli("export-mpc", "model.json", "-o", "mpc.json", "--json", cwd=folder)
    out["horizon"], out["swing_mode"] = exported["horizon"], exported["swing_frequency_hz"]
    cli("export-mpc", "model.json", "-o", "mpc_a5.json", "--accel-limit", 5, cwd=folder)
    out["knob"] = {}
    for value in knob_values if knob_option else []:
        cli("export-mpc", "model.json", "-o", f"mpc_knob_{value}.json", *knob_args(knob_option, value), cwd=folder)
        out["knob"][value] = f"mpc_knob_{value}.json"
    if not axes:  # the white-box MPC: no-load reference, mass and length estimates
        cli("simulate", "-o", "noload.ulg", "--duration", 60, "--seed", 2, "--payload", "none", cwd=folder)
        cli("ingest", "noload.ulg", "--profile", PROFILE, "-o", "noload.parquet", cwd=folder)
        cli("estimate-mass", "train.parquet", "--profile", PROFILE, "--reference", "noload.parquet", "-o", "mass.json", cwd=folder)
        cli("estimate-length", "smooth.parquet", "--profile", PROFILE, "--mass-estimate", "mass.json", "-o", "length.json",
            cwd=folder)
        cli("export-mpc", "-o", "whitebox.json", "--whitebox", "--mass-estimate", "mass.json", "--length-estimate",
            "length.json", cwd=folder)
        out["whitebox"] = json.loads((folder / "length.json").read_text())["effective_length_m"]
    out["train_s"] = time.perf_counter() - t0
    done.write_text(json.dumps(out))
    return out


def fly(task: dict) -> dict:
    """One `simulate --controller` run of a case; the closed_loop summary."""
    folder = Path(task["folder"])
    compare = ["--compare", task["compare"]] if task.get("compare") else []
    out = "fly_" + task["id"].replace("/", "_").replace("=", "") + ".parquet"
    res = cli("simulate", "-o", out, *task["plant"], *task["schedule"], "--controller", task["controller"], *compare,
              "--json", cwd=folder)
    (folder / out).unlink(missing_ok=True)
    return {"id": task["id"], "closed_loop": res["closed_loop"]}


def step_schedule(folder: Path) -> list[str]:
    """The 5-step schedule (2-3 m/s), written to folder/steps5.csv; simulate arguments."""
    from payloadctl.control.closed_loop import step_test_schedule

    schedule, duration = step_test_schedule(5, seed=0)
    (folder / "steps5.csv").write_text("time_s,vn_sp\n" + "".join(f"{t},{v}\n" for t, v in zip(schedule.time_s, schedule.vn_sp)))
    return ["--schedule", "steps5.csv", "--duration", f"{duration:.3f}", "--seed", "7"]


def tasks_for(name: str, t: dict, trained: dict, knob_values: list[str], quick: bool) -> list[dict]:
    """Every flight of one trained payload (id = payload/case/controller); `trained`: all payloads
    trained so far (the both-axes case also flies the north-only l = 1 m controller)."""
    tasks = []
    folder = Path(t["folder"])
    plant = PAYLOADS[name]
    shapers = "pid,zv,zvd,two-mode" if name == "double" else "pid,zv,zvd"

    def add(case, controller, schedule, compare=None, plant_args=plant, label="mpc"):
        tasks.append({"id": f"{name}/{case}/{label}", "folder": str(folder), "plant": plant_args,
                      "schedule": schedule, "controller": controller, "compare": compare})

    if name == "l1-ne":
        add("random", "mpc.json", RANDOM, shapers)
        if "l1" in trained:
            add("random", str(Path(trained["l1"]["folder"]) / "mpc.json"), RANDOM, label="north-only")
        return tasks
    add("random", "mpc.json", RANDOM, shapers)
    add("random", "whitebox.json", RANDOM, label="whitebox")
    add("accel5", "mpc_a5.json", RANDOM)
    steps = step_schedule(folder)
    add("steps", "mpc.json", steps, shapers)
    add("steps", "whitebox.json", steps, label="whitebox")
    for value in knob_values:
        add("steps", f"mpc_knob_{value}.json", steps, label=f"knob={value}")
    add("disturbance", "mpc.json", ["--scenario", "disturbance", "--seed", "22"], shapers)
    add("disturbance", "whitebox.json", ["--scenario", "disturbance", "--seed", "22"], label="whitebox")
    if name == "l1":
        for length in ("0.75", "1.3"):
            wrong = ["--length", length]
            add(f"model-error-{length}", "mpc.json", RANDOM, shapers, wrong)
            add(f"model-error-{length}", "whitebox.json", RANDOM, None, wrong, "whitebox")
    if quick:
        tasks = [t for t in tasks if "/whitebox" not in t["id"]]
    return tasks


def collect(results: list[dict]) -> dict:
    """{payload: {case: {controller: metrics, "pid": ..., ...}}}: compare runs give pid and the
    shapers; every other run is divided by its case's PID."""
    table: dict = {}
    for r in results:
        name, case, label = r["id"].split("/")
        loop = r["closed_loop"]
        flights = table.setdefault(name, {}).setdefault(case, {})
        for key, m in loop.items():
            if key not in ("ratio", "ratio_axes"):
                flights[label if key in ("mpc", "shaper") else key] = m
    return table


def sustained(m: dict, pid: dict) -> bool:
    """Sustained oscillation against PID's flight of the same schedule (module docstring)."""
    return (m["hold_velocity_error_rms_mps"] > max(HOLD_VS_PID * pid["hold_velocity_error_rms_mps"], HOLD_FLOOR)
            or m["hold_swing_rms_rad"] > max(pid["hold_swing_rms_rad"], HOLD_SWING_FLOOR))


def fmt(x, digits=2) -> str:
    return "   n/a" if x is None else f"{x:6.{digits}f}"


COLUMNS = [("RMS", "swing_rms_rad"), ("peak", "swing_peak_rad"), ("rise", "rise_time_s"), ("settle", "settling_time_s"),
           ("r*RMS2", "rise_x_rms2"), ("holdV", "hold_velocity_error_rms_mps"), ("holdSw", "hold_swing_rms_rad"),
           ("verr", "velocity_error_rms_mps")]


def print_case(title: str, flights: dict, order=("pid", "zv", "zvd", "two-mode", "mpc", "whitebox")) -> None:
    pid = flights["pid"]
    print(f"\n  {title}: ratios to PID (PID absolute: RMS {DEG(pid['swing_rms_rad']):.2f} deg, peak "
          f"{DEG(pid['swing_peak_rad']):.2f} deg, rise {fmt(pid['rise_time_s'])} s, settling {fmt(pid['settling_time_s'])} s, "
          f"overshoot {fmt(pid['overshoot_pct'], 1)} %, hold v-err {fmt(pid['hold_velocity_error_rms_mps'], 3)} m/s, "
          f"v-err {pid['velocity_error_rms_mps']:.3f} m/s)")
    print("    " + f"{'controller':12}" + "".join(f"{c:>8}" for c, _ in COLUMNS) + f"{'ovs %':>8}{'holdV m/s':>10}")
    names = [n for n in order if n in flights] + sorted(n for n in flights if n not in order)
    for n in names:
        m = flights[n]
        row = "".join(f"{fmt(ratio(m, pid, k), 3):>8}" for _, k in COLUMNS)
        print(f"    {n:12}{row}{fmt(m['overshoot_pct'], 1):>8}{fmt(m['hold_velocity_error_rms_mps'], 3):>10}")
        for link, v in m.get("links", {}).items():
            if link != "swing_n":
                base = pid["links"][link]
                print(f"    {'  ' + link:12}{fmt(ratio(v, base, 'swing_rms_rad'), 3):>8}{fmt(ratio(v, base, 'swing_peak_rad'), 3):>8}"
                      f"{'':48}(hold swing x{fmt(ratio(v, base, 'hold_swing_rms_rad'), 3)})")
        if "axes" in m:
            e, pe = m["axes"]["e"], pid["axes"]["e"]
            print(f"    {'  east':12}" + "".join(f"{fmt(ratio(e, pe, k), 3):>8}" for _, k in COLUMNS))


def knob_curve(flights: dict, knob_values: list[str]) -> list[tuple]:
    """(label, rise [s], swing RMS [rad]) of the MPC over its knob, the default included, sorted by rise."""
    points = [(v, flights[f"knob={v}"]["rise_time_s"], flights[f"knob={v}"]["swing_rms_rad"])
              for v in knob_values if f"knob={v}" in flights]
    points.append(("default", flights["mpc"]["rise_time_s"], flights["mpc"]["swing_rms_rad"]))
    return sorted(points, key=lambda p: p[1])


def curve_at(points: list[tuple], rise: float) -> float | None:
    """The curve's swing RMS at `rise` (linear between points), None outside its range."""
    for (_, r0, s0), (_, r1, s1) in zip(points, points[1:]):
        if r0 <= rise <= r1:
            return s0 + (s1 - s0) * (rise - r0) / (r1 - r0) if r1 > r0 else min(s0, s1)
    if points and abs(points[0][1] - rise) < 1e-9:
        return points[0][2]
    return None


def plot(table: dict, knob_values: list[str], path: Path, knob_option: str | None) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    names = [n for n in table if "steps" in table[n]]
    fig, axes = plt.subplots(1, len(names), figsize=(4.2 * len(names), 3.8), squeeze=False)
    for ax, name in zip(axes[0], names):
        flights = table[name]["steps"]
        pts = knob_curve(flights, knob_values)
        ax.plot([p[1] for p in pts], [DEG(p[2]) for p in pts], "o-", color="C0", label=f"MPC over {knob_option or 'knob'}")
        for label, r, s in pts:
            ax.annotate(label, (r, DEG(s)), textcoords="offset points", xytext=(4, 4), fontsize=7)
        for n, style in (("pid", "ks"), ("zv", "C1^"), ("zvd", "C2v"), ("two-mode", "C4D"), ("whitebox", "C3*")):
            if n in flights:
                ax.plot(flights[n]["rise_time_s"], DEG(flights[n]["swing_rms_rad"]), style, markersize=9, label=n)
        ax.set_title(f"{name}: 5 steps of 2-3 m/s")
        ax.set_xlabel("10-90% rise time [s]")
        ax.set_ylabel("swing RMS [deg]")
        ax.grid(alpha=0.3)
        ax.legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(path, dpi=120)


def verdicts(table: dict, knob_values: list[str]) -> list[tuple]:
    """(criterion, PASS/MISS/n/a, detail) per "Done when" criterion of issue 12."""
    out = []

    def check(name, ok, detail):
        out.append((name, "n/a" if ok is None else ("PASS" if ok else "MISS"), detail))

    payloads = [n for n in ("l0.5", "l1", "l2", "double") if n in table]
    # 1. random schedule, default knob
    for n in payloads:
        f = table[n].get("random")
        if not f or "mpc" not in f:
            continue
        pid, mpc = f["pid"], f["mpc"]
        shaper = min((s for s in ("zv", "zvd") if s in f), key=lambda s: f[s]["rise_x_rms2"])
        sh = f[shaper]
        a = mpc["rise_x_rms2"] / sh["rise_x_rms2"]
        b = mpc["swing_peak_rad"] / sh["swing_peak_rad"]
        c = ratio(mpc, pid, "settling_time_s")
        hold_cap = max(HOLD_VS_PID * pid["hold_velocity_error_rms_mps"], HOLD_FLOOR)
        check(f"random {n}: rise x RMS^2 <= {RISE_RMS2_VS_SHAPER} x {shaper}'s", a <= RISE_RMS2_VS_SHAPER, f"{a:.3f}")
        check(f"random {n}: swing peak <= {PEAK_VS_SHAPER} x {shaper}'s", b <= PEAK_VS_SHAPER, f"{b:.3f}")
        check(f"random {n}: settling <= {SETTLING_VS_PID} x PID's", c <= SETTLING_VS_PID, f"{c:.3f}")
        check(f"random {n}: hold velocity error <= max({HOLD_VS_PID} x PID's, {HOLD_FLOOR})",
              mpc["hold_velocity_error_rms_mps"] <= hold_cap, f"{mpc['hold_velocity_error_rms_mps']:.3f} vs {hold_cap:.3f} m/s")
    # 2. the knob curve at or below the shaper points
    for n in payloads:
        f = table[n].get("steps")
        if not f or "mpc" not in f:
            continue
        pts = knob_curve(f, knob_values)
        for s in ("zv", "zvd"):
            rise, rms = f[s]["rise_time_s"], f[s]["swing_rms_rad"]
            at = curve_at(pts, rise)
            dominant = [lab for lab, r, sw in pts if r <= rise and sw <= rms]  # faster and less swing
            detail = (f"MPC at {s}'s rise {rise:.2f} s: " +
                      (f"{DEG(at):.2f} deg vs {DEG(rms):.2f} deg" if at is not None else
                       f"outside the curve's rise range {pts[0][1]:.2f}-{pts[-1][1]:.2f} s") +
                      (f"; dominated by the MPC at {', '.join(dominant)}" if dominant else ""))
            check(f"steps {n}: MPC curve at or below the {s} point", (at is not None and at <= rms) or bool(dominant), detail)
    # 3. disturbance
    for n in payloads:
        f = table[n].get("disturbance")
        if f and "mpc" in f:
            cap = DISTURBANCE_RMS["double" if n == "double" else "single"]
            r = ratio(f["mpc"], f["pid"], "swing_rms_rad")
            check(f"disturbance {n}: swing RMS <= {cap} x PID's", r <= cap, f"{r:.3f}")
    # 4. model error
    for length in ("0.75", "1.3"):
        f = table.get("l1", {}).get(f"model-error-{length}")
        if f and "mpc" in f:
            r = ratio(f["mpc"], f["pid"], "swing_rms_rad")
            osc = sustained(f["mpc"], f["pid"])
            check(f"model error l=1 controller at l={length}: swing RMS <= {MODEL_ERROR_RMS} x PID's, no sustained oscillation",
                  r <= MODEL_ERROR_RMS and not osc, f"{r:.3f}{', sustained oscillation' if osc else ''}")
    # 5. accel limit 5
    for n in payloads:
        f = table[n]
        if "accel5" in f and "random" in f:
            m, pid = f["accel5"]["mpc"], f["random"]["pid"]
            osc = sustained(m, pid)
            check(f"accel-limit 5 {n}: no sustained oscillation", not osc,
                  f"hold v-err {m['hold_velocity_error_rms_mps']:.3f} m/s, hold swing {DEG(m['hold_swing_rms_rad']):.2f} deg "
                  f"(PID {pid['hold_velocity_error_rms_mps']:.3f}, {DEG(pid['hold_swing_rms_rad']):.2f})")
    # 6. both axes
    f = table.get("l1-ne", {}).get("random")
    if f and "mpc" in f:
        rn = ratio(f["mpc"], f["pid"], "swing_rms_rad")
        re = ratio(f["mpc"]["axes"]["e"], f["pid"]["axes"]["e"], "swing_rms_rad")
        check(f"both axes: two-axis MPC swing RMS <= {BOTH_AXES_RMS} x PID's on n and e",
              rn <= BOTH_AXES_RMS and re <= BOTH_AXES_RMS, f"n {rn:.3f}, e {re:.3f}")
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--knob-option", default="--reference-accel",
                    help="export-mpc option of the MPC's swing-vs-rise knob, e.g. '--weights swing=' (value appended); default the reference ramp")
    ap.add_argument("--knob-values", default="0.4,0.6,0.8,1.0,1.3,1.7,2.2,3.0",
                    help="comma list of knob values (default: ramps [m/s^2] from gentle to fast)")
    ap.add_argument("--quick", action="store_true", help="l = 1 m and the double pendulum only, no knob curve, no white-box")
    ap.add_argument("--only", help="comma list of payloads (l0.5, l1, l2, double, l1-ne)")
    ap.add_argument("--cache", type=Path, default=Path("/tmp/bench_closed_loop_cache"), help="training/export cache folder")
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--plot", type=Path, help="PNG of swing RMS vs rise time on the 5-step schedule")
    ap.add_argument("--json", type=Path, help="write every flight's metrics here")
    args = ap.parse_args()
    knob_values = [v.strip() for v in args.knob_values.split(",") if v.strip()] if args.knob_option else []
    names = args.only.split(",") if args.only else (["l1", "double"] if args.quick else list(PAYLOADS))
    if args.quick:
        knob_values = []
    args.cache.mkdir(parents=True, exist_ok=True)
    t0 = time.perf_counter()
    trained, flights, tasks = {}, [], []
    with ProcessPoolExecutor(args.workers) as pool:  # a payload's flights start as soon as it is trained
        training = {pool.submit(train, n, args.cache, args.knob_option, knob_values): n for n in names}
        for future in as_completed(training):
            n = training[future]
            trained[n] = t = future.result()
            print(f"  trained {n:7} q {t['delays']:3} p {t['rank']:3} horizon {t['horizon']:3}, model swing mode "
                  f"{fmt(t['swing_mode'], 3)} Hz, white-box length {fmt(t.get('whitebox'), 3)} m, training {t['train_s']:.0f} s"
                  f" ({time.perf_counter() - t0:.0f} s)", flush=True)
            if n != "l1-ne":  # the both-axes case also needs l1's controller: flown last
                tasks += (new := tasks_for(n, t, trained, knob_values, args.quick))
                flights += [pool.submit(fly, task) for task in new]
        if "l1-ne" in trained:
            tasks += (new := tasks_for("l1-ne", trained["l1-ne"], trained, knob_values, args.quick))
            flights += [pool.submit(fly, task) for task in new]
        results = [f.result() for f in flights]
    table = {n: v for n, v in sorted(collect(results).items(), key=lambda item: names.index(item[0]))}
    titles = {"random": "random schedule (--duration 120 --seed 22)", "steps": "5 steps of 2-3 m/s",
              "disturbance": "--scenario disturbance (whole flight)", "accel5": "export-mpc --accel-limit 5, random schedule",
              "model-error-0.75": "l = 1 m controllers flown at l = 0.75 m (random)",
              "model-error-1.3": "l = 1 m controllers flown at l = 1.3 m (random)"}
    for name, cases in table.items():
        print(f"\n=== {name} ({' '.join(PAYLOADS[name])})")
        for case, flights in cases.items():
            if "pid" not in flights:
                flights = dict(flights, pid=cases["random"]["pid"])  # accel5: the random schedule's PID
            print_case(titles.get(case, case) + (" [axes ne]" if name == "l1-ne" else ""), flights)
        if "steps" in cases and knob_values:
            pts = knob_curve(cases["steps"], knob_values)
            print(f"  knob curve {args.knob_option}: " + ", ".join(f"{lab}: rise {r:.2f} s RMS {DEG(s):.2f} deg" for lab, r, s in pts))
    print("\n=== issue 12, Done when")
    for name, verdict, detail in verdicts(table, knob_values):
        print(f"  {verdict:4}  {name}: {detail}")
    if args.plot:
        plot(table, knob_values, args.plot, args.knob_option)
        print(f"\nplot: {args.plot}")
    if args.json:
        args.json.write_text(json.dumps(table, indent=1, sort_keys=True))
    print(f"\n({time.perf_counter() - t0:.0f} s, {len(tasks)} flights runs, {args.workers} workers)")


if __name__ == "__main__":
    main()
