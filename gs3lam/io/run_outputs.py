"""Writes a run's results into its output folder (DESIGN §5)."""

from __future__ import annotations

import io
import json
import math
from pathlib import Path

import numpy as np
import torch

from gs3lam.io.atomic import atomic_write_bytes, atomic_write_text
from gs3lam.io.ply import gaussian_ply_array, write_ply
from gs3lam.io.tum import write_tum


def _timestamps(slam) -> np.ndarray:
    times = []
    for i in range(len(slam.state.poses)):
        t = slam.sequence[i].timestamp
        times.append(float(i) if t is None else t)
    return np.asarray(times)


def _json_safe(value):
    if isinstance(value, float) and not math.isfinite(value):
        return None
    if isinstance(value, dict):
        return {k: _json_safe(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_json_safe(v) for v in value]
    return value


def write_trajectories(slam, run_dir: Path) -> None:
    times = _timestamps(slam)
    write_tum(run_dir / "traj_est.tum", times, torch.stack(slam.state.poses).numpy())
    gt = [slam.sequence[i].pose_c2w for i in range(len(slam.state.poses))]
    known = [i for i, g in enumerate(gt) if g is not None]  # frames without one are left out
    if known:
        write_tum(run_dir / "traj_gt.tum", times[known], np.stack([gt[i] for i in known]))


def write_metrics(run_dir: Path, metrics: dict) -> None:
    text = json.dumps(_json_safe(metrics), indent=2, sort_keys=True)
    atomic_write_text(run_dir / "metrics.json", text + "\n")


def write_map(slam, run_dir: Path) -> None:
    """map.ply (3DGS layout), and with semantics map_semantic.npz and map_semcolor.ply."""
    field = slam.state.field
    p = {k: v.detach().cpu().numpy() for k, v in field.params.items()}
    colors = np.clip(p["colors"], 0.0, 1.0)
    write_ply(run_dir / "map.ply", gaussian_ply_array(
        p["means"], p["log_scales"], p["quats"], p["opacity_logits"], colors))  # fmt: skip
    decoder = slam.state.decoder
    if decoder is None:
        return
    with torch.no_grad():
        logits = decoder(field.params["features"].detach())
        labels = logits.argmax(-1).cpu().numpy()
    seq = slam.sequence
    names = seq.class_names or [str(k) for k in range(slam.num_classes)]
    palette = seq.class_colors
    if palette is None:
        palette = np.random.default_rng(0).integers(0, 256, (slam.num_classes, 3), dtype=np.uint8)
    buffer = io.BytesIO()
    np.savez_compressed(
        buffer,
        features=p["features"],
        labels=labels,
        decoder_weight=decoder.conv.weight.detach().cpu().numpy(),
        decoder_bias=decoder.conv.bias.detach().cpu().numpy(),
        class_names=np.asarray(names),
        class_colors=np.asarray(palette, dtype=np.uint8),
    )
    atomic_write_bytes(run_dir / "map_semantic.npz", buffer.getvalue())
    sem_colors = np.asarray(palette, dtype=np.float32)[labels] / 255.0
    write_ply(run_dir / "map_semcolor.ply", gaussian_ply_array(
        p["means"], p["log_scales"], p["quats"], p["opacity_logits"], sem_colors))  # fmt: skip
