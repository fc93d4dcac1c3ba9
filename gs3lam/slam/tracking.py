"""Frame-to-model tracking (paper §3.4, Eq. 14): the camera pose of a new frame
is optimised against the frozen SG-Field through the rasterizer's pose gradient."""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass

import torch

from gs3lam.slam.field import SGField
from gs3lam.slam.finite import finite_flag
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
    # The median over the mask without a host sync; an empty mask gives NaN,
    # which keeps it empty.
    median = torch.where(mask, err, torch.full_like(err, float("nan"))).nanmedian()
    return mask & (err <= outlier_factor * median)


def tracking_loss(
    field: SGField,
    decoder: SemanticDecoder | None,
    frame: FrameTensors,
    viewmat: torch.Tensor,
    s: TrackingSettings,
    ignore_index: int | None,
    inputs: dict[str, torch.Tensor] | None = None,
) -> torch.Tensor:
    """inputs: the field's detached render inputs, when the caller has them already."""
    semantics = decoder is not None and frame.labels is not None and s.weight_semantic > 0
    r = render_field(field, viewmat, frame.K, frame.width, frame.height, detach_field=True,
                     semantics=semantics, inputs=inputs)  # fmt: skip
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
    on_iteration: Callable[[], None] | None = None,
) -> TrackingResult:
    """Adam on the world-to-camera quaternion and translation; keeps the best pose.

    The loop never waits for the GPU: the best pose is kept on the device and
    the losses are read once, at the end. on_iteration: called at every
    iteration boundary (before the first iteration, between iterations, after
    the last), e.g. by gs3lam-bench to time each iteration.
    """
    w2c = invert_rigid(c2w_init.to(torch.float64))
    quat = rotmat_to_quat(w2c[:3, :3]).to(torch.float32).to(field.device).requires_grad_(True)
    trans = w2c[:3, 3].to(torch.float32).to(field.device).clone().requires_grad_(True)
    opt = torch.optim.Adam(
        [{"params": [quat], "lr": s.lr_rotation}, {"params": [trans], "lr": s.lr_translation}],
        fused=quat.is_cuda,
    )
    if decoder is not None:
        decoder.requires_grad_(False)
    best_q, best_t = quat.detach().clone(), trans.detach().clone()
    best_loss = torch.full((), float("inf"), device=field.device)
    first_loss = torch.full((), float("nan"), device=field.device)
    skipped = torch.zeros((), dtype=torch.int64, device=field.device)
    start = time.perf_counter()
    try:
        # The map is frozen while tracking: activate it once for all iterations.
        inputs = {k: v.detach() for k, v in field.render_inputs().items()}
        for it in range(s.iterations):
            if on_iteration is not None:
                on_iteration()
            viewmat = pose_matrix(quat, trans)
            loss = tracking_loss(field, decoder, frame, viewmat, s, ignore_index, inputs)
            value = loss.detach()
            if it == 0:
                first_loss = value.clone()
            finite = torch.isfinite(value)  # a non-finite loss: nothing to learn from
            # The last evaluated (finite) iterate when keep_best_pose is off.
            better = finite & (value < best_loss) if s.keep_best_pose else finite
            best_q = torch.where(better, quat.detach(), best_q)
            best_t = torch.where(better, trans.detach(), best_t)
            best_loss = torch.where(finite, torch.minimum(best_loss, value), best_loss)
            opt.zero_grad(set_to_none=True)
            loss.backward()
            skipped += step_if_finite(opt, (quat, trans), finite)
        if on_iteration is not None:
            on_iteration()
    finally:
        if decoder is not None:
            decoder.requires_grad_(True)
    # The one host read of the frame: the pose (kept on the host, like frame 0's) and the losses.
    c2w_best = invert_rigid(pose_matrix(best_q, best_t).detach().to(torch.float64))
    scalars = torch.stack([best_loss, first_loss, skipped.to(best_loss.dtype)]).to(torch.float64)
    host = torch.cat([c2w_best.reshape(-1), scalars]).tolist()
    best_value, first_value, skipped_value = host[16:]
    elapsed = time.perf_counter() - start
    return TrackingResult(
        c2w=torch.tensor(host[:16], dtype=torch.float64).reshape(4, 4),
        best_loss=best_value,
        first_loss=first_value,
        seconds_per_iteration=elapsed / max(1, s.iterations),
        skipped_steps=int(skipped_value),
    )


def step_if_finite(
    opt: torch.optim.Optimizer, params: tuple[torch.Tensor, ...], finite_loss: torch.Tensor
) -> torch.Tensor:
    """opt.step(), undone unless the loss, the gradients and the updated parameters are all
    finite; returns 1 (a device tensor) for a step not taken, else 0.

    Decided on the device, so the loop never waits for it: the pose parameters and their
    Adam moments are a few numbers, so keeping a copy to restore costs next to nothing.
    Only Adam's step counter still advances on a step not taken.
    """
    before = [_adam_tensors(opt, p) for p in params]
    saved = [{k: v.clone() for k, v in tensors.items()} for tensors in before]
    opt.step()
    with torch.no_grad():
        grads = [p.grad for p in params if p.grad is not None]
        if len(grads) == len(params):
            ok = finite_loss & finite_flag([*grads, *params])
        else:  # no gradient reached a parameter: nothing to step with
            ok = torch.zeros_like(finite_loss)
        for p, kept in zip(params, saved):
            for key, now in _adam_tensors(opt, p).items():
                # A moment the step created (the first step) is restored to zero.
                old = kept[key] if key in kept else torch.zeros_like(now)
                now.copy_(torch.where(ok, now, old))
    return (~ok).to(torch.int64)


def _adam_tensors(opt: torch.optim.Optimizer, p: torch.Tensor) -> dict[str, torch.Tensor]:
    """The parameter and its Adam moments (not the step counter, a host number)."""
    state = opt.state.get(p, {})
    moments = {k: state[k] for k in ("exp_avg", "exp_avg_sq") if k in state}
    return {"param": p.detach(), **moments}
