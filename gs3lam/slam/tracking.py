"""Frame-to-model tracking (paper §3.4, Eq. 14): the camera pose of a new frame
is optimised against the frozen SG-Field through the rasterizer's pose gradient."""

from __future__ import annotations

import math
import time
from dataclasses import dataclass

import torch

from gs3lam.slam.field import SGField
from gs3lam.slam.finite import all_finite
from gs3lam.slam.frame import FrameTensors
from gs3lam.slam.losses import semantic_cross_entropy
from gs3lam.slam.pose import invert_rigid, pose_matrix, rotmat_to_quat
from gs3lam.slam.render import SemanticDecoder, render_field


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


@dataclass(frozen=True)
class TrackingResult:
    c2w: torch.Tensor  # [4, 4] the pose with the lowest loss
    best_loss: float
    first_loss: float
    seconds_per_iteration: float
    # Steps with a non-finite loss, gradient or update, not taken (the pose rolled back).
    skipped_steps: int = 0


def observed_mask(
    render_alpha: torch.Tensor,
    render_depth: torch.Tensor,
    depth: torch.Tensor,
    tau_obs: float,
    outlier_factor: float,
    use_alpha: bool = True,
) -> torch.Tensor:
    """M_obs (Eq. 15): valid depth, alpha > tau_obs, depth error < factor x median error."""
    valid = depth > 0
    mask = valid.clone()
    if use_alpha:
        mask &= render_alpha > tau_obs
    err = (render_depth - depth).abs()
    if mask.any():
        mask &= err <= outlier_factor * err[mask].median()
    return mask


def tracking_loss(
    field: SGField,
    decoder: SemanticDecoder | None,
    frame: FrameTensors,
    viewmat: torch.Tensor,
    s: TrackingSettings,
    ignore_index: int | None,
) -> torch.Tensor:
    semantics = decoder is not None and frame.labels is not None and s.weight_semantic > 0
    r = render_field(field, viewmat, frame.K, frame.width, frame.height, detach_field=True,
                     semantics=semantics)  # fmt: skip
    with torch.no_grad():
        mask = observed_mask(r.alpha, r.depth, frame.depth, s.tau_obs, s.depth_outlier_factor,
                             s.use_observed_mask)  # fmt: skip
    m = mask.to(r.color.dtype)
    loss = s.weight_color * ((r.color - frame.rgb).abs().sum(-1) * m).sum()
    loss = loss + s.weight_depth * ((r.depth - frame.depth).abs() * m).sum()
    if semantics:
        ce = semantic_cross_entropy(
            decoder(r.features), frame.labels, mask, ignore_index, s.normalize_ce
        )
        loss = loss + s.weight_semantic * ce.sum()
    return loss


def track_frame(
    field: SGField,
    decoder: SemanticDecoder | None,
    frame: FrameTensors,
    c2w_init: torch.Tensor,
    s: TrackingSettings,
    ignore_index: int | None = None,
) -> TrackingResult:
    """Adam on the world-to-camera quaternion and translation; keeps the best pose."""
    w2c = invert_rigid(c2w_init.to(torch.float64))
    quat = rotmat_to_quat(w2c[:3, :3]).to(torch.float32).to(field.device).requires_grad_(True)
    trans = w2c[:3, 3].to(torch.float32).to(field.device).clone().requires_grad_(True)
    opt = torch.optim.Adam(
        [{"params": [quat], "lr": s.lr_rotation}, {"params": [trans], "lr": s.lr_translation}]
    )
    if decoder is not None:
        decoder.requires_grad_(False)
    best_loss, first_loss, skipped = float("inf"), float("nan"), 0
    best = (quat.detach().clone(), trans.detach().clone())
    start = time.perf_counter()
    try:
        for it in range(s.iterations):
            viewmat = pose_matrix(quat, trans)
            loss = tracking_loss(field, decoder, frame, viewmat, s, ignore_index)
            value = float(loss.detach())
            if it == 0:
                first_loss = value
            if not math.isfinite(value):  # nothing to learn from: the step is not taken
                skipped += 1
                continue
            if value < best_loss or not s.keep_best_pose:  # else the last evaluated iterate
                best = (quat.detach().clone(), trans.detach().clone())
            best_loss = min(best_loss, value)
            opt.zero_grad(set_to_none=True)
            loss.backward()
            before = (quat.detach().clone(), trans.detach().clone())
            ok = quat.grad is not None and trans.grad is not None
            ok = ok and all_finite((quat.grad, trans.grad))
            if ok:
                opt.step()
                ok = all_finite((quat, trans))
            if not ok:  # a non-finite gradient or update: roll the step back
                skipped += 1
                with torch.no_grad():
                    quat.copy_(before[0])
                    trans.copy_(before[1])
    finally:
        if decoder is not None:
            decoder.requires_grad_(True)
    elapsed = time.perf_counter() - start
    w2c_best = pose_matrix(best[0], best[1]).detach().to(torch.float64)
    return TrackingResult(
        c2w=invert_rigid(w2c_best),
        best_loss=best_loss,
        first_loss=first_loss,
        seconds_per_iteration=elapsed / max(1, s.iterations),
        skipped_steps=skipped,
    )
