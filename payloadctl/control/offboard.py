"""MAVLink front end of the runner: measurements from PX4 in, acceleration setpoints out (pymavlink).

Inputs: LOCAL_POSITION_NED (vx, vy, vz [m/s]) and NAMED_VALUE_FLOAT "swing_n"/"swing_e"
[rad] (optionally "vn_sp"/"ve_sp" [m/s], the velocity reference; otherwise the fixed
`reference`). Output every controller period: SET_POSITION_TARGET_LOCAL_NED in
MAV_FRAME_LOCAL_NED with TYPE_MASK (position, velocity, yaw and yaw rate ignored: the
acceleration afx, afy, afz is the setpoint; afz holds zero vertical speed, afz = -K_VD vd).

Safety: setpoints stream for `prestream_s` before offboard mode is requested (PX4 refuses
offboard without a live stream); if a measurement is older than `stale_after_s`, a tick
starts later than one period after it was due, a tick takes longer than a period (the
`late_after_s` slack, one period by default), a measurement is not finite (NaN, inf), or the QP
fails, the front end stops commanding for good and returns, so PX4's offboard-loss failsafe
(COM_OF_LOSS_T, COM_OBL_RC_ACT) takes over. It never sends a "last good" setpoint again.
"""

from __future__ import annotations

import math
import time

from ..errors import DataError, UsageError

#: acceleration only: ignore x, y, z, vx, vy, vz, yaw, yaw rate (bits 0-5, 10, 11); FORCE bit clear
TYPE_MASK = 1 | 2 | 4 | 8 | 16 | 32 | 1024 | 2048
FRAME = 1  # MAV_FRAME_LOCAL_NED
PX4_CUSTOM_MAIN_MODE_OFFBOARD = 6
MAV_CMD_DO_SET_MODE = 176
K_VD = 1.0  # vertical speed hold gain [1/s]


class OffboardLink:
    """Run `runner` against a MAVLink endpoint until `duration_s` passes or a safety stop."""

    def __init__(self, runner, connect: str, reference=(0.0, 0.0), stale_after_s: float = 0.1,
                 prestream_s: float = 1.0, request_offboard: bool = True, duration_s: float | None = None,
                 connect_timeout_s: float = 10.0, source_system: int = 1, source_component: int = 191,
                 late_after_s: float | None = None):
        self.runner = runner
        self.connect = connect
        self.reference = {"vn_sp": float(reference[0]), "ve_sp": float(reference[1] if len(reference) > 1 else 0.0)}
        self.stale_after_s = stale_after_s
        self.prestream_s = prestream_s
        self.request_offboard = request_offboard
        self.duration_s = duration_s
        self.connect_timeout_s = connect_timeout_s
        self.late_after_s = runner.ts if late_after_s is None else late_after_s  # deadline slack [s]
        self.source = (source_system, source_component)
        self.values: dict[str, tuple[float, float]] = {}  # name -> (value, arrival monotonic time)
        self.sent = 0
        self.worst_tick_s = 0.0

    def _needed(self) -> list[str]:
        names = [n for n in self.runner.outputs]
        return names + (["vd"] if "vd" not in names else [])

    def _drain(self, link) -> None:
        now = time.monotonic()
        while True:
            msg = link.recv_match(blocking=False)
            if msg is None:
                return
            kind = msg.get_type()
            if kind == "LOCAL_POSITION_NED":
                for name, value in (("vn", msg.vx), ("ve", msg.vy), ("vd", msg.vz)):
                    self.values[name] = (float(value), now)
            elif kind == "NAMED_VALUE_FLOAT":
                name = msg.name.rstrip("\x00") if isinstance(msg.name, str) else msg.name.decode().rstrip("\x00")
                self.values[name] = (float(msg.value), now)
            elif kind == "HEARTBEAT" and msg.get_srcComponent() == 1:
                self.target = (msg.get_srcSystem(), msg.get_srcComponent())

    def _signals(self, now: float) -> dict | None:
        """Fresh measurements by name, or None when one is missing or stale."""
        out = {}
        for name in self._needed():
            if name not in self.values or now - self.values[name][1] > self.stale_after_s:
                return None
            out[name] = self.values[name][0]
        for name in ("vn_sp", "ve_sp"):
            out[name] = self.values[name][0] if name in self.values else self.reference[name]
        return out

    def setpoint(self, signals: dict) -> tuple[float, float, float] | str:
        """(afx, afy, afz) [m/s^2] for one tick, or the reason to stop commanding: a non-finite
        measurement or reference, a failed solve, or a non-finite setpoint is never sent."""
        bad = [name for name, value in signals.items() if not math.isfinite(value)]
        if bad:
            return f"non-finite measurement {', '.join(f'{n} = {signals[n]}' for n in sorted(bad))}"
        try:
            command = self.runner.command(signals)
        except DataError as exc:
            return exc.message
        values = (command.get("an_sp", 0.0), command.get("ae_sp", 0.0), -K_VD * signals["vd"])
        if not all(math.isfinite(v) for v in values):
            return f"non-finite setpoint {values}"
        return values

    def run(self) -> dict:
        from pymavlink import mavutil

        try:
            link = mavutil.mavlink_connection(self.connect, source_system=self.source[0],
                                              source_component=self.source[1])
        except (OSError, ValueError, ImportError) as exc:  # a bad address, a missing device, no pyserial
            raise UsageError(f"cannot open the MAVLink connection ({exc.__class__.__name__}: {exc}); "
                             "e.g. udp:127.0.0.1:14540, udpout:HOST:PORT, tcp:HOST:PORT or /dev/ttyACM0",
                             self.connect) from None
        self.target = None
        try:
            return self._loop(link, mavutil.mavlink)
        finally:
            link.close()

    def _heartbeat(self, link, mav) -> None:
        link.mav.heartbeat_send(mav.MAV_TYPE_ONBOARD_CONTROLLER, mav.MAV_AUTOPILOT_INVALID, 0, 0, mav.MAV_STATE_ACTIVE)

    def _loop(self, link, mav) -> dict:
        ts = self.runner.ts
        start = time.monotonic()
        # wait for the autopilot and a first full set of measurements (no commands before)
        last_beat = -1.0
        while self.target is None or self._signals(time.monotonic()) is None:
            now = time.monotonic()
            if now - start > self.connect_timeout_s:
                raise DataError(f"no heartbeat and measurements (LOCAL_POSITION_NED, NAMED_VALUE_FLOAT "
                                f"{', '.join(self.runner.outputs)}) within {self.connect_timeout_s:g} s", self.connect)
            if now - last_beat >= 1.0:
                self._heartbeat(link, mav)
                last_beat = now
            self._drain(link)
            time.sleep(0.002)
        warm = self.setpoint(self._signals(time.monotonic()))  # warm-up solve (cold start), not sent
        self.runner.reset()
        if isinstance(warm, str):
            return {"setpoints_sent": 0, "offboard_requested": False, "stopped": warm,
                    "worst_tick_ms": 0.0, "seconds": 0.0}
        first = due = time.monotonic()
        requested, stop = False, None
        while True:
            now = time.monotonic()
            if self.duration_s is not None and now - first >= self.duration_s:
                break
            if now < due:
                self._drain(link)
                time.sleep(min(0.001, due - now))
                continue
            if now - due > self.late_after_s:
                stop = f"missed deadline (tick started {1e3 * (now - due):.1f} ms late)"
                break
            self._drain(link)
            signals = self._signals(time.monotonic())
            if signals is None:
                stop = f"stale measurement (older than {1e3 * self.stale_after_s:.0f} ms)"
                break
            tick_start = time.perf_counter()
            command = self.setpoint(signals)
            if isinstance(command, str):
                stop = command
                break
            elapsed = time.perf_counter() - tick_start
            self.worst_tick_s = max(self.worst_tick_s, elapsed)
            if elapsed > self.late_after_s:
                stop = f"missed deadline (tick took {1e3 * elapsed:.1f} ms)"
                break
            boot_ms = int(1e3 * (now - start)) & 0xFFFFFFFF
            link.mav.set_position_target_local_ned_send(
                boot_ms, self.target[0], self.target[1], FRAME, TYPE_MASK, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0,
                *command, 0.0, 0.0)
            self.sent += 1
            if now - last_beat >= 1.0:
                self._heartbeat(link, mav)
                last_beat = now
            if self.request_offboard and not requested and now - first >= self.prestream_s:
                link.mav.command_long_send(self.target[0], self.target[1], MAV_CMD_DO_SET_MODE, 0,
                                           mav.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, PX4_CUSTOM_MAIN_MODE_OFFBOARD,
                                           0, 0, 0, 0, 0)
                requested = True
            due += ts
        return {"setpoints_sent": self.sent, "offboard_requested": requested, "stopped": stop,
                "worst_tick_ms": 1e3 * self.worst_tick_s, "seconds": time.monotonic() - first}
