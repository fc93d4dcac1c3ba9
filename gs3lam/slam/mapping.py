"""Mapping (paper §3.3): expansion of the SG-Field where the map does not yet
explain the frame, then joint optimisation with RSKM or LCKM keyframes, the
mapping loss (Eq. 18) with DSR (Eq. 12), and pruning."""

from __future__ import annotations

import dataclasses
import logging
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass

import torch

from gs3lam.slam.budget import IntersectionBudget
from gs3lam.slam.field import (
    PAPER_INIT,
    InitSettings,
    SGField,
    gaussians_from_pixels,
    make_optimizer,
)
from gs3lam.slam.finite import all_finite, fused_step_if_finite
from gs3lam.slam.frame import FrameTensors
from gs3lam.slam.graphs import GraphedLoop, capturable
from gs3lam.slam.keyframes import Keyframe, covisible_keyframes, lckm_choice, rskm_choice
from gs3lam.slam.losses import (
    SsimTarget,
    cross_entropy_scale,
    depth_adaptive_scale_regularization,
    semantic_targets,
    ssim_to,
)
from gs3lam.slam.pose import invert_rigid
from gs3lam.slam.render import RenderLoss, SemanticDecoder, render_field

logger = logging.getLogger(__name__)


@dataclass(frozen=True)
class ExpansionSettings:
    enabled: bool  # False: the map never grows after frame 0
    use_unobserved_mask: bool  # False: the "w/o M_unobs" ablation (random valid pixels)
    tau_unobs: float
    depth_error_factor: float  # "geometry in front" when error > factor x median
    random_fraction: float  # share of valid pixels expanded without M_unobs
    max_gaussians: int = 0  # the map never grows beyond this many Gaussians (0 = no cap)


@dataclass(frozen=True)
class MappingSettings:
    iterations: int
    lrs: dict[str, float]  # per SG-Field parameter and "decoder"
    weight_color: float
    ssim_weight: float  # lambda of Eq. 15
    ssim_window: int
    ssim_sigma: float
    weight_depth: float
    weight_semantic: float
    dsr: bool
    dsr_weight_big: float
    dsr_weight_small: float
    dsr_band_sigmas: float
    keyframe_strategy: str  # "rskm" or "lckm"
    t_opt: int
    lckm_window: int
    lckm_sample_pixels: int
    prune_at: Sequence[int]  # mapping iterations at which to prune
    prune_opacity: float
    prune_big_scale: float  # x scene radius
    prune_small_scale: float  # x scene radius
    normalize_ce: bool = True  # divide the cross-entropy by ln K
    # Replay the iterations between two prunings, once every view has a capacity, as one
    # CUDA graph (graphs.py); needs sync-free renders (an IntersectionBudget), else ignored.
    cuda_graph: bool = False


@dataclass(frozen=True)
class MappingResult:
    first_loss: float
    last_loss: float
    pruned: int
    seconds_per_iteration: float
    # Steps with a non-finite loss or gradient, not taken (map and Adam state unchanged).
    skipped_steps: int = 0
    # True when the map had non-finite values after the frame and was restored as it was
    # before the frame's mapping.
    rolled_back: bool = False


def unobserved_mask(
    render_alpha: torch.Tensor,
    render_depth: torch.Tensor,
    depth: torch.Tensor,
    tau_unobs: float,
    depth_error_factor: float,
) -> torch.Tensor:
    """M_unobs (Eq. 11) restricted to valid depth: thin map, or geometry in front of the map.

    (The authors' code omits the valid-depth test and creates Gaussians at the
    camera centre in depth holes.)
    """
    valid = depth > 0
    err = (render_depth - depth).abs()
    median = err[valid].median() if valid.any() else err.new_zeros(())
    in_front = (render_depth > depth) & (err > depth_error_factor * median)
    return valid & ((render_alpha < tau_unobs) | in_front)


def expand(
    field: SGField,
    frame: FrameTensors,
    c2w: torch.Tensor,
    s: ExpansionSettings,
    generator: torch.Generator,
    init: InitSettings = PAPER_INIT,
) -> int:
    """Adds one Gaussian per valid pixel of M_unobs at the tracked pose; returns the count."""
    if not s.enabled:
        return 0
    if s.use_unobserved_mask:
        viewmat = invert_rigid(c2w).to(torch.float32).to(field.device)
        with torch.no_grad():
            r = render_field(field, viewmat, frame.K, frame.width, frame.height, semantics=False)
            mask = unobserved_mask(r.alpha, r.depth, frame.depth, s.tau_unobs, s.depth_error_factor)
    else:  # the paper's ablation: expand a random sample of the frame's pixels
        draw = torch.rand(frame.depth.shape, generator=generator).to(frame.depth.device)
        mask = (frame.depth > 0) & (draw < s.random_fraction)
    mask = cap_mask(mask, field.num_gaussians, s.max_gaussians, frame.index)
    if not mask.any():
        return 0
    new = gaussians_from_pixels(
        frame.rgb, frame.depth, mask, frame.K, c2w.to(torch.float32).to(field.device),
        field.params["features"].shape[1], field.isotropic, generator, init,
    )  # fmt: skip
    field.append(new)
    return int(mask.sum())


def cap_mask(mask: torch.Tensor, current: int, cap: int, frame_index: int) -> torch.Tensor:
    """mask with at most cap - current True pixels, evenly spread over the image's True pixels.

    Logs a warning when the cap cuts the mask. No random draw: the run's generators advance
    the same way whether or not the cap is hit.
    """
    wanted = int(mask.sum())
    if cap <= 0 or current + wanted <= cap:
        return mask
    room = max(0, cap - current)
    logger.warning(
        "frame %d: the map holds %d Gaussians and model.max_gaussians is %d: %d of the %d new "
        "Gaussians are added; raise model.max_gaussians (memory allowing) to map all of it",
        frame_index, current, cap, room, wanted,
    )  # fmt: skip
    flat = torch.nonzero(mask.reshape(-1)).squeeze(1)
    keep = torch.zeros_like(mask.reshape(-1))
    if room > 0:
        pick = torch.linspace(0, wanted - 1, room, device=flat.device).round().long()
        keep[flat[pick]] = True
    return keep.reshape(mask.shape)


def prune_mask(field: SGField, s: MappingSettings, scene_radius: float) -> torch.Tensor:
    """[N] bool: False for the near-transparent Gaussians and those far too big or small
    for the scene."""
    with torch.no_grad():
        largest = field.scales().max(dim=1).values
        smallest = field.scales().min(dim=1).values
        keep = field.opacities() >= s.prune_opacity
        keep &= largest <= s.prune_big_scale * scene_radius
        keep &= smallest >= s.prune_small_scale * scene_radius
    return keep


def prune(field: SGField, optimizer, s: MappingSettings, scene_radius: float) -> int:
    """Removes the Gaussians prune_mask rejects; returns how many."""
    return field.keep(prune_mask(field, s, scene_radius), optimizer)


@dataclass(frozen=True)
class FrameConstants:
    """What mapping_loss needs of a frame that stays the same over the iterations."""

    viewmat: torch.Tensor  # [4, 4] float32 on the device: the inverse of c2w
    ssim_target: SsimTarget  # the SSIM statistics of the frame's image
    semantic_targets: torch.Tensor | None  # the labels of the valid-depth pixels (losses)


def frame_constants(
    frame: FrameTensors,
    c2w: torch.Tensor,
    s: MappingSettings,
    device: torch.device,
    ignore_index: int | None,
) -> FrameConstants:
    """Computed once per frame and mapping call (map_frame keeps them per keyframe)."""
    viewmat = invert_rigid(c2w).to(torch.float32).to(device)
    targets = None
    if frame.labels is not None:
        targets = semantic_targets(frame.labels, frame.valid_depth, ignore_index)
    return FrameConstants(viewmat, SsimTarget.of(frame.rgb, s.ssim_window, s.ssim_sigma), targets)


class StaticView:
    """A view's tensors in buffers of their own, for iterations replayed as a CUDA graph:
    a replay reads the very memory of its capture, so the view an iteration draws is
    copied in before it (load)."""

    def __init__(self, frame: FrameTensors, constants: FrameConstants):
        clone = {k: getattr(frame, k).clone() for k in ("rgb", "depth", "K")}
        self.frame = dataclasses.replace(frame, index=-1, gt_c2w=None, **clone)
        # FrameTensors computes these once, as functools.cached_property values, which
        # live in the instance's __dict__: here they are buffers that load() overwrites.
        vars(self.frame).update(valid_depth=frame.valid_depth.clone(),
                                valid_count=frame.valid_count.clone())  # fmt: skip
        targets = constants.semantic_targets
        self.constants = FrameConstants(constants.viewmat.clone(), constants.ssim_target.cloned(),
                                        None if targets is None else targets.clone())  # fmt: skip
        self.loaded: int | None = None  # the choice whose tensors the buffers hold

    def holds(self, frame: FrameTensors, constants: FrameConstants) -> bool:
        """Whether a view fits the buffers (same image size, labels or not)."""
        return [t.shape for t in _view_tensors(frame, constants)] == [
            t.shape for t in _view_tensors(self.frame, self.constants)]  # fmt: skip

    def load(self, choice: int, frame: FrameTensors, constants: FrameConstants) -> None:
        if choice != self.loaded:
            torch._foreach_copy_(_view_tensors(self.frame, self.constants),
                                 _view_tensors(frame, constants))  # fmt: skip
            self.loaded = choice


def _view_tensors(frame: FrameTensors, constants: FrameConstants) -> list[torch.Tensor]:
    """What mapping_loss reads of a view, given its constants."""
    extra = [] if constants.semantic_targets is None else [constants.semantic_targets]
    return [frame.rgb, frame.depth, frame.K, frame.valid_depth, frame.valid_count,
            constants.viewmat, *constants.ssim_target.statistics(), *extra]  # fmt: skip


def mapping_loss(
    field: SGField,
    decoder: SemanticDecoder | None,
    frame: FrameTensors,
    c2w: torch.Tensor,
    s: MappingSettings,
    ignore_index: int | None,
    constants: FrameConstants | None = None,
    max_intersections: int | None = None,
    in_play: torch.Tensor | None = None,
) -> RenderLoss:
    """The loss, with its render's intersection count and status (a failed render is NaN,
    and so is this loss: its terms are masked by the frame's valid depth, not the render).

    constants: frame_constants(frame, c2w, ...), when the caller keeps them across
    iterations. in_play: [N] 1 or 0, 0 for the Gaussians a pruning has set aside (map_frame
    removes them at the end of the frame): not rendered, not regularised, no gradient."""
    semantics = decoder is not None and frame.labels is not None and s.weight_semantic > 0
    if constants is None:
        constants = frame_constants(frame, c2w, s, field.device, ignore_index)
    inputs = field.render_inputs()
    if in_play is not None:  # opacity 0: culled by the projection
        inputs["opacities"] = inputs["opacities"] * in_play
    r = render_field(field, constants.viewmat, frame.K, frame.width, frame.height,
                     semantics=semantics, inputs=inputs,
                     max_intersections=max_intersections)  # fmt: skip
    # The per-pixel terms (the L1 of colour, its 1 - lambda share, the L1 of depth and the
    # cross-entropy) are added per pixel and summed once: one reduction, one backward.
    color_l1 = (r.color - frame.rgb).abs().mean(-1)
    per_pixel = torch.add(s.weight_color * (1 - s.ssim_weight) * color_l1,
                          (r.depth - frame.depth).abs(), alpha=s.weight_depth)  # fmt: skip
    if semantics:
        ce = decoder.cross_entropy(r.features, constants.semantic_targets)  # 0 off the targets
        weight = s.weight_semantic * cross_entropy_scale(decoder.num_classes, s.normalize_ce)
        per_pixel = torch.add(per_pixel, ce, alpha=weight)
    loss = torch.where(frame.valid_depth, per_pixel, 0.0).sum() / frame.valid_count
    dssim = 1 - ssim_to(r.color, constants.ssim_target)
    loss = torch.add(loss, dssim, alpha=s.weight_color * s.ssim_weight)
    if s.dsr:
        loss = loss + depth_adaptive_scale_regularization(
            inputs["scales"], s.dsr_weight_big, s.dsr_weight_small, s.dsr_band_sigmas, in_play
        )
    return RenderLoss(loss, r.intersections, r.status)


def map_frame(
    field: SGField,
    decoder: SemanticDecoder | None,
    current: FrameTensors,
    current_c2w: torch.Tensor,
    keyframes: list[Keyframe],
    s: MappingSettings,
    iterations: int,
    scene_radius: float,
    generator: torch.Generator,
    ignore_index: int | None = None,
    on_iteration: Callable[[], None] | None = None,
    budget: IntersectionBudget | None = None,
) -> MappingResult:
    """`iterations` Adam steps on the SG-Field (and decoder) with the frame choice of s.

    on_iteration: called at every iteration boundary (iterations + 1 calls), as in tracking.
    budget: the renders' intersection capacities (budget.py). The current frame, whose
    view the expansion has just changed, is counted afresh by its first render; a render
    that needed more than its capacity renders NaN, and its step is skipped.
    """
    extra = {"decoder": decoder} if decoder is not None else {}
    optimizer = make_optimizer(field, s.lrs, extra)
    window = []
    if s.keyframe_strategy == "lckm":
        window = covisible_keyframes(
            current, current_c2w, keyframes, s.lckm_window, generator, s.lckm_sample_pixels
        )
    pruned, first, last = 0, float("nan"), float("nan")
    prepared: dict[int, FrameConstants] = {}  # per choice (-1: current)
    capacities: dict[int, int | None] = {}  # per view (frame index), for this call
    peaks: dict[int, torch.Tensor] = {}  # per view: the most intersections with them
    skipped = torch.zeros((), dtype=torch.int64, device=field.device)
    # Restored if, despite the per-step checks, the map ends the frame non-finite.
    snapshot = _snapshot(field, decoder)

    # From the first graphed step: 1 for the Gaussians in play, 0 for those a pruning has
    # set aside, updated in place, so that a pruning does not change the parameter tensors
    # (which would need a new capture, the device idle while the host records it); the
    # Gaussians set aside are removed at the end of the frame.
    in_play: torch.Tensor | None = None

    def step(frame: FrameTensors, c2w, constants: FrameConstants, capacity: int | None):
        loss, count, _ = mapping_loss(field, decoder, frame, c2w, s, ignore_index, constants,
                                      capacity, in_play)  # fmt: skip
        optimizer.zero_grad(set_to_none=True)
        loss.backward()
        value = loss.detach()  # kept on the device: reading it would make every step wait
        skipped.add_(fused_step_if_finite(optimizer, value))  # int64 += bool
        return value, count

    # Graphed steps render every view with one capacity, the largest of the views', and
    # read and write only fixed tensors: the view in `static`, the loss and the count.
    graphed = s.cuda_graph and budget is not None and budget.enabled
    drawn = window if s.keyframe_strategy == "lckm" else range(len(keyframes))
    graph_views = [current, *(keyframes[i].frame for i in drawn)] if graphed else []
    shared_capacity: int | None = None
    plain_views: set[int] = set()
    static: StaticView | None = None
    loop: GraphedLoop | None = None  # made at the first graphed step, with in_play
    graphed_loss = torch.zeros((), device=field.device)
    graphed_count = torch.zeros((), dtype=torch.int64, device=field.device)

    def graphed_step() -> None:
        value, count = step(static.frame, current_c2w, static.constants, shared_capacity)
        graphed_loss.copy_(value)
        graphed_count.copy_(count)

    start = time.perf_counter()
    for it in range(iterations):
        if on_iteration is not None:
            on_iteration()
        if it in s.prune_at:
            if in_play is not None:  # graphed steps have begun: set aside, the graph kept
                in_play.mul_(prune_mask(field, s, scene_radius))
            else:
                pruned += prune(field, optimizer, s, scene_radius)
        if s.keyframe_strategy == "rskm":
            choice = rskm_choice(it, s.t_opt, len(keyframes), generator)
        else:
            choice = lckm_choice(window, generator)
        frame, c2w = (current, current_c2w) if choice < 0 else (
            keyframes[choice].frame, keyframes[choice].c2w)  # fmt: skip
        if choice not in prepared:  # what stays the same for a frame, over the iterations
            prepared[choice] = frame_constants(frame, c2w, s, field.device, ignore_index)
        view = frame.index
        if budget is not None and view not in capacities:
            capacities[view] = None if choice < 0 else budget.capacity(view)
        if graphed and shared_capacity is None:
            shared_capacity = _shared_capacity(graph_views, capacities, budget)
            if shared_capacity is not None:  # the current frame has been rendered: its size
                static = StaticView(current, prepared[-1])
                # Views rendered already with a capacity of their own keep it, and their
                # plain steps, so that budget.settle judges each peak by its capacity.
                plain_views = set(peaks)
                for v in graph_views:
                    if v.index not in plain_views:
                        capacities[v.index] = shared_capacity
        capacity = capacities.get(view)
        if (shared_capacity is not None and view not in plain_views
                and static.holds(frame, prepared[choice])):  # fmt: skip
            if loop is None:  # step 0 ran eagerly (the current view's count): Adam has
                # its moments, and the first graphed step can be the capture
                in_play = torch.ones_like(field.params["opacity_logits"].detach())
                loop = GraphedLoop(graphed_step, field.device, True, warmup=0,
                                   on_capture=lambda: capturable(optimizer))  # fmt: skip
            static.load(choice, frame, prepared[choice])
            loop()
            value, count = graphed_loss, graphed_count
        else:
            value, count = step(frame, c2w, prepared[choice], capacity)
        if budget is not None:
            if capacity is None:  # counted on the host: the next renders get room
                budget.observe(view, count, latest=choice < 0)
                capacities[view] = budget.capacity(view)
            else:  # its running maximum on the device, as tracking keeps it
                if view not in peaks:
                    peaks[view] = torch.zeros((), dtype=torch.int64, device=field.device)
                peaks[view].clamp_(min=count)
        last = value
        first = value.clone() if it == 0 else first
    if on_iteration is not None:
        on_iteration()
    optimizer.zero_grad(set_to_none=True)  # leave no gradients on the map
    if in_play is not None:  # the Gaussians set aside go now (the optimizer goes too)
        pruned += field.keep(in_play > 0)
    skipped_steps = 0
    if iterations > 0:  # the frame's host read (with the removal's above), and the peaks
        views = list(peaks)
        scalars = [first, last, skipped.to(first.dtype), *(peaks[v] for v in views)]
        host = torch.stack([x.to(first.device, torch.float64) for x in scalars]).tolist()
        first, last, skipped_steps = host[:3]
        for view, peak in zip(views, host[3:]):
            if budget.settle(view, int(peak), capacities[view], latest=False):
                logger.info("mapping: renders of frame %d needed up to %d intersections, more "
                            "than their %d: those steps were skipped", view, int(peak),
                            capacities[view])  # fmt: skip
    rolled_back = not _map_finite(field, decoder)
    if rolled_back:
        _restore(field, decoder, snapshot)
    elapsed = time.perf_counter() - start
    return MappingResult(first, last, pruned, elapsed / max(1, iterations), int(skipped_steps),
                         rolled_back)  # fmt: skip


def _shared_capacity(views: list[FrameTensors], capacities: dict[int, int | None],
                     budget: IntersectionBudget) -> int | None:  # fmt: skip
    """The capacity of graphed steps: the largest of the views' (views[0] the current
    frame, whose capacity comes from its first render of the call, as its view changed
    with the expansion; a keyframe's from the budget), or None while one has none."""
    caps = [capacities.get(views[0].index), *(budget.capacity(v.index) for v in views[1:])]
    return None if any(c is None for c in caps) else max(caps)


def _map_finite(field: SGField, decoder: SemanticDecoder | None) -> bool:
    tensors = list(field.params.values())
    if decoder is not None:
        tensors += list(decoder.parameters())
    return all_finite(tensors)


def _snapshot(field: SGField, decoder: SemanticDecoder | None) -> tuple[dict, dict | None]:
    params = {k: v.detach().clone() for k, v in field.params.items()}
    dec = None if decoder is None else {k: v.clone() for k, v in decoder.state_dict().items()}
    return params, dec


def _restore(field: SGField, decoder: SemanticDecoder | None, snapshot) -> None:
    params, dec = snapshot
    field.set_params(params)
    if decoder is not None and dec is not None:
        decoder.load_state_dict(dec)
