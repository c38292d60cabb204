"""Honeybee's joystick gimbal: swing angles from the vehicle attitude and the joystick angles.

Pure functions on arrays (../shared/real-flights/README.md): the vehicle attitude with its
heading removed, then the joystick rotation (Euler ZYX, z = 0, y = angle about body y, x =
angle about body x); the payload direction v = R [0, 0, 1]; swing_n = atan2(v_n, v_d),
swing_e = atan2(v_e, v_d) (the thesis's angle.y and -angle.x).
"""

from __future__ import annotations

import numpy as np

from ..geometry import heading, quaternion_to_matrix


def remove_heading(q: np.ndarray) -> np.ndarray:
    """Quaternions (n, 4) with the Euler-ZYX yaw taken out: Rz(-yaw) q."""
    w, x, y, z = q.T
    yaw = heading(q)
    cw, sw = np.cos(yaw / 2), np.sin(yaw / 2)  # conj(q_yaw) = [cw, 0, 0, -sw]
    return np.stack([cw * w + sw * z, cw * x + sw * y, cw * y - sw * x, cw * z - sw * w], -1)


def joystick_matrix(about_y: np.ndarray, about_x: np.ndarray) -> np.ndarray:
    """Ry(about_y) Rx(about_x): the Euler ZYX rotation with z = 0, (n, 3, 3)."""
    cy, sy, cx, sx = np.cos(about_y), np.sin(about_y), np.cos(about_x), np.sin(about_x)
    zero, one = np.zeros_like(cy), np.ones_like(cy)
    ry = np.stack([np.stack([cy, zero, sy], -1), np.stack([zero, one, zero], -1), np.stack([-sy, zero, cy], -1)], -2)
    rx = np.stack([np.stack([one, zero, zero], -1), np.stack([zero, cx, -sx], -1), np.stack([zero, sx, cx], -1)], -2)
    return ry @ rx


def swing_angles(about_y: np.ndarray, about_x: np.ndarray, attitude: np.ndarray | None) -> tuple[np.ndarray, np.ndarray]:
    """(swing_n, swing_e) [rad] from joystick angles [rad] and the vehicle attitude quaternion
    (n, 4) [w, x, y, z]; with attitude None, the joystick alone (vehicle assumed level)."""
    r = joystick_matrix(about_y, about_x)
    if attitude is not None:
        r = quaternion_to_matrix(remove_heading(attitude)) @ r
    v = r[:, :, 2]  # R [0, 0, 1]
    return np.arctan2(v[:, 0], v[:, 2]), np.arctan2(v[:, 1], v[:, 2])
