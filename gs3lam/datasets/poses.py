"""Pose files (TUM 't tx ty tz qx qy qz qw' or 4x4 matrices) and pose look-up by timestamp."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from gs3lam.io.tum import quat_xyzw_to_rotmat, rotmat_to_quat_xyzw


def read_pose_file(path: Path) -> tuple[np.ndarray | None, np.ndarray]:
    """Camera-to-world poses, format detected from the numbers per line.

    8 per line: TUM (timestamps returned); 16: one row-major 4x4 per line; 12: one row-major
    3x4 per line; 4: 4x4 matrices written as four lines each. -> (timestamps or None,
    poses [N, 4, 4] float64). Non-finite entries are kept (the loader decides what they mean).
    """
    rows = []
    for lineno, line in enumerate(path.read_text().splitlines(), 1):
        if not line.strip() or line.lstrip().startswith("#"):
            continue
        try:
            rows.append([float(v) for v in line.replace(",", " ").split()])
        except ValueError:
            raise ValueError(f"{path}:{lineno}: not a line of numbers: {line!r}") from None
    if not rows:
        raise ValueError(f"{path}: no poses")
    widths = {len(r) for r in rows}
    if len(widths) != 1 or widths.pop() not in (4, 8, 12, 16):
        raise ValueError(f"{path}: every line must hold 8 numbers (TUM: t tx ty tz qx qy qz qw), "
                         "16 or 12 (a row-major 4x4 or 3x4 matrix) or 4 (matrix rows)")  # fmt: skip
    a = np.asarray(rows, dtype=np.float64)
    n = a.shape[1]
    if n == 8:
        poses = np.tile(np.eye(4), (len(a), 1, 1))
        for T, r in zip(poses, a):
            q = r[4:8]
            T[:3, :3] = quat_xyzw_to_rotmat(q) if np.linalg.norm(q) > 0 else np.nan
            T[:3, 3] = r[1:4]
        return a[:, 0], poses
    if n == 4:
        if len(a) % 4:
            raise ValueError(f"{path}: {len(a)} rows of 4 numbers is not a whole number of 4x4s")
        return None, a.reshape(-1, 4, 4)
    poses = np.tile(np.eye(4), (len(a), 1, 1))
    poses[:, : n // 4] = a.reshape(len(a), n // 4, 4)
    return None, poses


def _slerp(q0: np.ndarray, q1: np.ndarray, s: float) -> np.ndarray:
    if np.dot(q0, q1) < 0:
        q1 = -q1  # the shorter way round
    dot = min(1.0, float(np.dot(q0, q1)))
    theta = np.arccos(dot)
    if theta < 1e-9:
        return q0
    return (np.sin((1 - s) * theta) * q0 + np.sin(s * theta) * q1) / np.sin(theta)


def poses_at(
    times: np.ndarray,
    pose_times: np.ndarray,
    poses: np.ndarray,
    tolerance: float,
    mode: str = "interpolate",
) -> list[np.ndarray | None]:
    """The pose at each of ``times`` from a sorted, timestamped trajectory.

    'nearest': the closest pose, if no farther than ``tolerance``. 'interpolate': between the
    two poses around the time (translation linear, rotation slerp) when they are at most
    2 * tolerance apart; otherwise the nearest as above. None where no pose is close enough.
    """
    order = np.argsort(pose_times, kind="stable")
    pose_times, poses = pose_times[order], poses[order]
    out: list[np.ndarray | None] = []
    for t in times:
        k = int(np.searchsorted(pose_times, t))
        near = [j for j in (k - 1, k) if 0 <= j < len(pose_times)]
        j = min(near, key=lambda j: abs(pose_times[j] - t))
        if abs(pose_times[j] - t) > tolerance:
            out.append(None)
            continue
        if mode == "interpolate" and 0 < k < len(pose_times):
            t0, t1 = pose_times[k - 1], pose_times[k]
            if 0 < t1 - t0 <= 2 * tolerance and np.isfinite(poses[[k - 1, k]]).all():
                s = (t - t0) / (t1 - t0)
                T = np.eye(4)
                q = _slerp(rotmat_to_quat_xyzw(poses[k - 1][:3, :3]),
                           rotmat_to_quat_xyzw(poses[k][:3, :3]), s)  # fmt: skip
                T[:3, :3] = quat_xyzw_to_rotmat(q)
                T[:3, 3] = (1 - s) * poses[k - 1][:3, 3] + s * poses[k][:3, 3]
                out.append(T)
                continue
        out.append(poses[j].copy())
    return out
