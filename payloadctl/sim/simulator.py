"""simulate(): the thesis's plant flown through a velocity-step schedule, logged at 200 Hz."""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass, field

import numpy as np
import pandas as pd

from .. import __version__
from ..battery import CELL_V_NOMINAL, pack_range
from ..constants import GRAVITY
from ..errors import SettingError
from ..geometry import matrix_to_quaternion
from ..table import Flight, new_meta
from . import plant, sensors
from .controller import NSTATE as NCTRL
from .controller import S_ACC, S_INT, S_VPREV, VelocityGains
from .integrate import (C_NSUB, C_PID, C_RATIO, F_TS, F_IMU, F_MEST, NOUT, OUT_ACC, OUT_ACC_SP, OUT_ENERGY, OUT_F, OUT_Q,
                        OUT_QD, KernelConfig, KernelInputs, run)
from .schedule import Schedule


@dataclass(frozen=True)
class SimParams:
    """Physical parameters of the simulated flight (SI units throughout).

    Single pendulum: `mass` [kg] on a massless cable of `length` [m]. Double pendulum:
    `mass` at `length` below the pivot and `mass2` a further `length2` below it (the
    thesis's elongated payload). The pivot sits `pivot_offset` [m] below the vehicle's
    centre of mass along the body z axis.
    """

    payload: str = "single"  # "single" | "double" | "none"
    length: float = 1.0  # cable length l (l1) [m]
    mass: float = 0.2  # payload mass mp (m1) [kg]
    length2: float = 0.6  # lower link l2 [m] (double)
    mass2: float = 0.1  # lower mass m2 [kg] (double)
    vehicle_mass: float = 0.796  # m_q [kg] (Honeybee)
    axes: str = "n"  # "n": north only (2D); "ne": north and east (3D)
    pivot_offset: float = 0.0  # pivot below the centre of mass along body z [m]
    pivot_damping: float = 0.005  # viscous damping at each joint [N m s/rad]
    wind_mean: float = 0.0  # mean wind speed [m/s]
    wind_direction_deg: float = 0.0  # direction the wind blows toward, clockwise from north [deg]
    gust_fraction: float = 0.3  # gust standard deviation / mean wind speed [1]
    gust_time_s: float = 2.0  # gust correlation time [s]
    gusts: tuple = ()  # discrete gusts ((start_s, duration_s, speed_mps), ...): wind steps toward wind_direction_deg
    vehicle_drag: float = 0.03  # quadratic drag 0.5 rho Cd A of the vehicle [kg/m]
    payload_drag: float = 0.002  # quadratic drag of each payload mass [kg/m]
    thrust_lag_s: float = 0.06  # attitude/thrust first-order time constant [s]
    max_thrust: float = 28.18  # total thrust at normalised thrust 1 [N] (bare Honeybee hovers at 0.277)
    sensor_noise_std: float = math.radians(0.3)  # swing-angle sensor noise std [rad]
    sensor_noise_hz: float = 5.0  # swing-angle noise bandwidth [Hz]
    velocity_noise_std: float = 0.01  # velocity estimate noise std [m/s]
    velocity_noise_hz: float = 5.0  # velocity noise bandwidth [Hz]
    imu_accel_offset: tuple[float, float] = (0.1, -0.05)  # IMU offset biasing a_sp (north, east) [m/s^2]
    hover_thrust_noise_std: float = 0.002  # hover-thrust estimate noise std [1]
    hover_thrust_noise_time_s: float = 1.0  # its correlation time [s]
    battery_v0: float = 0.0  # battery open-circuit voltage at take-off [V]; 0: no battery model (thrust independent of it)
    battery_v_nominal: float = 16.0  # voltage at which max_thrust holds [V]
    battery_v_per_ah: float = 1.9  # open-circuit voltage drop per charge drawn [V/Ah] (4S 1.5 Ah: 2.8 V over its capacity)
    battery_resistance_ohm: float = 0.05  # internal resistance [ohm]
    battery_current_noload_a: float = 10.0  # current the bare vehicle draws in hover [A]
    velocity_control: bool = True  # False: controller off, a_sp = 0 (free swing tests)
    gains: VelocityGains = field(default_factory=VelocityGains)
    initial_swing: tuple[float, float, float, float] = (0.0, 0.0, 0.0, 0.0)  # (a1, b1, a2, b2) [rad]
    rate_hz: float = 200.0  # log rate [Hz]
    control_rate_hz: float = 50.0  # velocity PID rate [Hz]
    substeps: int = 2  # RK4 steps per log sample
    clock_start_s: float = 10.0  # autopilot clock at the first sample [s]
    altitude: float = 10.0  # initial height above the origin [m]

    def __post_init__(self):
        if self.payload not in ("single", "double", "none"):
            raise SettingError(f"payload must be single, double or none, got {self.payload!r}")
        if self.axes not in ("n", "ne"):
            raise SettingError(f"axes must be 'n' or 'ne', got {self.axes!r}")
        positive = {"vehicle_mass": self.vehicle_mass, "thrust_lag_s": self.thrust_lag_s, "max_thrust": self.max_thrust,
                    "rate_hz": self.rate_hz, "control_rate_hz": self.control_rate_hz, "battery_v_nominal": self.battery_v_nominal}
        if self.payload != "none":
            positive.update(length=self.length, mass=self.mass)
        if self.payload == "double":
            positive.update(length2=self.length2, mass2=self.mass2)
        for name, value in positive.items():
            if not (value > 0 and math.isfinite(value)):
                raise SettingError(f"{name.replace('_', '-')} must be positive, got {value}", setting=name)
        non_negative = {"pivot_offset": self.pivot_offset, "pivot_damping": self.pivot_damping, "wind_mean": self.wind_mean,
                        "sensor_noise_std": self.sensor_noise_std, "velocity_noise_std": self.velocity_noise_std,
                        "vehicle_drag": self.vehicle_drag, "payload_drag": self.payload_drag,
                        "hover_thrust_noise_std": self.hover_thrust_noise_std, "gust_fraction": self.gust_fraction,
                        "battery_v0": self.battery_v0, "battery_v_per_ah": self.battery_v_per_ah,
                        "battery_resistance_ohm": self.battery_resistance_ohm,
                        "battery_current_noload_a": self.battery_current_noload_a}
        for name, value in non_negative.items():
            if not (value >= 0 and math.isfinite(value)):
                raise SettingError(f"{name.replace('_', '-')} must be non-negative, got {value}", setting=name)
        for gust in self.gusts:
            if len(gust) != 3 or not all(math.isfinite(v) for v in gust) or gust[0] < 0 or gust[1] <= 0:
                raise SettingError(f"a gust is (start_s >= 0, duration_s > 0, speed_mps), got {gust!r}")
        if not (isinstance(self.substeps, int) and self.substeps >= 1):
            raise SettingError(f"substeps must be a positive integer, got {self.substeps!r}")
        ratio = self.rate_hz / self.control_rate_hz
        if abs(ratio - round(ratio)) > 1e-9:
            raise SettingError("rate_hz must be a whole multiple of control_rate_hz")
        if self.battery_v0 > 0:
            low, high = pack_range(self.battery_cells)
            if not low <= self.battery_v0 <= high:
                raise SettingError(f"a {self.battery_cells}-cell pack (nominal {self.battery_v_nominal:g} V) reads "
                                   f"{low:.1f}-{high:.1f} V, got {self.battery_v0:g} V", setting="battery_v0")
        if self.payload_mass_total * GRAVITY + self.vehicle_mass * GRAVITY > 0.9 * self.max_thrust:
            raise SettingError("vehicle and payload are too heavy to fly (hover thrust above 0.9)")

    @property
    def battery_cells(self) -> int:
        """Cells in series of the simulated pack: its nominal voltage over 3.7 V per cell."""
        return max(1, round(self.battery_v_nominal / CELL_V_NOMINAL))

    def battery_endurance_s(self) -> float:
        """Seconds of hover until the terminal voltage falls to the pack's empty voltage
        (`battery_state` at the hover current); inf without a battery model."""
        if self.battery_v0 <= 0:
            return math.inf
        current = self.battery_current_noload_a * (self.total_mass / self.vehicle_mass) ** 1.5
        margin = self.battery_v0 - self.battery_resistance_ohm * current - pack_range(self.battery_cells)[0]
        return 3600.0 * margin / (self.battery_v_per_ah * current) if self.battery_v_per_ah > 0 else math.inf

    @property
    def masses(self) -> tuple[float, float]:
        """(m1, m2) [kg] actually hung."""
        return {"none": (0.0, 0.0), "single": (self.mass, 0.0), "double": (self.mass, self.mass2)}[self.payload]

    @property
    def payload_mass_total(self) -> float:
        return sum(self.masses)

    @property
    def total_mass(self) -> float:
        return self.vehicle_mass + self.payload_mass_total

    @property
    def hover_thrust(self) -> float:
        """True normalised hover thrust (m_q + m_p) g / T_max."""
        return self.total_mass * GRAVITY / self.max_thrust

    @property
    def swing_frequency(self) -> float | None:
        """Small-angle free-swing frequency of a single pendulum, eq. 4.3 [rad/s]."""
        if self.payload != "single":
            return None
        return math.sqrt(GRAVITY / self.length * self.total_mass / self.vehicle_mass)

    @classmethod
    def from_dict(cls, d: dict) -> "SimParams":
        """Inverse of to_dict (e.g. ground_truth["params"] of a simulated log)."""
        d = dict(d)
        if "gains" in d:
            d["gains"] = VelocityGains(**d["gains"])
        for key in ("imu_accel_offset", "initial_swing"):
            if key in d:
                d[key] = tuple(d[key])
        if "gusts" in d:
            d["gusts"] = tuple(tuple(float(v) for v in g) for g in d["gusts"])
        return cls(**d)

    def to_dict(self) -> dict:
        d = dataclasses.asdict(self)
        d["imu_accel_offset"] = list(self.imu_accel_offset)
        d["initial_swing"] = list(self.initial_swing)
        d["gusts"] = [list(g) for g in self.gusts]
        if not self.gusts:  # recorded only when any: the ground truth of flights without gusts is unchanged
            del d["gusts"]
        if self.battery_v0 <= 0:  # likewise the battery model's parameters
            for key in [k for k in d if k.startswith("battery_")]:
                del d[key]
        return d


@dataclass
class SimResult:
    """A simulated flight: `log` (canonical columns on the 200 Hz log grid), `truth`
    (parameters, seed, schedule, and true signals under "signals"), `raw` (extra logged
    quantities the writers need: positions, vehicle acceleration, joystick angles)."""

    log: dict
    truth: dict
    raw: dict

    @property
    def duration(self) -> float:
        return float(self.truth["duration_s"])

    def ground_truth(self) -> dict:
        """What the files carry: everything in truth but the true signals (JSON-able)."""
        return {k: v for k, v in self.truth.items() if k != "signals"}

    def to_flight(self, ts: float = 0.03, profile: dict | None = None) -> Flight:
        """The canonical flight table, linearly resampled onto a uniform grid of step ts [s]."""
        t = self.log["time"]
        n = int(math.floor((t[-1] - t[0]) / ts + 1e-9)) + 1
        grid = t[0] + ts * np.arange(n)
        data = {"time": grid}
        for name, values in self.log.items():
            if name != "time":
                data[name] = np.interp(grid, t, values)
        meta = new_meta(
            ts,
            {"name": "payloadctl simulate", "sha256": None, "format": "simulation"},
            profile,
            ground_truth=self.ground_truth(),
        )
        meta["history"] = [{"stage": "simulate", "version": __version__, "params": self.truth["params"]}]
        return Flight(pd.DataFrame(data), meta)


def _parameter_vector(p: SimParams) -> np.ndarray:
    m1, m2 = p.masses
    plant_parameters = np.zeros(plant.NPARAM)
    plant_parameters[plant.P_MQ], plant_parameters[plant.P_M1], plant_parameters[plant.P_M2] = p.vehicle_mass, m1, m2
    plant_parameters[plant.P_L1], plant_parameters[plant.P_L2], plant_parameters[plant.P_H] = p.length, p.length2, p.pivot_offset
    plant_parameters[plant.P_C], plant_parameters[plant.P_KQ], plant_parameters[plant.P_KP], plant_parameters[plant.P_TAU] = p.pivot_damping, p.vehicle_drag, p.payload_drag, p.thrust_lag_s
    return plant_parameters


def _active(p: SimParams) -> np.ndarray:
    east = p.axes == "ne"
    single = p.payload != "none"
    double = p.payload == "double"
    return np.array([True, east, True, single, single and east, double, double and east])


def simulate(params: SimParams, schedule: Schedule, duration: float = 600.0, seed: int = 0, controller=None,
             payload_change: tuple[float, SimParams] | None = None) -> SimResult:
    """Fly `schedule` for `duration` s. With `controller` (attribute ts [s], method
    command(t, signals) -> (north, east) or (an_sp, ae_sp, vn_sp, ve_sp)), its output, held
    between calls every ts seconds and in effect from the sample it was computed at, replaces
    the velocity PID's horizontal acceleration setpoint [m/s^2] per axis (a NaN acceleration
    leaves that axis to the PID, which then tracks the returned velocity setpoint where it is
    finite, logged as the setpoint, else the schedule's) or, when the controller's attribute
    `setpoint` is "velocity", the PID's velocity setpoint [m/s] (a prefilter such as an input
    shaper; the log's vn_sp, ve_sp are then what the PID was given, truth["signals"]["reference"]
    the schedule's). `t` is the autopilot clock [s] and `signals` the measured {vn, ve, vd,
    swing_n, swing_e, vn_sp, ve_sp} at that instant (velocities with the velocity noise; swing
    angles true plus the sensor noise, as an onboard estimator composing the gimbal with the
    attitude would give them; vn_sp, ve_sp the schedule's), with the vehicle's position pn, pe,
    pd [m] and attitude estimate qw, qx, qy, qz (the thrust direction tilted by the IMU offset)
    as the logs carry them. `payload_change` (t_s, params): from t_s [s after the start] on, the
    plant's payload is that of `params` (a payload picked up or dropped, a cable winched; same
    payload kind), the vehicle's autopilot unchanged (its mass estimate stays)."""
    if payload_change is not None:
        change_s, changed = payload_change
        if changed.payload != params.payload or not 0 < change_s < duration:
            raise SettingError(f"a payload change keeps the payload kind ({params.payload}) and falls inside the "
                               f"flight (0, {duration:g}) s, got {changed.payload} at {change_s:g} s", setting="change_at")
        if controller is None:
            controller = _PidHook()
    if not (duration >= 1.0 and math.isfinite(duration)):
        raise SettingError(f"duration must be at least 1 s, got {duration}", setting="duration")
    if duration > params.battery_endurance_s():
        raise SettingError(f"the battery ({params.battery_v0:g} V at take-off) is empty after about "
                           f"{params.battery_endurance_s():.0f} s of hover, before the {duration:g} s flight ends",
                           setting="duration")
    p = params
    ts = 1.0 / p.rate_hz
    n = int(round(duration * p.rate_hz)) + 1
    t_rel = ts * np.arange(n)
    east = p.axes == "ne"
    # exogenous inputs, each from its own stream so that switching one off leaves the others
    streams = {k: np.random.default_rng([seed, i]) for i, k in enumerate(("wind", "velocity", "sensor", "hover"))}
    wind = sensors.wind_series(streams["wind"], n, ts, p.wind_mean, p.wind_direction_deg,
                               p.gust_fraction * p.wind_mean, p.gust_time_s, p.axes)
    heading = math.radians(p.wind_direction_deg)
    for start, length, speed in p.gusts:
        on = (t_rel >= start) & (t_rel < start + length)
        wind[on, 0] += speed * math.cos(heading)
        wind[on, 1] += speed * math.sin(heading) if east else 0.0
    v_noise = sensors.band_limited_noise(streams["velocity"], n, p.velocity_noise_std, p.velocity_noise_hz, ts, 3)
    if not east:
        v_noise[:, 1] = 0.0
    vn_sp, ve_sp = schedule.sample(t_rel)
    if not east:
        ve_sp = np.zeros(n)
    v_sp = np.ascontiguousarray(np.stack([vn_sp, ve_sp, np.zeros(n)], axis=1))
    reference = v_sp[:, :2].copy()
    imu = np.array([p.imu_accel_offset[0], p.imu_accel_offset[1] if east else 0.0, 0.0])

    active = _active(p)
    m_est = p.total_mass
    x = np.zeros(plant.NSTATE)
    x[2] = -p.altitude
    x[3:7] = np.asarray(p.initial_swing, float) * active[3:7]
    S = np.zeros(NCTRL)
    S[S_VPREV:S_VPREV + 3] = np.nan
    if p.velocity_control:  # start trimmed: integrator holds the steady offset against IMU bias and mean wind drag
        w0 = wind[0]
        drag = (p.vehicle_drag + p.payload_drag * bool(p.payload_mass_total)) * np.linalg.norm(w0) * w0
        S[S_INT:S_INT + 3] = -imu - drag / m_est
        S[S_INT + 2] = 0.0
        S[S_ACC:S_ACC + 3] = S[S_INT:S_INT + 3]
    x[14:17] = m_est * (S[S_ACC:S_ACC + 3] + imu - np.array([0.0, 0.0, GRAVITY]))
    ratio = int(round(p.rate_hz / p.control_rate_hz))
    icfg = np.zeros(3, dtype=np.int64)
    icfg[C_RATIO], icfg[C_NSUB], icfg[C_PID] = ratio, p.substeps, p.velocity_control
    fcfg = np.zeros(F_IMU + 3)
    fcfg[F_TS], fcfg[F_MEST], fcfg[F_IMU:F_IMU + 3] = ts, m_est, imu
    inputs = KernelInputs(v_sp, wind, v_noise)
    config = KernelConfig(_parameter_vector(p), active, p.gains.vector(), icfg, fcfg)
    out = np.zeros((n, NOUT))
    ext = np.full(2, np.nan)  # no external horizontal acceleration: the PID flies both axes
    if controller is None:
        run(x, S, 0, n, inputs, config, ext, out)
    else:
        _run_external(controller, p, seed, x, S, inputs, config, reference, out, payload_change)
    diverged = ~np.all(np.isfinite(out), axis=1)
    if diverged.any():
        raise SettingError(f"the simulation diverged (non-finite state) at {t_rel[np.argmax(diverged)]:.3f} s: "
                         "the parameters give no flyable plant (wind, masses, lengths?)")
    result = _assemble(p, schedule, duration, seed, t_rel, out, wind, v_noise, v_sp, reference, imu, m_est, controller)
    if payload_change is not None:
        result.truth["payload_change"] = {"time_s": float(payload_change[0]), "params": payload_change[1].to_dict()}
    return result


class _PidHook:
    """A controller hook that leaves both axes to the PID (NaN), for a PID flight with a payload change."""

    ts = 0.03

    def command(self, t: float, signals: dict) -> tuple[float, float]:
        return math.nan, math.nan


def _run_external(controller, p: SimParams, seed: int, x: np.ndarray, S: np.ndarray, inputs: KernelInputs,
                  config: KernelConfig, reference: np.ndarray, out: np.ndarray,
                  payload_change: tuple[float, SimParams] | None = None) -> None:
    """Fly `controller` (see simulate) from state x, S over the rows of `out`: the kernel `run`
    between its ticks, each command held until the next; `reference` (n, 2) the schedule's
    velocity [m/s] it is shown; `payload_change` (see simulate) at the first tick from its time on."""
    controller_ts = float(controller.ts)
    if not (controller_ts > 0):
        raise SettingError(f"controller.ts must be positive, got {controller_ts}")
    n, ts = out.shape[0], float(config.floats[F_TS])
    v_sp, v_noise = inputs.velocity_setpoint, inputs.velocity_noise
    velocity_setpoint = getattr(controller, "setpoint", "acceleration") == "velocity"
    # the sensor noise of the swing angle, drawn exactly as _assemble will draw it
    noise = _sensor_noise(p, seed, n, ts)
    ext = np.full(2, np.nan)  # NaN: the PID flies the axis
    m_est, imu = config.floats[F_MEST], config.floats[F_IMU:F_IMU + 3]
    i, tick = 0, 0
    change_at = n if payload_change is None else int(round(payload_change[0] / ts))
    while i < n:
        nxt = min(n, int(round((tick + 1) * controller_ts / ts)))
        nxt = max(nxt, i + 1)
        if i >= change_at:
            config.plant_parameters[:] = _parameter_vector(payload_change[1])
            change_at = n
        a, b = float(x[3]), float(x[4])  # true swing: swing_n = a, swing_e = atan2(sin b, cos a cos b)
        quat = matrix_to_quaternion(sensors.tilt_rotation(x[None, 14:17] - m_est * imu))[0]
        signals = {
            "vn": float(x[7] + v_noise[i, 0]), "ve": float(x[8] + v_noise[i, 1]), "vd": float(x[9] + v_noise[i, 2]),
            "swing_n": a + float(noise[i, 0]), "swing_e": math.atan2(math.sin(b), math.cos(a) * math.cos(b)) + float(noise[i, 1]),
            "vn_sp": float(reference[i, 0]), "ve_sp": float(reference[i, 1]),
            "pn": float(x[0]), "pe": float(x[1]), "pd": float(x[2]),
            "qw": float(quat[0]), "qx": float(quat[1]), "qy": float(quat[2]), "qz": float(quat[3]),
            # the acceleration setpoint in effect just before this instant (the PID's or the controller's)
            "an_sp": float(S[S_ACC]), "ae_sp": float(S[S_ACC + 1]),
        }
        command = controller.command(p.clock_start_s + i * ts, signals)
        east = float(command[1]) if p.axes == "ne" else 0.0
        if velocity_setpoint:  # a prefilter: the PID flies both axes to the returned velocity setpoints
            v_sp[i:nxt, 0], v_sp[i:nxt, 1] = float(command[0]), east
            velocity_overrides = ()
        else:
            ext[0], ext[1] = float(command[0]), east
            velocity_overrides = command[2:4]
        for k, value in enumerate(velocity_overrides):
            if math.isfinite(value) and (k == 0 or p.axes == "ne"):
                v_sp[i:nxt, k] = value
        run(x, S, i, nxt, inputs, config, ext, out)
        i, tick = nxt, tick + 1


def _sensor_noise(p: SimParams, seed: int, n: int, ts: float) -> np.ndarray:
    return sensors.band_limited_noise(np.random.default_rng([seed, 2]), n, p.sensor_noise_std, p.sensor_noise_hz, ts, 2)


def battery_state(p: SimParams, thrust_n: np.ndarray, ts: float) -> tuple[np.ndarray, np.ndarray] | None:
    """Battery terminal voltage [V] and current [A] under the thrust magnitude `thrust_n` [N]
    (None without a battery model): V = V0 - k Q - R I, the open-circuit voltage falling by k [V/Ah] per charge Q
    drawn, the current I growing as thrust^1.5 (rotor power, momentum theory) from the bare
    vehicle's hover current."""
    if p.battery_v0 <= 0:
        return None
    current = p.battery_current_noload_a * (np.asarray(thrust_n, float) / (p.vehicle_mass * GRAVITY)) ** 1.5
    charge_ah = np.concatenate([[0.0], np.cumsum(current[:-1]) * ts]) / 3600.0
    return p.battery_v0 - p.battery_v_per_ah * charge_ah - p.battery_resistance_ohm * current, current


def true_hover_thrust(p: SimParams, voltage: np.ndarray | None):
    """The normalised thrust [1] that holds the vehicle: with a battery, thrust is
    T_max u V / V_nominal (motor speed follows duty times voltage), so it rises as V sags."""
    return p.hover_thrust if voltage is None else p.hover_thrust * p.battery_v_nominal / voltage


def _hover_thrust_series(p: SimParams, seed: int, t: np.ndarray, hover_true) -> tuple[np.ndarray, np.ndarray]:
    """Logged hover-thrust estimate: converges from the bare vehicle's (tau 1 s, valid after
    3 s) to the true hover thrust `hover_true` [1], plus band-limited noise."""
    ts = t[1] - t[0]
    ht0 = p.vehicle_mass * GRAVITY / p.max_thrust
    noise = sensors.band_limited_noise(np.random.default_rng([seed, 3]), len(t), p.hover_thrust_noise_std,
                                       1.0 / (2 * np.pi * p.hover_thrust_noise_time_s), ts)[:, 0]
    est = hover_true + (ht0 - p.hover_thrust) * np.exp(-t / 1.0) + noise
    return est, (t >= 3.0).astype(float)


def _assemble(p, schedule, duration, seed, t_rel, out, wind, v_noise, v_sp, reference, imu, m_est, controller) -> SimResult:
    n = len(t_rel)
    ts = t_rel[1] - t_rel[0]
    q, qd, F = out[:, OUT_Q:OUT_Q + 7], out[:, OUT_QD:OUT_QD + 7], out[:, OUT_F:OUT_F + 3]
    acc_sp = out[:, OUT_ACC_SP:OUT_ACC_SP + 3]
    # true attitude from the lagged thrust; the estimate is off by the IMU offset's tilt
    R_true = sensors.tilt_rotation(F)
    R_est = sensors.tilt_rotation(F - m_est * imu)
    quat = matrix_to_quaternion(R_est)
    d1 = sensors.cable_direction(q[:, 3], q[:, 4])
    swing_n_true = np.arctan2(d1[:, 0], d1[:, 2])
    swing_e_true = np.arctan2(d1[:, 1], d1[:, 2])
    joy_y, joy_x = sensors.joystick_angles(R_true, d1)
    noise = _sensor_noise(p, seed, n, ts)
    if p.payload != "none":
        joy_y, joy_x = joy_y + noise[:, 0], joy_x + noise[:, 1]
    else:  # the gimbal hangs slack: noise about its rest position
        joy_y, joy_x = noise[:, 0], noise[:, 1]
    swing_n, swing_e = sensors.compose_swing(R_est, joy_y, joy_x)
    battery = battery_state(p, np.linalg.norm(F, axis=1), ts)
    voltage = None if battery is None else battery[0]
    hover_true = true_hover_thrust(p, voltage)
    hover, valid = _hover_thrust_series(p, seed, t_rel, hover_true)
    time = p.clock_start_s + t_rel
    v_meas = qd[:, 0:3] + v_noise
    log = {
        "time": time,
        "vn": v_meas[:, 0], "ve": v_meas[:, 1], "vd": v_meas[:, 2],
        "vn_sp": v_sp[:, 0], "ve_sp": v_sp[:, 1], "vd_sp": v_sp[:, 2],
        "an_sp": acc_sp[:, 0], "ae_sp": acc_sp[:, 1], "ad_sp": acc_sp[:, 2],
        "swing_n": swing_n, "swing_e": swing_e,
        "hover_thrust": hover,
        "qw": quat[:, 0], "qx": quat[:, 1], "qy": quat[:, 2], "qz": quat[:, 3],
    }
    if voltage is not None:
        log["battery_v"] = voltage
    raw = {
        "position": q[:, 0:3].copy(),
        "acceleration": out[:, OUT_ACC:OUT_ACC + 3].copy(),
        "joystick_about_y": joy_y, "joystick_about_x": joy_x,
        "hover_thrust_valid": valid,
        "thrust_sp_normalised": (acc_sp + imu - np.array([0.0, 0.0, GRAVITY])) * (np.reshape(hover_true, (-1, 1)) / GRAVITY),
    }
    if battery is not None:
        raw["battery_current_a"] = battery[1]
    m1, m2 = p.masses
    truth = {
        "generator": f"payloadctl {__version__} simulate",
        "seed": int(seed),
        "duration_s": float(duration),
        "params": p.to_dict(),
        "schedule": schedule.to_dict(),
        "payload_mass_kg": p.payload_mass_total,
        "vehicle_mass_kg": p.vehicle_mass,
        "cable_length_m": p.length if p.payload != "none" else None,
        "hover_thrust_true": p.hover_thrust,
        "hover_thrust_noload": p.vehicle_mass * GRAVITY / p.max_thrust,
        "swing_frequency_rad_s": p.swing_frequency,
        "swing_damping_rate_per_s": (p.pivot_damping / (m1 * p.length ** 2)) if p.payload == "single" else None,
        "external_controller": controller is not None,
        "clock_start_s": p.clock_start_s,
        "signals": {
            "time": time, "position": q[:, 0:3], "velocity": qd[:, 0:3], "swing_n": swing_n_true, "swing_e": swing_e_true,
            "reference": reference,
            "angles": q[:, 3:7], "angle_rates": qd[:, 3:7], "thrust": F, "wind": wind, "energy": out[:, OUT_ENERGY],
        },
    }
    return SimResult(log=log, truth=truth, raw=raw)


#: `simulate --scenario disturbance`: hover, the payload released from a swing, three gusts
DISTURBANCE = {"duration_s": 60.0, "release_deg": 15.0, "gusts": ((15.0, 1.0, 3.0), (30.0, 1.0, 3.0), (45.0, 1.0, 3.0))}


def disturbance_scenario(params: SimParams) -> tuple[SimParams, Schedule, float]:
    """(params, schedule, duration) of the disturbance scenario: a 60 s hover (zero velocity
    setpoint) with the payload released at rest from a 15 deg swing along north (every link),
    and 3 m/s wind steps of 1 s at 15, 30 and 45 s toward `params.wind_direction_deg`, on top
    of any wind and the sensor noise `params` ask for."""
    a = math.radians(DISTURBANCE["release_deg"])
    swing = (a, 0.0, a if params.payload == "double" else 0.0, 0.0)
    p = dataclasses.replace(params, initial_swing=swing, gusts=tuple(params.gusts) + DISTURBANCE["gusts"])
    return p, Schedule.steps([]), DISTURBANCE["duration_s"]
