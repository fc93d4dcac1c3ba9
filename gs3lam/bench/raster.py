"""The rasterizer benchmark: gs3lam and its peers on the same box-room Gaussians.

For every resolution and Gaussian count one scene is built (`gs3lam.bench.boxroom`, with
`peers.benchmark_scene` applied) and every backend renders it in turn, in this process:
gs3lam first, then each peer, whose colour image is compared with ours before it is timed
(`gs3lam.bench.image_check`). Timing is `gs3lam.bench.timing.time_rasterize`: forward under
no_grad, and forward + backward of the sum of mean |output| over every output, with
gradients to means, quats, scales, opacities, colours, features and the camera pose.
"""

from __future__ import annotations

import gc
import logging
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import torch

from gs3lam.bench.boxroom import make_boxroom
from gs3lam.bench.image_check import (
    DEFAULT_MEAN_TOLERANCE,
    DEFAULT_OUTLIER_FRACTION,
    compare_images,
    side_by_side,
)
from gs3lam.bench.peers import Backend, PeerUnavailable, benchmark_scene, gs3lam_backend
from gs3lam.bench.timing import time_rasterize

logger = logging.getLogger(__name__)


@dataclass(frozen=True)
class RasterSettings:
    sizes: Sequence[int]
    resolutions: Sequence[tuple[int, int]]
    device: torch.device
    n_features: int = 16
    isotropic: bool = True
    warmup: int = 3
    iters: int = 10
    seed: int = 0
    mean_tolerance: float = DEFAULT_MEAN_TOLERANCE
    outlier_tolerance: float = DEFAULT_OUTLIER_FRACTION
    check_image_dir: Path | None = None  # where failed checks leave ours|theirs|diff PNGs

    def as_dict(self) -> dict[str, Any]:
        return {
            "sizes": list(self.sizes),
            "resolutions": [f"{w}x{h}" for w, h in self.resolutions],
            "device": str(self.device),
            "n_features": self.n_features,
            "scales": "isotropic [N,1]" if self.isotropic else "anisotropic [N,3]",
            "warmup": self.warmup,
            "iters": self.iters,
            "seed": self.seed,
            "image_check_mean_tolerance": self.mean_tolerance,
            "image_check_outlier_tolerance": self.outlier_tolerance,
        }


def run_raster_benchmark(
    settings: RasterSettings,
    peers: Sequence[Backend],
    on_row: Callable[[dict[str, Any]], None] | None = None,
) -> list[dict[str, Any]]:
    """One row per (resolution, N, backend), gs3lam first in each group."""
    rows = []
    backends = [gs3lam_backend(), *peers]
    for width, height in settings.resolutions:
        for n in settings.sizes:
            scene = benchmark_scene(
                make_boxroom(
                    n,
                    width,
                    height,
                    settings.n_features,
                    seed=settings.seed,
                    device=settings.device,
                    isotropic=settings.isotropic,
                )
            )
            ours: dict[str, Any] = {}
            for backend in backends:
                row = _run_backend(backend, scene, settings, ours)
                rows.append(row)
                if on_row is not None:
                    on_row(row)
                _release_memory(settings.device)
            del scene, ours
            _release_memory(settings.device)
    return rows


def _run_backend(backend: Backend, scene, settings: RasterSettings, ours: dict) -> dict:
    """`ours` carries gs3lam's image and row from the first backend of a group to the rest."""
    row: dict[str, Any] = {
        "backend": backend.name,
        "description": backend.description,
        "n": scene.num_gaussians,
        "width": scene.width,
        "height": scene.height,
    }
    try:
        rasterize_fn = backend.make(scene)
    except PeerUnavailable as why:
        row["status"] = str(why)
        return row
    try:
        with torch.no_grad():
            image = rasterize_fn(**scene.as_kwargs()).color.detach().clone()
        if not backend.is_peer:
            ours["image"] = image
        elif "image" not in ours:
            row["status"] = "not checked: gs3lam did not render this scene"
            return row
        else:
            check = compare_images(
                ours["image"], image, settings.mean_tolerance, settings.outlier_tolerance
            )
            row["image_check"] = check.as_dict()
            if not check.passed:
                row["status"] = "not timed: image differs from gs3lam's (" + check.summary() + ")"
                _save_failed_check(settings.check_image_dir, row, ours["image"], image)
                return row
        timing = time_rasterize(
            scene, settings.device, settings.warmup, settings.iters, rasterize_fn
        )
    except (torch.cuda.OutOfMemoryError, MemoryError) as exc:
        row["status"] = f"out of memory: {exc}".splitlines()[0]
        return row
    except Exception as exc:
        if not backend.is_peer:
            raise
        logger.debug("peer %s failed", backend.name, exc_info=True)
        row["status"] = f"error: {type(exc).__name__}: {exc}".splitlines()[0]
        return row
    row["status"] = "ok"
    row.update(timing.as_dict())
    row["forward_fps"] = 1e3 / timing.forward.median_ms if timing.forward.median_ms > 0 else None
    if not backend.is_peer:
        ours["row"] = row
    elif "row" in ours:
        row["gs3lam_speedup"] = {
            phase: _ratio(row[phase]["median_ms"], ours["row"][phase]["median_ms"])
            for phase in ("forward", "forward_backward")
        }
    return row


def _ratio(peer_ms: float, ours_ms: float) -> float | None:
    return peer_ms / ours_ms if ours_ms > 0 else None


def _save_failed_check(folder: Path | None, row: dict, ours, theirs) -> None:
    if folder is None:
        return
    import cv2

    folder.mkdir(parents=True, exist_ok=True)
    path = folder / f"check_{row['backend']}_{row['n']}_{row['width']}x{row['height']}.png"
    strip = side_by_side(ours, theirs)
    cv2.imwrite(str(path), cv2.cvtColor(strip, cv2.COLOR_RGB2BGR))
    row["image_check"]["comparison_png"] = str(path)


def _release_memory(device: torch.device) -> None:
    gc.collect()
    if device.type == "cuda":
        torch.cuda.empty_cache()
