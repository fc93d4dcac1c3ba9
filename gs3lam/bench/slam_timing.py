"""Per-iteration and per-frame times of the SLAM system on the first frames of a sequence.

The Slam object's `iteration_hook` ticks at every iteration boundary of tracking, mapping
and the first frame's mapping; `IterationClock` turns consecutive ticks of one stage into
iteration times. On CUDA each tick synchronises the device first, so an iteration's time is
its GPU work too, not only its launches (the loop already waits on each iteration's loss
value, so this adds no stall of its own). Frame times are wall time of `Slam.step()`
(frame loading, tracking, expansion, mapping, keyframing), device synchronised around it.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from typing import Any

import torch

from gs3lam.bench.timing import stats_of
from gs3lam.config import Config
from gs3lam.datasets.factory import open_sequence
from gs3lam.slam.system import Slam, seed_everything

STAGES = ("first_frame_mapping", "tracking", "mapping")


class IterationClock:
    """Callable as Slam.iteration_hook; `reset()` after each frame."""

    def __init__(self, device: torch.device):
        self.device = device
        self.times_ms: dict[str, list[float]] = {stage: [] for stage in STAGES}
        self._last_tick: dict[str, float] = {}

    def __call__(self, stage: str) -> None:
        _synchronize(self.device)
        now = time.perf_counter()
        last = self._last_tick.get(stage)
        if last is not None:
            self.times_ms.setdefault(stage, []).append(1e3 * (now - last))
        self._last_tick[stage] = now

    def reset(self) -> None:
        """Forget the last ticks, so that no 'iteration' spans two frames."""
        self._last_tick.clear()


def run_slam_benchmark(
    cfg: Config,
    device: torch.device,
    frames: int,
    on_frame: Callable[[dict[str, Any]], None] | None = None,
) -> dict[str, Any]:
    """Runs the first `frames` frames of the configured sequence and times them."""
    if frames < 1:
        raise ValueError(f"frames must be >= 1, got {frames}")
    seed_everything(cfg.run.seed)
    sequence = open_sequence(cfg.data)
    slam = Slam(cfg, sequence, device)
    clock = IterationClock(device)
    slam.iteration_hook = clock
    per_frame = []
    for _ in range(min(frames, len(sequence))):
        counts = {stage: len(clock.times_ms[stage]) for stage in STAGES}
        _synchronize(device)
        start = time.perf_counter()
        log = slam.step()
        _synchronize(device)
        seconds = time.perf_counter() - start
        clock.reset()
        record: dict[str, Any] = {
            "index": log.index,
            "seconds": seconds,
            "gaussians": log.gaussians,
            "added": log.added,
        }
        for stage in STAGES:
            new = clock.times_ms[stage][counts[stage] :]
            if new:
                record[f"{stage}_iterations"] = len(new)
                record[f"{stage}_ms_median"] = stats_of(new).median_ms
        per_frame.append(record)
        if on_frame is not None:
            on_frame(record)
    summary: dict[str, Any] = {
        f"{stage}_ms_per_iteration": stats_of(clock.times_ms[stage]).as_dict()
        for stage in STAGES
        if clock.times_ms[stage]
    }
    tracked = [r["seconds"] * 1e3 for r in per_frame if r["index"] > 0]
    if tracked:
        summary["frame_ms"] = stats_of(tracked).as_dict()  # frames after the first
    summary["first_frame_ms"] = per_frame[0]["seconds"] * 1e3
    return {
        "sequence": {
            "frames_run": len(per_frame),
            "frames_in_sequence": len(sequence),
            "width": sequence.width,
            "height": sequence.height,
        },
        "iterations": {
            "tracking": cfg.tracking.iterations,
            "mapping": cfg.mapping.iterations,
            "first_frame_mapping": cfg.mapping.first_frame_iterations,
        },
        "summary": summary,
        "frames": per_frame,
        "final_gaussians": slam.state.field.num_gaussians,
    }


def _synchronize(device: torch.device) -> None:
    if device.type == "cuda":
        torch.cuda.synchronize(device)
