"""Rendering FPS of a finished map over its own frames' poses (what a paper's FPS table is).

Forward only, every output (colour, the semantic features, depth, alpha) in one call, at the
resolution the run used, from each estimated camera pose in turn. The activated parameters
(exp of log scales, sigmoid of opacity logits) are computed once up front: what is timed is
the rasterizer. Each pose is rendered once per pass and timed on its own (CUDA events on
CUDA); a frame's time is its median over the passes, and FPS = 1000 / the median of those.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import torch

from gs3lam.bench.timing import stats_of, time_calls
from gs3lam.config import load_config
from gs3lam.datasets.factory import open_sequence
from gs3lam.io.checkpoint import CHECKPOINT_NAME, load_checkpoint
from gs3lam.io.ply import SH_C0, read_ply
from gs3lam.io.tum import read_tum
from gs3lam.slam.field import SGField
from gs3lam.slam.pose import invert_rigid


@dataclass(frozen=True)
class RunMap:
    inputs: dict[str, torch.Tensor]  # activated, as gs3lam.rasterize takes them
    poses_c2w: list[torch.Tensor]  # [4, 4] float64 per frame
    K: torch.Tensor  # [3, 3] float32
    width: int
    height: int
    source: str  # which files the map came from

    @property
    def num_gaussians(self) -> int:
        return int(self.inputs["means"].shape[0])


def load_run_map(run_dir: str | Path, overrides: list[str], device: torch.device) -> RunMap:
    """The map and poses of a gs3lam-run output folder; the camera from its config's data.

    Prefers checkpoint/latest.pt (it holds the features too); without one, reads map.ply,
    map_semantic.npz (features, if there) and traj_est.tum.
    """
    run_dir = Path(run_dir)
    config_path = run_dir / "config.yaml"
    if not config_path.is_file():
        raise FileNotFoundError(f"{run_dir} is not a gs3lam-run output folder: no config.yaml")
    cfg = load_config(config_path, overrides)
    sequence = open_sequence(cfg.data)  # for the camera: intrinsics and image size
    K = torch.as_tensor(np.asarray(sequence.K), dtype=torch.float32).to(device)
    checkpoint = run_dir / "checkpoint"
    if (checkpoint / CHECKPOINT_NAME).is_file():
        state = load_checkpoint(checkpoint)
        if state.get("field") is None:
            raise ValueError(f"{checkpoint / CHECKPOINT_NAME} holds no map yet")
        field = SGField.from_state_dict(state["field"], device)
        with torch.no_grad():
            inputs = {k: v.detach().contiguous() for k, v in field.render_inputs().items()}
        poses = [torch.as_tensor(p, dtype=torch.float64) for p in state["poses"]]
        source = str(checkpoint / CHECKPOINT_NAME)
    else:
        inputs, source = _inputs_from_ply(run_dir, device)
        _, poses_array = read_tum(run_dir / "traj_est.tum")
        poses = [torch.as_tensor(p) for p in poses_array]
        source += " + traj_est.tum"
    if not poses:
        raise ValueError(f"{source}: no camera poses to render from")
    return RunMap(inputs, poses, K, sequence.width, sequence.height, source)


def _inputs_from_ply(run_dir: Path, device: torch.device) -> tuple[dict[str, torch.Tensor], str]:
    ply_path = run_dir / "map.ply"
    if not ply_path.is_file():
        raise FileNotFoundError(f"{run_dir} has neither checkpoint/{CHECKPOINT_NAME} nor map.ply")
    v = read_ply(ply_path)

    def column(*names: str) -> torch.Tensor:
        return torch.as_tensor(np.stack([v[name] for name in names], axis=1).astype(np.float32))

    log_scales = column("scale_0", "scale_1", "scale_2")
    if bool((log_scales == log_scales[:, :1]).all()):  # written isotropic: render it so
        log_scales = log_scales[:, :1]
    inputs = {
        "means": column("x", "y", "z"),
        "quats": column("rot_0", "rot_1", "rot_2", "rot_3"),
        "scales": torch.exp(log_scales),
        "opacities": torch.sigmoid(column("opacity")[:, 0]),
        "colors": column("f_dc_0", "f_dc_1", "f_dc_2") * SH_C0 + 0.5,
    }
    source = str(ply_path)
    semantic = run_dir / "map_semantic.npz"
    if semantic.is_file():
        with np.load(semantic) as data:
            inputs["features"] = torch.as_tensor(data["features"].astype(np.float32))
        source += " + map_semantic.npz"
    else:
        inputs["features"] = torch.zeros(len(v), 0)
    return {k: t.contiguous().to(device) for k, t in inputs.items()}, source


def time_map_fps(
    run_map: RunMap, device: torch.device, passes: int, warmup: int, max_frames: int | None
) -> dict[str, Any]:
    import gs3lam

    if passes < 1:
        raise ValueError(f"passes must be >= 1, got {passes}")
    poses = run_map.poses_c2w if max_frames is None else run_map.poses_c2w[:max_frames]
    viewmats = [invert_rigid(c2w).to(torch.float32).to(device) for c2w in poses]

    def render(viewmat: torch.Tensor):
        def call() -> None:
            with torch.no_grad():
                gs3lam.rasterize(
                    **run_map.inputs,
                    viewmat=viewmat,
                    K=run_map.K,
                    width=run_map.width,
                    height=run_map.height,
                )

        return call

    for i in range(warmup):
        render(viewmats[i % len(viewmats)])()
    per_pass = [[time_calls(render(vm), 1, device)[0] for vm in viewmats] for _ in range(passes)]
    frame_ms = np.median(np.asarray(per_pass), axis=0).tolist()
    stats = stats_of(frame_ms)
    pass_seconds = [sum(times) / 1e3 for times in per_pass]
    return {
        "frames": len(viewmats),
        "gaussians": run_map.num_gaussians,
        "width": run_map.width,
        "height": run_map.height,
        "n_features": int(run_map.inputs["features"].shape[1]),
        "passes": passes,
        "frame_ms": stats.as_dict(),
        "fps_median": 1e3 / stats.median_ms if stats.median_ms > 0 else None,
        "fps_mean": len(viewmats) / float(np.mean(pass_seconds)),
        "per_frame_ms": frame_ms,
        "map_source": run_map.source,
    }
