"""Frame-to-model tracking (paper §3.4, Eq. 20-21): the camera pose of a new frame
is optimised against the frozen SG-Field through the rasterizer's pose gradient."""

from __future__ import annotations

import logging
import time
from collections.abc import Callable
from dataclasses import dataclass

import torch

from gs3lam.slam.budget import IntersectionBudget
from gs3lam.slam.field import SGField
from gs3lam.slam.finite import fused_step_if_finite
from gs3lam.slam.frame import FrameTensors
from gs3lam.slam.graphs import GraphedLoop, capturable
from gs3lam.slam.losses import cross_entropy_scale, semantic_targets
from gs3lam.slam.pose import invert_rigid, pose_matrix, rotmat_to_quat
from gs3lam.slam.render import RenderLoss, SemanticDecoder, render_field

logger = logging.getLogger(__name__)


@dataclass(frozen=True)
class TrackingSettings:
    iterations: int
    lr_rotation: float
    lr_translation: float
    weight_color: float
    weight_depth: float
    weight_semantic: float
    tau_obs: float  # alpha above which a pixel counts as observed (M_obs)
    depth_outlier_factor: float  # depth errors above this x median are left out
    use_observed_mask: bool  # False: the "w/o M_obs" ablation (all valid-depth pixels)
    keep_best_pose: bool  # False: keep the last iterate instead of the lowest-loss one
    normalize_ce: bool = True  # divide the cross-entropy by ln K
    # Early stop: after every stop_window iterations, stop once the best loss fell by less
    # than stop_tolerance (a fraction) since the last check; 0 = run all iterations.
    stop_tolerance: float = 0.0
    stop_window: int = 20
    # Replay each frame's iterations, after an eager one, as one CUDA graph (graphs.py);
    # needs sync-free renders (an IntersectionBudget), else ignored.
    cuda_graph: bool = False


@dataclass(frozen=True)
class TrackingResult:
    c2w: torch.Tensor  # [4, 4] the pose with the lowest loss
    best_loss: float
    first_loss: float
    seconds_per_iteration: float
    # Steps with a non-finite loss, gradient or update, not taken (the pose rolled back).
    skipped_steps: int = 0
    iterations: int = 0  # iterations run (fewer than asked after an early stop)


def observed_mask(
    render_alpha: torch.Tensor,
    render_depth: torch.Tensor,
    depth: torch.Tensor,
    tau_obs: float,
    outlier_factor: float,
    use_alpha: bool = True,
    depth_error: torch.Tensor | None = None,
    valid: torch.Tensor | None = None,
) -> torch.Tensor:
    """M_obs (Eq. 21): valid depth, alpha > tau_obs, depth error < factor x median error.

    depth_error: |render_depth - depth|, and valid: depth > 0, when the caller has them.
    """
    mask = depth > 0 if valid is None else valid
    if use_alpha:
        mask = mask & (render_alpha > tau_obs)
    err = (render_depth - depth).abs() if depth_error is None else depth_error
    return mask & (err <= outlier_factor * masked_median(err, mask))


def masked_median(values: torch.Tensor, mask: torch.Tensor) -> torch.Tensor:
    """The lower median of values[mask] (nanmedian's), 0-dim, without a host read: CUDA's
    nanmedian reads its count on the host, which would make every tracking iteration
    wait for the GPU (and could not be captured in a CUDA graph), so there a sort finds
    it; on the CPU nanmedian's selection, 3.6x faster than the sort at 160x120. An empty
    mask gives +inf, which leaves M_obs empty; a NaN value counts as +inf."""
    if values.device.type == "cpu":
        return selected_masked_median(values, mask)
    return sorted_masked_median(values, mask)


_INF = float("inf")


def _nan_as_inf(values: torch.Tensor) -> torch.Tensor:
    """NaN made +inf, infinities kept (nan_to_num would make them the largest floats)."""
    return values.nan_to_num(nan=_INF, posinf=_INF, neginf=-_INF)


def selected_masked_median(values: torch.Tensor, mask: torch.Tensor) -> torch.Tensor:
    """masked_median by nanmedian's selection, the values off the mask made NaN."""
    median = torch.where(mask, _nan_as_inf(values), float("nan")).nanmedian()
    return _nan_as_inf(median)


def sorted_masked_median(values: torch.Tensor, mask: torch.Tensor) -> torch.Tensor:
    """masked_median by a sort of the values, those off the mask (and NaNs) made +inf."""
    ordered = torch.where(mask, _nan_as_inf(values), _INF).reshape(-1).sort().values
    lower_middle = (mask.sum() - 1).clamp(min=0).div(2, rounding_mode="floor")
    return ordered.take(lower_middle)


def tracking_loss(
    field: SGField,
    decoder: SemanticDecoder | None,
    frame: FrameTensors,
    viewmat: torch.Tensor,
    s: TrackingSettings,
    ignore_index: int | None,
    inputs: dict[str, torch.Tensor] | None = None,
    labels: torch.Tensor | None = None,
    max_intersections: int | None = None,
) -> RenderLoss:
    """The loss, with its render's intersection count and status.

    inputs: the field's detached render inputs; labels: the frame's semantic targets on
    its valid depth (semantic_targets); both when the caller has them already."""
    semantics = decoder is not None and frame.labels is not None and s.weight_semantic > 0
    r = render_field(field, viewmat, frame.K, frame.width, frame.height, detach_field=True,
                     semantics=semantics, inputs=inputs,
                     max_intersections=max_intersections)  # fmt: skip
    depth_error = (r.depth - frame.depth).abs()
    with torch.no_grad():
        mask = observed_mask(r.alpha, r.depth, frame.depth, s.tau_obs, s.depth_outlier_factor,
                             s.use_observed_mask, depth_error, frame.valid_depth)  # fmt: skip
    color_error = (r.color - frame.rgb).abs().sum(-1)
    per_pixel = torch.add(s.weight_color * color_error, depth_error, alpha=s.weight_depth)
    if semantics:
        if labels is None:
            labels = semantic_targets(frame.labels, frame.valid_depth, ignore_index)
        # Added per pixel and summed with the rest: one reduction, one backward. Its pixels
        # off M_obs are left out by that sum's mask, so the targets need not be masked.
        ce = decoder.cross_entropy(r.features, labels)
        weight = s.weight_semantic * cross_entropy_scale(decoder.num_classes, s.normalize_ce)
        per_pixel = torch.add(per_pixel, ce, alpha=weight)
    # A failed render (status) is NaN, but M_obs is then empty and this sum 0, not NaN:
    # the caller must read the status (track_frame does).
    return RenderLoss(torch.where(mask, per_pixel, 0.0).sum(), r.intersections, r.status)


def track_frame(
    field: SGField,
    decoder: SemanticDecoder | None,
    frame: FrameTensors,
    c2w_init: torch.Tensor,
    s: TrackingSettings,
    ignore_index: int | None = None,
    on_iteration: Callable[[], None] | None = None,
    budget: IntersectionBudget | None = None,
) -> TrackingResult:
    """Adam on the world-to-camera quaternion and translation; keeps the best pose.

    The loop never waits for the GPU: the best pose is kept on the device and
    the losses are read once, at the end (with an early stop, also once every
    stop_window iterations). on_iteration: called at every
    iteration boundary (before the first iteration, between iterations, after
    the last), e.g. by gs3lam-bench to time each iteration.

    budget: the renders' intersection capacities (budget.py), from the last counted
    view until this frame has a count. A frame one of whose renders failed (more
    intersections than its capacity, or an input error it could not raise) is tracked
    again from the start with every render synced, which cannot fail that way.
    """
    capacity = None if budget is None else budget.capacity(frame.index, nearby=True)
    result, peak, capacity, failed = _track(field, decoder, frame, c2w_init, s, ignore_index,
                                            on_iteration, budget, capacity)  # fmt: skip
    if budget is None or peak is None:
        return result
    budget.settle(frame.index, peak, capacity, latest=True)
    if failed:
        logger.info("frame %d: a render failed (%d intersections, room for %d): tracked "
                    "again with every render synced", frame.index, peak, capacity)  # fmt: skip
        result, peak, _, _ = _track(field, decoder, frame, c2w_init, s, ignore_index,
                                    on_iteration, budget, None, synced=True)  # fmt: skip
        budget.settle(frame.index, peak, None, latest=True)
    return result


def _track(
    field: SGField,
    decoder: SemanticDecoder | None,
    frame: FrameTensors,
    c2w_init: torch.Tensor,
    s: TrackingSettings,
    ignore_index: int | None,
    on_iteration: Callable[[], None] | None,
    budget: IntersectionBudget | None,
    capacity: int | None,
    synced: bool = False,
) -> tuple[TrackingResult, int | None, int | None, bool]:
    """track_frame's loop; also returns the most intersections of its renders (None
    when none was made), the capacity they had (None: rendered with the sync) and
    whether one of them failed. synced: every render with the sync (no capacity)."""
    w2c = invert_rigid(c2w_init.to(torch.float64))
    quat = rotmat_to_quat(w2c[:3, :3]).to(torch.float32).to(field.device).requires_grad_(True)
    trans = w2c[:3, 3].to(torch.float32).to(field.device).clone().requires_grad_(True)
    opt = torch.optim.Adam(
        [{"params": [quat], "lr": s.lr_rotation}, {"params": [trans], "lr": s.lr_translation}],
        fused=True,  # one kernel per step, and it can skip a step on the device (found_inf)
    )
    if decoder is not None:
        decoder.requires_grad_(False)
    # The loop's state, updated in place by every iteration, so that an iteration can be
    # replayed as a CUDA graph (graphs.py).
    best_pose = torch.cat([quat, trans]).detach()  # [7]: quaternion, translation
    best_loss = torch.full((), float("inf"), device=field.device)
    first_loss = torch.full((), float("nan"), device=field.device)
    skipped = torch.zeros((), dtype=torch.int64, device=field.device)
    peak = torch.zeros((), dtype=torch.int64, device=field.device)  # most intersections
    failed = torch.zeros((), dtype=torch.int32, device=field.device)  # renders' statuses
    window_start_loss = best_loss.clone()  # inf: the first window always counts as progress
    ran = 0
    start = time.perf_counter()
    try:
        # The map is frozen while tracking: activate it once for all iterations; the
        # frame's semantic targets do not change either.
        inputs = {k: v.detach() for k, v in field.render_inputs().items()}
        labels = None
        if frame.labels is not None:
            labels = semantic_targets(frame.labels, frame.valid_depth, ignore_index)

        def iteration() -> torch.Tensor:
            nonlocal capacity
            viewmat = pose_matrix(quat, trans)
            loss, count, status = tracking_loss(field, decoder, frame, viewmat, s, ignore_index,
                                                inputs, labels, capacity)  # fmt: skip
            if budget is not None:
                if capacity is None:  # counted on the host: the next renders get room
                    budget.observe(frame.index, count)
                    capacity = None if synced else budget.capacity(frame.index)
                else:  # a failed render's loss may be 0 (tracking_loss): remember it
                    failed.bitwise_or_(status)
                peak.clamp_(min=count)  # an int, or a tensor on peak's device
            value = loss.detach()
            with torch.no_grad():
                pose = torch.cat([quat, trans])  # the pose of this loss
                finite = torch.isfinite(value)  # a non-finite loss: nothing to learn from
                improved = finite & (value < best_loss)
                # The last evaluated (finite) iterate when keep_best_pose is off.
                keep = improved if s.keep_best_pose else finite
                torch.where(keep, pose, best_pose, out=best_pose)
                torch.where(improved, value, best_loss, out=best_loss)
            opt.zero_grad(set_to_none=True)
            loss.backward()
            skipped.add_(step_if_finite(opt, quat, trans, value, pose))  # int64 += bool
            return value

        # A graph needs every render sized ahead (a capacity): only with a budget, and not
        # when re-tracking with every render synced (that capture would fail, and a failed
        # capture turns graphs off for the whole process).
        graphed = s.cuda_graph and budget is not None and budget.enabled and not synced
        # One eager call first: it makes the pose optimiser's moments.
        run = GraphedLoop(iteration, field.device, graphed, warmup=1,
                          on_capture=lambda: capturable(opt))  # fmt: skip
        for it in range(s.iterations):
            if on_iteration is not None:
                on_iteration()
            value = run()
            if it == 0:
                first_loss = value
            ran = it + 1
            if s.stop_tolerance > 0 and ran % s.stop_window == 0 and ran < s.iterations:
                # The loop's only host read, once a window: has the best loss still moved?
                if not bool(best_loss < (1.0 - s.stop_tolerance) * window_start_loss):
                    break
                window_start_loss = best_loss.clone()
        if on_iteration is not None:
            on_iteration()
    finally:
        if decoder is not None:
            decoder.requires_grad_(True)
    # The one host read of the frame: the pose (kept on the host, like frame 0's), the
    # losses, the intersection peak and the renders' statuses (float64: exact counts).
    c2w_best = invert_rigid(pose_matrix(best_pose[:4], best_pose[4:]).to(torch.float64))
    scalars = torch.stack([best_loss, first_loss, skipped.to(best_loss.dtype)]).to(torch.float64)
    counts = torch.stack([peak, failed.to(peak.dtype)]).to(torch.float64)
    host = torch.cat([c2w_best.reshape(-1), scalars, counts]).tolist()
    best_value, first_value, skipped_value = host[16:19]
    elapsed = time.perf_counter() - start
    result = TrackingResult(
        c2w=torch.tensor(host[:16], dtype=torch.float64).reshape(4, 4),
        best_loss=best_value,
        first_loss=first_value,
        seconds_per_iteration=elapsed / max(1, ran),
        skipped_steps=int(skipped_value),
        iterations=ran,
    )
    peak_value = None if budget is None or ran == 0 else int(host[19])
    return result, peak_value, capacity, bool(host[20])


def step_if_finite(
    opt: torch.optim.Adam,
    quat: torch.Tensor,
    trans: torch.Tensor,
    loss: torch.Tensor,
    before: torch.Tensor,
) -> torch.Tensor:
    """opt.step() on quat and trans, not taken unless the loss and the gradients are finite
    (fused_step_if_finite), and undone unless the updated pose is; returns a 0-dim bool
    device tensor, True for a step not taken. Decided on the device: the loop never waits.

    before: torch.cat([quat, trans]) before the step, what an undone step restores.
    """
    if quat.grad is None or trans.grad is None:  # no gradient reached the pose
        return torch.ones((), dtype=torch.bool, device=loss.device)
    with torch.no_grad():
        bad_input = fused_step_if_finite(opt, loss)
        after = torch.cat([quat, trans])
        good_update = torch.isfinite(after).all()
        kept = torch.where(good_update, after, before)
        torch._foreach_copy_([quat, trans], list(kept.split([4, 3])))
    return bad_input | good_update.logical_not()
