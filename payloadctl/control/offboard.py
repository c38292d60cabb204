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


class OffboardLink:
    """Run `runner` against a MAVLink endpoint `connect` until `settings.duration_s` passes or a safety stop."""

    def __init__(self, runner, connect: str, settings: LinkSettings = LinkSettings()):
        self.runner = runner
        self.connect = connect
        reference = settings.reference
        self.reference = {"vn_sp": float(reference[0]), "ve_sp": float(reference[1] if len(reference) > 1 else 0.0)}
        self.settings = settings
        self.late_after_s = runner.ts if settings.late_after_s is None else settings.late_after_s  # deadline slack [s]
        self.velocity = getattr(runner, "setpoint", "acceleration") == "velocity"  # a shaper runner
        self.type_mask = type_mask(None if self.velocity else runner.inputs)
        #: the autopilot listened to: (system, component) of the first autopilot HEARTBEAT (of
        #: `target_system` when given); every other sender's messages are ignored and counted
        self.target: tuple[int, int] | None = None
        self.ignored: dict[str, int] = {}  # "system/component" -> messages ignored
        self.values: dict[str, tuple[float, float]] = {}  # name -> (value, arrival monotonic time)
        self.sent = 0
        self.worst_tick_s = 0.0
        self.clock_samples: list[tuple[float, float]] = []  # (vehicle time_boot [s], arrival) first and last

    def _needed(self) -> list[str]:
        if self.velocity:  # a shaper needs only the references; the vehicle's velocity shows the link is alive
            return ["vn", "ve", "vd"]
        names = [n for n in self.runner.outputs]
        if self.runner.swing is not None:  # swing_source "estimate": velocity and attitude instead
            names = [n for n in names if n not in ("swing_n", "swing_e")] + ["vn", "ve", "qw", "qx", "qy", "qz"]
        return list(dict.fromkeys(names + ["vd"]))

    def _sources(self) -> str:
        """The needed measurements by the message that carries them, e.g. "LOCAL_POSITION_NED
        vn, vd; NAMED_VALUE_FLOAT swing_n"."""
        carriers = {"vn": "LOCAL_POSITION_NED", "ve": "LOCAL_POSITION_NED", "vd": "LOCAL_POSITION_NED",
                    "qw": "ATTITUDE_QUATERNION", "qx": "ATTITUDE_QUATERNION", "qy": "ATTITUDE_QUATERNION",
                    "qz": "ATTITUDE_QUATERNION"}
        by_message: dict[str, list[str]] = {}
        for name in self._needed():
            by_message.setdefault(carriers.get(name, "NAMED_VALUE_FLOAT"), []).append(name)
        return "; ".join(f"{message} {', '.join(names)}" for message, names in by_message.items())

    def _drain(self, link) -> None:
        now = time.monotonic()
        while True:
            msg = link.recv_match(blocking=False)
            if msg is None:
                return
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
        bound = self.runner.limits.accel_mps2
        afz = min(max(-K_VD * signals["vd"], -bound), bound)
        values = (*self._horizontal(command, signals), afz)
        used = [values[3 + k] if name in command else values[k] for k, (name, _, _) in enumerate(AXES)] + [values[5]]
        if not all(math.isfinite(v) for v in used):
            return f"non-finite setpoint {values}"
        return values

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

    def _loop(self, link, mav) -> dict:
        clock = self.settings.speed_up  # vehicle seconds per wall second
        ts, late_after = self.runner.ts / clock, self.late_after_s / clock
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
        warm = self.setpoint(self._signals(time.monotonic()))  # warm-up solve (cold start), not sent
        self.runner.reset()
        if isinstance(warm, str):
            return {"setpoints_sent": 0, "offboard_requested": False, "stopped": warm,
                    "worst_tick_ms": 0.0, "seconds": 0.0, **self._senders()}
        first = due = time.monotonic()
        requested, stop = False, None
        while True:
            now = time.monotonic()
            if self.settings.duration_s is not None and clock * (now - first) >= self.settings.duration_s:
                break
            if now < due:
                self._drain(link)
                time.sleep(min(0.001, due - now))
                continue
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

    def _senders(self) -> dict:
        """The summary's autopilot listened to ("system/component") and messages ignored per other sender."""
        return {"autopilot": f"{self.target[0]}/{self.target[1]}", "ignored_messages": dict(sorted(self.ignored.items()))}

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
