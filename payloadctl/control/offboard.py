"""MAVLink front end of the runner: measurements from PX4 in, acceleration setpoints out (pymavlink);
for a shaper file (ShaperRunner) the shaped velocity setpoints out instead (VELOCITY_TYPE_MASK).

Inputs: LOCAL_POSITION_NED (vx, vy, vz [m/s]) and NAMED_VALUE_FLOAT "swing_n"/"swing_e"
[rad], or, for a controller with swing_source "estimate", ATTITUDE_QUATERNION (q1..q4) from
which the runner estimates the swing (optionally "vn_sp"/"ve_sp" [m/s], the velocity reference; otherwise the fixed
`reference`). Output every controller period: SET_POSITION_TARGET_LOCAL_NED in
MAV_FRAME_LOCAL_NED with TYPE_MASK (position, velocity, yaw and yaw rate ignored: the
acceleration afx, afy, afz is the setpoint; afz holds zero vertical speed, afz = -K_VD vd).
A horizontal axis the controller has no input for (ae_sp of a north-only controller) gets
the reference velocity instead (`type_mask`): the vehicle's velocity loop holds it, so no
zero acceleration is ever commanded by omission.

Safety: setpoints stream for `prestream_s` before offboard mode is requested (PX4 refuses
offboard without a live stream); if a measurement is older than `stale_after_s`, a tick
starts later than one period after it was due, a tick takes longer than a period (the
`late_after_s` slack, one period by default), a measurement is not finite (NaN, inf), or the QP
fails, the front end stops commanding for good and returns, so PX4's offboard-loss failsafe
(COM_OF_LOSS_T, COM_OBL_RC_ACT) takes over. It never sends a "last good" setpoint again.

Times (periods, staleness, deadlines, pre-stream, duration, time_boot_ms) are in vehicle
seconds; `speed_up` > 1 flies a simulated vehicle running that much faster than real time,
and a vehicle clock (time_boot_ms) running at another rate stops commanding too.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass

from ..constants import VELOCITY_OF
from ..errors import DataError, SettingError

#: acceleration only: ignore x, y, z, vx, vy, vz, yaw, yaw rate (bits 0-5, 10, 11); FORCE bit clear
TYPE_MASK = 1 | 2 | 4 | 8 | 16 | 32 | 1024 | 2048
#: velocity only (a shaper file: the shaped velocity setpoint): ignore x, y, z, afx, afy, afz, yaw, yaw rate
VELOCITY_TYPE_MASK = 1 | 2 | 4 | 64 | 128 | 256 | 1024 | 2048
FRAME = 1  # MAV_FRAME_LOCAL_NED
MAV_AUTOPILOT_INVALID = 8  # the autopilot type of a GCS or companion computer's heartbeat
PX4_CUSTOM_MAIN_MODE_OFFBOARD = 6
PX4_CUSTOM_MAIN_MODE_POSCTL = 3  # position control: the pilot's sticks through the vehicle's velocity PID
MAV_RESULT_ACCEPTED = 0
MAV_CMD_DO_SET_MODE = 176
K_VD = 1.0  # vertical speed hold gain [1/s]
#: per horizontal axis (north, east): the controller input, its type_mask velocity and acceleration bits
AXES = (("an_sp", 8, 64), ("ae_sp", 16, 128))


def type_mask(inputs) -> int:
    """TYPE_MASK, with each horizontal axis the controller has no input for switched from
    acceleration to velocity (the reference: the vehicle's velocity loop holds that axis);
    `inputs` None (a shaper runner, which commands velocities): VELOCITY_TYPE_MASK."""
    if inputs is None:
        return VELOCITY_TYPE_MASK
    mask = TYPE_MASK
    for name, velocity_bit, accel_bit in AXES:
        if name not in inputs:
            mask = (mask & ~velocity_bit) | accel_bit
    return mask


#: a measurement older than this stops commanding [s]: several missed updates of PX4's 30-50 Hz
#: LOCAL_POSITION_NED, a quarter of its 1 s offboard-loss timeout (COM_OF_LOSS_T); 0.1 s stopped
#: the loopback demo after 4 setpoints on a busy laptop (issue 21)
STALE_AFTER_S = 0.25


@dataclass(frozen=True)
class LinkSettings:
    """How OffboardLink talks to the vehicle: the fixed velocity `reference` (vn_sp, ve_sp) [m/s]
    used where the vehicle sends none; the safety stops `stale_after_s`, `late_after_s` (None:
    one controller period) and `duration_s` (None: until a stop) [vehicle s]; `prestream_s` of
    setpoints before offboard mode is requested (if `request_offboard`); `connect_timeout_s` for
    the autopilot's first heartbeat [s]; this end's MAVLink (`source_system`, `source_component`);
    the autopilot listened to (`target_system`, None: the first); `speed_up` of a simulated vehicle."""

    reference: tuple[float, float] = (0.0, 0.0)
    stale_after_s: float = STALE_AFTER_S
    prestream_s: float = 1.0
    request_offboard: bool = True
    duration_s: float | None = None
    connect_timeout_s: float = 10.0
    source_system: int = 1
    source_component: int = 191
    late_after_s: float | None = None
    speed_up: float = 1.0
    target_system: int | None = None


class MavlinkPeer:
    """What every peer of the autopilot does on `connect`: open the link, take the first autopilot's
    messages (measurements, its mode, its command acknowledgements), heartbeat, check the vehicle's
    clock. `OffboardLink` flies a controller file; `InflightLink` identifies one in flight."""

    def __init__(self, connect: str, settings: LinkSettings, ts: float):
        self.connect = connect
        reference = settings.reference
        self.reference = {"vn_sp": float(reference[0]), "ve_sp": float(reference[1] if len(reference) > 1 else 0.0)}
        self.settings = settings
        self.late_after_s = ts if settings.late_after_s is None else settings.late_after_s  # deadline slack [s]
        #: the autopilot listened to: (system, component) of the first autopilot HEARTBEAT (of
        #: `target_system` when given); every other sender's messages are ignored and counted
        self.target: tuple[int, int] | None = None
        self.ignored: dict[str, int] = {}  # "system/component" -> messages ignored
        self.values: dict[str, tuple[float, float]] = {}  # name -> (value, arrival monotonic time)
        self.sent = 0
        self.worst_tick_s = 0.0
        self.clock_samples: list[tuple[float, float]] = []  # (vehicle time_boot [s], arrival) first and last
        self.vehicle_mode: int | None = None  # the autopilot's HEARTBEAT custom_mode
        self.mode_acks: list[int] = []  # MAV_CMD_DO_SET_MODE results (MAV_RESULT) not yet looked at

    def _sources(self) -> str:
        """The needed measurements by the message that carries them, e.g. "LOCAL_POSITION_NED
        vn, vd; NAMED_VALUE_FLOAT swing_n"."""
        carriers = {"vn": "LOCAL_POSITION_NED", "ve": "LOCAL_POSITION_NED", "vd": "LOCAL_POSITION_NED",
                    "qw": "ATTITUDE_QUATERNION", "qx": "ATTITUDE_QUATERNION", "qy": "ATTITUDE_QUATERNION",
                    "qz": "ATTITUDE_QUATERNION", "an_sp": "POSITION_TARGET_LOCAL_NED",
                    "ae_sp": "POSITION_TARGET_LOCAL_NED"}
        by_message: dict[str, list[str]] = {}
        for name in self._needed():
            by_message.setdefault(carriers.get(name, "NAMED_VALUE_FLOAT"), []).append(name)
        return "; ".join(f"{message} {', '.join(names)}" for message, names in by_message.items())

    def _drain(self, link) -> None:
        while True:
            msg = link.recv_match(blocking=False)
            if msg is None:
                return
            now = time.monotonic()
            kind = msg.get_type()
            if kind == "BAD_DATA":
                continue
            sender = (msg.get_srcSystem(), msg.get_srcComponent())
            if self.target is None and kind == "HEARTBEAT" and self._is_autopilot(msg):
                self.target = sender
            if sender != self.target:  # before the autopilot's heartbeat nothing is taken
                if self.target is not None:
                    key = f"{sender[0]}/{sender[1]}"
                    self.ignored[key] = self.ignored.get(key, 0) + 1
                continue
            if kind == "LOCAL_POSITION_NED":
                self._clock_sample(msg.time_boot_ms * 1e-3, now)
                for name, value in (("vn", msg.vx), ("ve", msg.vy), ("vd", msg.vz)):
                    self.values[name] = (float(value), now)
            elif kind == "HEARTBEAT":
                self.vehicle_mode = int(msg.custom_mode)
            elif kind == "POSITION_TARGET_LOCAL_NED":  # the acceleration setpoint the vehicle flies
                for name, value in (("an_sp", msg.afx), ("ae_sp", msg.afy)):
                    self.values[name] = (float(value), now)
            elif kind == "COMMAND_ACK" and msg.command == MAV_CMD_DO_SET_MODE:
                self.mode_acks.append(int(msg.result))
            elif kind == "ATTITUDE_QUATERNION":
                for name, value in (("qw", msg.q1), ("qx", msg.q2), ("qy", msg.q3), ("qz", msg.q4)):
                    self.values[name] = (float(value), now)
            elif kind == "NAMED_VALUE_FLOAT":
                name = msg.name.rstrip("\x00") if isinstance(msg.name, str) else msg.name.decode().rstrip("\x00")
                self.values[name] = (float(msg.value), now)

    def _is_autopilot(self, msg) -> bool:
        """A HEARTBEAT of an autopilot (component 1, an autopilot type), of `target_system` when given."""
        return (msg.get_srcComponent() == 1 and msg.autopilot != MAV_AUTOPILOT_INVALID
                and (self.settings.target_system is None or msg.get_srcSystem() == self.settings.target_system))

    def _clock_sample(self, boot_s: float, now: float) -> None:
        if self.clock_samples:
            self.clock_samples[1] = (boot_s, now)
        else:
            self.clock_samples = [(boot_s, now), (boot_s, now)]

    def clock_mismatch(self) -> str | None:
        """Why the vehicle's clock (LOCAL_POSITION_NED time_boot_ms against arrival, over at
        least 0.5 s) does not run at `speed_up` x real time (within 25%), or None."""
        if not self.clock_samples or self.clock_samples[1][1] - self.clock_samples[0][1] < 0.5:
            return None
        (b0, w0), (b1, w1) = self.clock_samples
        rate = (b1 - b0) / (w1 - w0)
        if abs(rate / self.settings.speed_up - 1.0) <= 0.25:
            return None
        return f"the vehicle's clock runs at {rate:.2f}x real time, not the {self.settings.speed_up:g}x speed-up asked for"

    def _signals(self, now: float) -> dict | None:
        """Fresh measurements by name, or None when one is missing or stale."""
        out = {}
        for name in self._needed():
            if name not in self.values or now - self.values[name][1] > self.settings.stale_after_s / self.settings.speed_up:
                return None
            out[name] = self.values[name][0]
        for name in ("vn_sp", "ve_sp"):
            out[name] = self.values[name][0] if name in self.values else self.reference[name]
        return out

    def run(self) -> dict:
        from pymavlink import mavutil

        from .connection import parse_connection

        address = parse_connection(self.connect)
        try:
            link = mavutil.mavlink_connection(address.pymavlink, baud=address.baud, source_system=self.settings.source_system,
                                              source_component=self.settings.source_component)
        except (OSError, ValueError, ImportError) as exc:  # a bad address, a missing device, no pyserial
            raise SettingError(f"cannot open the MAVLink connection ({exc.__class__.__name__}: {exc}); "
                             "e.g. udp://:14540, udpout://HOST:PORT, tcp://HOST:PORT or serial:///dev/ttyACM0:57600",
                             self.connect) from None
        self.target, self.ignored = None, {}
        try:
            return self._loop(link, mavutil.mavlink)
        finally:
            link.close()

    def _heartbeat(self, link, mav) -> None:
        link.mav.heartbeat_send(mav.MAV_TYPE_ONBOARD_CONTROLLER, mav.MAV_AUTOPILOT_INVALID, 0, 0, mav.MAV_STATE_ACTIVE)

    def _next_tick(self, link, first: float, due: float, clock: float) -> float | None:
        """Drain the link until the tick due at `due` (time.monotonic s): the time it starts, or None
        once the flight's duration (settings.duration_s, vehicle s at `clock` x) since `first` has passed."""
        while True:
            now = time.monotonic()
            if self.settings.duration_s is not None and clock * (now - first) >= self.settings.duration_s:
                return None
            if now >= due:
                return now
            self._drain(link)
            time.sleep(min(0.001, due - now))

    def _wait_for_vehicle(self, link, mav) -> float:
        """Heartbeat until the autopilot's HEARTBEAT and a first full set of measurements came (no
        commands before); DataError after connect_timeout_s. Returns the last heartbeat's time."""
        start = time.monotonic()
        # wait for the autopilot and a first full set of measurements (no commands before)
        last_beat = -1.0
        while self.target is None or self._signals(time.monotonic()) is None:
            now = time.monotonic()
            if now - start > self.settings.connect_timeout_s:
                raise DataError(f"no heartbeat and measurements ({self._sources()}) within "
                                f"{self.settings.connect_timeout_s:g} s", self.connect)
            if now - last_beat >= 1.0:
                self._heartbeat(link, mav)
                last_beat = now
            self._drain(link)
            time.sleep(0.002)
        return last_beat

    def _senders(self) -> dict:
        """The summary's autopilot listened to ("system/component") and messages ignored per other sender."""
        return {"autopilot": f"{self.target[0]}/{self.target[1]}", "ignored_messages": dict(sorted(self.ignored.items()))}

    def _acceleration_setpoint(self, command: dict, signals: dict, bound: float) -> tuple | str:
        """(vx, vy, vz, afx, afy, afz) of an acceleration command {an_sp, ae_sp: m/s^2} (an axis it
        lacks: the reference velocity), afz holding zero vertical speed within +-`bound` [m/s^2]; or
        why it is not sent (a non-finite field the vehicle would use)."""
        afz = min(max(-K_VD * signals["vd"], -bound), bound)
        values = (*self._horizontal(command, signals), afz)
        used = [values[3 + k] if name in command else values[k] for k, (name, _, _) in enumerate(AXES)] + [values[5]]
        if not all(math.isfinite(v) for v in used):
            return f"non-finite setpoint {values}"
        return values

    def _horizontal(self, command: dict, signals: dict) -> tuple:
        """(vx, vy, vz, afx, afy): the commanded accelerations, and the reference velocity on an
        axis without input (its acceleration field NaN, ignored by the type_mask)."""
        velocity, accel = [0.0, 0.0, 0.0], [0.0, 0.0]
        for k, (name, _, _) in enumerate(AXES):
            if name in command:
                accel[k] = command[name]
            else:
                velocity[k], accel[k] = signals[VELOCITY_OF[name][1]], math.nan
        return (*velocity, *accel)


class OffboardLink(MavlinkPeer):
    """Run `runner` against a MAVLink endpoint `connect` until `settings.duration_s` passes or a safety stop."""

    def __init__(self, runner, connect: str, settings: LinkSettings = LinkSettings()):
        super().__init__(connect, settings, runner.ts)
        self.runner = runner
        self.velocity = getattr(runner, "setpoint", "acceleration") == "velocity"  # a shaper runner
        self.type_mask = type_mask(None if self.velocity else runner.inputs)

    def _needed(self) -> list[str]:
        if self.velocity:  # a shaper needs only the references; the vehicle's velocity shows the link is alive
            return ["vn", "ve", "vd"]
        names = [n for n in self.runner.outputs]
        if self.runner.swing is not None:  # swing_source "estimate": velocity and attitude instead
            names = [n for n in names if n not in ("swing_n", "swing_e")] + ["vn", "ve", "qw", "qx", "qy", "qz"]
        return list(dict.fromkeys(names + ["vd"]))

    def setpoint(self, signals: dict) -> tuple | str:
        """(vx, vy, vz [m/s], afx, afy, afz [m/s^2]) for one tick (a field the type_mask ignores
        is NaN), or the reason to stop commanding: a non-finite measurement or reference, a failed
        solve, or a non-finite field the vehicle would use is never sent."""
        bad = [name for name, value in signals.items() if not math.isfinite(value)]
        if bad:
            return f"non-finite measurement {', '.join(f'{n} = {signals[n]}' for n in sorted(bad))}"
        try:
            command = self.runner.command(signals)
        except DataError as exc:
            return exc.message
        if self.velocity:  # shaped velocity setpoints, zero vertical speed (the vehicle's velocity loop flies them)
            values = (command["vn_sp"], command["ve_sp"], 0.0, math.nan, math.nan, math.nan)
            return values if all(math.isfinite(v) for v in values[:3]) else f"non-finite setpoint {values}"
        return self._acceleration_setpoint(command, signals, self.runner.limits.accel_mps2)

    def _loop(self, link, mav) -> dict:
        clock = self.settings.speed_up  # vehicle seconds per wall second
        ts, late_after = self.runner.ts / clock, self.late_after_s / clock
        start = time.monotonic()
        last_beat = self._wait_for_vehicle(link, mav)
        warm = self.setpoint(self._signals(time.monotonic()))  # warm-up solve (cold start), not sent
        self.runner.reset()
        if isinstance(warm, str):
            return {"setpoints_sent": 0, "offboard_requested": False, "stopped": warm,
                    "worst_tick_ms": 0.0, "seconds": 0.0, **self._senders()}
        first = due = time.monotonic()
        requested, stop = False, None
        while True:
            now = self._next_tick(link, first, due, clock)
            if now is None:
                break
            if now - due > late_after:
                stop = f"missed deadline (tick started {1e3 * (now - due):.1f} ms late)"
                break
            self._drain(link)
            signals = self._signals(time.monotonic())
            if signals is None:
                stop = f"stale measurement (older than {1e3 * self.settings.stale_after_s:.0f} ms, --stale-after)"
                break
            if (stop := self.clock_mismatch()) is not None:
                break
            tick_start = time.perf_counter()
            command = self.setpoint(signals)
            if isinstance(command, str):
                stop = command
                break
            elapsed = time.perf_counter() - tick_start
            self.worst_tick_s = max(self.worst_tick_s, elapsed)
            if elapsed > late_after:
                stop = f"missed deadline (tick took {1e3 * elapsed:.1f} ms)"
                break
            boot_ms = int(1e3 * clock * (now - start)) & 0xFFFFFFFF
            link.mav.set_position_target_local_ned_send(
                boot_ms, self.target[0], self.target[1], FRAME, self.type_mask, 0.0, 0.0, 0.0,
                *command, 0.0, 0.0)
            self.sent += 1
            if now - last_beat >= 1.0:
                self._heartbeat(link, mav)
                last_beat = now
            if self.settings.request_offboard and not requested and clock * (now - first) >= self.settings.prestream_s:
                link.mav.command_long_send(self.target[0], self.target[1], MAV_CMD_DO_SET_MODE, 0,
                                           mav.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, PX4_CUSTOM_MAIN_MODE_OFFBOARD,
                                           0, 0, 0, 0, 0)
                requested = True
            due += ts
        return {"setpoints_sent": self.sent, "offboard_requested": requested, "stopped": stop,
                "worst_tick_ms": 1e3 * self.worst_tick_s, "seconds": clock * (time.monotonic() - first), **self._senders()}


#: the in-flight runner re-sends an unacknowledged mode request after MODE_RETRY_S, and hands back
#: to the PID when the vehicle has not entered OFFBOARD MODE_TIMEOUT_S after the first [vehicle s]
MODE_RETRY_S, MODE_TIMEOUT_S = 0.3, 1.0
#: the in-flight runner's ticks catch up on a delay of up to this [vehicle s] (the recording's grid
#: stays the vehicle's clock); a longer one restarts the grid from then on
CATCH_UP_S = 0.5
#: an identification without a result after this [wall s] counts as failed, its worker replaced (as one that died)
IDENTIFY_TIMEOUT_S = 90.0
#: the in-flight tick's phases timed in its summary (tick_phases_us): the measurements (parsed while
#: waiting for the tick) taken and checked, the hand-over's step (its decisions and the MPC: estimator, QP), the setpoint, mode requests
#: and heartbeat sent, the tick recorded (the recursive identifier's update), the identifications' queue
TICK_PHASES = ("receive", "step", "send", "record", "identify")


def _failed_identification(flight, detail: str) -> dict:
    """The checks of an identification that raised (Handover's checks layout)."""
    return {"passed": False, "checks": [{"check": "identify", "passed": False, "detail": detail}], "swing_mode": None,
            "model": None, "seconds": {}, "samples": int(len(flight.column("time")))}


def identification_worker(jobs, results) -> None:
    """The identification process (spawned by InflightLink): BLAS and numba on one thread; each job
    (flight, previous_modes, agree, options) on `jobs` gives (controller document or None, checks, wall s)
    on `results` (control.inflight.identify_for_control, and the document's self-tests replayed here,
    MPCSolver.self_test: a failure withdraws it, check "self_test"); None ends it. It first rehearses
    on a short simulated flight, so that loading the compiled search and design kernels (seconds on a
    busy machine) happens during the flight's first 15 s, not in its first identification."""
    import numba

    from ..models import native
    from ..numerics import single_threaded_blas
    from .condensed import design_of
    from .inflight import identify_for_control
    from .solver import MPCSolver

    numba.set_num_threads(1)  # the other core stays the tick's
    native.set_threads(1)
    with single_threaded_blas():
        from ..sim import SimParams, random_step_schedule, simulate

        rehearsal = simulate(SimParams(), random_step_schedule(20.0, seed=0), 20.0, seed=0).to_flight(0.03)
        try:
            identify_for_control(rehearsal, previous_modes=[])
        except DataError:
            pass
    while (job := jobs.get()) is not None:
        flight, previous_modes, agree, options = job
        start = time.perf_counter()
        try:
            with single_threaded_blas():
                design, checks = identify_for_control(flight, previous_modes=previous_modes, agree=agree, **options)
                document = None if design is None else design.document
                if document is not None:
                    try:
                        solver = document["solver"]
                        MPCSolver(design_of(document), solver["settings"]).self_test(document["self_tests"],
                                                                                     float(solver["self_test_tolerance"]))
                    except DataError as exc:
                        document = None
                        checks = {**checks, "passed": False, "checks": checks["checks"] + [
                            {"check": "self_test", "passed": False, "detail": exc.message}]}
        except Exception as exc:  # noqa: BLE001 - a failed identification is an event of the flight, not its end
            document, checks = None, _failed_identification(flight, f"{exc.__class__.__name__}: {exc}")
        results.put((document, checks, time.perf_counter() - start))


#: the tick thread's real-time priority (SCHED_FIFO, 1..99) where the system allows it: the tick then
#: preempts every ordinary process, so a busy machine's scheduler no longer delays it (wall p99)
REALTIME_PRIORITY = 10


def realtime_tick() -> bool:
    """Make the calling thread a SCHED_FIFO thread at REALTIME_PRIORITY whose forked children start
    ordinary (SCHED_RESET_ON_FORK); False where the system refuses (no privilege, not Linux)."""
    import os

    try:
        os.sched_setscheduler(0, os.SCHED_FIFO | os.SCHED_RESET_ON_FORK, os.sched_param(REALTIME_PRIORITY))
    except (AttributeError, OSError):
        return False
    return True


def ordinary_thread() -> None:
    """Back to the ordinary scheduler for the calling thread (a thread started by a real-time one
    inherits its policy; SCHED_RESET_ON_FORK does not cover threads)."""
    import os

    try:
        os.sched_setscheduler(0, os.SCHED_OTHER, os.sched_param(0))
    except (AttributeError, OSError):
        pass


class InflightLink(MavlinkPeer):
    """`run-controller --identify-in-flight`: identify in the air over MAVLink with `handover`
    (control.inflight.Handover; its runner_factory builds a controller document's runner).

    Listens while the vehicle's own PID flies (no setpoints sent, no mode requested): each tick
    (handover.ts [vehicle s]) records LOCAL_POSITION_NED vn, ve, vd, NAMED_VALUE_FLOAT swing_n
    (swing_e, vn_sp, ve_sp where sent) and POSITION_TARGET_LOCAL_NED afx, afy (the acceleration
    setpoint the vehicle flies); identifications run one at a time in a spawned worker process
    (`identification_worker`, which also replays each controller's self-tests) and each controller's
    runner is built in a thread (its result unpickled there too), so neither delays the tick (a worker
    that dies or takes IDENTIFY_TIMEOUT_S is replaced, the identification counted as failed); the tick
    thread runs at real-time priority where the system allows (`realtime_tick`); the hand-over engages
    and disengages exactly as in process. On engagement the first setpoint goes out with the OFFBOARD
    request (as MAVSDK's offboard start does) and setpoints stream every tick; on disengagement (the
    swing past the bound, a refused tick, a late tick, the vehicle not entering OFFBOARD within
    MODE_TIMEOUT_S or leaving it) the setpoints stop and POSCTL is requested, so the vehicle's PID flies again. A stale or non-finite
    measurement or a vehicle clock at another rate ends the run (handed back to the PID first;
    `stopped_engaged` in the summary says whether a controller was flying then: a safety stop,
    else the flight's end as the runner saw it)."""

    def __init__(self, handover, connect: str, settings: LinkSettings = LinkSettings()):
        super().__init__(connect, settings, handover.ts)
        self.handover = handover
        self.ts = float(handover.ts)
        self.tick_seconds: list[float] = []  # wall time of each tick's work [s]
        self.tick_cpu_seconds: list[float] = []  # the same in this thread's CPU time (without a busy machine's waits)
        self.phase_seconds: list[tuple] = []  # each tick's wall time per phase (TICK_PHASES) [s]
        self.start_late_seconds: list[float] = []  # each tick's start after it was due [wall s]
        self.unprepared: list = []  # runners delivered whose OSQP is not set up yet (MPCSolver.prepare)
        self.realtime = False  # the tick thread runs at real-time priority (realtime_tick)
        self.late_ticks = 0
        self.offboard_ticks = 0
        self.wanted: str | None = None  # the mode requested and not yet acknowledged: "OFFBOARD" or "POSCTL"
        self.offboard = False  # the vehicle accepted OFFBOARD and has not left it
        self.requested_at = self.first_request_at = -math.inf
        self.discarded = 0  # identifications on data from before a disengagement, dropped
        self.seen_mode: int | None = None  # the vehicle's mode at the last tick
        self.running = None  # the identification under way: (request, wall start)

    def _needed(self) -> list[str]:
        return ["vn", "ve", "vd", "swing_n", "an_sp", "ae_sp"]

    def _signals(self, now: float) -> dict | None:
        out = super()._signals(now)
        if out is not None:  # a north-only swing sensor sends no swing_e
            out["swing_e"] = self.values["swing_e"][0] if "swing_e" in self.values else 0.0
        return out

    # --- modes --------------------------------------------------------------------------------------
    def _event(self, t: float, what: str, **fields) -> None:
        self.handover.events.append({"event": what, "t_s": round(t - (self.handover.t0 or 0.0), 3), **fields})

    def _request_mode(self, link, mav, t: float, mode: str) -> None:
        main = PX4_CUSTOM_MAIN_MODE_OFFBOARD if mode == "OFFBOARD" else PX4_CUSTOM_MAIN_MODE_POSCTL
        link.mav.command_long_send(self.target[0], self.target[1], MAV_CMD_DO_SET_MODE, 0,
                                   mav.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, main, 0, 0, 0, 0, 0)
        if self.wanted != mode:
            self.first_request_at = t
            self._event(t, "mode", mode=mode, result="requested")
        self.wanted, self.requested_at = mode, t

    def _modes(self, link, mav, t: float, engaged: bool) -> None:
        """Mode requests and their acknowledgements this tick: OFFBOARD while a controller is engaged,
        POSCTL once it is not; the hand-over told when the vehicle refuses or leaves OFFBOARD."""
        from ..px4_modes import MODE_NAMES, OFFBOARD

        for result in self.mode_acks:
            if self.wanted is None:
                continue
            if result == MAV_RESULT_ACCEPTED:
                self.offboard = self.wanted == "OFFBOARD"
                self._event(t, "mode", mode=self.wanted, result="accepted")
                self.wanted = None
            else:
                self._event(t, "mode", mode=self.wanted, result=f"refused (MAV_RESULT {result})")
        self.mode_acks.clear()
        seen, self.seen_mode = self.seen_mode, self.vehicle_mode
        if self.offboard and seen == OFFBOARD and self.vehicle_mode != OFFBOARD:  # its heartbeat says it left
            self.offboard = False
            if engaged:
                self.handover.disengage(t, f"the vehicle left OFFBOARD "
                                           f"({MODE_NAMES.get(self.vehicle_mode, self.vehicle_mode)})")
                engaged = False
        if engaged and not self.offboard:
            if self.wanted == "OFFBOARD" and t - self.first_request_at > MODE_TIMEOUT_S:
                self.handover.disengage(t, f"the vehicle did not enter OFFBOARD within {MODE_TIMEOUT_S:g} s")
                engaged = False
            elif self.wanted != "OFFBOARD" or t - self.requested_at >= MODE_RETRY_S:
                self._request_mode(link, mav, t, "OFFBOARD")
        if not engaged and (self.offboard or self.wanted == "OFFBOARD"):
            self._request_mode(link, mav, t, "POSCTL")
        elif self.wanted == "POSCTL" and t - self.requested_at >= MODE_RETRY_S:
            self._request_mode(link, mav, t, "POSCTL")

    # --- identification -----------------------------------------------------------------------------
    def _start_worker(self) -> None:
        """A spawned `identification_worker` with its job and result queues, and the thread that takes
        its results and builds their runners (`_receive`) into the queue the tick polls."""
        import multiprocessing
        import queue
        import threading

        context = multiprocessing.get_context("spawn")
        self.jobs, self.results, self.built = context.Queue(), context.Queue(), queue.SimpleQueue()
        self.worker = context.Process(target=identification_worker, args=(self.jobs, self.results), daemon=True,
                                      name="payloadctl-identify")
        self.worker.start()
        self.workers.append((self.worker, self.jobs, self.results))
        threading.Thread(target=self._receive, args=(self.results, self.built), daemon=True,
                         name="payloadctl-receive").start()

    def _receive(self, results, built) -> None:
        """The worker's results, each controller document's runner built here (validation, the QP;
        its self-tests replayed in the worker), so neither unpickling nor building runs on the tick
        thread: (runner or None, checks, failure or None) on `built`; None on `results` ends it."""
        ordinary_thread()
        while (result := results.get()) is not None:
            document, checks, _ = result
            runner, failure = None, None
            if document is not None:
                try:
                    runner = self.handover.runner_factory(document)
                except DataError as exc:
                    failure = exc.message
            built.put((runner, checks, failure))

    def _identify(self, t: float) -> None:
        """Hand finished identifications (and their runners, built off the tick) to the hand-over;
        start the next one when it is due and none runs."""
        import queue

        h = self.handover
        if self.running is not None:
            request, started = self.running
            try:
                runner, checks, failure = self.built.get_nowait()
            except queue.Empty:
                failure = (f"the identification worker ended (exit code {self.worker.exitcode})"
                           if not self.worker.is_alive() else
                           f"no result within {IDENTIFY_TIMEOUT_S:g} s" if time.perf_counter() - started > IDENTIFY_TIMEOUT_S
                           else None)
                if failure is not None:  # a fresh worker for the next one
                    self._deliver(request, _failed_identification(request.flight, failure + "; a new worker started"),
                                  started, None)
                    self.worker.terminate()
                    self.results.put(None)  # its receiving thread ends
                    self._start_worker()
                return
            if failure is not None:
                checks = {**checks, "passed": False,
                          "checks": checks["checks"] + [{"check": "runner", "passed": False, "detail": failure}]}
            self._deliver(request, checks, started, runner)
            if runner is not None:
                self.unprepared.append(runner)
            return  # the next request after the hand-over took this result (its swing mode is one to agree with)
        request = h.request(t)
        if request is not None:
            self.jobs.put((request.flight, request.previous_modes, h.settings.agree, request.options))  # pickled by the queue's thread
            self.running = (request, time.perf_counter())

    def _deliver(self, request, checks: dict, started: float, runner) -> None:
        self.running = None
        if request.t + 1e-9 < self.handover.since:  # on what flew before a disengagement: stale evidence
            self.discarded += 1
            return
        self.handover.deliver(request, None, checks, time.perf_counter() - started, runner)

    # --- the loop -----------------------------------------------------------------------------------
    def warm_up(self) -> None:
        """A throwaway hand-over on noise up to its first request: the compiled recursive update and
        everything a tick first imports load here (3 s on a busy machine), not in the first ticks."""
        import numpy as np

        from . import mpc  # noqa: F401 - the hand-over's bounds at the first engagement (0.2 s of import)
        from .inflight import Handover

        h = self.handover
        rehearsal = Handover(h.ts, h.runner_factory, h.settings)
        rng = np.random.default_rng(0)
        t = 0.0
        while True:
            signals = dict(zip(("vn", "ve", "vd", "swing_n", "swing_e", "an_sp", "ae_sp"), rng.normal(0.0, 0.1, 7)))
            rehearsal.step(t, signals)
            rehearsal.observe(t, signals, (signals["an_sp"], signals["ae_sp"]))
            try:
                if rehearsal.request(t) is not None:
                    return
            except DataError:  # noise has no swing mode: warm all the same
                return
            t += h.ts

    def _loop(self, link, mav) -> dict:
        import gc
        import sys

        clock = self.settings.speed_up  # vehicle seconds per wall second
        period, late_after = self.ts / clock, self.late_after_s / clock
        h = self.handover
        self.workers = []
        self._start_worker()
        self.running = None
        switch = sys.getswitchinterval()
        sys.setswitchinterval(1e-4)  # the tick takes the interpreter from the runner-building thread at once
        stop, tick, last_beat, first = None, 0, -1.0, time.monotonic()
        self.stopped_engaged = False
        try:
            self.warm_up()
            gc.freeze()  # what is loaded by now is never scanned again: no full collection pauses a tick
            self.realtime = realtime_tick()
            last_beat = self._wait_for_vehicle(link, mav)
            first = due = time.monotonic()
            while True:
                now = self._next_tick(link, first, due, clock)
                if now is None:
                    break
                tick_start, cpu_start = time.perf_counter(), time.thread_time()
                t = tick * self.ts
                lateness = now - due
                late = lateness > late_after
                if late:  # late ticks catch up (one recorded sample per tick: the grid stays the vehicle's clock)
                    self.late_ticks += 1
                    if lateness > CATCH_UP_S / clock:  # too far behind: the grid goes on from now
                        due = now
                # the messages are parsed while waiting for the tick (MavlinkPeer._next_tick: at most 1 ms old)
                signals = self._signals(time.monotonic())
                if signals is None:
                    stop = f"stale measurement (older than {1e3 * self.settings.stale_after_s:.0f} ms, --stale-after)"
                    break
                bad = sorted(name for name, value in signals.items() if not math.isfinite(value))
                if bad:
                    stop = f"non-finite measurement {', '.join(f'{n} = {signals[n]}' for n in bad)}"
                    break
                if (stop := self.clock_mismatch()) is not None:
                    break
                received = time.perf_counter()
                if late and h.engaged is not None:
                    h.disengage(t, f"tick started {1e3 * clock * lateness:.0f} ms late (--late-after)")
                north, east = h.step(t, signals)
                stepped = time.perf_counter()
                engaged = h.engaged is not None
                if engaged:
                    runner = h.engaged[0]
                    command = {name: value for name, value in (("an_sp", north), ("ae_sp", east)) if math.isfinite(value)}
                    values = self._acceleration_setpoint(command, signals, runner.limits.accel_mps2)
                    if isinstance(values, str):
                        h.disengage(t, values)
                        engaged = False
                    else:
                        link.mav.set_position_target_local_ned_send(
                            int(1e3 * t) & 0xFFFFFFFF, self.target[0], self.target[1], FRAME, type_mask(runner.inputs),
                            0.0, 0.0, 0.0, *values, 0.0, 0.0)
                        self.sent += 1
                self._modes(link, mav, t, engaged)
                if now - last_beat >= 1.0:
                    self._heartbeat(link, mav)
                    last_beat = now
                sent = time.perf_counter()
                engaged = h.engaged is not None
                flying = engaged and self.offboard  # what the vehicle flies: our command, else its own PID's
                self.offboard_ticks += flying
                applied = (north if flying and math.isfinite(north) else signals["an_sp"],
                           east if flying and math.isfinite(east) else signals["ae_sp"])
                h.observe(t, signals, applied)
                recorded = time.perf_counter()
                self._identify(t)
                end = time.perf_counter()
                self.tick_seconds.append(end - tick_start)
                self.tick_cpu_seconds.append(time.thread_time() - cpu_start)
                self.phase_seconds.append((received - tick_start, stepped - received, sent - stepped, recorded - sent,
                                           end - recorded))
                self.start_late_seconds.append(lateness)
                due += period
                tick += 1
                if self.unprepared and due - time.monotonic() > 0.5 * period:  # idle time: a new runner's OSQP
                    self.unprepared.pop().mpc.prepare()
        finally:
            sys.setswitchinterval(switch)
            gc.unfreeze()
            if self.realtime:
                ordinary_thread()
            self.stopped_engaged = stop is not None and h.engaged is not None
            if self.target is not None and (self.offboard or self.wanted == "OFFBOARD"):
                if h.engaged is not None:
                    h.disengage(tick * self.ts, stop or "the run ended")
                self._request_mode(link, mav, tick * self.ts, "POSCTL")  # the vehicle's PID flies on
            for worker, _, _ in self.workers:
                worker.terminate()
            for worker, jobs, results in self.workers:
                worker.join(2.0)
                results.put(None)  # its receiving thread ends
                jobs.close()
                results.close()
        return self.summary(stop, clock * (time.monotonic() - first))

    def summary(self, stop: str | None, seconds: float) -> dict:
        """The run's summary (JSON-able): the hand-over's counts and times, the link's, the tick's wall cost."""
        import numpy as np

        us, cpu = (1e6 * np.asarray(values or [0.0]) for values in (self.tick_seconds, self.tick_cpu_seconds))
        phases = 1e6 * np.asarray(self.phase_seconds or [(0.0,) * len(TICK_PHASES)])
        late = 1e6 * np.asarray(self.start_late_seconds or [0.0])
        return {**self.handover.summary(), "setpoints_sent": self.sent, "offboard_s": round(self.offboard_ticks * self.ts, 3),
                "stopped": stop, "stopped_engaged": self.stopped_engaged, "seconds": seconds, "ticks": len(self.tick_seconds), "late_ticks": self.late_ticks,
                "discarded_identifications": self.discarded, "realtime": self.realtime,
                "tick_us": {"median": float(np.median(us)), "p99": float(np.percentile(us, 99)), "max": float(us.max()),
                            "cpu_median": float(np.median(cpu)), "cpu_p99": float(np.percentile(cpu, 99))},
                "start_late_us": {"median": float(np.median(late)), "p99": float(np.percentile(late, 99)), "max": float(late.max())},
                "tick_phases_us": {name: {"median": float(np.median(phases[:, k])), "p99": float(np.percentile(phases[:, k], 99)),
                                          "max": float(phases[:, k].max())} for k, name in enumerate(TICK_PHASES)},
                **(self._senders() if self.target is not None else {})}
