"""Quaternion <-> rotation matrix in numpy (w, x, y, z; w >= 0), for code that must not import
jax."""

from __future__ import annotations

import numpy as np

__all__ = ["quaternion_from_matrix", "matrix_from_quaternion", "pose_from_quaternion"]


def quaternion_from_matrix(R: np.ndarray) -> np.ndarray:
    """Unit quaternion (w, x, y, z) with w >= 0 of a rotation matrix ``(..., 3, 3)``."""
    R = np.asarray(R, dtype=float)
    m = R.reshape(-1, 3, 3)
    q = np.empty((m.shape[0], 4))
    for k, r in enumerate(m):
        tr = np.trace(r)
        # Shepperd: divide by the largest of 4 candidates for accuracy near 180 degrees.
        i = int(np.argmax([tr, r[0, 0], r[1, 1], r[2, 2]]))
        if i == 0:
            s = 2.0 * np.sqrt(1.0 + tr)
            v = [s / 4, (r[2, 1] - r[1, 2]) / s, (r[0, 2] - r[2, 0]) / s, (r[1, 0] - r[0, 1]) / s]
        elif i == 1:
            s = 2.0 * np.sqrt(1.0 + r[0, 0] - r[1, 1] - r[2, 2])
            v = [(r[2, 1] - r[1, 2]) / s, s / 4, (r[0, 1] + r[1, 0]) / s, (r[0, 2] + r[2, 0]) / s]
        elif i == 2:
            s = 2.0 * np.sqrt(1.0 + r[1, 1] - r[0, 0] - r[2, 2])
            v = [(r[0, 2] - r[2, 0]) / s, (r[0, 1] + r[1, 0]) / s, s / 4, (r[1, 2] + r[2, 1]) / s]
        else:
            s = 2.0 * np.sqrt(1.0 + r[2, 2] - r[0, 0] - r[1, 1])
            v = [(r[1, 0] - r[0, 1]) / s, (r[0, 2] + r[2, 0]) / s, (r[1, 2] + r[2, 1]) / s, s / 4]
        v = np.asarray(v) / np.linalg.norm(v)
        q[k] = -v if v[0] < 0 else v
    return q.reshape(R.shape[:-2] + (4,))


def matrix_from_quaternion(q: np.ndarray) -> np.ndarray:
    """Rotation matrix ``(..., 3, 3)`` of quaternions (w, x, y, z), normalised first."""
    q = np.asarray(q, dtype=float)
    q = q / np.linalg.norm(q, axis=-1, keepdims=True)
    w, x, y, z = np.moveaxis(q, -1, 0)
    return np.stack(
        [
            np.stack([1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)], -1),
            np.stack([2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)], -1),
            np.stack([2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)], -1),
        ],
        -2,
    )


def pose_from_quaternion(q: np.ndarray, t: np.ndarray) -> np.ndarray:
    """4x4 poses ``(..., 4, 4)`` from quaternions (w, x, y, z) and translations."""
    q, t = np.asarray(q, dtype=float), np.asarray(t, dtype=float)
    T = np.zeros(np.broadcast_shapes(q.shape[:-1], t.shape[:-1]) + (4, 4))
    T[..., :3, :3] = matrix_from_quaternion(q)
    T[..., :3, 3] = t
    T[..., 3, 3] = 1.0
    return T
