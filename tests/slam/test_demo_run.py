"""End to end on the embedded demo scene: the SLAM loop's accuracy, and gs3lam-run's outputs."""

from __future__ import annotations

import json

import numpy as np
import pytest
import torch
import yaml

from gs3lam.cli.run import main
from gs3lam.config import load_config
from gs3lam.eval.run_eval import evaluate_run
from gs3lam.io.checkpoint import load_checkpoint
from gs3lam.io.ply import PROPERTIES, SH_C0, read_ply
from gs3lam.slam.system import Slam

from .helpers import CPU, demo_config, demo_scene

# The demo config with iteration counts set for this short test (10 frames at 96x72): a
# shorter first-frame fit and mapping, more tracking iterations.
RUN_OVERRIDES = (
    "mapping.first_frame_iterations=300",
    "tracking.iterations=60",
    "mapping.iterations=20",
)


@pytest.mark.slow
def test_slow_demo_run_reaches_its_accuracy():
    """10 frames of the demo scene at 96x72 through Slam, evaluated on every frame.

    Measured (CPU, 2 threads): ATE RMSE 0.15-0.16 cm aligned, PSNR 31.2-31.3 dB, mIoU
    92.6 %, depth L1 2.7 cm, ~7700 Gaussians, ~13 s. The thresholds are the demo's targets
    (ATE <= 1 cm, PSNR >= 30 dB, mIoU >= 90 %), ATE's tightened to 0.5 cm.
    """
    scene = demo_scene(10, 96, 72)
    cfg = demo_config(*RUN_OVERRIDES)
    slam = Slam(cfg, scene, CPU)
    logs = []
    slam.run(on_frame=logs.append)

    assert [log.index for log in logs] == list(range(10))
    assert slam.done() and len(slam.state.poses) == 10
    assert slam.state.keyframe_ids == [0, 5]
    assert logs[0].added == int((scene[0].depth > 0).sum())  # one Gaussian per pixel
    assert sum(log.added for log in logs[1:]) > 0  # the map grew as the camera moved
    assert all(np.isfinite(log.tracking_loss) for log in logs[1:])

    metrics = evaluate_run(slam, every=1)
    assert metrics["ate_rmse_cm"] < 0.5, metrics["ate_rmse_cm"]
    assert metrics["psnr_db"] >= 30.0, metrics["psnr_db"]
    assert metrics["miou_percent"] >= 90.0, metrics["miou_percent"]
    assert metrics["depth_l1_cm"] < 5.0, metrics["depth_l1_cm"]
    assert metrics["gaussians"] == slam.state.field.num_gaussians
    assert metrics["evaluated_frames"] == list(range(10))


def test_an_anisotropic_run_tracks_and_maps():
    """6 frames at 64x48 with model.isotropic=false: three scales and a trained rotation per
    Gaussian. Measured: ATE 0.49 cm (isotropic, same settings: 0.55), PSNR 29.5 dB, 10-14 s."""
    cfg = demo_config("mapping.first_frame_iterations=200", "tracking.iterations=60",
                      "mapping.iterations=20", "model.isotropic=false")  # fmt: skip
    slam = Slam(cfg, demo_scene(6, 64, 48), CPU)
    slam.run()
    params = {k: t.detach() for k, t in slam.state.field.params.items()}
    assert params["log_scales"].shape[1] == 3
    assert float(params["log_scales"].std(dim=1).max()) > 0.1  # the axes grew apart
    assert float((params["quats"][:, 1:].abs().sum(1) > 1e-3).float().mean()) > 0.5  # turned

    metrics = evaluate_run(slam, every=1)
    assert metrics["ate_rmse_cm"] < 1.0, metrics["ate_rmse_cm"]
    assert metrics["psnr_db"] > 27.0, metrics["psnr_db"]


def test_cli_writes_every_output(tmp_path, capsys):
    """gs3lam-run on 3 frames of the demo (its size is fixed at 160x120) with few iterations."""
    out = tmp_path / "run"
    overrides = ["data.last_frame=2", "mapping.first_frame_iterations=20",
                 "tracking.iterations=5", "mapping.iterations=5", "eval.every=1"]  # fmt: skip
    argv = ["--config", "demo", "--output", str(out), "--device", "cpu", "--no-progress"]
    assert main(argv + overrides) == 0
    assert capsys.readouterr().err.count("error") == 0

    names = {p.relative_to(out).as_posix() for p in out.rglob("*") if p.is_file()}
    expected = {"config.yaml", "traj_est.tum", "traj_gt.tum", "metrics.json", "map.ply",
                "map_semantic.npz", "map_semcolor.ply", "checkpoint/latest.pt"}  # fmt: skip
    assert expected <= names, sorted(names)
    assert not [n for n in names if n.endswith(".tmp")]  # no leftovers of atomic writes

    # The resolved config reads back as the run's config.
    cfg = load_config(out / "config.yaml")
    assert cfg == load_config("demo", [*overrides, "run.device=cpu", f"run.output_dir={out}"])
    assert yaml.safe_load((out / "config.yaml").read_text())["tracking"]["iterations"] == 5

    # Trajectories: 3 TUM rows "t tx ty tz qx qy qz qw"; frame 0 is the identity.
    est = np.loadtxt(out / "traj_est.tum")
    gt = np.loadtxt(out / "traj_gt.tum")
    assert est.shape == gt.shape == (3, 8)
    assert np.array_equal(est[:, 0], gt[:, 0]) and np.all(np.diff(est[:, 0]) > 0)
    assert np.allclose(est[0, 1:], [0, 0, 0, 0, 0, 0, 1])
    assert np.allclose(np.linalg.norm(est[:, 4:], axis=1), 1.0, atol=1e-6)

    metrics = json.loads((out / "metrics.json").read_text())
    for key in ("ate_rmse_cm", "psnr_db", "miou_percent"):
        assert isinstance(metrics[key], float) and np.isfinite(metrics[key]), key
    assert 0 <= metrics["miou_percent"] <= 100 and metrics["psnr_db"] > 10
    assert metrics["frames"] == 3
    n = metrics["gaussians"]

    # map.ply: the 62 properties of the 3DGS layout, one row per Gaussian, equal to the field.
    ply = read_ply(out / "map.ply")
    assert ply.dtype.names == PROPERTIES and len(PROPERTIES) == 62 and len(ply) == n
    state = load_checkpoint(out / "checkpoint")
    assert state["next_frame"] == 3 and len(state["poses"]) == 3
    field = state["field"]
    assert field["means"].shape[0] == n
    assert np.allclose(np.stack([ply["x"], ply["y"], ply["z"]], 1), field["means"].numpy())
    assert np.allclose(ply["opacity"], field["opacity_logits"].numpy())
    assert np.allclose(ply["scale_0"], field["log_scales"][:, 0].numpy())
    colors = field["colors"].clamp(0, 1).numpy()
    assert np.allclose(ply["f_dc_0"], (colors[:, 0] - 0.5) / SH_C0, atol=1e-5)
    quats = np.stack([ply[f"rot_{i}"] for i in range(4)], 1)
    assert np.allclose(np.linalg.norm(quats, axis=1), 1.0, atol=1e-5)
    est_poses = torch.stack(state["poses"]).numpy()
    assert np.allclose(est_poses[:, :3, 3], est[:, 1:4], atol=1e-8)

    # Semantics: features and decoder in the sidecar, class colours in map_semcolor.ply.
    sem = np.load(out / "map_semantic.npz")
    assert sem["features"].shape == (n, 16) and sem["labels"].shape == (n,)
    k = len(sem["class_names"])
    assert sem["decoder_weight"].shape == (k, 16) and sem["decoder_bias"].shape == (k,)
    assert sem["class_colors"].shape == (k, 3) and sem["class_colors"].dtype == np.uint8
    semcolor = read_ply(out / "map_semcolor.ply")
    assert semcolor.dtype.names == PROPERTIES and len(semcolor) == n
    want = sem["class_colors"][sem["labels"]] / 255.0
    got = np.stack([semcolor[f"f_dc_{i}"] for i in range(3)], 1) * SH_C0 + 0.5
    assert np.allclose(got, want, atol=1e-5)
    assert np.array_equal(semcolor["x"], ply["x"])
