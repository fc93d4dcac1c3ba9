"""The GS3LAM run loop: initialise on frame 0, then track, expand, map and
keyframe every frame; checkpoints let a killed run resume to the same result."""

from __future__ import annotations

import dataclasses
import logging
import random
import time
from collections.abc import Callable
from dataclasses import asdict, dataclass

import numpy as np
import torch

from gs3lam.config import Config
from gs3lam.datasets.base import RGBDSequence
from gs3lam.eval.memory import cuda_max_allocated_mib, peak_rss_mib
from gs3lam.slam.field import SGField, gaussians_from_pixels
from gs3lam.slam.frame import FrameTensors
from gs3lam.slam.keyframes import Keyframe
from gs3lam.slam.mapping import MappingResult, expand, map_frame
from gs3lam.slam.pose import predict_constant_velocity
from gs3lam.slam.render import SemanticDecoder
from gs3lam.slam.settings import (
    expansion_settings,
    init_settings,
    mapping_settings,
    tracking_settings,
)
from gs3lam.slam.tracking import track_frame

logger = logging.getLogger(__name__)


@dataclass(frozen=True)
class FrameLog:
    index: int
    tracking_loss: float
    mapping_loss: float
    gaussians: int
    added: int
    pruned: int
    tracking_ms_per_iteration: float
    mapping_ms_per_iteration: float
    seconds: float
    # Peaks of the process up to this frame, MiB (nan: not measured, e.g. an old checkpoint).
    peak_rss_mib: float = float("nan")
    cuda_max_allocated_mib: float = float("nan")


@dataclass
class SlamState:
    """Everything a resumed run needs (saved after whole frames only)."""

    next_frame: int = 0
    field: SGField | None = None
    decoder: SemanticDecoder | None = None
    poses: list[torch.Tensor] = dataclasses.field(
        default_factory=list
    )  # [4, 4] float64 c2w per frame
    keyframe_ids: list[int] = dataclasses.field(
        default_factory=list
    )  # frame indices of the keyframes
    logs: list[FrameLog] = dataclasses.field(default_factory=list)
    scene_radius: float = 1.0
    generator: torch.Generator = dataclasses.field(default_factory=torch.Generator)


def resolve_device(name: str) -> torch.device:
    if name == "auto":
        return torch.device("cuda" if torch.cuda.is_available() else "cpu")
    device = torch.device(name)
    if device.type == "cuda" and not torch.cuda.is_available():
        raise ValueError(f"run.device is {name!r} but torch sees no CUDA device")
    return device


def seed_everything(seed: int) -> None:
    random.seed(seed)
    np.random.seed(seed)
    torch.manual_seed(seed)


class Slam:
    """Runs GS3LAM over a sequence. `step()` processes one frame; `run()` all of them."""

    def __init__(self, cfg: Config, sequence: RGBDSequence, device: torch.device):
        if len(sequence) == 0:
            raise ValueError("the sequence has no frames")
        self.cfg = cfg
        self.sequence = sequence
        self.device = device
        self.track = tracking_settings(cfg)
        self.expansion = expansion_settings(cfg)
        self.mapping = mapping_settings(cfg)
        self.init = init_settings(cfg)
        self.num_classes = cfg.semantics.num_classes or sequence.num_classes
        self.semantic = cfg.semantics.enabled and self.num_classes > 0
        if cfg.semantics.enabled and sequence.num_classes == 0:
            self.semantic = False
            logger.info("the sequence has no labels: semantics off (data.label_dir gives "
                        "pseudo-labels)")  # fmt: skip
        self.K = np.asarray(sequence.K, dtype=np.float64)
        self.state = SlamState()
        self.state.generator.manual_seed(cfg.run.seed)
        self._keyframe_cache: dict[int, FrameTensors] = {}
        # Optional timing hook: called with "tracking", "mapping" or "first_frame_mapping" at
        # every iteration boundary of that stage (gs3lam-bench slam uses it).
        self.iteration_hook: Callable[[str], None] | None = None

    # -- frames -------------------------------------------------------------------------

    def frame(self, i: int) -> FrameTensors:
        f = FrameTensors.from_frame(self.sequence[i], self.K, self.device)
        if not self.semantic:
            f = FrameTensors(f.index, f.rgb, f.depth, None, f.K, f.gt_c2w)
        return f

    def keyframes(self) -> list[Keyframe]:
        s = self.state
        frames = []
        for i in s.keyframe_ids:
            if i not in self._keyframe_cache:
                self._keyframe_cache[i] = self.frame(i)
            frames.append(Keyframe(self._keyframe_cache[i], s.poses[i]))
        return frames

    # -- the algorithm ------------------------------------------------------------------

    def _initialise(self, frame: FrameTensors) -> tuple[MappingResult, int]:
        """Frame 0: identity pose, one Gaussian per valid pixel, mapped for longer."""
        s, cfg = self.state, self.cfg
        c2w = torch.eye(4, dtype=torch.float64)
        valid = frame.depth > 0
        if not valid.any():
            raise ValueError(f"frame {frame.index} has no valid depth: cannot initialise the map")
        s.scene_radius = float(frame.depth.max()) / cfg.mapping.scene_radius_depth_ratio
        params = gaussians_from_pixels(
            frame.rgb, frame.depth, valid, frame.K, c2w.to(torch.float32).to(self.device),
            cfg.model.n_features, cfg.model.isotropic, s.generator, self.init,
        )  # fmt: skip
        s.field = SGField(params)
        if self.semantic:
            torch.manual_seed(cfg.run.seed)
            s.decoder = SemanticDecoder(cfg.model.n_features, self.num_classes).to(self.device)
        s.poses.append(c2w)
        result = map_frame(
            s.field, s.decoder, frame, c2w, [], self.mapping, cfg.mapping.first_frame_iterations,
            s.scene_radius, s.generator, self.sequence.ignore_index,
            self._hook("first_frame_mapping"),
        )  # fmt: skip
        return result, int(valid.sum())

    def _hook(self, stage: str) -> Callable[[], None] | None:
        hook = self.iteration_hook
        return None if hook is None else lambda: hook(stage)

    def step(self) -> FrameLog:
        """Processes frame state.next_frame."""
        s, cfg = self.state, self.cfg
        i = s.next_frame
        start = time.perf_counter()
        frame = self.frame(i)
        track_loss, track_ms, added = float("nan"), 0.0, 0
        if i == 0:
            mapped, added = self._initialise(frame)
        else:
            prev2 = s.poses[i - 2] if i >= 2 and cfg.tracking.constant_velocity else None
            guess = predict_constant_velocity(s.poses[i - 1], prev2)
            tracked = track_frame(s.field, s.decoder, frame, guess, self.track,
                                  self.sequence.ignore_index, self._hook("tracking"))  # fmt: skip
            s.poses.append(tracked.c2w)
            track_loss, track_ms = tracked.best_loss, 1e3 * tracked.seconds_per_iteration
            added = expand(s.field, frame, tracked.c2w, self.expansion, s.generator, self.init)
            mapped = map_frame(
                s.field, s.decoder, frame, tracked.c2w, self.keyframes(), self.mapping,
                cfg.mapping.iterations, s.scene_radius, s.generator, self.sequence.ignore_index,
                self._hook("mapping"),
            )  # fmt: skip
        if i % cfg.mapping.keyframe_every == 0:
            s.keyframe_ids.append(i)
        log = FrameLog(
            index=i,
            tracking_loss=track_loss,
            mapping_loss=mapped.last_loss,
            gaussians=s.field.num_gaussians,
            added=added,
            pruned=mapped.pruned,
            tracking_ms_per_iteration=track_ms,
            mapping_ms_per_iteration=1e3 * mapped.seconds_per_iteration,
            seconds=time.perf_counter() - start,
            peak_rss_mib=peak_rss_mib(),
            cuda_max_allocated_mib=cuda_max_allocated_mib(self.device),
        )
        s.logs.append(log)
        s.next_frame = i + 1
        return log

    def done(self) -> bool:
        return self.state.next_frame >= len(self.sequence)

    def run(self, on_frame: Callable[[FrameLog], None] | None = None) -> SlamState:
        while not self.done():
            log = self.step()
            if on_frame is not None:
                on_frame(log)
        return self.state

    # -- checkpoints --------------------------------------------------------------------

    def state_dict(self) -> dict:
        s = self.state
        return {
            "version": 1,
            "next_frame": s.next_frame,
            "field": s.field.state_dict() if s.field is not None else None,
            "decoder": None if s.decoder is None else s.decoder.state_dict(),
            "poses": [p.clone() for p in s.poses],
            "keyframe_ids": list(s.keyframe_ids),
            "logs": [asdict(log) for log in s.logs],
            "scene_radius": s.scene_radius,
            "generator": s.generator.get_state(),
            "torch_rng": torch.get_rng_state(),
        }

    def load_state_dict(self, d: dict) -> None:
        if d.get("version") != 1:
            raise ValueError(f"unsupported checkpoint version {d.get('version')!r}")
        s = self.state
        s.next_frame = int(d["next_frame"])
        s.field = None if d["field"] is None else SGField.from_state_dict(d["field"], self.device)
        if d["decoder"] is not None:
            s.decoder = SemanticDecoder(self.cfg.model.n_features, self.num_classes).to(self.device)
            s.decoder.load_state_dict(d["decoder"])
        s.poses = [p.to(torch.float64) for p in d["poses"]]
        s.keyframe_ids = list(d["keyframe_ids"])
        s.logs = [FrameLog(**log) for log in d["logs"]]
        s.scene_radius = float(d["scene_radius"])
        s.generator.set_state(d["generator"])
        torch.set_rng_state(d["torch_rng"])
        self._keyframe_cache.clear()
