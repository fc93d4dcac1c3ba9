"""Every script in examples/ runs at a tiny size and does what it says."""

from __future__ import annotations

import importlib.util
from pathlib import Path

import cv2
import numpy as np
import pytest
import yaml

EXAMPLES = Path(__file__).resolve().parents[2] / "examples"


def load(name: str):
    spec = importlib.util.spec_from_file_location(f"example_{name}", EXAMPLES / f"{name}.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def test_fit_image_improves_and_writes_the_before_after_png(tmp_path):
    fit_image = load("fit_image")
    out = tmp_path / "fit.png"
    argv = ["--gaussians", "400", "--iterations", "40", "--width", "48", "--height", "32",
            "--out", str(out), "--log-every", "0"]  # fmt: skip
    before, after = fit_image.fit(fit_image.parse_args(argv))
    assert after > before + 5.0  # 9 -> 16 dB at this size
    png = cv2.imread(str(out))
    assert png.shape == (32, 3 * 48, 3)  # target | before | after
    assert fit_image.main(argv) == 0
    # The check can fail: no steps cannot gain the required PSNR.
    assert fit_image.main([*argv, "--iterations", "1", "--min-gain", "20"]) == 1


def test_pose_from_render_recovers_the_pose():
    pose = load("pose_from_render")
    argv = ["--gaussians", "3000", "--width", "64", "--height", "48", "--iterations", "80",
            "--log-every", "0"]  # fmt: skip
    (rot0, trans0), (rot1, trans1) = pose.recover(pose.parse_args(argv))
    assert rot0 == pytest.approx(3.0, abs=1e-3) and trans0 == pytest.approx(0.1, abs=1e-4)
    assert rot1 < 0.2 * rot0 and trans1 < 0.2 * trans0
    assert pose.main([*argv, "--iterations", "2"]) == 1  # too few steps: reported as failure


def test_own_folder_writes_the_generic_folder_format(tmp_path):
    own = load("own_folder")
    root = tmp_path / "scan"
    own.write_example_folder(root, frames=3, width=32, height=24)
    camera = yaml.safe_load((root / "camera.yaml").read_text())
    assert set(camera) == {"fx", "fy", "cx", "cy", "width", "height", "depth_scale"}
    assert (camera["width"], camera["height"], camera["cx"]) == (32, 24, 15.5)
    for sub in ("rgb", "depth", "labels"):
        names = sorted(p.name for p in (root / sub).iterdir())
        assert names == ["000000.png", "000001.png", "000002.png"]
    depth = cv2.imread(str(root / "depth" / "000000.png"), cv2.IMREAD_UNCHANGED)
    assert depth.dtype == np.uint16 and depth.shape == (24, 32) and depth.max() > 500
    poses = np.loadtxt(root / "poses.txt")
    assert poses.shape == (3, 16)
    np.testing.assert_allclose(poses[:, 12:], [[0, 0, 0, 1]] * 3)
    labels = yaml.safe_load((root / "labels.yaml").read_text())
    assert labels["classes"][0]["name"] == "unlabelled" and labels["ignore_index"] == 0


def test_own_folder_rejects_a_folder_without_camera_yaml(tmp_path):
    own = load("own_folder")
    with pytest.raises(SystemExit, match="camera.yaml is missing"):
        own.main([str(tmp_path)])


def test_own_folder_maps_a_tiny_folder(tmp_path):
    if importlib.util.find_spec("gs3lam.datasets.folder") is None:
        pytest.skip("the generic folder loader (gs3lam.datasets.folder, issue 5) is not merged")
    own = load("own_folder")
    run_dir = tmp_path / "run"
    code = own.main([str(tmp_path / "scan"), "--make-example", "4", "--width", "32",
                     "--height", "24", "--output", str(run_dir), "--device", "cpu",
                     "tracking.iterations=3", "mapping.iterations=3",
                     "mapping.first_frame_iterations=10"])  # fmt: skip
    assert code == 0
    for name in ("map.ply", "traj_est.tum", "traj_gt.tum", "metrics.json", "config.yaml"):
        assert (run_dir / name).is_file(), name
    assert len(np.loadtxt(run_dir / "traj_est.tum")) == 4
