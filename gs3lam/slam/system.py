"""The GS3LAM run loop: initialise on frame 0, then track, expand, map and
keyframe every frame; checkpoints let a killed run resume to the same result."""

from __future__ import annotations

import dataclasses
import functools
import logging
import math
import random
import time
from collections.abc import Callable
from dataclasses import asdict, dataclass

import numpy as np
import torch

from gs3lam.config import Config
from gs3lam.datasets.base import RGBDSequence
from gs3lam.device import resolve_device  # noqa: F401 - re-exported (gs3lam-run uses it)
from gs3lam.eval.memory import cuda_max_allocated_mib, peak_rss_mib
from gs3lam.slam.budget import IntersectionBudget
from gs3lam.slam.field import SGField, gaussians_from_pixels
from gs3lam.slam.frame import FrameTensors
from gs3lam.slam.keyframes import Keyframe
from gs3lam.slam.mapping import MappingResult, cap_mask, expand, map_frame
from gs3lam.slam.pose import predict_constant_velocity
from gs3lam.slam.render import SemanticDecoder
from gs3lam.slam.settings import (
    expansion_settings,
    init_settings,
    mapping_settings,
    tracking_settings,
)
from gs3lam.slam.tracking import TrackingResult, track_frame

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
    skipped_steps: int = 0  # tracking and mapping steps not taken (non-finite loss or gradient)
    lost: bool = False  # tracking lost even after re-initialising: the frame was not mapped
    rolled_back: bool = False  # the frame's mapping made the map non-finite and was undone
    # Tracking iterations run (of the kept attempt if a lost track was retried); fewer than
    # tracking.iterations after an early stop.
    tracking_iterations: int = 0
    # Renders that needed more intersections than their capacity (run.sync_free_renders):
    # the frame's tracking was redone, or those mapping steps skipped.
    over_capacity: int = 0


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
    lost_frames: list[int] = dataclasses.field(default_factory=list)  # still lost: not mapped
    generator: torch.Generator = dataclasses.field(default_factory=torch.Generator)


def seed_everything(seed: int) -> None:
    random.seed(seed)
    np.random.seed(seed)
    torch.manual_seed(seed)


def _missing_gt_pose(frame_name: str) -> ValueError:
    return ValueError(
        f"tracking.use_gt_poses is true but frame {frame_name} has no ground-truth pose"
    )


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
        if cfg.tracking.use_gt_poses and self._first_gt_pose is None:  # before any work
            raise _missing_gt_pose(sequence.frame_name(0))
        self.K = np.asarray(sequence.K, dtype=np.float64)
        self.state = SlamState()
        self.state.generator.manual_seed(cfg.run.seed)
        self._keyframe_cache: dict[int, FrameTensors] = {}
        sync_free = cfg.run.sync_free_renders
        self.budget = IntersectionBudget(
            sync_free == "always" or (sync_free == "auto" and device.type == "cuda"),
            cfg.run.intersection_margin,
        )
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
        valid = cap_mask(valid, 0, cfg.model.max_gaussians, frame.index)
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
            self._hook("first_frame_mapping"), self.budget,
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
        overflows = self.budget.overflows
        track_loss, track_ms, track_its, added, skipped, lost = float("nan"), 0.0, 0, 0, 0, False
        if i == 0:
            mapped, added = self._initialise(frame)
        else:
            tracked, skipped, lost = self._track(frame)
            s.poses.append(tracked.c2w)
            track_loss, track_ms = tracked.best_loss, 1e3 * tracked.seconds_per_iteration
            track_its = tracked.iterations
            if lost:  # a wrong pose would write wrong geometry into the map: leave it alone
                mapped = MappingResult(float("nan"), float("nan"), 0, 0.0)
            else:
                added = expand(s.field, frame, tracked.c2w, self.expansion, s.generator,
                               self.init)  # fmt: skip
                mapped = map_frame(
                    s.field, s.decoder, frame, tracked.c2w, self.keyframes(), self.mapping,
                    cfg.mapping.iterations, s.scene_radius, s.generator,
                    self.sequence.ignore_index, self._hook("mapping"), self.budget,
                )  # fmt: skip
        skipped += mapped.skipped_steps
        if skipped:
            logger.warning("frame %d: %d optimisation steps had a non-finite loss or gradient "
                           "and were not taken", i, skipped)  # fmt: skip
        if mapped.rolled_back:
            logger.warning("frame %d: mapping left non-finite values in the map; the map was "
                           "restored to its state before this frame's mapping", i)  # fmt: skip
        if i % cfg.mapping.keyframe_every == 0 and not lost:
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
            skipped_steps=skipped,
            over_capacity=self.budget.overflows - overflows,
            lost=lost,
            rolled_back=mapped.rolled_back,
            tracking_iterations=track_its,
        )
        s.logs.append(log)
        s.next_frame = i + 1
        return log

    def _reference_loss(self) -> float | None:
        """Median best tracking loss of the last good frames, or None with fewer than two.

        Zero losses (nothing observed) are left out: any loss would be "lost" against them.
        """
        s, n = self.state, self.cfg.tracking.lost_history
        good = [log.tracking_loss for log in s.logs if log.index > 0 and not log.lost
                and math.isfinite(log.tracking_loss) and log.tracking_loss > 0]  # fmt: skip
        good = good[-n:]
        return float(np.median(good)) if len(good) >= min(2, n) else None

    def _is_lost(self, loss: float, reference: float | None) -> bool:
        ratio = self.cfg.tracking.lost_loss_ratio
        if ratio <= 0 or reference is None:
            return False
        return not loss <= ratio * reference  # a NaN or infinite loss is lost too

    def _track(self, frame: FrameTensors) -> tuple[TrackingResult, int, bool]:
        """Tracks frame; a lost track is tracked again from the last good pose.

        Returns (the result with the lower loss, steps skipped, whether still lost).
        """
        s, cfg, i = self.state, self.cfg, frame.index
        if cfg.tracking.use_gt_poses:
            return self._known_pose(frame), 0, False
        prev2 = s.poses[i - 2] if i >= 2 and cfg.tracking.constant_velocity else None
        guess = predict_constant_velocity(s.poses[i - 1], prev2)
        ignore = self.sequence.ignore_index
        hook = self._hook("tracking")
        tracked = track_frame(s.field, s.decoder, frame, guess, self.track, ignore, hook,
                              self.budget)  # fmt: skip
        skipped = tracked.skipped_steps
        reference = self._reference_loss()
        if not self._is_lost(tracked.best_loss, reference):
            return tracked, skipped, False
        good = max(j for j in range(i) if j not in s.lost_frames)
        logger.warning("frame %d: track lost (tracking loss %.4g, %.1fx the recent median %.4g); "
                       "tracking again from the pose of frame %d", i, tracked.best_loss,
                       tracked.best_loss / reference, reference, good)  # fmt: skip
        retry = track_frame(s.field, s.decoder, frame, s.poses[good], self.track, ignore, hook,
                            self.budget)  # fmt: skip
        skipped += retry.skipped_steps
        best = retry if retry.best_loss < tracked.best_loss else tracked
        lost = self._is_lost(best.best_loss, reference)
        streak = next((k for k in range(i) if i - 1 - k not in s.lost_frames), i)
        if lost and streak >= cfg.tracking.lost_history:
            # So many frames in a row: the scene has changed rather than the track failed.
            # Map again (with the best pose found) so that the map cannot freeze.
            logger.warning("frame %d: still lost (loss %.4g) after %d lost frames in a row; "
                           "mapping it anyway with the pose of lowest loss", i, best.best_loss,
                           streak)  # fmt: skip
            lost = False
        elif lost:
            s.lost_frames.append(i)
            logger.warning("frame %d: still lost (loss %.4g); keeping the pose of lowest loss and "
                           "not mapping this frame", i, best.best_loss)  # fmt: skip
        else:
            logger.info("frame %d: track recovered (loss %.4g)", i, best.best_loss)
        return best, skipped, lost

    @functools.cached_property
    def _first_gt_pose(self) -> torch.Tensor | None:
        pose = self.sequence[0].pose_c2w
        return None if pose is None else torch.as_tensor(pose, dtype=torch.float64)

    def _known_pose(self, frame: FrameTensors) -> TrackingResult:
        """tracking.use_gt_poses: the frame's ground-truth pose in the run's world, where
        frame 0 is at the identity."""
        if frame.gt_c2w is None:
            raise _missing_gt_pose(self.sequence.frame_name(frame.index))
        c2w = torch.linalg.solve(self._first_gt_pose, frame.gt_c2w.to(torch.float64).cpu())
        return TrackingResult(c2w, float("nan"), float("nan"), 0.0)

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
            "lost_frames": list(s.lost_frames),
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
        s.lost_frames = [int(j) for j in d.get("lost_frames", [])]
        s.generator.set_state(d["generator"])
        torch.set_rng_state(d["torch_rng"])
        self._keyframe_cache.clear()
