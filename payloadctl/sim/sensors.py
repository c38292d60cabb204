"""Disturbances and measurements: band-limited noise, gusty wind, attitude, the joystick gimbal.

Angle conventions follow /work/shared/real-flights/README.md and docs/formats.md: the
vehicle attitude R (body FRD to NED, heading zero) has its body z axis along minus the
thrust vector; the joystick reads the cable direction in the body frame as Euler ZYX angles
(z = 0, y, x), d_body = R_y(y) R_x(x) [0, 0, 1] = [sin y cos x, -sin x, cos y cos x]; the
measured swing angles come from the composition v = R_est R_joy [0, 0, 1]:
swing_n = atan2(v_n, v_d), swing_e = atan2(v_e, v_d).
"""

from __future__ import annotations

import numpy as np
from numba import njit


def band_limited_noise(rng: np.random.Generator, n: int, std: float, cutoff_hz: float, ts: float, channels: int = 1) -> np.ndarray:
    """Gaussian noise of stationary standard deviation `std` through a first-order low-pass
    of corner `cutoff_hz`, sampled every `ts` s; shape (n, channels)."""
    white = rng.standard_normal((n, channels))
    if std == 0 or n == 0:
        return np.zeros((n, channels))
    a = float(np.exp(-2.0 * np.pi * cutoff_hz * ts))
    return std * _ar1(white, a)


@njit(cache=True)
def _ar1(white, a):
    """y_0 = w_0, y_k = a y_(k-1) + sqrt(1 - a^2) w_k: unit stationary variance from the start."""
    out = np.empty_like(white)
    gain = np.sqrt(1.0 - a * a)
    out[0] = white[0]
    for k in range(1, white.shape[0]):
        out[k] = a * out[k - 1] + gain * white[k]
    return out


def wind_series(rng, n, ts, mean_speed, direction_deg, gust_std, gust_time_s, axes) -> np.ndarray:
    """Air velocity (n, 3) NED [m/s]: a mean of `mean_speed` blowing toward `direction_deg`
    (clockwise from north) plus horizontal gusts, first-order Gauss-Markov processes of
    standard deviation `gust_std` and correlation time `gust_time_s` (a Dryden-like model)."""
    heading = np.radians(direction_deg)
    w = np.zeros((n, 3))
    w[:, 0] = mean_speed * np.cos(heading)
    w[:, 1] = mean_speed * np.sin(heading)
    if gust_std > 0:
        gust = band_limited_noise(rng, n, gust_std, 1.0 / (2.0 * np.pi * gust_time_s), ts, channels=2)
        w[:, :2] += gust
    if axes == "n":
        w[:, 1] = 0.0
    return w


def tilt_rotation(thrust: np.ndarray) -> np.ndarray:
    """Rotations (n, 3, 3) body FRD -> NED with heading zero and body z along -thrust."""
    z = -thrust / np.linalg.norm(thrust, axis=1, keepdims=True)
    x = np.stack([z[:, 2], np.zeros(len(z)), -z[:, 0]], axis=1)  # (0, 1, 0) x z
    x /= np.linalg.norm(x, axis=1, keepdims=True)
    y = np.cross(z, x)
    return np.stack([x, y, z], axis=2)


def joystick_angles(R: np.ndarray, d: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Gimbal angles (about body y, about body x) [rad] of the cable direction d (n, 3) NED."""
    b = np.einsum("nji,nj->ni", R, d)  # R^T d
    y = np.arctan2(b[:, 0], b[:, 2])
    x = np.arctan2(-b[:, 1], np.hypot(b[:, 0], b[:, 2]))
    return y, x


def compose_swing(R: np.ndarray, about_y: np.ndarray, about_x: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(swing_n, swing_e) [rad] from the attitude and the joystick angles (the ingest composition)."""
    b = np.stack([np.sin(about_y) * np.cos(about_x), -np.sin(about_x), np.cos(about_y) * np.cos(about_x)], axis=1)
    v = np.einsum("nij,nj->ni", R, b)
    return np.arctan2(v[:, 0], v[:, 2]), np.arctan2(v[:, 1], v[:, 2])


def cable_direction(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Unit vectors (n, 3) NED of the plant's swing coordinates (see plant.py)."""
    return np.stack([np.sin(a) * np.cos(b), np.sin(b), np.cos(a) * np.cos(b)], axis=1)
