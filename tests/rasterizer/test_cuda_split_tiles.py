"""The CUDA forward blend's split tiles (csrc/cuda/blend_plan.cuh): the longest lists are
blended in segments by blocks of their own, after prefix blocks took each chunk's
transmittance. A pixel must stop where it would in one walk, and the result must match
the CPU and the unsplit blend (marked `cuda`)."""

from __future__ import annotations

from dataclasses import replace

import pytest
import torch

import gs3lam
from gs3lam.rasterizer import stages
from gs3lam.rasterizer._native import backends

from .scenes import single_tile_crowd, with_features
from .test_cuda import compare_cuda_cpu

pytestmark = [
    pytest.mark.cuda,
    pytest.mark.skipif(
        not torch.cuda.is_available() or "cuda" not in backends(),
        reason="needs an NVIDIA GPU and a gs3lam build with the CUDA backend",
    ),
]

# Opacity ranges of a crowd of 6000 on one tile: a pixel that never stops, one that stops
# somewhere in the middle of the list (in a later segment), and one that stops early.
OPACITIES = {"faint": (0.01, 0.06), "stops_mid_list": (0.08, 0.2), "opaque": (0.5, 0.9)}


def crowd(opacity: str, n: int = 6000, seed: int = 1, size: int = 16):
    scene = single_tile_crowd(n, seed=seed, size=size)
    low, high = OPACITIES[opacity]
    g = torch.Generator().manual_seed(seed)
    return replace(scene, opacities=low + (high - low) * torch.rand(n, generator=g))


def blend_stages(scene):
    """Projection, bins and blend of `scene` on the GPU with stages.SPLIT_MIN_CHUNK as it is."""
    s = {k: (v.cuda() if isinstance(v, torch.Tensor) else v) for k, v in vars(scene).items()}
    cam = stages.Camera(s["viewmat"], s["K"], s["width"], s["height"], s["near"], s["far"])
    appearance = (s["colors"], s["features"], s["background"])
    proj = stages.project(s["means"], s["quats"], s["scales"], s["opacities"], cam, appearance)
    bins = stages.bin_gaussians(proj, cam)
    return bins, stages.blend(proj, bins, s["opacities"], *appearance, cam)


def blocks_of(bins) -> int:
    return int(bins.blend_plan[0])  # BlendPlan::header[0], the forward's work items


@pytest.mark.parametrize("opacity", list(OPACITIES))
@pytest.mark.parametrize("c", [16, 70])  # 70: two channel passes
def test_split_tiles_match_the_cpu(opacity, c):
    compare_cuda_cpu(with_features(crowd(opacity), c, seed=c))


@pytest.mark.parametrize("c", [0, 32])
def test_many_split_tiles_match_the_cpu(c):
    """4 tiles of about 4000 entries each: every one split, each with its own slots."""
    scene = with_features(crowd("stops_mid_list", n=16_000, size=32), c, seed=c)
    bins, _ = blend_stages(scene)
    assert blocks_of(bins) > 4 * 3
    compare_cuda_cpu(scene)


def blend_unsplit(monkeypatch, scene):
    """The blend of `scene` with every tile walked by one block."""
    with monkeypatch.context() as m:
        m.setattr(stages, "SPLIT_MIN_CHUNK", 1 << 20)
        bins, whole = blend_stages(scene)
    assert blocks_of(bins) == stages.num_tiles(scene.width, scene.height)
    return whole


def assert_blends_alike(split, whole):
    """The split blend against one walk per tile: the transmittance is a product in another
    order (over chunks), so a pixel whose T lands on the stop threshold may take one
    Gaussian more or less."""
    same = split.n_contrib == whole.n_contrib
    assert same.float().mean() >= 0.99
    for k in ("color", "features", "depth", "transmittance"):
        a, b = getattr(split, k), getattr(whole, k)
        assert torch.allclose(a[same], b[same], rtol=1e-5, atol=1e-6), k
        assert torch.allclose(a, b, rtol=1e-5, atol=2e-4), k


@pytest.mark.parametrize("opacity", list(OPACITIES))
def test_split_tiles_blend_as_one_walk_does(monkeypatch, opacity):
    scene = with_features(crowd(opacity), 16)
    bins, split = blend_stages(scene)
    assert blocks_of(bins) > 1 + 4  # one tile: its segments and their prefix chunks
    assert_blends_alike(split, blend_unsplit(monkeypatch, scene))


def test_split_tile_in_an_image_of_over_8192_tiles(monkeypatch):
    """The plan keeps the list lengths in shared memory up to 8192 tiles and reads them
    from tile_starts beyond: the crowd's tile in the corner of a 1600 x 1300 image (against
    the unsplit blend: the CPU comparison's margin analysis is too slow at that size)."""
    scene = with_features(replace(crowd("stops_mid_list"), width=1600, height=1300), 8)
    bins, split = blend_stages(scene)
    assert stages.num_tiles(1600, 1300) > 8192
    assert blocks_of(bins) > stages.num_tiles(1600, 1300)  # the crowd's tile is split
    assert_blends_alike(split, blend_unsplit(monkeypatch, scene))


def test_plan_doubles_the_chunk_past_its_bounds(monkeypatch):
    """200 tiles of 1500-3800 entries (the top 160 rows of a 320 x 320 crowd): chunks of 256
    would need 559 segments, more than the plan's 512, so it takes chunks of 512 (the 141
    lists over 2048 entries cut in two)."""
    scene = with_features(crowd("stops_mid_list", n=380_000, size=16 * 20), 4, seed=3)
    scene = replace(scene, height=16 * 10)
    bins, split = blend_stages(scene)
    lengths = (bins.tile_starts[1:] - bins.tile_starts[:-1]).cpu()
    most = 4 * 256  # a segment's entries at chunks of 256
    assert int(((lengths + most - 1) // most)[lengths > most].sum()) > 512
    assert int(bins.blend_plan[1]) == 512  # BlendPlan::header[1], the chunk
    assert blocks_of(bins) > stages.num_tiles(scene.width, scene.height)
    assert_blends_alike(split, blend_unsplit(monkeypatch, scene))


def test_split_tiles_are_deterministic():
    scene = with_features(crowd("stops_mid_list"), 16)
    (bins, a), (_, b) = blend_stages(scene), blend_stages(scene)
    assert blocks_of(bins) > 1
    for k in ("color", "features", "depth", "transmittance", "n_contrib"):
        assert torch.equal(getattr(a, k), getattr(b, k)), k


def test_split_tiles_replay_in_a_cuda_graph():
    """A call given a capacity (no host sync) captured once and replayed: the plan's
    counters start from zero every time."""
    scene = with_features(crowd("stops_mid_list"), 16)
    leaves = {k: v.cuda() for k, v in scene.leaves(torch.float32).items()}
    K = scene.K.cuda()

    def run():
        return gs3lam.rasterize(
            leaves["means"], leaves["quats"], leaves["scales"], leaves["opacities"],
            leaves["colors"], leaves["viewmat"], K, scene.width, scene.height,
            features=leaves["features"], background=leaves["background"],
            max_intersections=2 * scene.n,
        )  # fmt: skip

    eager = run()
    side = torch.cuda.Stream()
    side.wait_stream(torch.cuda.current_stream())
    with torch.cuda.stream(side):
        run()  # warm-up outside the capture
    torch.cuda.current_stream().wait_stream(side)
    graph = torch.cuda.CUDAGraph()
    with torch.cuda.graph(graph):
        captured = run()
    for _ in range(3):
        graph.replay()
        torch.cuda.synchronize()
        for k in ("color", "features", "depth", "alpha"):
            assert torch.equal(getattr(captured, k), getattr(eager, k)), k
