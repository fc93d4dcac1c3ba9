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


@dataclass(frozen=True)
class RelativePoseError:
    delta: int  # frames between the two poses of each pair
    translation: np.ndarray  # [N - delta] metres
    rotation_deg: np.ndarray  # [N - delta] degrees

    @property
    def translation_rmse(self) -> float:
        t = self.translation
        return float(np.sqrt(np.mean(t**2))) if t.size else float("nan")

    @property
    def rotation_rmse_deg(self) -> float:
        r = self.rotation_deg
        return float(np.sqrt(np.mean(r**2))) if r.size else float("nan")


def relative_pose_error(est_c2w: np.ndarray, gt_c2w: np.ndarray, delta: int = 1):
    """RPE over pose pairs (i, i + delta), Sturm et al. 2012 (evo_rpe's definition).

    E_i = (G_i^-1 G_{i+d})^-1 (P_i^-1 P_{i+d}); its translation norm and rotation angle.
    Invariant to any rigid change of world frame, so no alignment is needed.
    """
    if est_c2w.shape != gt_c2w.shape:
        raise ValueError(f"trajectories differ in shape: {est_c2w.shape} vs {gt_c2w.shape}")
    if delta < 1:
        raise ValueError(f"RPE delta must be >= 1 frame, got {delta}")
    n = len(est_c2w) - delta
    trans, rot = np.zeros(max(n, 0)), np.zeros(max(n, 0))
    for i in range(max(n, 0)):
        est_motion = np.linalg.inv(est_c2w[i]) @ est_c2w[i + delta]
        gt_motion = np.linalg.inv(gt_c2w[i]) @ gt_c2w[i + delta]
        error = np.linalg.inv(gt_motion) @ est_motion
        trans[i] = np.linalg.norm(error[:3, 3])
        rot[i] = rotation_angle_deg(error[:3, :3])
    return RelativePoseError(delta=delta, translation=trans, rotation_deg=rot)


def rotation_angle_deg(R: np.ndarray) -> float:
    """Angle of a rotation matrix, degrees in [0, 180]."""
    cos = np.clip((np.trace(R) - 1.0) / 2.0, -1.0, 1.0)
    return float(np.degrees(np.arccos(cos)))


def first_pose_alignment(est_c2w: np.ndarray, gt_c2w: np.ndarray) -> np.ndarray:
    """[4, 4] world transform that puts the estimate's first pose on the ground truth's."""
    return gt_c2w[0] @ np.linalg.inv(est_c2w[0])


def spans_a_plane(points: np.ndarray, tol: float = 1e-6) -> bool:
    """True when points [N, 3] are not (nearly) collinear, so that a rigid fit of them fixes
    the rotation; with collinear centres the rotation about their line is arbitrary."""
    if len(points) < 3:
        return False
    s = np.linalg.svd(points - points.mean(0), compute_uv=False)
    return bool(s[1] > tol * max(s[0], 1e-12) and s[1] > 1e-9)


def umeyama_alignment(est_c2w: np.ndarray, gt_c2w: np.ndarray) -> np.ndarray:
    """[4, 4] world transform of the rigid fit (no scale) of estimated to true camera centres,
    the alignment of the ATE (`evo_ape -a`)."""
    R, t = align_rigid(est_c2w[:, :3, 3], gt_c2w[:, :3, 3])
    T = np.eye(4)
    T[:3, :3], T[:3, 3] = R, t
    return T
