"""TUM RGB-D trajectory files: one `t tx ty tz qx qy qz qw` line per pose (camera-to-world)."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from gs3lam.io.atomic import atomic_write_text


def rotmat_to_quat_xyzw(R: np.ndarray) -> np.ndarray:
    """[3, 3] -> [4] (qx, qy, qz, qw), qw >= 0."""
    m = np.asarray(R, dtype=np.float64)
    trace = np.trace(m)
    if trace > 0:
        s = 2.0 * np.sqrt(1.0 + trace)
        q = [(m[2, 1] - m[1, 2]) / s, (m[0, 2] - m[2, 0]) / s, (m[1, 0] - m[0, 1]) / s, 0.25 * s]
    elif m[0, 0] > m[1, 1] and m[0, 0] > m[2, 2]:
        s = 2.0 * np.sqrt(1.0 + m[0, 0] - m[1, 1] - m[2, 2])
        q = [0.25 * s, (m[0, 1] + m[1, 0]) / s, (m[0, 2] + m[2, 0]) / s, (m[2, 1] - m[1, 2]) / s]
    elif m[1, 1] > m[2, 2]:
        s = 2.0 * np.sqrt(1.0 + m[1, 1] - m[0, 0] - m[2, 2])
        q = [(m[0, 1] + m[1, 0]) / s, 0.25 * s, (m[1, 2] + m[2, 1]) / s, (m[0, 2] - m[2, 0]) / s]
    else:
        s = 2.0 * np.sqrt(1.0 + m[2, 2] - m[0, 0] - m[1, 1])
        q = [(m[0, 2] + m[2, 0]) / s, (m[1, 2] + m[2, 1]) / s, 0.25 * s, (m[1, 0] - m[0, 1]) / s]
    q = np.asarray(q)
    q /= np.linalg.norm(q)
    return -q if q[3] < 0 else q


def quat_xyzw_to_rotmat(q: np.ndarray) -> np.ndarray:
    x, y, z, w = np.asarray(q, dtype=np.float64) / np.linalg.norm(q)
    return np.array(
        [
            [1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
            [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
            [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)],
        ]
    )


def write_tum(path: str | Path, timestamps: np.ndarray, poses_c2w: np.ndarray) -> None:
    """poses_c2w [N, 4, 4]; written atomically."""
    lines = []
    for t, T in zip(timestamps, poses_c2w):
        q = rotmat_to_quat_xyzw(T[:3, :3])
        x, y, z = T[:3, 3]
        lines.append(f"{t:.6f} {x:.9f} {y:.9f} {z:.9f} {q[0]:.9f} {q[1]:.9f} {q[2]:.9f} {q[3]:.9f}")
    atomic_write_text(path, "\n".join(lines) + ("\n" if lines else ""))


def read_tum(path: str | Path) -> tuple[np.ndarray, np.ndarray]:
    """-> (timestamps [N], poses_c2w [N, 4, 4]); '#' comment lines are skipped."""
    times, poses = [], []
    for lineno, line in enumerate(Path(path).read_text().splitlines(), 1):
        if not line.strip() or line.lstrip().startswith("#"):
            continue
        values = line.split()
        if len(values) != 8:
            raise ValueError(f"{path}:{lineno}: expected 8 numbers 't tx ty tz qx qy qz qw'")
        t, x, y, z, qx, qy, qz, qw = (float(v) for v in values)
        T = np.eye(4)
        T[:3, :3] = quat_xyzw_to_rotmat(np.array([qx, qy, qz, qw]))
        T[:3, 3] = (x, y, z)
        times.append(t)
        poses.append(T)
    return np.asarray(times), np.asarray(poses).reshape(-1, 4, 4)
