"""The loaders on the real sequences of ../shared/data (skipped when absent): intrinsics,
sizes, depth ranges, pose rigidity and convention, label ranges, and the options on real
frames. Facts checked against each data set's README."""

from __future__ import annotations

import numpy as np
import pytest
from shared_data import shared_data_dir

from gs3lam.config import DataConfig
from gs3lam.datasets.factory import open_sequence

from . import writers


def rigid(T: np.ndarray, tol: float = 1e-3) -> bool:
    R = T[:3, :3]
    return (np.abs(R.T @ R - np.eye(3)).max() < tol and abs(np.linalg.det(R) - 1) < tol
            and np.allclose(T[3], [0, 0, 0, 1]))  # fmt: skip


def median_reprojection_dz(K, a, b) -> float:
    """Back-project frame a's valid depth with its c2w pose into frame b: median |z_b - d_b|."""
    h, w = a.depth.shape
    v, u = np.mgrid[0:h:4, 0:w:4]
    z = a.depth[v, u].astype(np.float64)
    ok = z > 0
    u, v, z = u[ok], v[ok], z[ok]
    p = np.stack([(u - K[0, 2]) / K[0, 0] * z, (v - K[1, 2]) / K[1, 1] * z, z, np.ones_like(z)])
    q = np.linalg.inv(b.pose_c2w) @ a.pose_c2w @ p
    ub = np.round(K[0, 0] * q[0] / q[2] + K[0, 2]).astype(int)
    vb = np.round(K[1, 1] * q[1] / q[2] + K[1, 2]).astype(int)
    inside = (q[2] > 0) & (ub >= 0) & (ub < w) & (vb >= 0) & (vb < h)
    db = b.depth[vb[inside], ub[inside]]
    seen = db > 0
    return float(np.median(np.abs(q[2][inside][seen] - db[seen])))


def test_7scenes_redkitchen():
    root = shared_data_dir("7scenes-redkitchen")
    seq = open_sequence(DataConfig(dataset="7scenes", root=str(root), stride=30))
    assert len(seq) == 10 and (seq.width, seq.height) == (640, 480)
    np.testing.assert_allclose(seq.K, [[585, 0, 320], [0, 585, 240], [0, 0, 1]])
    assert seq.num_classes == 0
    frames = [seq[i] for i in range(len(seq))]
    for f in frames:
        valid = f.depth > 0
        assert 0.8 < valid.mean() < 0.95
        assert 0.5 < f.depth[valid].min() and f.depth.max() < 4.0
        assert rigid(f.pose_c2w, tol=1e-3)
    d0 = frames[0].depth[frames[0].depth > 0]
    assert d0.min() == pytest.approx(0.80, abs=0.01) and d0.max() == pytest.approx(3.49, abs=0.01)
    # KinectFusion poses as camera-to-world: frames 30 apart agree to about a centimetre.
    assert median_reprojection_dz(seq.K, frames[0], frames[1]) < 0.03


def test_replica_office0_nice_slam_layout():
    root = shared_data_dir("replica-office0") / "office0"
    seq = open_sequence(DataConfig(dataset="replica", root=str(root)))
    assert len(seq) == 4 and (seq.width, seq.height) == (1200, 680)
    np.testing.assert_allclose(seq.K, [[600, 0, 599.5], [0, 600, 339.5], [0, 0, 1]])
    assert seq.num_classes == 0  # no semantic_class/ here: semantics would be off
    frames = [seq[i] for i in range(4)]
    for f in frames:
        assert rigid(f.pose_c2w, tol=1e-9) and f.labels is None
        assert (f.depth > 0).mean() > 0.99 and f.depth.max() <= 10.0
    assert median_reprojection_dz(seq.K, frames[0], frames[1]) < 0.002  # README: 0.6 mm


def test_replica_office0_synth_labels():
    root = shared_data_dir("replica-office0-synth") / "office0"
    seq = open_sequence(DataConfig(dataset="replica", root=str(root), stride=199))
    assert len(seq) == 2  # frames 0 and 199
    assert seq.num_classes == 36 and seq.ignore_index == 0
    assert seq.class_names[:4] == ["unlabelled", "floor", "ceiling", "wall"]
    assert seq.class_colors.shape == (36, 3) and seq.class_colors.dtype == np.uint8
    for f in (seq[0], seq[1]):
        valid = f.depth > 0
        assert valid.mean() > 0.999  # all but a few hundred pixels (holes of the decimated mesh)
        assert 1.1 < f.depth[valid].min() and f.depth.max() < 3.64
        assert f.labels.dtype == np.int64 and 0 <= f.labels.min() and f.labels.max() < 36
        assert 10 <= len(np.unique(f.labels)) <= 25  # README: most frames hold 15-20 ids
        assert rigid(f.pose_c2w, tol=1e-9)


def test_replica_synth_with_options():
    """Crop, resize and depth truncation on real 1200x680 frames keep K consistent."""
    root = shared_data_dir("replica-office0-synth") / "office0"
    data = DataConfig(dataset="replica", root=str(root), last_frame=10, stride=10, crop=10,
                      resize=(590, 330), depth_trunc=2.5)  # fmt: skip
    seq = open_sequence(data)
    assert (seq.width, seq.height) == (590, 330)
    np.testing.assert_allclose(seq.K[0, 0], 300.0)
    np.testing.assert_allclose(seq.K[:2, 2], [(589.5 + 0.5) / 2 - 0.5, (329.5 + 0.5) / 2 - 0.5])
    a, b = seq[0], seq[1]
    assert a.labels.shape == (330, 590) and a.depth.max() <= 2.5
    # Labels are picked, never blended: each id is one of its 2x2 source block's (the
    # authors' INTER_LINEAR resize would make up ids at class boundaries).
    full = open_sequence(DataConfig(dataset="replica", root=str(root), last_frame=0))[0].labels
    blocks = full[10:-10, 10:-10].reshape(330, 2, 590, 2).transpose(0, 2, 1, 3).reshape(330, 590, 4)
    assert (blocks == a.labels[..., None]).any(-1).all()
    assert median_reprojection_dz(seq.K, a, b) < 0.01


def test_pseudo_labels_on_real_frames(tmp_path):
    root = shared_data_dir("replica-office0") / "office0"
    for i in range(4):  # a stand-in segmenter: near / far
        depth = open_sequence(DataConfig(dataset="replica", root=str(root)))[i].depth
        writers.write_labels(tmp_path / f"frame{i:06d}.png", 1 + (depth > 2.0))
    seq = open_sequence(DataConfig(dataset="replica", root=str(root), label_dir=str(tmp_path)))
    assert seq.class_names == ["class_0", "class_1", "class_2"]
    f = seq[3]
    np.testing.assert_array_equal(f.labels, 1 + (f.depth > 2.0))


def test_replica_synth_runs_end_to_end(tmp_path):
    """The loader chain under the SLAM loop on real labelled frames (tiny size and iterations)."""
    import json

    import gs3lam.cli.run as cli

    root = shared_data_dir("replica-office0-synth") / "office0"
    argv = ["--config", "replica", f"data.root={root}", "data.last_frame=2",
            "data.resize=[120, 68]", "tracking.iterations=3", "mapping.iterations=3",
            "mapping.first_frame_iterations=10", "run.checkpoint_every=0",
            "--output", str(tmp_path / "run"), "--device", "cpu", "--no-progress"]  # fmt: skip
    assert cli.main(argv) == 0
    metrics = json.loads((tmp_path / "run" / "metrics.json").read_text())
    assert metrics["frames"] == 3 and metrics["ate_frames"] == 3
    assert 0 <= metrics["miou_percent"] <= 100
    assert set(metrics["iou_per_class_percent"]) <= set(
        open_sequence(DataConfig(dataset="replica", root=str(root))).class_names
    )
