"""In-flight identification (issue 26): the flight so far turned into a controller, and the hand-over
from the vehicle's velocity PID to that MPC and back.

    design, checks = identify_for_control(flight_so_far)    # search, design, guard
    handover = Handover(ts=0.03)                             # the decisions, tick by tick

`identify_for_control` is export-mpc's workflow on the single best validated model of the fast
search (thesis sec. 4.6.2-4.6.3) over windows scaled to the flight's length, with the guard of
control.structured (the structured pendulum within FREQUENCY_GUARD of the identified model's own
dominant swing mode, damping below SWING_DAMPING_MAX). `Handover` records what the vehicle
measures, says when an identification is due, and engages a controller only when it passed every
check, the swing is small and no setpoint step is in progress; it disengages back to the PID when
the swing grows past a bound or the controller fails a tick, and re-identifies on what it sees
after. A `RecursiveDMDc` (models.recursive) runs every tick: an identification passes only when its
swing mode agrees with the recursive model's or the previous identification's. While a controller
flies, a SwingLawMonitor (models.recursive: the pendulum's and the vehicle's laws, which identify
under any controller) watches the pendulum's own frequency w_0 (its length; optionally the
coupling k, the payload's mass); when it moves from what the monitor saw as the controller engaged
(a payload picked up or dropped, a cable length change), a probe starts (a dither on the MPC's command, the
probe's data identified by the recursive fit) and its controller, where it passes, replaces the
engaged one. No change, no probe: the dither costs swing (periodic probes,
HandoverSettings.watch_every_s, are off by default). Core module: flight tables and arrays in, controller
documents and JSON-able events out, no files; the caller runs identifications (in simulated time,
a thread or a worker process) and hands the results back with `deliver`.
"""

from __future__ import annotations

import math
import time
from collections import deque
from dataclasses import dataclass, field

import numpy as np

from ..errors import DataError, SettingError
from ..models.recursive import RecursiveDMDc, SwingLawMonitor
from .structured import dominant_swing_mode

#: the signals the hand-over records each tick (ad_sp is the vertical loop's and not flown here: 0)
RECORDED = ("vn", "ve", "vd", "swing_n", "swing_e", "an_sp", "ae_sp", "vn_sp", "ve_sp")


def search_windows(duration_s: float) -> dict:
    """The search's windows for a flight of `duration_s` [s] (a third for the test window, at most
    50 s; rollout horizons of at most 20 s; training lengths of 30-120 s cut to what remains; delays
    up to a tenth of the training samples at 0.03 s): what issue 21's measurements flew."""
    test = min(50.0, duration_s / 3)
    horizon = min(20.0, test / 2.5)
    train = duration_s - test - 1.0
    return {"test_seconds": test, "horizon_seconds": horizon, "validation_seconds": min(30.0, 2 * horizon),
            "train_seconds": sorted({min(t, train) for t in (30, 60, 90, 120)}),
            "delays": range(2, max(3, min(60, int(train / 0.03 / 10))) + 1)}


def _check(name: str, passed: bool, detail: str) -> dict:
    return {"check": name, "passed": bool(passed), "detail": detail}


#: the in-flight controllers' design options: the solver's unconstrained shortcut (control.solver: the
#: exact optimum in tens of microseconds where no bound binds, OSQP only where one does; the tick's p99)
INFLIGHT_DESIGN = {"solver": {"unconstrained_shortcut": True}}

#: NO_CONTROLLER's errors by the check they fail
_FAILED_CHECK = {"UnstableModelError": "stable", "WrongWayModelError": "direction",
                 "SwingModeMismatchError": "guard", "NoPendulumFitError": "pendulum"}


def recursive_fit(flight, delays: int = 20, early: float = 0.75):
    """The recursive delay regression (models.recursive, forgetting 1: least squares) over a flight
    table's north axis (vn, swing_n from an_sp): (its model, the dominant swing mode {omega [rad/s],
    damping_ratio} of its snapshot after the first `early` fraction of the samples, or None)."""
    rls = RecursiveDMDc(delays, 1.0, ts=flight.ts)
    y = np.column_stack([flight.column("vn"), flight.column("swing_n")])
    u = flight.column("an_sp")[:, None]
    snapshot, mode = int(early * len(u)), None
    for k in range(len(u)):
        rls.update(y[k], u[k])
        if k + 1 == snapshot and rls.updates:
            m = rls.model()
            mode = dominant_swing_mode(m.A, m.B, m.C[[m.outputs.index("swing_n")]], m.ts)
    return rls.model(), mode


def identify_for_control(flight, *, smoothed: bool = False, previous_modes: list | None = None,
                         agree: float = 0.05, design_options: dict | None = None, method: str = "search",
                         recursive_delays: int = 20):
    """The flight so far -> (design or None, checks).

    Parameters
    ----------
    flight : Flight
        The flight table so far (vn, swing_n, an_sp, ... on a uniform grid).
    smoothed : bool
        The table is already smoothed (else smoothing.smooth_flight's thesis defaults first; the
        recursive method takes the raw table).
    previous_modes : list of dict, optional
        Earlier swing modes {omega [rad/s], damping_ratio} (the recursive model's, the previous
        identification's): the new one must agree with one of them within `agree` (relative
        frequency) to pass ("consistent"; an empty list fails it: a controller needs two estimates
        that agree); None: no such check (a controller from a whole flight, as export-mpc makes).
    method : str
        "search": the single best validated DMDc of the fast search (thesis sec. 4.6.2-4.6.3);
        "recursive": the recursive delay regression over the whole table (`recursive_fit`, q =
        `recursive_delays`), its swing mode also checked against its own snapshot at three
        quarters of the table (two estimates that agree, whatever `previous_modes` holds): milliseconds
        instead of seconds, and it identifies data flown under a dithered MPC (Handover's probe).
    design_options : dict, optional
        Options of control.export.design_controller (default INFLIGHT_DESIGN).

    Returns
    -------
    (control.export.Design or None, dict)
        The design when every check passed; checks {passed, checks [{check, passed, detail}],
        swing_mode {omega [rad/s], damping_ratio, k_mps2_rad (the payload's coupling g m_p / m_q),
        tau_s (the thrust lag)} of the structured fit, model {delays, rank},
        seconds {search, design}, samples}.
    """
    from ..models.search import search
    from ..smoothing import smooth_flight
    from .export import NO_CONTROLLER, design_controller

    if method not in ("search", "recursive"):
        raise SettingError(f"method must be 'search' or 'recursive', got {method!r}", setting="method")
    out = {"passed": False, "checks": [], "swing_mode": None, "model": None, "seconds": {},
           "samples": int(len(flight.column("time")))}
    duration = out["samples"] * flight.ts
    t0 = time.perf_counter()
    try:
        if method == "recursive":
            model, early = recursive_fit(flight, recursive_delays)
            previous_modes = list(previous_modes or []) + ([early] if early is not None else [])
            found = f"recursive DMDc q={model.delays} (least squares)"
        elif method == "search":
            table = flight if smoothed else smooth_flight(flight)
            searched = search(table, "dmdc", **search_windows(duration))
            model = searched.fit_selected(searched.select("best")).model_
            found = f"best validated DMDc q={model.delays} p={model.rank}"
    except DataError as exc:
        out["checks"].append(_check("search", False, exc.message))
        out["seconds"]["search"] = time.perf_counter() - t0
        return None, out
    out["seconds"]["search"] = time.perf_counter() - t0
    out["model"] = {"delays": int(model.delays), "rank": int(model.rank)}
    out["checks"].append(_check("search", True, f"{found} on {duration:.1f} s"))
    t1 = time.perf_counter()
    try:
        design = design_controller(model, **(INFLIGHT_DESIGN if design_options is None else design_options))
    except NO_CONTROLLER as exc:
        out["seconds"]["design"] = time.perf_counter() - t1
        out["checks"].append(_check(_FAILED_CHECK.get(type(exc).__name__, "design"), False, exc.message))
        return None, out
    out["seconds"]["design"] = time.perf_counter() - t1
    fit = design.model.provenance["structured_fit"][0]
    mode = {"omega": float(fit["omega_rad_s"]), "damping_ratio": float(fit["damping_ratio"]),
            "k_mps2_rad": float(fit["k_mps2_rad"]), "tau_s": float(fit["tau_s"])}
    out["swing_mode"] = mode
    out["checks"].append(_check("guard", True, f"structured pendulum {fit['omega_rad_s']:.3f} rad/s, damping "
                                f"{fit['damping_ratio']:.3f}, the model's own mode {fit['mode_omega_rad_s']:.3f} rad/s"))
    offs = [mode["omega"] / m["omega"] - 1.0 for m in previous_modes or []]
    if previous_modes is not None:
        out["checks"].append(_check("consistent", any(abs(o) <= agree for o in offs),
                                    "no earlier swing mode to agree with" if not offs else
                                    f"swing mode {', '.join(f'{100 * o:+.1f}%' for o in offs)} from the earlier estimates "
                                    f"(the recursive model's, the previous identification's, a recursive fit's own "
                                    f"snapshot; at most {100 * agree:g}% from one)"))
    out["passed"] = all(c["passed"] for c in out["checks"])
    return (design if out["passed"] else None), out


@dataclass
class HandoverSettings:
    """The hand-over's schedule and bounds.

    identify_every_s [s]: between identifications while the PID flies; first_after_s [s]: flight
    before the first (and after a disengagement); window_s [s]: identify on at most the last this
    many seconds; engage_below_deg [deg]: the swing amplitude (largest swing over the last swing
    period) below which a controller engages (None: half the controller's soft swing bound);
    disengage_above_deg [deg]: the swing that hands back to the PID (None: twice the soft bound);
    quiet_s [s]: no setpoint change for this long before engaging; agree [1]: an identification's
    swing mode agrees with the recursive model's or the previous identification's within this (its
    "consistent" check); detect: while a controller flies, a move of the SwingLawMonitor's
    pendulum frequency w_0 (models.recursive, memory monitor_memory_s [s]) by more than
    detect_omega [1] (relative) from its estimate as the controller engaged (or the first after a
    swap), each on at least detect_evidence_s [s] of swing, starts a probe, and a passing probe so
    started replaces the engaged controller (False: no detection). Only for a payload whose swing
    the swing law explained, while the PID flew, to detect_explained at best (a single pendulum
    0.96-0.99 over 150 s; a double pendulum's upper link 0.86-0.88, its fitted frequency wandering
    by 5-21 % under the MPC with no change; a cable length change moves it 20-100 %). detect_k [1]:
    also on the coupling k (the payload's mass) moving by more than this, on detect_k_evidence_s
    [s] (None, the default: k comes from the vehicle's small reaction to the swing, and on seeds
    1-4 a setpoint step under the MPC moved it by 60-150 % with no change, a mass change by 50-130 %);
    watch_every_s, watch_s [s]: besides, a probe starts every watch_every_s (None: only on a
    detection; the dither costs swing, 1.3-1.8x the undithered controller's RMS at 15 s): for
    watch_s a dither of +-dither_mps2 [m/s^2] (north, held 0.3-1.5 s at random) rides on the
    controller's command, and the probe's data alone are identified by the recursive fit
    (identify_for_control's method "recursive": data flown under an undithered MPC identify poorly,
    its swing damped and its input a function of its state); a passing periodic probe whose swing
    mode is `change` [1] from the engaged controller's replaces it; thrust_lag_s [s]: the monitor's
    lag before a controller gives its fit's; latency_s [s of flight]: an identification's result is used
    this long after its data end (None: after its measured wall time, which each event reports; a
    number is the deterministic stand-in); recursive_delays: q of the recursive model
    (models.recursive) that runs every tick.
    """

    identify_every_s: float = 5.0
    first_after_s: float = 15.0
    window_s: float = 120.0
    engage_below_deg: float | None = None
    disengage_above_deg: float | None = None
    quiet_s: float = 3.0
    agree: float = 0.05
    detect: bool = True
    detect_omega: float = 0.15
    detect_k: float | None = None
    detect_evidence_s: float = 4.0
    detect_explained: float = 0.92
    detect_k_evidence_s: float = 6.0
    monitor_memory_s: float = 12.0
    watch_every_s: float | None = None
    watch_s: float = 10.0
    dither_mps2: float = 0.3
    change: float = 0.10
    thrust_lag_s: float = 0.06
    latency_s: float | None = 2.0
    recursive_delays: int = 20

    def __post_init__(self):
        for name in ("identify_every_s", "first_after_s", "window_s", "watch_s", "change", "detect_omega",
                     "detect_evidence_s", "detect_explained", "detect_k_evidence_s", "monitor_memory_s", "thrust_lag_s"):
            if not getattr(self, name) > 0:
                raise DataError(f"{name} must be positive, got {getattr(self, name)}")
        for name in ("engage_below_deg", "disengage_above_deg"):
            value = getattr(self, name)
            if value is not None and not (0 < value < 90):
                raise DataError(f"{name} must be in (0, 90) deg, got {value}")
        if self.latency_s is not None and not self.latency_s >= 0:
            raise DataError(f"latency_s must be non-negative, got {self.latency_s}")
        if not 0 <= self.dither_mps2 <= 2.0:
            raise DataError(f"dither_mps2 must be in [0, 2] m/s^2, got {self.dither_mps2}")
        if self.detect_k is not None and not self.detect_k > 0:
            raise DataError(f"detect_k must be positive or None, got {self.detect_k}")
        if self.watch_every_s is not None and not self.watch_s <= self.watch_every_s:
            raise DataError(f"a probe (watch_s {self.watch_s} s) must fit between probes (watch_every_s {self.watch_every_s} s)")


@dataclass
class Request:
    """An identification to run: identify_for_control(flight, previous_modes=..., **options)."""

    t: float
    flight: object
    previous_modes: list
    kind: str  # "identify" (the PID flies) or "watch" (a probe of the controller flying)
    options: dict = field(default_factory=dict)  # identify_for_control's (a probe's: method "recursive")
    monitor: dict | None = None  # the SwingLawMonitor's estimate as the request was made (logged with its result)


@dataclass
class Handover:
    """The PID-to-MPC hand-over's state, tick by tick (module docstring).

    Each tick: `step(t, signals)` returns the acceleration command (north, east) [m/s^2] of the
    engaged controller, or NaN (the PID flies); `observe(t, signals, applied)` records the measured
    signals and the acceleration setpoints in effect; `request(t)` gives an identification to run
    (a Request) when one is due, whose result goes back through `deliver(request, design, checks,
    wall_s, runner)`. `events` holds every identification and decision (JSON-able).
    """

    ts: float
    runner_factory: object  # a controller document -> its runner (runner.Runner: the layer above builds it)
    settings: HandoverSettings = field(default_factory=HandoverSettings)
    events: list = field(default_factory=list)

    def __post_init__(self):
        self._columns = {name: [] for name in ("time", *RECORDED)}
        self.t0 = None
        self.since = None  # the first instant identification uses (take-off, or a disengagement)
        self.next_identification = None
        self.pending = []  # (available_at, runner or None, checks, request)
        self.ready = None  # (runner, checks): passed, waiting for a small swing
        self.engaged = None  # (runner, checks): flying
        self.last_mode = None  # the swing mode of the last identification that had one
        self.first_engaged_s = None
        self.recursive = RecursiveDMDc(self.settings.recursive_delays, 0.999, ts=self.ts)
        self.monitor = SwingLawMonitor(self.ts, self.settings.thrust_lag_s, memory_s=self.settings.monitor_memory_s)
        self.baseline = None  # the monitor's estimate the engaged controller is compared with (None: not yet)
        self.baseline_k = None  # and its first on the evidence k needs
        self.detected = None  # the detection that started the probe under way, or None
        self.failed_probes = 0  # the detection's probes that failed in a row
        self.pendulum_explained = 0.0  # the most of the swing the monitor's swing law explained while the PID flew
        self._swing = deque()
        self._last_reference = None
        self._reference_changed = -math.inf
        self.probe_from = None  # the start of the probe under way (the dither on), or None
        self._dither = np.zeros(2)  # the dither [m/s^2] (north, east) and when it next switches [s]
        self._dither_switch = -math.inf
        self._dither_rng = np.random.default_rng(26)  # deterministic: the same flight gives the same dither

    # --- recording -------------------------------------------------------------------------------
    def observe(self, t: float, signals: dict, applied: tuple[float, float]) -> None:
        """Record one tick: the measured signals and the acceleration setpoints (north, east) [m/s^2]
        in effect from this tick on; the recursive model absorbs it."""
        if self.t0 is None:
            self.t0 = self.since = t
            self.next_identification = t + self.settings.first_after_s
        cols = self._columns
        cols["time"].append(t)
        for name in RECORDED:
            cols[name].append(float(signals.get(name, 0.0)))
        cols["an_sp"][-1], cols["ae_sp"][-1] = float(applied[0]), float(applied[1])
        self.recursive.update((signals["vn"], signals["swing_n"]), (applied[0],))
        self.monitor.update(signals["swing_n"], applied[0], signals["vn"])
        self._swing.append((t, math.hypot(signals["swing_n"], signals.get("swing_e", 0.0))))
        reference = (signals.get("vn_sp", 0.0), signals.get("ve_sp", 0.0))
        if self._last_reference is not None and reference != self._last_reference:
            self._reference_changed = t
        self._last_reference = reference

    def flight_so_far(self, seconds: float):
        """The recorded flight since `since`, at most its last `seconds`, as a flight table (table.Flight)."""
        from ..table import Flight, new_meta

        time_ = np.asarray(self._columns["time"])
        first = int(np.searchsorted(time_, max(self.since, time_[-1] - seconds) - 1e-9))
        data = {name: np.asarray(values[first:], dtype=float) for name, values in self._columns.items()}
        data["time"] = time_[first] + self.ts * np.arange(len(data["time"]))  # the tick grid
        data["ad_sp"] = np.zeros(len(data["time"]))
        return Flight(data, new_meta(self.ts, {"name": "in-flight", "sha256": None, "format": "in-flight"}))

    def recursive_mode(self) -> dict | None:
        """The recursive model's dominant swing mode {omega [rad/s], damping_ratio}, or None."""
        if self.recursive.samples * self.ts < self.settings.first_after_s - 1e-9:
            return None
        m = self.recursive.model()
        return dominant_swing_mode(m.A, m.B, m.C[[m.outputs.index("swing_n")]], m.ts)

    # --- identification --------------------------------------------------------------------------
    def request(self, t: float) -> Request | None:
        """The identification due now, if any: while the PID flies, on the flight since `since` (at
        most window_s), agreeing with the recursive model or the previous identification; while a
        controller flies, at the end of each probe, on the probe's data (the recursive fit)."""
        if self.next_identification is None or t + 1e-9 < self.next_identification:
            return None
        s = self.settings
        if self.engaged is None:
            self.next_identification = t + s.identify_every_s
            modes = [m for m in (self.recursive_mode(), self.last_mode) if m is not None]
            return Request(t, self.flight_so_far(s.window_s), modes, "identify", monitor=self.monitor.estimate())
        if self.probe_from is None:  # the dither on from now (from zero); identify when it has flown watch_s
            self.probe_from, self.next_identification = t, t + s.watch_s
            self._dither, self._dither_switch = np.zeros(2), -math.inf
            return None
        start, self.probe_from = self.probe_from, None
        self.next_identification = None if s.watch_every_s is None else start + s.watch_every_s
        return Request(t, self.flight_so_far(t - start), [], "watch", {
            "method": "recursive", "recursive_delays": s.recursive_delays,
            # a least-squares fit of a lightly damped pendulum on 10 s may land just outside the unit
            # circle: projected onto it (the structured model and its guard decide what flies)
            "design_options": {**INFLIGHT_DESIGN, "stabilise": True}})

    def deliver(self, request: Request, design, checks: dict, wall_s: float, runner=None) -> None:
        """The result of `request`, usable from request.t + latency_s (None: + `wall_s`, its measured
        cost) (`runner`: the design's runner, built and self-tested by the caller off the tick; else built here)."""
        if design is not None and runner is None:
            runner = self._runner(design.document)
        latency = wall_s if self.settings.latency_s is None else self.settings.latency_s
        self.pending.append((request.t + latency, runner, dict(checks, wall_s=round(wall_s, 3)), request))
        self.pending.sort(key=lambda p: p[0])

    def _take_pending(self, t: float) -> None:
        while self.pending and self.pending[0][0] <= t + 1e-9:
            _, runner, checks, request = self.pending.pop(0)
            self.events.append({"event": "identification", "kind": request.kind, "t_s": self._rel(t),
                                "data_end_s": self._rel(request.t), "data_s": round(checks["samples"] * self.ts, 2),
                                "passed": checks["passed"], "swing_mode": checks["swing_mode"],
                                "agree_with": request.previous_modes, "model": checks["model"],
                                "monitor": request.monitor,
                                "wall_s": checks["wall_s"],
                                "seconds": {k: round(v, 3) for k, v in checks["seconds"].items()},
                                "checks": checks["checks"]})
            if checks["swing_mode"] is not None:
                self.last_mode = checks["swing_mode"]
            if request.kind == "watch":
                if self.engaged is not None:
                    self._probed(t, runner, checks)
                continue
            # the newest evidence while the PID flies: a passing controller waits, a failure withdraws it
            self.ready = (runner, checks) if runner is not None and self.engaged is None else None

    def _probed(self, t: float, runner, checks: dict) -> None:
        """A probe's result while a controller flies: its controller (`runner`, None where it failed)
        replaces the engaged one when the monitor's detection started the probe, or (a periodic
        probe) its swing mode moved more than `change`. After a failed probe the monitor's baseline
        stays (a change still seen starts another probe), after a second in a row it is taken anew;
        with periodic probes, a failed probe or a swap starts the next at once."""
        swapped, detected, self.detected = False, self.detected, None
        self.failed_probes = self.failed_probes + 1 if runner is None and detected is not None else 0
        if self.failed_probes >= 2:  # the detection's second failed probe: the monitor's reference anew
            self.baseline = self.baseline_k = None
            self.failed_probes = 0
        if runner is not None:
            off = checks["swing_mode"]["omega"] / self.engaged[1]["swing_mode"]["omega"] - 1.0
            why = (f"the monitor saw the payload change ({detected}) and the probe's controller passed (swing mode "
                   f"{100 * off:+.1f}% from the engaged one's)" if detected is not None else
                   f"a probe's swing mode is {100 * off:+.1f}% from the engaged controller's (more than "
                   f"{100 * self.settings.change:g}%)" if abs(off) > self.settings.change else None)
            if why is not None:  # the payload changed: fly the new controller
                runner.reset()
                self.engaged, swapped = (runner, checks), True
                self._decide(t, "swap", why)
                self.monitor.set_lag(checks["swing_mode"]["tau_s"])
                self.monitor.reset()  # the new payload's evidence alone from now on
            self.baseline = self.baseline_k = None  # the monitor's next estimates are what the flying controller is compared with
        if self.settings.watch_every_s is not None and (runner is None or swapped) and self.probe_from is None:
            self.next_identification = min(self.next_identification, t)

    def _watch(self, t: float) -> None:
        """While a controller flies and no probe is under way: the monitor's pendulum frequency w_0
        and coupling k against its baselines (taken first); a move of w_0 by more than detect_omega or
        of k by more than detect_k (relative; k's to at least 1 m/s^2/rad) starts a probe now."""
        s = self.settings
        estimate = self.monitor.estimate()
        if estimate is None or estimate["evidence_s"] < s.detect_evidence_s:
            return
        if self.baseline is None:
            self.baseline = estimate
        if s.detect_k is not None and self.baseline_k is None and estimate["evidence_s"] >= s.detect_k_evidence_s:
            self.baseline_k = estimate
        dw = estimate["omega_pendulum"] / self.baseline["omega_pendulum"] - 1.0
        moved = [f"pendulum frequency {100 * dw:+.1f}% (more than {100 * s.detect_omega:g}%)"] if abs(dw) > s.detect_omega else []
        if s.detect_k is not None and self.baseline_k is not None and estimate["evidence_s"] >= s.detect_k_evidence_s:
            dk = (estimate["k_mps2_rad"] - self.baseline_k["k_mps2_rad"]) / max(abs(self.baseline_k["k_mps2_rad"]), 1.0)
            if abs(dk) > s.detect_k:
                moved.append(f"coupling {100 * dk:+.0f}% (more than {100 * s.detect_k:g}%)")
        if moved:
            moved = " and ".join(moved)
            self.next_identification = t if self.next_identification is None else min(self.next_identification, t)
            self.detected = moved
            self.events.append({"event": "change", "t_s": self._rel(t), "why": f"the monitor's {moved} from "
                                "what it saw as the controller engaged: a probe", "monitor": estimate,
                                "baseline": self.baseline, "baseline_k": self.baseline_k})

    def _runner(self, document):
        return self.runner_factory(document)

    # --- decisions -------------------------------------------------------------------------------
    def _rel(self, t: float) -> float:
        return round(t - self.t0, 3)

    def _decide(self, t: float, what: str, why: str) -> None:
        self.events.append({"event": what, "t_s": self._rel(t), "why": why})

    def _amplitude(self, t: float, period_s: float) -> float:
        """The largest swing [rad] over the last `period_s`."""
        while self._swing and self._swing[0][0] < t - max(period_s, 10.0):
            self._swing.popleft()
        return max((a for s, a in self._swing if s >= t - period_s), default=0.0)

    def _bounds(self, runner) -> tuple[float, float]:
        """(engage below, disengage above) [rad] for `runner`'s controller."""
        from .mpc import SWING_LIMIT_MIN_DEG

        soft = runner.document["bounds"].get("swing_limit") or math.radians(SWING_LIMIT_MIN_DEG)
        s = self.settings
        engage = math.radians(s.engage_below_deg) if s.engage_below_deg is not None else 0.5 * soft
        disengage = math.radians(s.disengage_above_deg) if s.disengage_above_deg is not None else 2.0 * soft
        return engage, disengage

    def step(self, t: float, signals: dict) -> tuple[float, float]:
        """The acceleration command (north, east) [m/s^2] this tick: the engaged controller's, or NaN
        (the PID flies). Takes finished identifications, engages and disengages as it goes."""
        self._take_pending(t)
        if self.engaged is None and self.ready is not None:
            runner, checks = self.ready
            engage, _ = self._bounds(runner)
            amplitude = self._amplitude(t, 2 * math.pi / checks["swing_mode"]["omega"])
            if amplitude < engage and t - self._reference_changed >= self.settings.quiet_s:
                runner.reset()
                self.engaged, self.ready = (runner, checks), None
                w = self.settings.watch_every_s
                self.next_identification = None if w is None else t + w
                self.monitor.set_lag(checks["swing_mode"]["tau_s"])
                self.baseline = self.baseline_k = None
                self.first_engaged_s = self._rel(t) if self.first_engaged_s is None else self.first_engaged_s
                self._decide(t, "engage", f"swing {math.degrees(amplitude):.1f} deg over the last period "
                             f"< {math.degrees(engage):.1f} deg, no setpoint change for {self.settings.quiet_s:g} s")
        if self.monitor.samples % 10 == 0:
            if self.engaged is None:
                estimate = self.monitor.estimate()
                if estimate is not None and estimate["evidence_s"] >= self.settings.detect_evidence_s:
                    self.pendulum_explained = max(self.pendulum_explained, estimate["explained"])
            elif (self.settings.detect and self.probe_from is None and not self.pending
                  and self.pendulum_explained >= self.settings.detect_explained):
                self._watch(t)
        if self.engaged is None:
            return math.nan, math.nan
        runner, _ = self.engaged
        _, disengage = self._bounds(runner)
        swing = math.hypot(signals["swing_n"], signals.get("swing_e", 0.0))
        why = None
        if swing > disengage:
            why = f"swing {math.degrees(swing):.1f} deg > {math.degrees(disengage):.1f} deg"
        else:
            try:
                out = runner.command(signals)
            except DataError as exc:
                why = f"the controller refused a tick: {exc.message}"
            else:
                if runner.status not in (None, "solved", "solved inaccurate"):
                    why = f"the MPC's solver ended {runner.status!r}"
        if why is None:
            if self.probe_from is not None and self.settings.dither_mps2 > 0:
                out = self._dithered(t, runner, out, signals)
            return out.get("an_sp", math.nan), out.get("ae_sp", math.nan)
        self.disengage(t, why)
        return math.nan, math.nan

    def disengage(self, t: float, why: str) -> None:
        """Back to the PID now (for `why`: a check of this tick, or the caller's: the link, a late
        tick, the vehicle leaving OFFBOARD); identify afresh on what it flies from now on."""
        self.engaged, self.ready, self.last_mode, self.pending, self.since = None, None, None, [], t
        self.probe_from, self.baseline, self.baseline_k, self.detected = None, None, None, None
        self.recursive.reset()
        self.next_identification = t + self.settings.first_after_s
        self._decide(t, "disengage", why + "; identifying afresh on what the PID flies from now on")

    def _dithered(self, t: float, runner, out: dict, signals: dict) -> dict:
        """The controller's command `out` with the probe's dither added (a random +-dither_mps2 on
        the north axis, held 0.3-1.5 s), within the controller's and the vehicle's acceleration bounds
        and the vehicle's jerk bound from the setpoint in effect; the runner told what flies (its
        estimator predicts with the command applied)."""
        if t + 1e-9 >= self._dither_switch:
            # north only: the axis the recursive fit identifies (an east dither only costs swing, and on a
            # vehicle flying north alone it winds the east disturbance estimate up to the input bound)
            self._dither = self.settings.dither_mps2 * self._dither_rng.choice((-1.0, 1.0), size=2) * (1.0, 0.0)
            self._dither_switch = t + self._dither_rng.uniform(0.3, 1.5)
        names = list(runner.inputs)
        previous = np.array([float(signals.get(n, 0.0)) for n in names])
        wanted = np.array([out[n] + self._dither[("an_sp", "ae_sp").index(n)] for n in names])
        applied = runner.limits.bound_acceleration(np.clip(wanted, runner.accel_min, runner.accel_max), previous, runner.ts)
        runner.last_command = applied
        return dict(zip(names, applied.tolist()))

    def summary(self) -> dict:
        """Counts and times of the flight so far (JSON-able)."""
        kinds = [e["event"] for e in self.events]
        walls = [e["wall_s"] for e in self.events if e["event"] == "identification"]
        return {"engaged_at_s": self.first_engaged_s, "identifications": kinds.count("identification"),
                "passed": sum(1 for e in self.events if e["event"] == "identification" and e["passed"]),
                "engagements": kinds.count("engage"), "disengagements": kinds.count("disengage"),
                "swaps": kinds.count("swap"), "changes_detected": kinds.count("change"), "wall_s_max": max(walls, default=None),
                "wall_s_median": float(np.median(walls)) if walls else None, "engaged_now": self.engaged is not None}


class InflightHook:
    """The simulator's controller hook (sim.simulate's `controller`) flying a Handover in process:
    identification runs synchronously in simulated time, its result used latency_s later; the wall
    time of every tick without identification is kept in `tick_seconds` (the identifier's and the
    MPC's cost, what the runner pays per tick; identifications run in a worker there)."""

    def __init__(self, runner_factory, ts: float = 0.03, settings: HandoverSettings | None = None,
                 identify=identify_for_control, **identify_options):
        self.ts = ts
        self.handover = Handover(ts, runner_factory, settings or HandoverSettings())
        self.identify, self.identify_options = identify, identify_options
        self.tick_seconds = []  # per tick: the hand-over's decisions, the MPC when engaged, the recording and identifier
        self.identifier_seconds = []  # per tick: the recording, the recursive update and the schedule alone
        #: the same as this thread's CPU time (without the waits of a loaded machine's scheduler)
        self.tick_cpu_seconds, self.identifier_cpu_seconds = [], []
        self.commands = []  # (t, north, east) the flight's commands, NaN where the PID flew

    def command(self, t: float, signals: dict) -> tuple[float, float]:
        h = self.handover
        start, cpu_start = time.perf_counter(), time.thread_time()
        north, east = h.step(t, signals)
        applied = (signals["an_sp"] if math.isnan(north) else north, signals["ae_sp"] if math.isnan(east) else east)
        middle, cpu_middle = time.perf_counter(), time.thread_time()
        h.observe(t, signals, applied)
        request = h.request(t)
        end, cpu_end = time.perf_counter(), time.thread_time()
        self.tick_seconds.append(end - start)
        self.identifier_seconds.append(end - middle)
        self.tick_cpu_seconds.append(cpu_end - cpu_start)
        self.identifier_cpu_seconds.append(cpu_end - cpu_middle)
        if request is not None:
            start = time.perf_counter()
            design, checks = self.identify(request.flight, previous_modes=request.previous_modes,
                                           agree=h.settings.agree, **{**self.identify_options, **request.options})
            runner = None if design is None else h._runner(design.document)
            h.deliver(request, design, checks, time.perf_counter() - start, runner)
        return north, east


def fly_identifying(params, schedule, duration: float, runner_factory, seed: int = 0,
                    settings: HandoverSettings | None = None, payload_change=None, ts: float = 0.03):
    """A simulated flight from take-off with the PID flying and the hand-over identifying in flight
    (InflightHook; `runner_factory`: document -> runner, e.g. runner.Runner): (sim.SimResult, the hook)."""
    from ..sim import simulate

    hook = InflightHook(runner_factory, ts, settings)
    return simulate(params, schedule, duration, seed, controller=hook, payload_change=payload_change), hook


def _swing_rms(result, first: int, last: int | None = None) -> float | None:
    """RMS of the true swing (north and east, link 1) [rad] over samples first..last of the log grid."""
    sig = result.truth["signals"]
    a = np.hypot(np.asarray(sig["swing_n"])[first:last], np.asarray(sig["swing_e"])[first:last])
    return float(np.sqrt(np.mean(a * a))) if a.size else None


def swing_spans(result, pid, engaged_at_s: float | None) -> dict:
    """Swing RMS [rad] of `result` before and after `engaged_at_s` [s from take-off] (None: never
    engaged) and after the payload change if any, each with the PID's (`pid`, or None) over the same
    span and their ratio: {before, after, after_change: {swing_rms_rad, pid_swing_rms_rad, ratio}}."""
    time_ = np.asarray(result.truth["signals"]["time"])
    rel = time_ - time_[0]
    spans, out = {}, {}
    if engaged_at_s is not None:
        k = int(np.searchsorted(rel, engaged_at_s))
        spans["before"], spans["after"] = (0, k), (k, None)
    change = result.truth.get("payload_change")
    if change is not None:
        k = int(np.searchsorted(rel, change["time_s"]))
        spans["after_change"] = (k, None)
    for name, (first, last) in spans.items():
        ours, theirs = _swing_rms(result, first, last), None if pid is None else _swing_rms(pid, first, last)
        out[name] = {"swing_rms_rad": ours, "pid_swing_rms_rad": theirs,
                     "ratio": ours / theirs if ours is not None and theirs else None}
    return out


def mavlink_spans(result, pid) -> dict:
    """The in-flight report of a flight over MAVLink as the vehicle saw it: the first OFFBOARD
    entry as the engagement [s from take-off], the spans in and out of OFFBOARD, and the swing
    before and after the engagement against the PID alone (`pid`, or None) over the same spans."""
    record = result.truth["mavlink"]
    start = float(result.truth["signals"]["time"][0])
    entries = [m["time_s"] - start for m in record["modes"] if m["mode"] == "OFFBOARD"]
    engaged = round(entries[0], 3) if entries else None
    return {"engaged_at_s": engaged, "engagements": len(entries), "offboard_s": record["offboard_s"],
            "disengagements": sum(1 for a, b in zip(record["modes"], record["modes"][1:]) if a["mode"] == "OFFBOARD"),
            **swing_spans(result, pid, engaged)}


def span_report(result, pid, hook) -> dict:
    """The in-flight flight against the PID alone (`pid`, or None) on the same schedule, seed and noise: the hand-over's
    summary, swing RMS [rad] before and after the first engagement (and the PID's over the same
    spans, their ratio), after the payload change if any, and the per-tick cost [us] (wall, and this
    thread's CPU time)."""
    h = hook.handover
    out = dict(h.summary())
    out.update(swing_spans(result, pid, h.first_engaged_s))
    out["tick_us"] = {}
    for key, values in (("", hook.tick_seconds), ("identifier_", hook.identifier_seconds),
                        ("cpu_", hook.tick_cpu_seconds), ("identifier_cpu_", hook.identifier_cpu_seconds)):
        us = np.asarray(values) * 1e6
        out["tick_us"].update({f"{key}median": float(np.median(us)), f"{key}p99": float(np.percentile(us, 99))})
    return out
