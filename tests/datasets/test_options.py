"""The data.* options on small generated sequences: frame selection, crop, resize, depth
truncation, label maps and remapping, pseudo-labels, sequences without poses or labels,
undistortion, timestamp association and pose look-up."""

from __future__ import annotations

import logging

import cv2
import numpy as np
import pytest
import yaml

from gs3lam.config import DataConfig, load_config
from gs3lam.datasets.camera import read_camera
from gs3lam.datasets.factory import open_sequence
from gs3lam.datasets.poses import poses_at
from gs3lam.datasets.timestamps import associate

from . import writers


def open_folder(root, **kw):
    return open_sequence(DataConfig(dataset="folder", root=str(root), **kw))


@pytest.fixture
def folder(tmp_path):
    root = tmp_path / "seq"
    return root, writers.write_folder(root, n=6)


def test_range_and_stride(folder):
    root, truth = folder
    seq = open_folder(root, first_frame=1, last_frame=5, stride=2)
    assert len(seq) == 3
    for i, j in enumerate((1, 3, 5)):
        assert seq[i].index == i
        np.testing.assert_allclose(seq[i].pose_c2w, truth[j].pose_c2w, atol=1e-8)
    assert seq.frame_name(1) == "000003"


def test_crop_cuts_borders_and_moves_the_principal_point(folder):
    root, truth = folder
    seq = open_folder(root, crop=3)
    assert (seq.width, seq.height) == (writers.W - 6, writers.H - 6)
    K = truth.K.copy()
    K[0, 2] -= 3
    K[1, 2] -= 3
    np.testing.assert_allclose(seq.K, K)
    f, t = seq[0], truth[0]
    np.testing.assert_allclose(f.depth, t.depth[3:-3, 3:-3], atol=5e-4)
    np.testing.assert_array_equal(f.labels, t.labels[3:-3, 3:-3])
    # The same 3D point projects to the same content: pixel (u, v) of the crop is (u+3, v+3).
    assert f.rgb.flags["C_CONTIGUOUS"]


def test_crop_then_resize_scales_intrinsics(folder):
    root, truth = folder
    seq = open_folder(root, crop=2, resize=(14, 10))
    cw, ch = writers.W - 4, writers.H - 4
    K = seq.K
    assert K[0, 0] == pytest.approx(truth.K[0, 0] * 14 / cw)
    assert K[0, 2] == pytest.approx((truth.K[0, 2] - 2 + 0.5) * 14 / cw - 0.5)
    assert K[1, 2] == pytest.approx((truth.K[1, 2] - 2 + 0.5) * 10 / ch - 0.5)
    f = seq[0]
    assert f.rgb.shape == (10, 14, 3) and f.depth.shape == (10, 14) and f.labels.shape == (10, 14)


def test_depth_truncation(folder):
    root, truth = folder
    far = float(np.median(truth[0].depth))
    d = open_folder(root, depth_trunc=far)[0].depth
    assert d.max() <= far and (d == 0).sum() >= (truth[0].depth > far + 1e-3).sum()


def test_label_map_file_remaps_and_renames(folder, tmp_path):
    root, truth = folder
    path = tmp_path / "map.yaml"
    remap = {3: 1, 1: 2}  # wall -> 1, floor -> 2, everything else -> ignore (0)
    path.write_text(yaml.safe_dump({"ignore_index": 0, "remap": remap,
                                    "classes": ["void", "wall", "floor"]}))  # fmt: skip
    seq = open_folder(root, label_map=str(path))
    assert seq.class_names == ["void", "wall", "floor"] and seq.ignore_index == 0
    lab, t = seq[0].labels, truth[0].labels
    np.testing.assert_array_equal(lab, np.select([t == 3, t == 1], [1, 2], 0))


def test_inline_label_remap_from_yaml_mapping(folder):
    root, truth = folder
    cfg = load_config("folder", [f"data.root={root}", "data.label_remap={3: 1, 1: 2}"])
    assert cfg.data.label_remap == ((3, 1), (1, 2))
    seq = open_sequence(cfg.data)
    t = truth[0].labels
    # The folder's labels.yaml gives the ignore index 0: unlisted ids go there.
    np.testing.assert_array_equal(seq[0].labels, np.select([t == 3, t == 1], [1, 2], 0))
    # A remap defines new ids, so the classes are 0..max target, without the old names.
    assert seq.class_names == ["class_0", "class_1", "class_2"] and seq.ignore_index == 0


def test_remap_without_ignore_index_uses_minus_one(tmp_path):
    root = tmp_path / "seq"
    truth = writers.write_folder(root, label_map=False)
    seq = open_folder(root, label_remap=((3, 0), (1, 1)))
    assert seq.class_names == ["class_0", "class_1"] and seq.ignore_index == -1
    t = truth[0].labels
    np.testing.assert_array_equal(seq[0].labels, np.select([t == 3, t == 1], [0, 1], -1))


def test_pseudo_label_folder(folder, tmp_path):
    root, truth = folder
    pseudo = tmp_path / "pseudo"
    for i in range(6):
        writers.write_labels(pseudo / f"{i:06d}.png", (truth[i].labels > 3).astype(np.uint8))
    seq = open_folder(root, label_dir=str(pseudo))
    np.testing.assert_array_equal(seq[2].labels, (truth[2].labels > 3).astype(np.int64))


def test_pseudo_labels_on_a_sequence_without_labels(tmp_path):
    root = tmp_path / "seq"
    truth = writers.write_folder(root, labels=False)
    pseudo = tmp_path / "pseudo"
    for i in range(4):
        writers.write_labels(pseudo / f"{i:06d}.png", truth[i].labels)
    seq = open_folder(root, label_dir=str(pseudo))
    assert seq.num_classes == int(max(truth[i].labels.max() for i in range(4))) + 1
    np.testing.assert_array_equal(seq[1].labels, truth[1].labels)


def test_no_poses_and_no_labels(tmp_path, caplog):
    root = tmp_path / "seq"
    writers.write_folder(root, poses=None, labels=False)
    with caplog.at_level(logging.INFO):
        seq = open_folder(root)
    assert "no poses.txt" in caplog.text
    assert seq.num_classes == 0 and seq.class_names is None
    assert seq[0].pose_c2w is None and seq[0].labels is None


def test_semantics_turn_off_without_labels(tmp_path, caplog):
    import torch

    from gs3lam.slam.system import Slam

    root = tmp_path / "seq"
    writers.write_folder(root, labels=False)
    cfg = load_config("folder", [f"data.root={root}"])
    with caplog.at_level(logging.INFO):
        slam = Slam(cfg, open_sequence(cfg.data), torch.device("cpu"))
    assert not slam.semantic
    assert caplog.text.count("semantics off") == 1


def test_camera_override(folder, tmp_path):
    root, truth = folder
    cam = yaml.safe_load((root / "camera.yaml").read_text())
    cam["fx"] = 99.0
    other = tmp_path / "other.yaml"
    other.write_text(yaml.safe_dump(cam))
    assert open_folder(root, camera=str(other)).K[0, 0] == 99.0


def distort(image: np.ndarray, K: np.ndarray, dist: np.ndarray, interpolation: int):
    """The image a camera with this distortion would have taken of the pinhole image."""
    h, w = image.shape[:2]
    v, u = np.mgrid[0:h, 0:w].astype(np.float32)
    pts = np.stack([u.ravel(), v.ravel()], -1)[:, None, :]
    und = cv2.undistortPoints(pts, K, dist, P=K).reshape(h, w, 2)
    return cv2.remap(image, und[..., 0], und[..., 1], interpolation)


def test_undistortion_recovers_the_pinhole_images(tmp_path):
    root = tmp_path / "seq"
    truth = writers.scene(1, 64, 48)
    root.mkdir()
    dist = np.array([0.25, -0.1, 0.002, -0.002, 0.0])  # pixels move up to ~4 px
    f = truth[0]
    writers.write_rgb(root / "rgb" / "a.png", distort(f.rgb, truth.K, dist, cv2.INTER_LINEAR))
    writers.write_depth(root / "depth" / "a.png",
                        distort(f.depth, truth.K, dist, cv2.INTER_NEAREST), 1000.0)  # fmt: skip
    cam = writers.camera_yaml(truth, 1000.0, distortion=dist.tolist())
    (root / "camera.yaml").write_text(yaml.safe_dump(cam))
    assert read_camera(root / "camera.yaml").distorted
    got = open_folder(root)[0]
    inner = np.s_[6:-6, 8:-8]
    d_err = np.abs(got.depth - f.depth)[inner]
    assert np.median(d_err) < 1e-3
    raw = open_folder(root, camera=str(write_pinhole(root, truth)))[0]  # no undistortion
    assert np.abs(raw.depth - f.depth)[inner].mean() > 3 * d_err.mean()
    assert np.abs(got.rgb - f.rgb)[inner].mean() < np.abs(raw.rgb - f.rgb)[inner].mean()


def write_pinhole(root, seq):
    path = root / "pinhole.yaml"
    path.write_text(yaml.safe_dump(writers.camera_yaml(seq, 1000.0)))
    return path


def test_associate_is_nearest_and_one_to_one():
    a = np.array([0.0, 0.033, 0.034, 0.2])
    b = np.array([0.001, 0.030, 0.5])
    # 0.033 and 0.034 both want b[1]: the closer (0.033) keeps it; 0.2 has nothing near.
    assert associate(a, b, 0.02) == [(0, 0), (1, 1)]
    assert associate(a, b, 0.0005) == []


def rot_z(angle: float) -> np.ndarray:
    c, s = np.cos(angle), np.sin(angle)
    return np.array([[c, -s, 0], [s, c, 0], [0, 0, 1.0]])


def test_pose_lookup_interpolates_or_takes_the_nearest():
    times = np.arange(0, 1.0, 0.01)  # mocap at 100 Hz: constant turn rate and velocity
    poses = np.tile(np.eye(4), (len(times), 1, 1))
    for T, t in zip(poses, times):
        T[:3, :3] = rot_z(2.0 * t)
        T[:3, 3] = (t, -2 * t, 0.5)
    query = np.array([0.123, 0.5049, 2.0])
    interp = poses_at(query, times, poses, 0.02, "interpolate")
    near = poses_at(query, times, poses, 0.02, "nearest")
    assert interp[2] is None and near[2] is None  # beyond the tolerance
    for q, T, N in zip(query[:2], interp, near):
        np.testing.assert_allclose(T[:3, :3], rot_z(2.0 * q), atol=1e-9)
        np.testing.assert_allclose(T[:3, 3], (q, -2 * q, 0.5), atol=1e-12)
        t_near = times[np.argmin(np.abs(times - q))]
        np.testing.assert_allclose(N[:3, 3], (t_near, -2 * t_near, 0.5), atol=1e-12)


def test_float_depth_in_metres(tmp_path):
    root = tmp_path / "seq"
    truth = writers.write_folder(root, n=2, poses=None, labels=False)
    for i in range(2):
        (root / "depth" / f"{i:06d}.png").unlink()
        depth = truth[i].depth.copy()
        depth[0, :5] = np.nan  # holes as NaN: invalid
        cv2.imwrite(str(root / "depth" / f"{i:06d}.tiff"), depth)
    f = open_folder(root)[1]
    assert (f.depth[0, :5] == 0).all()
    np.testing.assert_array_equal(f.depth[1:], truth[1].depth[1:])  # exact: no depth_scale


def ray_pattern(intrinsics, width: int, height: int) -> np.ndarray:
    """RGB in [0, 1], a smooth function of each pixel's ray (x/z, y/z) for (fx, fy, cx, cy)."""
    fx, fy, cx, cy = intrinsics
    v, u = np.mgrid[0:height, 0:width].astype(np.float64)
    x, y = (u - cx) / fx, (v - cy) / fy
    return np.stack([0.5 + 0.4 * np.sin(3 * x), 0.5 + 0.4 * np.cos(2 * y), 0.5 + 0.3 * x * y], -1)


def test_color_intrinsics_register_colour_to_the_depth_camera(tmp_path):
    """Colour seen through its own camera (a shorter focal length, a shifted centre) lands on
    the depth pixels whose rays it sees once it is resampled into the depth camera."""
    root = tmp_path / "seq"
    truth = writers.write_7scenes(root, n=1)
    K = truth.K
    color = (0.8 * K[0, 0], 0.85 * K[1, 1], K[0, 2] + 1.5, K[1, 2] - 1.0)
    w, h = truth.width, truth.height
    writers.write_rgb(root / "frame-000000.color.png", ray_pattern(color, w, h))
    depth_pattern = 255 * ray_pattern((K[0, 0], K[1, 1], K[0, 2], K[1, 2]), w, h)
    config = {"dataset": "7scenes", "root": str(root)}
    plain = open_sequence(DataConfig(**config))[0]
    raw = plain.rgb.astype(np.float64) * 255
    registered = open_sequence(DataConfig(**config, color_intrinsics=color))[0]
    got = registered.rgb.astype(np.float64) * 255
    inner = (slice(2, -2), slice(2, -2))  # the border replicates the colour image's edge
    assert np.abs(got - depth_pattern)[inner].max() <= 2.0
    assert np.abs(raw - depth_pattern)[inner].max() > 20.0  # unregistered: visibly off
    np.testing.assert_array_equal(registered.depth, plain.depth)


def test_color_intrinsics_are_checked():
    with pytest.raises(ValueError, match="color_intrinsics"):
        DataConfig(dataset="7scenes", root="x", color_intrinsics=(0.0, 525.0, 320.0, 240.0))
