"""The simulator as a PX4-like vehicle on a MAVLink link (`payloadctl simulate --mavlink`).

`MavlinkVehicle` is the simulator's controller hook, called every velocity-loop tick (50 Hz)
with the measured signals: it paces the flight to the wall clock (`speed_up` times faster),
reads what the peer sent, keeps PX4's mode logic and publishes what PX4 would, stamped with
the vehicle's clock (time_boot_ms = the simulated autopilot clock): HEARTBEAT (1 Hz),
LOCAL_POSITION_NED, ATTITUDE_QUATERNION, POSITION_TARGET_LOCAL_NED (the velocity setpoint and
the horizontal acceleration setpoint in effect, afx/afy) and NAMED_VALUE_FLOAT swing_n, swing_e,
vn_sp, ve_sp every tick. Modes (PX4 custom modes,
main mode in bits 16-23 of custom_mode, sub mode in bits 24-31):

- POSCTL (3), the start: the vehicle's velocity PID flies the schedule (the pilot's sticks);
- OFFBOARD (6), on MAV_CMD_DO_SET_MODE only while a valid SET_POSITION_TARGET_LOCAL_NED
  arrived within COM_OF_LOSS_T (PX4 refuses offboard without a live stream): per horizontal
  axis the setpoint's acceleration replaces the PID's, or its velocity is what the PID tracks;
- AUTO.LOITER (4, sub 3), hold, commanded or PX4's offboard-loss failsafe when no valid
  setpoint came for COM_OF_LOSS_T in OFFBOARD: the vehicle brakes along a jerk-limited
  profile (PX4's MPC_JERK_AUTO, MPC_ACC_HOR defaults) and holds where it stops; the PID
  tracks v_ref + MPC_XY_P (p_ref - p) of that braking trajectory.

The vertical axis always stays with the vehicle's own PID (zero vertical speed).
"""

from __future__ import annotations

import math
import time

import numpy as np

from ..errors import DataError
from ..px4_modes import (BASE_MODE, LOITER, MAIN_AUTO, MAIN_OFFBOARD, MAIN_POSCTL, MODE_NAMES, OFFBOARD, POSCTL,
                              SUB_AUTO_LOITER)

MAV_CMD_DO_SET_MODE = 176
MAV_RESULT_ACCEPTED, MAV_RESULT_TEMPORARILY_REJECTED, MAV_RESULT_DENIED, MAV_RESULT_UNSUPPORTED = 0, 1, 2, 3
MAV_FRAME_LOCAL_NED = 1
#: POSITION_TARGET_TYPEMASK bits: x, y, z; vx, vy, vz; afx, afy, afz; FORCE_SET
IGNORE_POSITION, IGNORE_VELOCITY, IGNORE_ACCEL, FORCE_SET = (1, 2, 4), (8, 16, 32), (64, 128, 256), 512
MPC_XY_P = 0.95  # PX4's horizontal position gain [1/s], the hold's position loop
MPC_JERK_AUTO, MPC_ACC_HOR = 4.0, 3.0  # PX4's jerk [m/s^3] and acceleration [m/s^2] limits of auto modes


def braking_speed(speed: float, tau: float) -> float:
    """Speed [m/s] tau [s] into a stop from `speed` with jerk MPC_JERK_AUTO and deceleration at
    most MPC_ACC_HOR: deceleration ramps up, holds, ramps down (a triangle when the speed is low)."""
    ramp = min(MPC_ACC_HOR / MPC_JERK_AUTO, math.sqrt(speed / MPC_JERK_AUTO))
    peak = MPC_JERK_AUTO * ramp
    hold = (speed - MPC_JERK_AUTO * ramp * ramp) / peak if peak > 0 else 0.0
    if tau < ramp:
        return speed - 0.5 * MPC_JERK_AUTO * tau * tau
    if tau < ramp + hold:
        return speed - 0.5 * MPC_JERK_AUTO * ramp * ramp - peak * (tau - ramp)
    left = max(0.0, 2 * ramp + hold - tau)
    return 0.5 * MPC_JERK_AUTO * left * left


def setpoint_axes(msg) -> tuple[tuple, ...] | str:
    """The horizontal commands of a SET_POSITION_TARGET_LOCAL_NED as (("accel" | "velocity",
    value) north, east), or why the vehicle does not take it (a string)."""
    mask = int(msg.type_mask)
    if msg.coordinate_frame != MAV_FRAME_LOCAL_NED:
        return f"frame {msg.coordinate_frame} (only MAV_FRAME_LOCAL_NED)"
    if mask & FORCE_SET:
        return "force setpoint"
    axes = []
    for k, (accel, velocity) in enumerate(((msg.afx, msg.vx), (msg.afy, msg.vy))):
        if not mask & IGNORE_POSITION[k]:
            return "position setpoint (not simulated)"
        use_accel, use_velocity = not mask & IGNORE_ACCEL[k], not mask & IGNORE_VELOCITY[k]
        if use_accel == use_velocity:
            return "each horizontal axis needs exactly one of acceleration or velocity"
        value = float(accel if use_accel else velocity)
        if not math.isfinite(value):
            return "non-finite setpoint"
        axes.append(("accel" if use_accel else "velocity", value))
    return tuple(axes)


class MavlinkVehicle:
    """The controller hook of `sim.simulate` that is a PX4-like vehicle on `connect` (a
    pymavlink connection string). Use as a context manager; `wait_for_peer` before flying."""

    def __init__(self, connect: str, speed_up: float = 1.0, offboard_loss_s: float = 1.0,
                 rate_hz: float = 50.0, system: int = 1, component: int = 1, on_event=None):
        self.connect = connect
        self.speed_up = float(speed_up)
        self.offboard_loss_s = float(offboard_loss_s)
        self.ts = 1.0 / rate_hz
        self.system, self.component = system, component
        self.on_event = on_event
        self.link = None
        self.mode = POSCTL
        self.modes: list[tuple[float, int]] = []  # (vehicle time [s], custom_mode) at each change
        self.events: list[dict] = []
        self.setpoint = None  # (vehicle time of arrival [s], axes)
        self.received, self.rejected = 0, {}
        self.hold = None  # braking trajectory of AUTO.LOITER: start time, speed, direction, p_ref, last tick
        self.clock = None  # (wall time, vehicle time) of the first tick
        self.last_beat = -math.inf
        self.worst_lag_s = 0.0

    def __enter__(self) -> "MavlinkVehicle":
        from pymavlink import mavutil

        self._mav = mavutil.mavlink
        try:
            self.link = mavutil.mavlink_connection(self.connect, source_system=self.system, source_component=self.component)
        except OSError as exc:
            raise DataError(f"cannot open the MAVLink link ({exc.strerror or exc})", self.connect) from None
        return self

    def __exit__(self, *exc) -> None:
        self.link.close()

    @property
    def address(self) -> str:
        """The link's local address, e.g. udp:127.0.0.1:PORT with the port a 0 picked."""
        sock = getattr(self.link, "port", None)
        if self.connect.split(":")[0] in ("udp", "udpin") and sock is not None:
            host, port = sock.getsockname()[:2]
            return f"udp:{host}:{port}"
        return self.connect

    def wait_for_peer(self, timeout_s: float) -> None:
        """Heartbeat (1 Hz) until a peer's HEARTBEAT arrives; DataError after `timeout_s` [s]."""
        start = time.monotonic()
        while time.monotonic() - start < timeout_s:
            if time.monotonic() - self.last_beat >= 1.0:
                self._heartbeat()
                self.last_beat = time.monotonic()
            msg = self.link.recv_match(blocking=True, timeout=0.05)
            if msg is not None and msg.get_type() == "HEARTBEAT":
                self.last_beat = -math.inf
                return
        raise DataError(f"no MAVLink peer sent a HEARTBEAT within {timeout_s:g} s", self.connect)

    # --- the hook -------------------------------------------------------------------------
    def command(self, t: float, signals: dict) -> tuple[float, float, float, float]:
        """One vehicle tick at autopilot time t [s]: pace, receive, mode logic, publish; the
        horizontal (an_sp, ae_sp, vn_sp, ve_sp) for the simulator (NaN: the PID / schedule)."""
        self._pace(t)
        if not self.modes:
            self.modes.append((t, self.mode))
        self._receive(t, signals)
        if self.mode == OFFBOARD and not self._live(t):
            self._switch(t, LOITER, signals, f"offboard lost: no valid setpoint for {self.offboard_loss_s:g} s "
                                             "(COM_OF_LOSS_T), failsafe hold")
        self._publish(t, signals)
        nan = math.nan
        if self.mode == OFFBOARD:
            out = [nan, nan, nan, nan]
            for k, (kind, value) in enumerate(self.setpoint[1]):
                out[k if kind == "accel" else k + 2] = value
            return tuple(out)
        if self.mode == LOITER:
            return (nan, nan, *self._hold(t, signals))
        return nan, nan, nan, nan

    def _hold(self, t: float, signals: dict) -> tuple[float, float]:
        """The hold's velocity setpoint: the braking trajectory's velocity plus its position loop."""
        h = self.hold
        speed = braking_speed(h["speed"], t - h["t0"])
        v_ref = [speed * d for d in h["direction"]]
        h["p_ref"] = [p + v * (t - h["t"]) for p, v in zip(h["p_ref"], v_ref)]
        h["t"] = t
        return tuple(v + MPC_XY_P * (p - signals[k]) for v, p, k in zip(v_ref, h["p_ref"], ("pn", "pe")))

    def _pace(self, t: float) -> None:
        now = time.monotonic()
        if self.clock is None:
            self.clock = (now, t)
        due = self.clock[0] + (t - self.clock[1]) / self.speed_up
        if due > now:
            time.sleep(due - now)
        else:
            self.worst_lag_s = max(self.worst_lag_s, now - due)

    def _live(self, t: float) -> bool:
        return self.setpoint is not None and t - self.setpoint[0] <= self.offboard_loss_s

    def _receive(self, t: float, signals: dict) -> None:
        while (msg := self.link.recv_match(blocking=False)) is not None:
            kind = msg.get_type()
            if kind == "SET_POSITION_TARGET_LOCAL_NED" and msg.target_system == self.system:
                axes = setpoint_axes(msg)
                if isinstance(axes, str):
                    self.rejected[axes] = self.rejected.get(axes, 0) + 1
                else:
                    self.setpoint = (t, axes)
                    self.received += 1
            elif kind == "COMMAND_LONG" and msg.target_system == self.system:
                result = self._handle_command(t, msg, signals)
                self.link.mav.command_ack_send(msg.command, result)

    def _handle_command(self, t: float, msg, signals: dict) -> int:
        if msg.command != MAV_CMD_DO_SET_MODE:
            return MAV_RESULT_UNSUPPORTED
        main, sub = int(msg.param2), int(msg.param3)
        wanted = {MAIN_POSCTL: POSCTL, MAIN_OFFBOARD: OFFBOARD}.get(main)
        if main == MAIN_AUTO and sub == SUB_AUTO_LOITER:
            wanted = LOITER
        source = f"{msg.get_srcSystem()}/{msg.get_srcComponent()}"
        if not int(msg.param1) & 1 or wanted is None:
            self._event(t, f"mode request main {main} sub {sub} from {source} denied (not simulated)")
            return MAV_RESULT_DENIED
        if wanted == OFFBOARD and not self._live(t):
            self._event(t, f"OFFBOARD refused ({source}): no setpoint stream")
            return MAV_RESULT_TEMPORARILY_REJECTED
        if wanted != self.mode:
            self._switch(t, wanted, signals, f"requested by {source}")
        return MAV_RESULT_ACCEPTED

    def _switch(self, t: float, mode: int, signals: dict, why: str) -> None:
        self.mode = mode
        self.modes.append((t, mode))
        if mode == LOITER:
            speed = math.hypot(signals["vn"], signals["ve"])
            direction = (signals["vn"] / speed, signals["ve"] / speed) if speed > 0 else (0.0, 0.0)
            self.hold = {"t0": t, "t": t, "speed": speed, "direction": direction, "p_ref": [signals["pn"], signals["pe"]]}
        self._event(t, f"{MODE_NAMES[mode]}: {why}")

    def _event(self, t: float, text: str) -> None:
        self.events.append({"time_s": round(t, 3), "mode": MODE_NAMES[self.mode], "event": text})
        if self.on_event is not None:
            self.on_event(f"t = {t:.2f} s: {text}")

    def _heartbeat(self) -> None:
        mav = self._mav
        self.link.mav.heartbeat_send(mav.MAV_TYPE_QUADROTOR, mav.MAV_AUTOPILOT_PX4, BASE_MODE[self.mode], self.mode,
                                     mav.MAV_STATE_ACTIVE)

    def _publish(self, t: float, s: dict) -> None:
        if t - self.last_beat >= 1.0:
            self._heartbeat()
            self.last_beat = t
        ms = int(round(t * 1e3))
        mav = self.link.mav
        mav.local_position_ned_send(ms, s["pn"], s["pe"], s["pd"], s["vn"], s["ve"], s["vd"])
        mav.attitude_quaternion_send(ms, s["qw"], s["qx"], s["qy"], s["qz"], 0.0, 0.0, 0.0)
        # the setpoint in effect (PX4's vehicle_local_position_setpoint): the velocity the PID tracks and the
        # horizontal acceleration setpoint flown (the PID's, or an OFFBOARD peer's), what in-flight identification records
        mav.position_target_local_ned_send(ms, MAV_FRAME_LOCAL_NED, sum(IGNORE_POSITION) | 1024 | 2048, 0.0, 0.0, 0.0,
                                           s["vn_sp"], s["ve_sp"], 0.0, s["an_sp"], s["ae_sp"], 0.0, 0.0, 0.0)
        for name in ("swing_n", "swing_e", "vn_sp", "ve_sp"):
            mav.named_value_float_send(ms, name.encode(), s[name])

    # --- after the flight -----------------------------------------------------------------
    def summary(self, end_s: float) -> dict:
        """The flight's MAVLink record (JSON-able): modes, events, setpoints, seconds in OFFBOARD."""
        spans = self.modes + [(end_s, None)]
        offboard = sum(b[0] - a[0] for a, b in zip(spans, spans[1:]) if a[1] == OFFBOARD)
        return {"connection": self.connect, "speed_up": self.speed_up, "com_of_loss_t_s": self.offboard_loss_s,
                "modes": [{"time_s": round(t, 3), "mode": MODE_NAMES[m], "custom_mode": m} for t, m in self.modes],
                "final_mode": MODE_NAMES[self.mode], "events": self.events, "setpoints_received": self.received,
                "last_setpoint_s": None if self.setpoint is None else round(self.setpoint[0], 3),
                "setpoints_rejected": dict(sorted(self.rejected.items())), "offboard_s": round(offboard, 3)}

    def record(self, result) -> None:
        """Put the MAVLink record into a SimResult: truth["mavlink"] and the per-sample
        raw["custom_mode"] the log writers turn into PX4 modes."""
        time_s = np.asarray(result.log["time"])
        changes = np.array([t for t, _ in self.modes])
        modes = np.array([m for _, m in self.modes], dtype=np.int64)
        index = np.clip(np.searchsorted(changes, time_s + 1e-9, side="right") - 1, 0, len(modes) - 1)
        result.raw["custom_mode"] = modes[index]
        result.truth["mavlink"] = self.summary(float(time_s[-1]))
