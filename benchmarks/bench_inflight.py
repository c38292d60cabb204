"""Issue 26: identify in the air and hand over from the PID to the MPC, in process.

Per payload (0.5, 1, 2 m single; 0.5 + 0.6 m double) and seed, from take-off on a random step
schedule (thesis Table 4.1): the PID flies, control.inflight's hand-over identifies every 5 s and
engages the MPC when a controller passes its checks (simulate --identify-in-flight's defaults).
Measured: the engagement time; swing RMS after it against the PID alone over the same span (same
seed and noise) and against the controller export-mpc's workflow makes offline from a 240 s PID
flight of another seed, engaged at the same instant; the identifications' wall time; the per-tick
cost with the recursive identifier running (the recording and RLS update alone, and the whole tick
with the MPC; the thread's CPU time in the table, wall times in the JSON lines). The payload
changes at 90 s of 150 s (CHANGES: a 1 m cable lengthened to 2 m, a 2 m one shortened to 0.5 m,
the 1 m payload's mass 0.2 -> 0.3 kg), flown with the hand-over's defaults (the change detection
starts a probe, no periodic probes unless --probe-every): the time from the change to its
detection and to the new controller (the first swap after it), the swing between the change and
the swap and after it against the PID's over the same spans (no oscillation in between?) and after
it against the offline controllers of both payloads handed over at our engagement and swap, the
probes before the change and after the swap (each costs swing), and any disengagement. The flights
from take-off fly the defaults too (a probe there is a false detection). One JSON line per case,
then tables.

Over MAVLink (`--mavlink`): the same flights flown across processes, `simulate --mavlink
--identify-in-flight --compare pid` (the stand-in PX4 flying its PID, --speed-up times real time)
with `run-controller --identify-in-flight` (its worker process identifying, latency its real
wall time); the engagement is the vehicle's first OFFBOARD entry; xoffline flies the offline
controller in process from that instant; the runner's per-tick wall cost (p50/p99, and its CPU
time) with identification running comes from its summary (and per phase, tick_phases_us). With
`--mavlink-changes` the payload-change scenarios fly over MAVLink too (the vehicle changes the
payload, run-controller --probe-every probes): the time from the change to the runner's first swap.

    python benchmarks/bench_inflight.py [--seeds 11,12,13] [--payloads l0.5,l1,l2,double] [--duration 150]
        [--latency 2|measured] [--probe-every S] [--changes l1-l2,l2-l0.5,l1-m0.3] [--no-change] [--no-take-off]
    python benchmarks/bench_inflight.py --mavlink [--speed-up 2] [--late-after 1] [--mavlink-changes [--no-take-off]] ...
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import math
import sys
import time

import numpy as np

from payloadctl.control.closed_loop import RunnerHook
from payloadctl.control.inflight import HandoverSettings, fly_identifying, identify_for_control, span_report
from payloadctl.numerics import single_threaded_blas
from payloadctl.runner import Runner
from payloadctl.sim import SimParams, random_step_schedule, simulate

PAYLOADS = {"l0.5": SimParams(length=0.5), "l1": SimParams(length=1.0), "l2": SimParams(length=2.0),
            "double": SimParams(payload="double", length=0.5, mass=0.2, length2=0.6, mass2=0.1)}
#: the offline controller's flight: 240 s of PID on another seed (export-mpc's workflow on it)
OFFLINE_S, OFFLINE_SEED = 240.0, 1000
#: the payload changes: (payload flown from take-off, the payload from CHANGE_AT_S on)
CHANGES = {"l1-l2": ("l1", dataclasses.replace(PAYLOADS["l1"], length=2.0)),
           "l2-l0.5": ("l2", dataclasses.replace(PAYLOADS["l2"], length=0.5)),
           "l1-m0.3": ("l1", dataclasses.replace(PAYLOADS["l1"], mass=0.3))}
CHANGE_AT_S, CHANGE_FLIGHT_S = 90.0, 150.0
#: HandoverSettings beyond the defaults for every in-process flight (main's --detect-k)
HANDOVER_OPTIONS = {}


class EngageAt:
    """The PID until `t_s` [s from take-off], then the runner (reset there): the offline controller
    handed over at the in-flight controller's instant."""

    def __init__(self, runner, t_s: float, clock_start_s: float):
        self.hook, self.t, self.ts = RunnerHook(runner), clock_start_s + t_s, runner.ts
        runner.reset()

    def command(self, t, signals):
        return (math.nan, math.nan) if t < self.t - 1e-9 else self.hook.command(t, signals)


class EngageThenSwap:
    """EngageAt's offline controller until `swap_s` [s from take-off], then `after` (reset there): the
    offline controllers of the payload before and after a change, handed over at our instants."""

    def __init__(self, before, t_s: float, after, swap_s: float, clock_start_s: float):
        self.first, self.second = EngageAt(before, t_s, clock_start_s), EngageAt(after, swap_s, clock_start_s)
        self.swap, self.ts = clock_start_s + swap_s, before.ts

    def command(self, t, signals):
        return (self.first if t < self.swap - 1e-9 else self.second).command(t, signals)


def offline_controller(params):
    flight = simulate(params, random_step_schedule(OFFLINE_S, seed=OFFLINE_SEED), OFFLINE_S, seed=OFFLINE_SEED)
    design, checks = identify_for_control(flight.to_flight(0.03))
    return design, checks


def _peak_deg(result, first, last=None):
    sig = result.truth["signals"]
    a = np.hypot(sig["swing_n"][first:last], sig["swing_e"][first:last])
    return math.degrees(float(np.max(a))) if a.size else None


def _rms(result, first, last=None):
    sig = result.truth["signals"]
    a = np.hypot(sig["swing_n"][first:last], sig["swing_e"][first:last])
    return float(np.sqrt(np.mean(a * a))) if a.size else None


def case(name: str, seed: int, duration: float, offline: dict, change=None, latency_s: float | None = 2.0,
         probe_every_s: float | None = None) -> dict:
    """One in-flight flight against the PID and the offline controller (the module docstring)."""
    return _fly(name, seed, duration, offline, change, latency_s, probe_every_s)[0]


def _fly(name, seed, duration, offline, change, latency_s, probe_every_s=None):
    params = PAYLOADS[name]
    schedule = random_step_schedule(duration, seed=seed)
    t0 = time.perf_counter()
    with single_threaded_blas():
        result, hook = fly_identifying(params, schedule, duration, Runner, seed, payload_change=change,
                                       settings=HandoverSettings(latency_s=latency_s, watch_every_s=probe_every_s,
                                                                 **HANDOVER_OPTIONS))
    wall = time.perf_counter() - t0
    pid = simulate(params, schedule, duration, seed, payload_change=change)
    report = span_report(result, pid, hook)
    out = {"payload": name, "seed": seed, "duration_s": duration, "wall_s": round(wall, 1), **report}
    peak = float(np.max(np.abs(result.truth["signals"]["swing_n"])))
    out["swing_peak_deg"], out["pid_swing_peak_deg"] = math.degrees(peak), math.degrees(
        float(np.max(np.abs(pid.truth["signals"]["swing_n"]))))
    out["events"] = [{k: e[k] for k in e if k not in ("checks", "agree_with")} |
                     ({"failed": [c["check"] for c in e["checks"] if not c["passed"]]} if "checks" in e else {})
                     for e in hook.handover.events]
    design = offline.get(name)
    if design is not None and hook.handover.first_engaged_s is not None:
        te = hook.handover.first_engaged_s
        other = simulate(params, schedule, duration, seed, payload_change=change,
                         controller=EngageAt(Runner(design.document), te, params.clock_start_s))
        k = int(np.searchsorted(result.truth["signals"]["time"] - result.truth["signals"]["time"][0], te))
        out["offline_after_swing_rms_rad"] = _rms(other, k)
        out["vs_offline"] = out["after"]["swing_rms_rad"] / out["offline_after_swing_rms_rad"]
    return out, result, pid


def change_case(change: str, seed: int, latency_s, probe_every_s: float | None = None, offline: dict | None = None) -> dict:
    """A payload change mid-flight (CHANGES[change] at CHANGE_AT_S): case's report plus the time from
    the change to the new controller and the swing between them and after (against the PID's, and
    after it against the offline controllers of both payloads (`offline`: {name: design}) handed
    over at our engagement and swap)."""
    name, changed = CHANGES[change]
    r, result, pid = _fly(name, seed, CHANGE_FLIGHT_S, {}, (CHANGE_AT_S, changed), latency_s, probe_every_s)
    # the new controller: a swap, or an engagement after a disengagement (the PID flew in between)
    swaps = [e["t_s"] for e in r["events"] if e["event"] in ("swap", "engage") and e["t_s"] >= CHANGE_AT_S]
    r["change"], r["new_controller_after_change_s"] = change, (round(swaps[0] - CHANGE_AT_S, 2) if swaps else None)
    r["disengaged_after_change"] = any(e["event"] == "disengage" and e["t_s"] >= CHANGE_AT_S for e in r["events"])
    detected = [e["t_s"] for e in r["events"] if e["event"] == "change" and e["t_s"] >= CHANGE_AT_S]
    r["detected_after_change_s"] = round(detected[0] - CHANGE_AT_S, 2) if detected else None
    r["probes_before_change"] = sum(1 for e in r["events"] if e["event"] == "identification" and e["kind"] == "watch"
                                    and e["t_s"] < CHANGE_AT_S)
    end = CHANGE_AT_S + (r["new_controller_after_change_s"] or CHANGE_FLIGHT_S - CHANGE_AT_S)
    r["probes_after_swap"] = sum(1 for e in r["events"] if e["event"] == "identification" and e["kind"] == "watch"
                                 and e["t_s"] > end)
    rel = result.truth["signals"]["time"] - result.truth["signals"]["time"][0]
    k0, k1 = (int(np.searchsorted(rel, v)) for v in (CHANGE_AT_S, end))
    for span, (first, last) in (("between", (k0, k1)), ("after_swap", (k1, None))):
        if first >= len(rel) - 1:  # no new controller: nothing after it
            r[span] = {key: None for key in ("swing_rms_rad", "pid_swing_rms_rad", "ratio", "peak_deg", "pid_peak_deg")}
            continue
        ours, theirs = _rms(result, first, last), _rms(pid, first, last)
        r[span] = {"swing_rms_rad": ours, "pid_swing_rms_rad": theirs, "ratio": ours / theirs if ours and theirs else None,
                   "peak_deg": _peak_deg(result, first, last), "pid_peak_deg": _peak_deg(pid, first, last)}
    if offline and r["new_controller_after_change_s"] is not None and r["engaged_at_s"] is not None:
        params = PAYLOADS[name]
        other = simulate(params, random_step_schedule(CHANGE_FLIGHT_S, seed=seed), CHANGE_FLIGHT_S, seed,
                         payload_change=(CHANGE_AT_S, changed),
                         controller=EngageThenSwap(Runner(offline[name].document), r["engaged_at_s"],
                                                   Runner(offline[change].document), end, params.clock_start_s))
        r["after_swap"]["offline_swing_rms_rad"] = _rms(other, k1)
        r["after_swap"]["vs_offline"] = r["after_swap"]["swing_rms_rad"] / r["after_swap"]["offline_swing_rms_rad"]
    return r


#: the vehicle's options of each payload (simulate's defaults are SimParams')
PAYLOAD_OPTIONS = {"l0.5": ["--length", "0.5"], "l1": ["--length", "1"], "l2": ["--length", "2"],
                   "double": ["--payload", "double", "--length", "0.5", "--mass", "0.2", "--length2", "0.6", "--mass2", "0.1"]}


def _cli(*args, cwd):
    import os
    import subprocess

    return subprocess.Popen([sys.executable, "-m", "payloadctl", *map(str, args)], cwd=cwd, text=True,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, env={**os.environ, "COLUMNS": "200"})


def mavlink_case(name: str, seed: int, duration: float, offline: dict, speed_up: float, late_after: float,
                 vehicle_args=(), runner_args=()) -> dict:
    """One flight over loopback MAVLink: the vehicle (simulate --mavlink, and `vehicle_args`) and the runner
    (run-controller --identify-in-flight, and `runner_args`) as two processes; the vehicle's in-flight
    report, the runner's summary."""
    import re
    import tempfile

    with tempfile.TemporaryDirectory() as work:
        vehicle = _cli("simulate", "--mavlink", "udp:127.0.0.1:0", "--speed-up", speed_up, "--duration", duration,
                       "--seed", seed, *PAYLOAD_OPTIONS[name], "--identify-in-flight", "--compare", "pid", "--json",
                       "-o", "flight.parquet", *vehicle_args, cwd=work)
        line = vehicle.stderr.readline()
        port = re.search(r"vehicle on udp:127\.0\.0\.1:(\d+)", line)
        if port is None:
            raise RuntimeError(f"the vehicle did not start: {line}{vehicle.stderr.read()}")
        t0 = time.perf_counter()
        runner = _cli("run-controller", "--identify-in-flight", "--connect", f"udpout:127.0.0.1:{port.group(1)}",
                      "--speed-up", speed_up, "--duration", duration - 1.0, "--late-after", late_after,
                      "--log", "events.jsonl", "--json", *runner_args, cwd=work)
        r_out, r_err = runner.communicate(timeout=120 + 3 * duration / speed_up)
        v_out, v_err = vehicle.communicate(timeout=60)
        if runner.returncode != 0 or vehicle.returncode != 0:
            raise RuntimeError(f"{name} seed {seed}: runner exit {runner.returncode} {r_err[-400:]}; vehicle exit "
                               f"{vehicle.returncode} {v_err[-400:]}")
        events = [json.loads(line) for line in open(f"{work}/events.jsonl")]
    link, flown = json.loads(r_out), json.loads(v_out)
    report = flown["in_flight"]
    out = {"payload": name, "seed": seed, "duration_s": duration, "speed_up": speed_up, "wall_s": round(time.perf_counter() - t0, 1),
           **report, "runner": {k: link[k] for k in ("engaged_at_s", "identifications", "passed", "engagements",
                                                     "disengagements", "swaps", "offboard_s", "late_ticks", "ticks",
                                                     "tick_us", "tick_phases_us", "start_late_us", "realtime", "wall_s_median",
                                                     "wall_s_max", "discarded_identifications")},
           "events": [{k: e[k] for k in e if k not in ("checks", "agree_with")} for e in events
                      if e["event"] != "identification" or e["passed"]]}
    design = offline.get(name)
    if design is not None and report["engaged_at_s"] is not None:
        params, te = PAYLOADS[name], report["engaged_at_s"]
        schedule = random_step_schedule(duration, seed=seed)
        other = simulate(params, schedule, duration, seed, controller=EngageAt(Runner(design.document), te, params.clock_start_s))
        k = int(np.searchsorted(other.truth["signals"]["time"] - other.truth["signals"]["time"][0], te))
        out["offline_after_swing_rms_rad"] = _rms(other, k)
        out["vs_offline"] = report["after"]["swing_rms_rad"] / out["offline_after_swing_rms_rad"]
    return out


def mavlink_change_case(change: str, seed: int, speed_up: float, late_after: float, probe_every_s: float) -> dict:
    """A payload change mid-flight over MAVLink (CHANGES[change] at CHANGE_AT_S on the vehicle, probes every
    `probe_every_s` by the runner): mavlink_case's report plus the time from the change to the new controller
    (the runner's first swap after it) and whether it disengaged in between."""
    name, changed = CHANGES[change]
    params = PAYLOADS[name]
    options = ["--change-at", CHANGE_AT_S] + (["--change-length", changed.length] if changed.length != params.length else []) + (
        ["--change-mass", changed.mass] if changed.mass != params.mass else [])
    r = mavlink_case(name, seed, CHANGE_FLIGHT_S, {}, speed_up, late_after, options, ["--probe-every", probe_every_s])
    swaps = [e["t_s"] for e in r["events"] if e["event"] == "swap" and e["t_s"] >= CHANGE_AT_S]
    r["change"], r["new_controller_after_change_s"] = change, (round(swaps[0] - CHANGE_AT_S, 2) if swaps else None)
    r["disengaged_after_change"] = any(e["event"] == "disengage" and CHANGE_AT_S <= e["t_s"] < CHANGE_FLIGHT_S - 1.5
                                       for e in r["events"])
    return r


def mavlink_change_table(rows: list) -> str:
    lines = [f"{'change':>8} {'seed':>4} | {'engaged s':>9} {'new ctl s':>9} {'dis':>3} | {'after change':>12} {'PID':>6} "
             f"{'xPID':>5} | {'tick p99 us':>11} {'cpu p99':>7}"]
    for r in rows:
        a = r.get("after_change") or {}
        lines.append(f"{r['change']:>8} {r['seed']:>4} | {str(r['engaged_at_s']):>9} {str(r['new_controller_after_change_s']):>9} "
                     f"{int(r['disengaged_after_change']):>3} | {_deg(a.get('swing_rms_rad')):>12} {_deg(a.get('pid_swing_rms_rad')):>6} "
                     f"{_num(a.get('ratio')):>5} | {r['runner']['tick_us']['p99']:>11.0f} {r['runner']['tick_us']['cpu_p99']:>7.0f}")
    return "\n".join(lines) + "\n(swing RMS in deg from the change on)"


def mavlink_table(rows: list) -> str:
    lines = [f"{'payload':>8} {'seed':>4} | {'engaged s':>9} {'ids':>3} {'pass':>4} {'eng':>3} {'dis':>3} {'OFFB s':>6} | "
             f"{'after RMS':>9} {'PID':>6} {'xPID':>5} {'xoffline':>8} | {'id wall med':>11} {'max':>5} | "
             f"{'tick p50 us':>11} {'p99 us':>7} {'cpu p99':>7} {'late':>4}"]
    for r in rows:
        after, run = r.get("after") or {}, r["runner"]
        lines.append(
            f"{r['payload']:>8} {r['seed']:>4} | {str(r['engaged_at_s']):>9} {run['identifications']:>3} {run['passed']:>4} "
            f"{r['engagements']:>3} {r['disengagements']:>3} {r['offboard_s']:>6.1f} | {_deg(after.get('swing_rms_rad')):>9} "
            f"{_deg(after.get('pid_swing_rms_rad')):>6} {_num(after.get('ratio')):>5} {_num(r.get('vs_offline')):>8} | "
            f"{_num(run['wall_s_median'], 1):>11} {_num(run['wall_s_max'], 1):>5} | {run['tick_us']['median']:>11.0f} "
            f"{run['tick_us']['p99']:>7.0f} {run['tick_us']['cpu_p99']:>7.0f} {run['late_ticks']:>4}")
    return "\n".join(lines)


def table(rows: list) -> str:
    lines = [f"{'payload':>8} {'seed':>4} | {'engaged s':>9} {'ids':>3} {'swaps':>5} {'dis':>3} | {'after RMS':>9} "
             f"{'PID':>6} {'xPID':>5} {'xoffline':>8} | {'wall med':>8} {'max':>5} | {'id cpu p99 us':>13} {'tick cpu p99 us':>15}"]
    for r in rows:
        after = r.get("after") or {}
        lines.append(
            f"{r['payload']:>8} {r['seed']:>4} | {str(r['engaged_at_s']):>9} {r['identifications']:>3} {r['swaps']:>5} "
            f"{r['disengagements']:>3} | {_deg(after.get('swing_rms_rad')):>9} {_deg(after.get('pid_swing_rms_rad')):>6} "
            f"{_num(after.get('ratio')):>5} {_num(r.get('vs_offline')):>8} | {_num(r['wall_s_median'], 1):>8} "
            f"{_num(r['wall_s_max'], 1):>5} | {r['tick_us']['identifier_cpu_p99']:>13.0f} {r['tick_us']['cpu_p99']:>15.0f}")
    return "\n".join(lines)


def _deg(v):
    return "-" if v is None else f"{math.degrees(v):.2f}"


def _num(v, digits=2):
    return "-" if v is None else f"{v:.{digits}f}"


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seeds", default="11,12,13")
    ap.add_argument("--payloads", default=",".join(PAYLOADS))
    ap.add_argument("--duration", type=float, default=150.0)
    ap.add_argument("--latency", default="2",
                    help="s of flight from an identification's data end to its use, or 'measured': its wall time")
    ap.add_argument("--probe-every", type=float, default=None,
                    help="s between probes besides those the change detection starts (default none)")
    ap.add_argument("--changes", default=",".join(CHANGES), help="the payload-change scenarios (CHANGES)")
    ap.add_argument("--detect-k", type=float, default=None,
                    help="also detect a change of the coupling k (the payload's mass) beyond this fraction (default: off)")
    ap.add_argument("--change", action=argparse.BooleanOptionalAction, default=True,
                    help="also the payload-change scenarios (in process)")
    ap.add_argument("--take-off", action=argparse.BooleanOptionalAction, default=True,
                    help="the flights from take-off (4 payloads, against the offline controller)")
    ap.add_argument("--mavlink", action="store_true", help="fly over loopback MAVLink across processes instead")
    ap.add_argument("--speed-up", type=float, default=2.0, help="--mavlink: the vehicle's speed-up [1]")
    ap.add_argument("--mavlink-changes", action="store_true",
                    help="--mavlink: also the payload-change scenarios over MAVLink (probes every --probe-every, default 15 s)")
    ap.add_argument("--late-after", type=float, default=1.0,
                    help="--mavlink: run-controller's --late-after [vehicle s] (a loaded machine's scheduler is late)")
    a = ap.parse_args(argv)
    latency = None if a.latency == "measured" else float(a.latency)
    if a.detect_k is not None:
        HANDOVER_OPTIONS["detect_k"] = a.detect_k
    seeds = [int(s) for s in a.seeds.split(",")]
    names = a.payloads.split(",")
    if a.mavlink and a.mavlink_changes:
        changed = []
        for seed in seeds:
            for change in a.changes.split(","):
                changed.append(mavlink_change_case(change, seed, a.speed_up, a.late_after, a.probe_every or 15.0))
                print(json.dumps(changed[-1]), flush=True)
        print(mavlink_change_table(changed))
        if not a.take_off:
            return
    if a.take_off or a.mavlink:
        offline = {}
        for name in names:
            design, checks = offline_controller(PAYLOADS[name])
            offline[name] = design
            print(json.dumps({"offline": name, "passed": checks["passed"], "swing_mode": checks["swing_mode"],
                              "failed": [c["check"] for c in checks["checks"] if not c["passed"]]}), flush=True)
        rows = []
        if a.mavlink:
            for seed in seeds:
                for name in names:
                    rows.append(mavlink_case(name, seed, a.duration, offline, a.speed_up, a.late_after))
                    print(json.dumps(rows[-1]), flush=True)
            print(mavlink_table(rows))
            return
        for seed in seeds:
            for name in names:
                rows.append(case(name, seed, a.duration, offline, latency_s=latency, probe_every_s=a.probe_every))
                print(json.dumps(rows[-1]), flush=True)
        print(table(rows))
    if a.change:
        changed, offline = [], {}
        for change in a.changes.split(","):  # the offline controllers of both payloads
            for key, params in ((CHANGES[change][0], PAYLOADS[CHANGES[change][0]]), (change, CHANGES[change][1])):
                if key not in offline:
                    offline[key] = offline_controller(params)[0]
        for seed in seeds:
            for change in a.changes.split(","):
                changed.append(change_case(change, seed, latency, a.probe_every, offline))
                print(json.dumps(changed[-1]), flush=True)
        print(change_table(changed))


def change_table(rows: list) -> str:
    lines = [f"{'change':>8} {'seed':>4} | {'engaged s':>9} {'new ctl s':>9} {'dis':>3} | {'between':>7} {'PID':>6} "
             f"{'xPID':>5} | {'after':>6} {'PID':>6} {'xPID':>5} {'xoff':>5} | {'peak':>5} {'PID':>5} | {'det s':>5} "
             f"{'probes pre/post':>15} | {'tick cpu p99 us':>15}"]
    for r in rows:
        b, a = r["between"], r["after_swap"]
        lines.append(
            f"{r['change']:>8} {r['seed']:>4} | {str(r['engaged_at_s']):>9} {str(r['new_controller_after_change_s']):>9} "
            f"{int(r['disengaged_after_change']):>3} | {_deg(b['swing_rms_rad']):>7} {_deg(b['pid_swing_rms_rad']):>6} "
            f"{_num(b['ratio']):>5} | {_deg(a['swing_rms_rad']):>6} {_deg(a['pid_swing_rms_rad']):>6} {_num(a['ratio']):>5} "
            f"{_num(a.get('vs_offline')):>5} | {_num(b['peak_deg'], 1):>5} {_num(b['pid_peak_deg'], 1):>5} | "
            f"{str(r['detected_after_change_s']):>5} {r['probes_before_change']:>7}/{r['probes_after_swap']:<7} | "
            f"{r['tick_us']['cpu_p99']:>15.0f}")
    return "\n".join(lines) + "\n(swing RMS in deg: between the change and the new controller, and after it; the peak swing between them)"


if __name__ == "__main__":
    sys.exit(main())
