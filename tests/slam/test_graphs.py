"""GraphedLoop (slam/graphs.py): eager on the CPU; on CUDA, eager warm-up calls, then one
captured call replayed; a body that cannot be captured runs eagerly. And tracking and
mapping whose iterations are replayed as CUDA graphs end where eager ones do."""

from __future__ import annotations

import dataclasses
import logging

import pytest
import torch

from gs3lam.datasets.demo import DemoScene
from gs3lam.rasterizer._native import backends
from gs3lam.slam import mapping
from gs3lam.slam.budget import IntersectionBudget
from gs3lam.slam.field import SGField
from gs3lam.slam.graphs import GraphedLoop
from gs3lam.slam.keyframes import Keyframe
from gs3lam.slam.mapping import map_frame
from gs3lam.slam.render import SemanticDecoder
from gs3lam.slam.settings import mapping_settings, tracking_settings
from gs3lam.slam.system import Slam
from gs3lam.slam.tracking import track_frame

from .helpers import (
    CPU,
    demo_config,
    demo_scene,
    frame_tensors,
    mapped_demo_frame,
    perturb_pose,
)

HAS_CUDA = torch.cuda.is_available() and "cuda" in backends()


def cuda_only(test):
    """Marked cuda, and skipped without a GPU and a CUDA build."""
    skip = pytest.mark.skipif(not HAS_CUDA, reason="needs an NVIDIA GPU and a gs3lam CUDA build")
    return pytest.mark.cuda(skip(test))


@pytest.fixture(autouse=True)
def graphs_allowed():
    """A failed capture turns graphs off for the process: each test starts with them on,
    and with no capture context (streams, memory pool) left by another."""
    GraphedLoop.broken = False
    GraphedLoop._contexts.clear()
    yield
    GraphedLoop.broken = False
    GraphedLoop._contexts.clear()


def counter_body(x: torch.Tensor):
    def body():
        x.add_(1.0)
        return x.clone()

    return body


def test_on_the_cpu_every_call_is_eager():
    x = torch.zeros(())
    loop = GraphedLoop(counter_body(x), torch.device("cpu"), enabled=True)
    values = [loop() for _ in range(5)]
    assert float(x) == 5 and loop.graph is None
    assert [float(v) for v in values] == [1, 2, 3, 4, 5]


@cuda_only
@pytest.mark.parametrize("warmup", [0, 1, 2])
def test_cuda_calls_after_the_warmup_are_replays(warmup):
    x = torch.zeros((), device="cuda")
    loop = GraphedLoop(counter_body(x), x.device, enabled=True, warmup=warmup)
    values = [loop() for _ in range(6)]
    assert float(x) == 6 and loop.graph is not None
    assert all(v is not None for v in values[:warmup]) and all(v is None for v in values[warmup:])


@cuda_only
def test_captures_keep_the_allocators_cache_and_share_one_pool():
    """torch.cuda.graph empties the cache before a capture and gives each graph a pool of
    its own; a SLAM run captures a graph or two per frame, so GraphedLoop does neither."""
    x = torch.zeros((), device="cuda")

    def body():  # a temporary allocated and freed inside the capture
        x.add_(torch.ones(1 << 18, device="cuda").sum())

    torch.cuda.synchronize()
    cached = torch.empty(64 << 20, dtype=torch.uint8, device="cuda")
    del cached  # 64 MiB the cache keeps
    before = torch.cuda.memory_reserved()
    first = GraphedLoop(body, x.device, enabled=True, warmup=0)
    first()
    after_first = torch.cuda.memory_reserved()
    assert after_first >= before, "the capture released the allocator's cached memory"
    second = GraphedLoop(body, x.device, enabled=True, warmup=0)
    second()  # its temporary reuses the pool memory the first capture freed
    second()
    assert torch.cuda.memory_reserved() == after_first
    assert first.graph is not None and second.graph is not None
    assert float(x) == 3 * (1 << 18)
    # The pool outlives the loops that used it (torch refuses a pool no graph holds): a
    # capture after they are gone still works.
    del first, second
    third = GraphedLoop(body, x.device, enabled=True, warmup=0)
    third()
    assert third.graph is not None and not GraphedLoop.broken and float(x) == 4 * (1 << 18)


@cuda_only
def test_a_capture_out_of_memory_is_tried_again_after_the_cache_is_released(monkeypatch):
    x = torch.zeros((), device="cuda")
    loop = GraphedLoop(counter_body(x), x.device, enabled=True, warmup=0)
    real, calls, released = loop._record, [], []

    def out_of_memory_once():
        calls.append(1)
        if len(calls) == 1:
            raise torch.cuda.OutOfMemoryError("out of memory (a test)")
        return real()

    monkeypatch.setattr(loop, "_record", out_of_memory_once)
    monkeypatch.setattr(torch.cuda, "empty_cache", lambda: released.append(1))
    loop()
    loop()
    assert len(calls) == 2 and released == [1] and loop.graph is not None
    assert float(x) == 2 and not GraphedLoop.broken


@cuda_only
def test_a_body_that_cannot_be_captured_runs_eagerly(caplog):
    x = torch.zeros((), device="cuda")

    def body():
        x.add_(1.0)
        return float(x)  # a host read: not capturable

    loop = GraphedLoop(body, x.device, enabled=True)
    with caplog.at_level(logging.WARNING, logger="gs3lam.slam.graphs"):
        for _ in range(5):
            loop()
    assert float(x) == 5 and loop.graph is None and not loop.enabled
    assert "capture failed" in caplog.text
    assert not GraphedLoop(body, x.device, enabled=True).enabled  # no more tries


@pytest.fixture(scope="module")
def mapped_on_cuda():
    field, decoder, frame, cfg, ignore, _ = mapped_demo_frame(60)
    dev = torch.device("cuda")
    field = SGField.from_state_dict(field.params, dev)
    frame = dataclasses.replace(frame, **{k: getattr(frame, k).to(dev) for k in
                                          ("rgb", "depth", "labels", "K")})  # fmt: skip
    return field, decoder.to(dev), frame, cfg, ignore


@cuda_only
def test_graphed_tracking_ends_where_eager_tracking_does(mapped_on_cuda, monkeypatch):
    field, decoder, frame, cfg, ignore = mapped_on_cuda
    start = perturb_pose(frame.gt_c2w, 0.01, 0.5, 0)
    loops = []
    real_init = GraphedLoop.__init__

    def recording_init(self, *args, **kwargs):
        real_init(self, *args, **kwargs)
        loops.append(self)

    monkeypatch.setattr(GraphedLoop, "__init__", recording_init)

    def track(graph: bool):
        s = dataclasses.replace(tracking_settings(cfg), iterations=30, cuda_graph=graph)
        return track_frame(field, decoder, frame, start, s, ignore,
                           budget=IntersectionBudget(True))  # fmt: skip

    eager, graphed = track(False), track(True)
    assert loops[-1].graph is not None, "the graphed run fell back to eager"
    assert graphed.iterations == eager.iterations == 30 and graphed.skipped_steps == 0
    # CUDA sums the pose gradient with atomics: the two runs agree to float noise.
    assert float((graphed.c2w - eager.c2w).abs().max()) < 1e-4
    assert abs(graphed.best_loss - eager.best_loss) <= 1e-3 * abs(eager.best_loss)


@pytest.fixture(scope="module")
def mapped():
    return mapped_demo_frame(60)


def drop_one_at_the_second_pruning(field, s, scene_radius):
    """mapping.prune_mask, except that its second call also rejects the last Gaussian: a
    pruning then removes one mid-frame (plain steps: new parameter tensors; graphed steps:
    that Gaussian set aside until the end of the frame)."""
    drop_one_at_the_second_pruning.calls += 1
    keep = REAL_PRUNE_MASK(field, s, scene_radius)
    if drop_one_at_the_second_pruning.calls % 2 == 0:
        keep[-1] = False
    return keep


drop_one_at_the_second_pruning.calls = 0
REAL_PRUNE_MASK = mapping.prune_mask


def map_two_views(mapped, graph: bool, device=CPU, keyframe_count=10**6, keyframe_scene=None,
                  prune_mask=drop_one_at_the_second_pruning, **settings):  # fmt: skip
    """Demo frame 1 mapped for 12 iterations with frame 0 as a keyframe (RSKM, t_opt 2),
    pruned at steps 0 and 6 (by `prune_mask`), with sync-free renders; returns the result,
    the map and the GraphedLoops made."""
    field, decoder, frame0, cfg, ignore, radius = mapped
    frame1 = frame_tensors(demo_scene(2, 64, 48), 1)
    if keyframe_scene is not None:
        frame0 = frame_tensors(keyframe_scene, 0)
    move = {k: getattr(frame0, k).to(device) for k in ("rgb", "depth", "labels", "K")}
    frame0 = dataclasses.replace(frame0, **move)
    frame1 = dataclasses.replace(frame1, **{k: getattr(frame1, k).to(device) for k in move})
    field = SGField.from_state_dict(field.params, device)
    dec = SemanticDecoder(16, decoder.conv.out_features).to(device)
    dec.load_state_dict(decoder.state_dict())
    budget = IntersectionBudget(True, 1.5)
    budget.observe(frame0.index, keyframe_count)
    s = dataclasses.replace(mapping_settings(cfg), t_opt=2, prune_at=(0, 6), cuda_graph=graph,
                            **settings)  # fmt: skip
    loops = []
    real = mapping.GraphedLoop

    def recording(*args, **kwargs):
        loops.append(real(*args, **kwargs))
        return loops[-1]

    drop_one_at_the_second_pruning.calls = 0
    with pytest.MonkeyPatch.context() as patch:
        patch.setattr(mapping, "GraphedLoop", recording)
        patch.setattr(mapping, "prune_mask", prune_mask)
        result = map_frame(field, dec, frame1, frame1.gt_c2w, [Keyframe(frame0, frame0.gt_c2w)],
                           s, 12, radius, torch.Generator().manual_seed(1), ignore,
                           budget=budget)  # fmt: skip
    return result, field, loops, budget


def assert_same_map(a: SGField, b: SGField, atol: float = 0.0) -> None:
    for k, v in a.params.items():
        assert torch.allclose(v, b.params[k], rtol=0.0, atol=atol), k


def test_graphed_mapping_on_the_cpu_is_mapping(mapped):
    """On the CPU a GraphedLoop calls its body eagerly: the steps through the fixed view
    buffers (copied in at each step, views alternating) are the plain steps, exactly."""
    plain, plain_field, no_loops, _ = map_two_views(mapped, graph=False)
    result, field, loops, budget = map_two_views(mapped, graph=True)
    assert not no_loops
    # Step 0 counts the current view (with the sync); one loop from step 1: the pruning at
    # step 6 sets its Gaussian aside (the same parameter tensors), removed after step 11.
    assert [loop.calls for loop in loops] == [11]
    assert result.pruned == plain.pruned == 1
    assert field.num_gaussians == plain_field.num_gaussians
    assert result.first_loss == plain.first_loss and result.skipped_steps == 0
    assert budget.overflows == 0
    # The Gaussian set aside renders nothing and has no gradient, as if removed; DSR's
    # moments are then sums over one more (zero) term, which may round differently.
    assert result.last_loss == pytest.approx(plain.last_loss, rel=1e-6)
    assert_same_map(field, plain_field, atol=1e-6)


def test_a_pruning_that_removes_nothing_is_plain_mapping_exactly(mapped):
    plain, plain_field, _, _ = map_two_views(mapped, graph=False, prune_mask=REAL_PRUNE_MASK)
    result, field, loops, _ = map_two_views(mapped, graph=True, prune_mask=REAL_PRUNE_MASK)
    assert [loop.calls for loop in loops] == [11]  # steps 1-11
    assert result.pruned == plain.pruned == 0 and result.last_loss == plain.last_loss
    assert_same_map(field, plain_field)


def test_a_view_rendered_before_the_graph_keeps_its_capacity_and_plain_steps(mapped, monkeypatch):
    """LCKM may draw a keyframe before the current frame has its count: that keyframe's
    renders then keep the capacity they started with, so budget.settle judges its peak by
    it (a graphed render of it at the shared capacity would be judged by the smaller one)."""
    draws = iter([0, -1] * 6)  # the keyframe first, then alternately
    monkeypatch.setattr(mapping, "lckm_choice", lambda window, generator: next(draws))
    plain, plain_field, _, _ = map_two_views(mapped, graph=False, keyframe_strategy="lckm")
    draws = iter([0, -1] * 6)
    result, field, loops, budget = map_two_views(mapped, graph=True, keyframe_strategy="lckm")
    # The current frame's steps 3, 5, 7, 9, 11 (after its counted step 1) are graphed.
    assert [loop.calls for loop in loops] == [5]
    assert result.last_loss == pytest.approx(plain.last_loss, rel=1e-6) and budget.overflows == 0
    assert_same_map(field, plain_field, atol=1e-6)  # a Gaussian set aside at step 6


def test_graphed_steps_share_the_largest_capacity(mapped):
    """A keyframe whose last count is far too small fails its plain renders (their steps
    skipped); graphed, every view renders with the largest capacity, and it fits."""
    plain, _, _, plain_budget = map_two_views(mapped, graph=False, keyframe_count=10)
    result, _, _, budget = map_two_views(mapped, graph=True, keyframe_count=10)
    assert plain.skipped_steps == 6 and plain_budget.overflows == 1
    assert result.skipped_steps == 0 and budget.overflows == 0


def test_a_view_of_another_size_takes_plain_steps(mapped):
    """The buffers hold one image size: a keyframe of another one is mapped eagerly."""
    small = demo_scene(1, 32, 24)
    plain, plain_field, _, _ = map_two_views(mapped, graph=False, keyframe_scene=small)
    result, field, loops, _ = map_two_views(mapped, graph=True, keyframe_scene=small)
    assert [loop.calls for loop in loops] == [5]  # the current frame's steps 2, 4, 6, 8, 10
    assert result.last_loss == pytest.approx(plain.last_loss, rel=1e-6)
    assert_same_map(field, plain_field, atol=1e-6)  # a Gaussian set aside at step 6


def test_a_cpu_slam_run_asking_for_graphs_is_the_run_without(monkeypatch):
    """The whole run through the graphed code paths (each GraphedLoop eager on the CPU):
    keyframes drawn over several frames, renders sized by the budget."""
    overrides = ("mapping.first_frame_iterations=20", "tracking.iterations=6",
                 "mapping.iterations=8", "mapping.keyframe_every=2",
                 "run.sync_free_renders=always")  # fmt: skip

    def run(graphs: bool) -> Slam:
        scene = DemoScene(num_frames=5, width=64, height=48)
        slam = Slam(demo_config(*overrides, f"run.cuda_graphs={graphs}"), scene, CPU)
        slam.run()
        return slam

    made = []
    real = mapping.GraphedLoop

    def recording(*args, **kwargs):
        made.append(real(*args, **kwargs))
        return made[-1]

    monkeypatch.setattr(mapping, "GraphedLoop", recording)
    on = run(True)
    assert len(made) >= 4  # mapping of frames 1-4 took graphed steps
    off = run(False)
    for a, b in zip(on.state.poses, off.state.poses, strict=True):
        assert torch.equal(a, b)
    assert_same_map(on.state.field, off.state.field)


@cuda_only
def test_graphed_mapping_ends_where_eager_mapping_does(mapped):
    plain, plain_field, _, _ = map_two_views(mapped, graph=False, device=torch.device("cuda"))
    result, field, loops, _ = map_two_views(mapped, graph=True, device=torch.device("cuda"))
    assert all(loop.graph is not None for loop in loops), "a graphed loop fell back to eager"
    assert [loop.calls for loop in loops] == [11] and result.skipped_steps == 0
    # CUDA's backward adds with atomics: the two runs agree to float noise.
    assert abs(result.last_loss - plain.last_loss) <= 1e-3 * abs(plain.last_loss)
    assert_same_map(field, plain_field, atol=1e-3)
