"""Each format's loader on a small sequence written from the demo scene: what it reads back
must be the scene's colour, depth, intrinsics, poses and labels."""

from __future__ import annotations

import cv2
import numpy as np
import pytest

from gs3lam.config import DataConfig
from gs3lam.datasets.factory import open_sequence
from gs3lam.datasets.folder import FolderSequence
from gs3lam.datasets.scannet import ScanNetSequence
from gs3lam.datasets.tum import FREIBURG_INTRINSICS, TUMSequence, default_camera

from . import writers


def open_data(dataset: str, root, **kw):
    return open_sequence(DataConfig(dataset=dataset, root=str(root), **kw))


def assert_same_frame(frame, truth, depth_unit: float, jpeg: bool = False):
    """PNG colour to the 8-bit step; JPEG (lossy on tiny textured frames) on average."""
    assert frame.rgb.shape == truth.rgb.shape and frame.rgb.dtype == np.float32
    err = np.abs(frame.rgb - truth.rgb)
    assert err.mean() < 0.05 if jpeg else err.max() <= 1 / 255 + 1e-6
    assert frame.depth.dtype == np.float32
    assert np.abs(frame.depth - truth.depth).max() <= depth_unit / 2 + 1e-6


@pytest.mark.parametrize("poses", ["tum", "4x4", "rows"])
def test_folder_reads_frames_poses_and_labels(tmp_path, poses):
    truth = writers.write_folder(tmp_path, poses=poses)
    seq = open_data("folder", tmp_path)
    assert len(seq) == 4 and (seq.width, seq.height) == (writers.W, writers.H)
    np.testing.assert_allclose(seq.K, truth.K)
    assert seq.class_names == list(truth.class_names) and seq.ignore_index == 0
    np.testing.assert_array_equal(seq.class_colors, truth.class_colors)
    for i in range(4):
        f, t = seq[i], truth[i]
        assert f.index == i
        assert_same_frame(f, t, depth_unit=1e-3)
        np.testing.assert_allclose(f.pose_c2w, t.pose_c2w, atol=1e-8)
        np.testing.assert_array_equal(f.labels, t.labels)


def test_folder_pairs_by_timestamp(tmp_path):
    truth = writers.write_folder(tmp_path, stems="timestamp")
    seq = FolderSequence(tmp_path)
    assert len(seq) == 4
    for i in range(4):
        assert seq[i].timestamp == pytest.approx(100.0 + i / 30, abs=1e-6)
        assert_same_frame(seq[i], truth[i], depth_unit=1e-3)
        np.testing.assert_allclose(seq[i].pose_c2w, truth[i].pose_c2w, atol=1e-8)


def test_folder_timestamp_pairing_respects_the_tolerance(tmp_path):
    writers.write_folder(tmp_path, stems="timestamp")  # depth 5 ms after colour
    with pytest.raises(ValueError, match="no colour image has a depth image within 0.001 s"):
        FolderSequence(tmp_path, pairing="timestamp", time_tolerance=0.001)


def test_folder_tum_poses_by_timestamp_when_counts_differ(tmp_path):
    truth = writers.write_folder(tmp_path, stems="timestamp")
    lines = (tmp_path / "poses.txt").read_text().splitlines()
    (tmp_path / "poses.txt").write_text("\n".join(lines[::-1][:3]) + "\n")  # 3 poses, shuffled
    seq = FolderSequence(tmp_path)
    got = [seq[i].pose_c2w for i in range(4)]
    assert got[0] is None  # frame 0's pose was dropped and the next one is 33 ms away
    for i in (1, 2, 3):
        np.testing.assert_allclose(got[i], truth[i].pose_c2w, atol=1e-8)


def test_tum_associates_and_reads_poses(tmp_path):
    truth = writers.write_tum(tmp_path)
    seq = open_data("tum", tmp_path)
    assert len(seq) == 4 and seq.num_classes == 0
    np.testing.assert_allclose(seq.K, truth.K)
    for i in range(4):
        f = seq[i]
        assert f.timestamp == pytest.approx(1000.0 + i / 30, abs=1e-6)
        assert f.labels is None
        assert_same_frame(f, truth[i], depth_unit=1 / 5000)
        np.testing.assert_allclose(f.pose_c2w, truth[i].pose_c2w, atol=1e-8)


def test_tum_drops_colour_frames_without_depth(tmp_path):
    writers.write_tum(tmp_path)
    lines = (tmp_path / "depth.txt").read_text().splitlines()
    (tmp_path / "depth.txt").write_text("\n".join(lines[:2] + lines[3:]) + "\n")  # no depth 1
    seq = TUMSequence(tmp_path)
    assert len(seq) == 3
    assert [round(seq[i].timestamp - 1000.0, 4) for i in range(3)] == [0.0, 0.0667, 0.1]


def test_tum_without_groundtruth_has_no_poses(tmp_path):
    writers.write_tum(tmp_path, gt=False)
    seq = TUMSequence(tmp_path)
    assert all(seq[i].pose_c2w is None for i in range(len(seq)))


def test_tum_camera_from_the_folder_name(tmp_path):
    for k, (fx, fy, cx, cy) in FREIBURG_INTRINSICS.items():
        folder = tmp_path / f"rgbd_dataset_freiburg{k}_desk"
        folder.mkdir()
        cam = default_camera(folder)
        assert (cam.fx, cam.fy, cam.cx, cam.cy, cam.width, cam.height) == (fx, fy, cx, cy, 640, 480)
        assert cam.depth_scale == 5000.0 and not cam.distorted
    with pytest.raises(ValueError, match="data.camera"):
        default_camera(tmp_path)


def test_scannet_resizes_colour_and_labels_to_the_depth_size(tmp_path):
    truth = writers.write_scannet(tmp_path)
    seq = open_data("scannet", tmp_path)
    assert (seq.width, seq.height) == (writers.W, writers.H)
    # intrinsic_color scaled from 64x48 to 32x24: the demo's K at 32x24 exactly.
    np.testing.assert_allclose(seq.K, truth.K, atol=1e-9)
    # NYU40 classes (41 ids with 0 = unlabelled), named from the .tsv where it lists them.
    assert seq.num_classes == 41 and seq.ignore_index == 0
    assert seq.class_names[1:12] == list(truth.class_names[1:])
    for i in range(4):
        f, t = seq[i], truth[i]
        assert f.rgb.shape == (writers.H, writers.W, 3)
        # The 2x colour file, area-filtered to the depth size, in RGB order; near the render.
        big = cv2.imread(str(tmp_path / "color" / f"{i}.jpg"))[:, :, ::-1] / np.float32(255)
        expected = cv2.resize(big, (writers.W, writers.H), interpolation=cv2.INTER_AREA)
        np.testing.assert_allclose(f.rgb, expected, atol=1e-6)
        assert np.abs(f.rgb - t.rgb).mean() < 0.08
        assert np.abs(f.depth - t.depth).max() <= 5e-4 + 1e-6
        np.testing.assert_allclose(f.pose_c2w, t.pose_c2w, atol=1e-12)
        # Nearest-neighbour downsampled labels, mapped back through the .tsv.
        assert (f.labels == t.labels).mean() > 0.9
        assert f.labels.min() >= 0 and f.labels.max() < seq.num_classes


def test_scannet_invalid_poses_become_none(tmp_path, caplog):
    writers.write_scannet(tmp_path)
    (tmp_path / "pose" / "2.txt").write_text(("-inf " * 4 + "\n") * 4)
    seq = ScanNetSequence(tmp_path)
    assert seq[2].pose_c2w is None and seq[1].pose_c2w is not None
    assert "1 of 4 frames have no valid ground-truth pose" in caplog.text
    assert "2.txt" in caplog.text


def test_scannet_without_label_table_has_no_classes(tmp_path):
    writers.write_scannet(tmp_path, tsv=False)
    seq = open_data("scannet", tmp_path)
    assert seq.num_classes == 0  # semantics then off


def test_scannet_uses_depth_intrinsics_without_colour_ones(tmp_path):
    truth = writers.write_scannet(tmp_path)
    (tmp_path / "intrinsic" / "intrinsic_color.txt").unlink()
    np.testing.assert_allclose(ScanNetSequence(tmp_path).K, truth.K)


def test_replica_and_7scenes_still_read(tmp_path):
    truth = writers.write_replica(tmp_path / "replica")
    seq = open_data("replica", tmp_path / "replica")
    for i in range(3):
        assert_same_frame(seq[i], truth[i], depth_unit=1 / 6553.5, jpeg=True)
        np.testing.assert_array_equal(seq[i].labels, truth[i].labels)
    truth = writers.write_7scenes(tmp_path / "7s")
    seq = open_data("7scenes", tmp_path / "7s")
    for i in range(3):
        assert_same_frame(seq[i], truth[i], depth_unit=1e-3)
        np.testing.assert_allclose(seq[i].pose_c2w, truth[i].pose_c2w, atol=1e-12)


@pytest.mark.parametrize(
    "config, writer",
    [
        ("folder", writers.write_folder),
        ("tum_fr1_desk", writers.write_tum),
        ("scannet_scene0000_00", writers.write_scannet),
        ("replica_office0", writers.write_replica),
        ("7scenes_redkitchen", writers.write_7scenes),
    ],
)
def test_packaged_configs_open_their_format(tmp_path, config, writer):
    from gs3lam.config import load_config

    truth = writer(tmp_path)
    cfg = load_config(config, [f"data.root={tmp_path}", f"data.resize=[{writers.W}, {writers.H}]"])
    seq = open_sequence(cfg.data)
    assert len(seq) == len(truth) and seq[0].depth.shape == (writers.H, writers.W)


def test_readme_camera_yaml_is_valid(tmp_path):
    """The camera.yaml the README shows is one the folder loader accepts."""
    from pathlib import Path

    from gs3lam.datasets.camera import read_camera

    readme = (Path(__file__).resolve().parents[2] / "README.md").read_text()
    block = readme.split("# camera.yaml\n", 1)[1].split("```", 1)[0]
    (tmp_path / "camera.yaml").write_text(block)
    cam = read_camera(tmp_path / "camera.yaml")
    assert (cam.width, cam.height, cam.depth_scale) == (640, 480, 1000.0)
