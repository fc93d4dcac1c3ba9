"""Absolute trajectory error after rigid alignment (Horn/Umeyama without scale)."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class AlignedTrajectory:
    rotation: np.ndarray  # [3, 3]
    translation: np.ndarray  # [3]
    errors: np.ndarray  # [N] per-pose camera-centre error after alignment, metres

    @property
    def rmse(self) -> float:
        return float(np.sqrt(np.mean(self.errors**2))) if self.errors.size else float("nan")


def align_rigid(source: np.ndarray, target: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """R, t minimising sum |R source_i + t - target_i|^2 (no scale); points [N, 3]."""
    mu_s, mu_t = source.mean(0), target.mean(0)
    cov = (target - mu_t).T @ (source - mu_s) / len(source)
    U, _, Vt = np.linalg.svd(cov)
    D = np.eye(3)
    D[2, 2] = np.sign(np.linalg.det(U @ Vt)) or 1.0
    R = U @ D @ Vt
    return R, mu_t - R @ mu_s


def absolute_trajectory_error(est_c2w: np.ndarray, gt_c2w: np.ndarray, align: bool = True):
    """ATE of camera centres; est and gt [N, 4, 4] camera-to-world, same frames.

    With align=True the estimate is first rigidly aligned to the ground truth
    (the TUM / evo `-a` convention, no scale correction).
    """
    if est_c2w.shape != gt_c2w.shape:
        raise ValueError(f"trajectories differ in shape: {est_c2w.shape} vs {gt_c2w.shape}")
    est, gt = est_c2w[:, :3, 3], gt_c2w[:, :3, 3]
    if align and len(est) >= 2:
        R, t = align_rigid(est, gt)
    else:
        R, t = np.eye(3), np.zeros(3)
    errors = np.linalg.norm(est @ R.T + t - gt, axis=1)
    return AlignedTrajectory(rotation=R, translation=t, errors=errors)
