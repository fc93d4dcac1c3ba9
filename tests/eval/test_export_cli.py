"""gs3lam-export: the map and trajectories in the ground-truth or first-camera frame."""

from __future__ import annotations

import json

import numpy as np
import pytest

from gs3lam.cli.export import main
from gs3lam.eval.trajectory import absolute_trajectory_error, umeyama_alignment
from gs3lam.io.ply import gaussian_ply_array, read_ply, write_ply
from gs3lam.io.tum import read_tum, write_tum


def xyz(v: np.ndarray) -> np.ndarray:
    return np.stack([v["x"], v["y"], v["z"]], 1).astype(np.float64)


def test_gt_frame_uses_the_ate_fit(demo_run, tmp_path):
    out = tmp_path / "gt"
    assert main([str(demo_run), "--frame", "gt", "--output", str(out)]) == 0
    _, est = read_tum(demo_run / "traj_est.tum")
    _, gt = read_tum(demo_run / "traj_gt.tum")
    info = json.loads((out / "transform.json").read_text())
    T = np.array(info["map_and_estimate_transform"])
    assert info["frame"] == "gt" and "umeyama" in info["method"]
    assert np.allclose(T, umeyama_alignment(est, gt), atol=1e-9)
    # The exported estimate lies on the ground truth as closely as the ATE says.
    _, est_out = read_tum(out / "traj_est.tum")
    aligned = absolute_trajectory_error(est, gt, align=True).rmse
    assert absolute_trajectory_error(est_out, gt, align=False).rmse == pytest.approx(
        aligned, abs=1e-6
    )
    assert np.allclose(read_tum(out / "traj_gt.tum")[1], gt, atol=1e-8)
    for name in ("map.ply", "map_semcolor.ply"):
        before, after = read_ply(demo_run / name), read_ply(out / name)
        assert len(after) == len(before)
        want = xyz(before) @ T[:3, :3].T + T[:3, 3]
        assert np.allclose(xyz(after), want, atol=1e-5)
        assert np.array_equal(after["scale_1"], before["scale_1"])
        assert np.array_equal(after["f_dc_2"], before["f_dc_2"])


def test_first_pose_alignment_and_first_frame(demo_run, tmp_path):
    _, gt = read_tum(demo_run / "traj_gt.tum")
    out = tmp_path / "anchored"
    assert main([str(demo_run), "--frame", "gt", "--align", "first-pose",
                 "--output", str(out)]) == 0  # fmt: skip
    _, est_out = read_tum(out / "traj_est.tum")
    assert np.allclose(est_out[0], gt[0], atol=1e-6)
    first = tmp_path / "first"
    assert main([str(demo_run), "--frame", "first", "--output", str(first)]) == 0
    for name in ("traj_est.tum", "traj_gt.tum"):
        assert np.allclose(read_tum(first / name)[1][0], np.eye(4), atol=1e-6), name
    assert json.loads((first / "transform.json").read_text())["frame"] == "first"
    assert (demo_run / "export_first").exists() is False  # --output was used


def synthetic_run(folder, gt_centres, with_gt: bool = True):
    """A run folder with a 2-Gaussian map and an estimate equal to the truth moved rigidly."""
    folder.mkdir()
    write_ply(folder / "map.ply", gaussian_ply_array(
        np.array([[0.0, 0, 1], [1, 0, 1]]), np.zeros((2, 1)), np.array([[1.0, 0, 0, 0]] * 2),
        np.zeros(2), np.full((2, 3), 0.5),
    ))  # fmt: skip
    gt = np.stack([np.eye(4)] * len(gt_centres))
    gt[:, :3, 3] = gt_centres
    shift = np.eye(4)
    shift[:3, 3] = (0.0, 0.0, 5.0)
    times = np.arange(len(gt), dtype=float)
    write_tum(folder / "traj_est.tum", times, shift @ gt)
    if with_gt:
        write_tum(folder / "traj_gt.tum", times, gt)
    return folder


def test_collinear_cameras_fall_back_to_first_pose(tmp_path, caplog):
    run = synthetic_run(tmp_path / "run", [(0, 0, 0), (1, 0, 0), (2, 0, 0)])
    assert main([str(run), "--frame", "gt"]) == 0
    info = json.loads((run / "export_gt" / "transform.json").read_text())
    assert "first" in info["method"]
    assert np.allclose(read_tum(run / "export_gt" / "traj_est.tum")[1][:, :3, 3],
                       [(0, 0, 0), (1, 0, 0), (2, 0, 0)], atol=1e-8)  # fmt: skip
    assert np.allclose(xyz(read_ply(run / "export_gt" / "map.ply"))[:, 2], -4.0)


def test_export_errors(tmp_path, capsys):
    run = synthetic_run(tmp_path / "no_gt", [(0, 0, 0), (1, 0, 0), (1, 1, 0)], with_gt=False)
    assert main([str(run), "--frame", "gt"]) == 2
    assert "traj_gt.tum" in capsys.readouterr().err
    assert main([str(run), "--frame", "first"]) == 0  # no ground truth needed
    (run / "map.ply").unlink()
    assert main([str(run), "--frame", "first"]) == 2
    assert str(run / "map.ply") in capsys.readouterr().err
