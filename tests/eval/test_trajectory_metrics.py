"""ATE (with and without the rigid fit) and RPE against values worked out by hand."""

from __future__ import annotations

import numpy as np
import pytest

from gs3lam.eval.trajectory import (
    absolute_trajectory_error,
    first_pose_alignment,
    relative_pose_error,
    spans_a_plane,
    umeyama_alignment,
)


def rot_z(deg: float) -> np.ndarray:
    a = np.radians(deg)
    return np.array([[np.cos(a), -np.sin(a), 0], [np.sin(a), np.cos(a), 0], [0, 0, 1]])


def rigid(R: np.ndarray, t) -> np.ndarray:
    T = np.eye(4)
    T[:3, :3], T[:3, 3] = R, t
    return T


def poses_at(points) -> np.ndarray:
    return np.stack([rigid(np.eye(3), p) for p in points])


SQUARE = [(0, 0, 0), (1, 0, 0), (1, 1, 0), (0, 1, 0)]
# A rotation of 30 deg about z then 20 deg about x, and a translation: a generic rigid map.
TILT = np.array([[1, 0, 0], [0, np.cos(0.35), -np.sin(0.35)], [0, np.sin(0.35), np.cos(0.35)]])
WORLD = rigid(TILT @ rot_z(30), (0.5, -2.0, 1.0))


def test_ate_is_zero_for_a_trajectory_in_another_rigid_frame():
    gt = poses_at(SQUARE)
    est = np.linalg.inv(WORLD) @ gt  # the same motion, expressed in another world frame
    ate = absolute_trajectory_error(est, gt, align=True)
    assert ate.rmse < 1e-9
    assert np.allclose(umeyama_alignment(est, gt), WORLD, atol=1e-9)  # the fit finds it
    # Without the fit the error is the distance between the two frames' copies.
    raw = absolute_trajectory_error(est, gt, align=False)
    want = np.sqrt(np.mean(np.sum((est[:, :3, 3] - gt[:, :3, 3]) ** 2, axis=1)))
    assert raw.rmse == pytest.approx(want) and raw.rmse > 1.0


def test_ate_keeps_the_error_no_rigid_motion_can_remove():
    """Corners of a unit square in z = 0, estimate moved +d, -d, +d, -d along z: no rotation
    or translation reduces that (the pattern is orthogonal to every rigid displacement of
    the square), so the aligned RMSE is d, the same in any world frame."""
    d = 0.03
    gt = poses_at(SQUARE)
    bumped = [(x, y, z + s * d) for (x, y, z), s in zip(SQUARE, (1, -1, 1, -1))]
    est = np.linalg.inv(WORLD) @ poses_at(bumped)
    ate = absolute_trajectory_error(est, gt, align=True)
    assert ate.rmse == pytest.approx(d, rel=1e-6)
    assert np.allclose(ate.errors, d, rtol=1e-5)


def test_first_pose_alignment_puts_the_first_poses_together():
    gt = np.stack([rigid(rot_z(10 * i), (i, 0.5 * i, 0)) for i in range(4)])
    est = np.linalg.inv(WORLD) @ gt
    T = first_pose_alignment(est, gt)
    assert np.allclose(T @ est[0], gt[0])
    assert absolute_trajectory_error(T @ est, gt, align=False).rmse < 1e-9


def test_rpe_of_a_known_per_step_error():
    """Ground truth moves 1 m along its x per frame; the estimate 1.1 m and turns 2 deg about
    z per frame: each relative-motion error is (Rz(2 deg), 0.1 m)."""
    step_gt = rigid(np.eye(3), (1.0, 0, 0))
    step_est = rigid(rot_z(2.0), (1.1, 0, 0))
    gt, est = [np.eye(4)], [np.eye(4)]
    for _ in range(5):
        gt.append(gt[-1] @ step_gt)
        est.append(est[-1] @ step_est)
    gt, est = np.stack(gt), np.stack(est)
    rpe = relative_pose_error(est, gt, delta=1)
    assert rpe.translation == pytest.approx([0.1] * 5)
    assert rpe.rotation_deg == pytest.approx([2.0] * 5)
    assert rpe.translation_rmse == pytest.approx(0.1)
    assert rpe.rotation_rmse_deg == pytest.approx(2.0)
    # Invariant to the estimate's world frame.
    moved = relative_pose_error(WORLD @ est, gt, delta=1)
    assert moved.translation == pytest.approx(rpe.translation)
    # delta 2: Rz(4 deg) and a translation of |Rz(2)(1.1, 0) + (1.1, 0) - (2, 0)|.
    two = relative_pose_error(est, gt, delta=2)
    a = np.radians(2.0)
    want = np.hypot(1.1 * np.cos(a) + 1.1 - 2.0, 1.1 * np.sin(a))
    assert two.translation == pytest.approx([want] * 4)
    assert two.rotation_deg == pytest.approx([4.0] * 4)


def test_bad_trajectory_input():
    with pytest.raises(ValueError, match="differ in shape"):
        relative_pose_error(np.stack([np.eye(4)] * 3), np.stack([np.eye(4)] * 2))
    with pytest.raises(ValueError, match="delta"):
        relative_pose_error(np.stack([np.eye(4)] * 3), np.stack([np.eye(4)] * 3), delta=0)


def test_collinear_centres_do_not_span_a_plane():
    assert not spans_a_plane(np.array([[0, 0, 0], [1, 1, 0], [2, 2, 0.0]]))
    assert spans_a_plane(np.array(SQUARE, dtype=float))
