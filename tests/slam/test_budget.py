"""Sync-free renders of the SLAM loops (run.sync_free_renders, slam/budget.py): every
render after a view's first is given its last count x margin as its intersection
capacity. The CPU follows the same capacity semantics as CUDA (a render over its capacity
is NaN), so these tests run the whole logic on the CPU: the same results as renders
without capacities, and a render over its capacity redone (tracking) or its step skipped
(mapping)."""

from __future__ import annotations

import dataclasses

import pytest
import torch

from gs3lam.datasets.demo import DemoScene
from gs3lam.slam import tracking
from gs3lam.slam.budget import MIN_ROOM, IntersectionBudget
from gs3lam.slam.field import SGField
from gs3lam.slam.keyframes import Keyframe
from gs3lam.slam.mapping import map_frame
from gs3lam.slam.render import RenderLoss, SemanticDecoder
from gs3lam.slam.settings import mapping_settings, tracking_settings
from gs3lam.slam.system import Slam
from gs3lam.slam.tracking import track_frame

from .helpers import (
    CPU,
    assert_same_poses_and_map,
    demo_config,
    demo_scene,
    finished_demo_run,
    frame_tensors,
    mapped_demo_frame,
    perturb_pose,
)


def test_budget_capacities():
    b = IntersectionBudget(True, margin=1.5)
    assert b.capacity(3) is None  # never counted: render with the sync
    assert b.observe(3, 10_000)
    assert b.capacity(3) == 15_000
    assert b.capacity(4) is None and b.capacity(4, nearby=True) == 15_000
    assert not b.settle(4, 12_000, 15_000, latest=True)
    assert b.capacity(4) == 18_000 and b.overflows == 0
    assert b.settle(4, 20_000, 18_000, latest=True) and b.overflows == 1
    assert b.capacity(4) == 30_000
    assert b.capacity(5, nearby=True) == 30_000  # the newest view's
    b.settle(1, 100_000, None, latest=False)  # a keyframe's: not what a next frame takes
    assert b.capacity(5, nearby=True) == 30_000 and b.capacity(1) == 150_000
    b.observe(6, 0)
    assert b.capacity(6) == MIN_ROOM  # room even after none
    off = IntersectionBudget(False)
    off.observe(3, 10)
    assert off.capacity(3) is None
    with pytest.raises(ValueError, match="margin"):
        IntersectionBudget(True, margin=0.9)


@pytest.fixture(scope="module")
def mapped():
    return mapped_demo_frame(60)


def track(mapped, budget=None):
    field, decoder, frame, cfg, ignore, _ = mapped
    s = dataclasses.replace(tracking_settings(cfg), iterations=10)
    start = perturb_pose(frame.gt_c2w, 0.01, 0.5, 0)
    return track_frame(field, decoder, frame, start, s, ignore, budget=budget)


def capacities_seen(monkeypatch) -> list:
    """Records the max_intersections of every tracking render."""
    seen = []
    real = tracking.tracking_loss

    def spy(*args, **kwargs):
        seen.append(args[8] if len(args) > 8 else kwargs.get("max_intersections"))
        return real(*args, **kwargs)

    monkeypatch.setattr(tracking, "tracking_loss", spy)
    return seen


def test_tracking_with_capacities_is_tracking_without(mapped, monkeypatch):
    plain = track(mapped)
    seen = capacities_seen(monkeypatch)
    budget = IntersectionBudget(True, 1.5)
    result = track(mapped, budget)
    assert torch.equal(result.c2w, plain.c2w) and result.best_loss == plain.best_loss
    # The first render counts the view (with the sync); the rest get 1.5 x that count.
    count = budget.counts[mapped[2].index]
    assert seen[0] is None and all(c is not None and c >= count for c in seen[1:])
    assert budget.overflows == 0


def test_tracking_over_capacity_is_redone(mapped, monkeypatch):
    plain = track(mapped)
    seen = capacities_seen(monkeypatch)
    budget = IntersectionBudget(True, 1.5)
    budget.observe(-5, 10)  # a "previous frame" with far fewer intersections
    result = track(mapped, budget)
    assert budget.overflows == 1
    assert seen[0] == 10 + MIN_ROOM and len(seen) == 20  # every render of the first try failed
    assert seen[10:] == [None] * 10  # the second try syncs every render: it cannot fail
    # The failed try left nothing behind: the same pose as tracking without capacities.
    assert torch.equal(result.c2w, plain.c2w) and result.skipped_steps == 0
    assert budget.capacity(mapped[2].index) > seen[0]  # the frame's real count


def test_a_synced_retrack_asks_for_no_cuda_graph(mapped, monkeypatch):
    """Its renders wait for their counts, which a capture cannot (and a failed capture
    turns graphs off for the process): only the first try may be graphed."""
    asked = []
    real = tracking.GraphedLoop

    def spy(body, device, enabled, **kwargs):
        asked.append(enabled)
        return real(body, device, enabled, **kwargs)

    monkeypatch.setattr(tracking, "GraphedLoop", spy)
    field, decoder, frame, cfg, ignore, _ = mapped
    s = dataclasses.replace(tracking_settings(cfg), iterations=10, cuda_graph=True)
    budget = IntersectionBudget(True, 1.5)
    budget.observe(-5, 10)  # far too few: the first try fails and is redone synced
    track_frame(field, decoder, frame, perturb_pose(frame.gt_c2w, 0.01, 0.5, 0), s, ignore,
                budget=budget)  # fmt: skip
    assert budget.overflows == 1 and asked == [True, False]


def test_a_render_failing_midway_is_caught(mapped, monkeypatch):
    """A failed render's tracking loss is 0, not NaN (its M_obs is empty): without its
    status read, it would become the "best" pose. Here render 4 of 10 fails."""
    plain = track(mapped)
    real = tracking.tracking_loss
    calls = {"n": 0}

    def failing(*args, **kwargs):
        out = real(*args, **kwargs)
        calls["n"] += 1
        if calls["n"] == 5:  # the loss a failed render gives, with its status
            capacity = args[8]
            return RenderLoss(
                out.loss * 0.0, torch.tensor(capacity + 1), torch.tensor(64, dtype=torch.int32)
            )
        return out

    monkeypatch.setattr(tracking, "tracking_loss", failing)
    budget = IntersectionBudget(True, 1.5)
    result = track(mapped, budget)
    assert calls["n"] == 20  # tracked again
    assert torch.equal(result.c2w, plain.c2w) and result.best_loss == plain.best_loss
    assert budget.overflows == 1


def map_once(mapped, budget, keyframe_count: int | None):
    """Frame 1 mapped with frame 0 as a keyframe (RSKM: every other iteration)."""
    field, decoder, frame0, cfg, ignore, radius = mapped
    field = SGField({k: v.detach().clone() for k, v in field.params.items()})
    scene = demo_scene(2, 64, 48)
    frame1 = frame_tensors(scene, 1)
    if keyframe_count is not None:
        budget.observe(frame0.index, keyframe_count)
    # Plain steps: graphed mapping renders every view with the views' largest capacity
    # (tests/slam/test_graphs.py).
    s = dataclasses.replace(mapping_settings(cfg), t_opt=2, prune_at=(), cuda_graph=False)
    gen = torch.Generator().manual_seed(1)
    torch.manual_seed(0)
    dec = SemanticDecoder(16, scene.num_classes)
    dec.load_state_dict(decoder.state_dict())
    return map_frame(field, dec, frame1, frame1.gt_c2w, [Keyframe(frame0, frame0.gt_c2w)], s, 10,
                     radius, gen, ignore, budget=budget), field  # fmt: skip


def test_mapping_with_capacities_is_mapping_without(mapped):
    plain, plain_field = map_once(mapped, None, None)
    budget = IntersectionBudget(True, 1.5)
    result, field = map_once(mapped, budget, 10**6)
    assert result.last_loss == plain.last_loss and result.skipped_steps == 0
    for k, v in field.params.items():
        assert torch.equal(v, plain_field.params[k]), k
    assert budget.overflows == 0 and set(budget.counts) == {0, 1}
    assert budget.counts[0] < 10**6  # the keyframe's real count replaced the stale one


def test_mapping_renders_over_capacity_skip_their_steps(mapped):
    budget = IntersectionBudget(True, 1.5)
    result, field = map_once(mapped, budget, 10)  # the keyframe's renders cannot fit
    assert budget.overflows == 1  # one view failed (all its renders)
    assert result.skipped_steps == 5  # RSKM with t_opt=2: 5 of 10 iterations on the keyframe
    assert all(bool(torch.isfinite(v).all()) for v in field.params.values())
    assert budget.capacity(0) > 15  # the next mapping gets the room its count gives


def test_a_slam_run_with_sync_free_renders_is_the_run_without():
    overrides = ("mapping.first_frame_iterations=20", "tracking.iterations=6",
                 "mapping.iterations=6", "mapping.keyframe_every=2")  # fmt: skip

    on = finished_demo_run(4, *overrides, "run.sync_free_renders=always")
    off = finished_demo_run(4, *overrides, "run.sync_free_renders=never")
    assert on.budget.enabled and not off.budget.enabled
    assert_same_poses_and_map(on, off)
    assert sum(log.over_capacity for log in on.state.logs) == 0
    auto = Slam(demo_config(), DemoScene(num_frames=1, width=8, height=8), CPU)
    assert not auto.budget.enabled  # 'auto': on CUDA only
