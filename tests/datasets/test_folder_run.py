"""The README's second example: a folder of RGB and depth images with a camera.yaml runs end
to end with one command (at a tiny size and iteration count), also without poses and with a
corrupt frame skipped."""

from __future__ import annotations

import json

import numpy as np

import gs3lam.cli.run as cli
from gs3lam.io.tum import read_tum

from . import writers

TINY = ["tracking.iterations=3", "mapping.iterations=3", "mapping.first_frame_iterations=10",
        "run.checkpoint_every=0"]  # fmt: skip


def run_folder(root, out, *extra) -> int:
    return cli.main(["--config", "folder", f"data.root={root}", *TINY, "--output", str(out),
                     "--device", "cpu", "--no-progress", *extra])  # fmt: skip


def test_folder_runs_end_to_end(tmp_path):
    root, out = tmp_path / "my_camera", tmp_path / "run"
    truth = writers.write_folder(root, n=4)
    assert run_folder(root, out) == 0
    for name in ("config.yaml", "traj_est.tum", "traj_gt.tum", "metrics.json", "map.ply",
                 "map_semantic.npz", "map_semcolor.ply"):  # fmt: skip
        assert (out / name).is_file(), name
    metrics = json.loads((out / "metrics.json").read_text())
    assert metrics["frames"] == 4 and metrics["ate_frames"] == 4
    assert np.isfinite(metrics["ate_rmse_cm"]) and "miou_percent" in metrics
    times, gt = read_tum(out / "traj_gt.tum")
    np.testing.assert_allclose(gt[:, :3, 3], [truth[i].pose_c2w[:3, 3] for i in range(4)],
                               atol=1e-6)  # fmt: skip


def test_folder_without_poses_or_labels_skips_ate_with_a_note(tmp_path, caplog):
    root, out = tmp_path / "my_camera", tmp_path / "run"
    writers.write_folder(root, n=3, poses=None, labels=False)
    assert run_folder(root, out) == 0
    metrics = json.loads((out / "metrics.json").read_text())
    assert "ate_rmse_cm" not in metrics
    assert metrics["descriptions"]["ate_rmse_cm"].startswith("not computed: 0 of 3 frames")
    assert not (out / "traj_gt.tum").exists() and (out / "traj_est.tum").is_file()
    assert not (out / "map_semantic.npz").exists()  # no labels: semantics were off
    assert "ATE not computed" in caplog.text and "semantics off" in caplog.text


def test_skip_bad_frames_flag_carries_the_run_on(tmp_path, caplog):
    root, out = tmp_path / "my_camera", tmp_path / "run"
    writers.write_folder(root, n=4)
    (root / "depth" / "000001.png").write_bytes(b"\x89PNG\r\n\x1a\nbroken")
    assert run_folder(root, out) == 2  # without the flag: a clear error, no crash
    assert run_folder(root, out, "--skip-bad-frames") == 0
    times, est = read_tum(out / "traj_est.tum")
    np.testing.assert_allclose(times, [0, 2, 3])  # numeric names are the times: frame 1 is gone
    assert "skipping frame 1" in caplog.text
