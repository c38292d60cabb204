"""Rotations as matrices and quaternions [w, x, y, z], shared by the log readers and writers and the simulator."""

from __future__ import annotations

import numpy as np


def quaternion_to_matrix(q: np.ndarray) -> np.ndarray:
    """Rotation matrices (n, 3, 3) of quaternions q (n, 4) = [w, x, y, z], body to NED, used as
    they are (component-wise interpolated quaternions are not renormalised)."""
    w, x, y, z = q.T
    return np.stack(
        [
            np.stack([1 - 2 * (y * y + z * z), 2 * (x * y + w * z), 2 * (x * z - w * y)], -1),
            np.stack([2 * (x * y - w * z), 1 - 2 * (x * x + z * z), 2 * (y * z + w * x)], -1),
            body_z(q),
        ],
        axis=-1,
    )


def body_z(q: np.ndarray) -> np.ndarray:
    """The body z axis in NED (n, 3), the third column of `quaternion_to_matrix`, of quaternions q (n, 4)."""
    w, x, y, z = q.T
    return np.stack([2 * (x * z + w * y), 2 * (y * z - w * x), 1 - 2 * (x * x + y * y)], -1)


def heading(q: np.ndarray) -> np.ndarray:
    """Euler-ZYX yaw [rad] (n,) of quaternions q (n, 4) = [w, x, y, z]."""
    w, x, y, z = q.T
    return np.arctan2(2 * (w * z + x * y), 1 - 2 * (y * y + z * z))


def matrix_to_quaternion(R: np.ndarray) -> np.ndarray:
    """Quaternions (n, 4) [w, x, y, z] of rotations (n, 3, 3) with w > 0 (tilts below 90 deg)."""
    w = 0.5 * np.sqrt(np.maximum(1.0 + R[:, 0, 0] + R[:, 1, 1] + R[:, 2, 2], 0.0))
    q = np.stack(
        [w, (R[:, 2, 1] - R[:, 1, 2]) / (4 * w), (R[:, 0, 2] - R[:, 2, 0]) / (4 * w), (R[:, 1, 0] - R[:, 0, 1]) / (4 * w)],
        axis=1,
    )
    return q / np.linalg.norm(q, axis=1, keepdims=True)
