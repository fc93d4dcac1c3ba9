"""CUDA backend against the CPU backend and the float64 reference (marked `cuda`).

Same tolerances and the same discontinuity masks as the CPU tests: forward
max |error| <= 1e-5 (depth relative to the depth scale) on pixels away from the
renderer's edges, gradients with relative L2 error <= 1e-3 with upstream
gradients zeroed on risky pixels. Run on a GPU machine with: pytest -m cuda
"""

from __future__ import annotations

import functools

import pytest
import torch

import gs3lam
from gs3lam.rasterizer import validation
from gs3lam.rasterizer._native import backends, cuda_stream
from gs3lam.rasterizer.api import RasterOutput

from .cases import CASES, MAX_RISKY_FRACTION, prepared
from .margins import analyse
from .scenes import (
    DIFF_INPUTS,
    gradients,
    native,
    random_scene,
    random_upstream,
    reference,
    render,
    single_tile_crowd,
    with_features,
)
from .test_footprint import faint_elongated_scene

pytestmark = [
    pytest.mark.cuda,
    pytest.mark.skipif(
        not torch.cuda.is_available() or "cuda" not in backends(),
        reason="needs an NVIDIA GPU and a gs3lam build with the CUDA backend",
    ),
]

FWD_TOL = 1e-5
GRAD_TOL = 1e-3


def on_cuda(device: str = "cuda"):
    """rasterize() on `device`, taking and returning CPU tensors (autograd flows through)."""

    def fn(means, quats, scales, opacities, colors, viewmat, K, width, height, **kw):
        moved = {k: (v.to(device) if isinstance(v, torch.Tensor) else v) for k, v in kw.items()}
        out = gs3lam.rasterize(
            *(t.to(device) for t in (means, quats, scales, opacities, colors, viewmat, K)),
            width, height, **moved,
        )  # fmt: skip
        return RasterOutput(
            color=out.color.cpu(), features=out.features.cpu(), depth=out.depth.cpu(),
            alpha=out.alpha.cpu(), radii=out.radii.cpu(),
        )  # fmt: skip

    return fn


cuda_native = on_cuda()


def forward_errors(out_a, out_b, keep: torch.Tensor, z_max: float) -> dict[str, float]:
    errs = {}
    for k in ("color", "features", "alpha", "depth"):
        a, b = getattr(out_a, k).double(), getattr(out_b, k).double()
        if a.shape[-1] == 0:
            continue
        e = (a - b)[keep].abs().max() if keep.any() else torch.tensor(0.0)
        errs[k] = float(e) / (z_max if k == "depth" else 1.0)
    return errs


def rel_l2(a: torch.Tensor, b: torch.Tensor) -> float:
    denom = b.double().norm()
    return float((a.double() - b.double()).norm() / denom) if denom > 0 else float(a.norm())


@functools.cache
def analysed(name: str):
    scene, m = prepared(name)
    assert m.risky_fraction <= MAX_RISKY_FRACTION, m.summary()
    return scene, m


@pytest.mark.parametrize("name", list(CASES))
def test_forward_matches_reference_and_cpu(name):
    scene, m = analysed(name)
    keep = ~m.risky
    out_g = render(scene, cuda_native)
    for other in (render(scene, reference, torch.float64), render(scene, native)):
        errs = forward_errors(out_g, other, keep, m.z_max)
        assert all(e <= FWD_TOL for e in errs.values()), f"{errs}; {m.summary()}"
    assert torch.equal(out_g.radii, render(scene, native).radii)


@pytest.mark.parametrize("name", list(CASES))
def test_gradients_match_reference_and_cpu(name):
    scene, m = analysed(name)
    up = random_upstream(scene, 7, ~m.risky)
    g_g = gradients(scene, cuda_native, torch.float32, up)
    g_r = gradients(scene, reference, torch.float64, up)
    g_c = gradients(scene, native, torch.float32, up)
    for k in DIFF_INPUTS:
        if k == "quats" and scene.isotropic:
            assert torch.count_nonzero(g_g[k]) == 0
            continue
        assert rel_l2(g_g[k], g_r[k]) <= GRAD_TOL, (k, rel_l2(g_g[k], g_r[k]), m.summary())
        assert rel_l2(g_g[k], g_c[k]) <= GRAD_TOL, (k, rel_l2(g_g[k], g_c[k]))


def compare_cuda_cpu(scene, fwd_only: bool = False):
    """CUDA vs CPU on an arbitrary scene, masked by its own margins."""
    m = analyse(scene)
    keep = ~m.risky
    errs = forward_errors(render(scene, cuda_native), render(scene, native), keep, m.z_max)
    assert all(e <= FWD_TOL for e in errs.values()), errs
    if fwd_only:
        return
    up = random_upstream(scene, 3, keep)
    g_g = gradients(scene, cuda_native, torch.float32, up)
    g_c = gradients(scene, native, torch.float32, up)
    for k in DIFF_INPUTS:
        if g_c[k] is None:
            continue
        assert rel_l2(g_g[k], g_c[k]) <= GRAD_TOL, (k, rel_l2(g_g[k], g_c[k]))


@pytest.mark.parametrize("c", [0, 1, 16, 64, 200])
def test_feature_channel_counts(c):
    compare_cuda_cpu(with_features(random_scene(300, seed=11, isotropic=False), c, seed=c))


@pytest.mark.parametrize("size", [(1, 1), (1, 999), (999, 1), (37, 23)])
def test_odd_image_sizes(size):
    w, h = size
    compare_cuda_cpu(random_scene(200, seed=5, isotropic=True, width=w, height=h))


@pytest.mark.parametrize("anisotropic", [True, False])
def test_faint_elongated_scene_on_cuda(anisotropic):
    """Needles at every angle, opacities down to below 1/255: the opacity-aware tile lists
    (and any skipping the blend may do) must drop no contributing pixel, so whole images are
    compared, edges included."""
    scene = faint_elongated_scene(anisotropic=anisotropic)
    out_g, out_r = render(scene, cuda_native), render(scene, reference, torch.float64)
    for k in ("color", "features", "alpha"):
        err = float((getattr(out_g, k).double() - getattr(out_r, k)).abs().max())
        assert err <= FWD_TOL, (k, err)
    compare_cuda_cpu(scene)


def test_crowded_tile():
    compare_cuda_cpu(single_tile_crowd(6000, seed=1))


def test_empty_scene_and_background():
    scene = random_scene(0, seed=0, isotropic=True)
    out = render(scene, cuda_native)
    assert torch.equal(out.color, scene.background.expand_as(out.color))
    assert torch.count_nonzero(out.alpha) == 0
    up = random_upstream(scene, 1)
    g = gradients(scene, cuda_native, torch.float32, up)
    expected = up["color"].sum(dim=(0, 1))  # T = 1 everywhere
    assert torch.allclose(g["background"], expected, rtol=1e-5)


def test_forward_is_deterministic():
    scene = single_tile_crowd(6000, seed=2)
    a, b = render(scene, cuda_native), render(scene, cuda_native)
    for k in ("color", "features", "depth", "alpha", "radii"):
        assert torch.equal(getattr(a, k), getattr(b, k)), k


def test_tile_order_is_a_permutation_longest_lists_first():
    from gs3lam.bench.boxroom import make_boxroom
    from gs3lam.rasterizer import stages

    w, h = 320, 240
    s = make_boxroom(20_000, w, h, device=torch.device("cuda"))
    cam = stages.Camera(s.viewmat, s.K, w, h, 0.01, 1e10)
    proj = stages.project(s.means, s.quats, s.scales, s.opacities, cam)
    bins = stages.bin_gaussians(proj, cam)
    order = bins.tile_order.long().cpu()
    assert torch.equal(order.sort().values, torch.arange(stages.num_tiles(w, h)))
    lengths = (bins.tile_starts[1:] - bins.tile_starts[:-1]).cpu()[order]
    assert lengths.max() > 2 * lengths.float().mean()  # a scene where the order matters
    # Counting-sort buckets are longest / 1023 wide: a later tile is never longer by more.
    later_longest = lengths.flip(0).cummax(0).values.flip(0)
    assert (later_longest - lengths).max() <= lengths.max() // 1023 + 1


@pytest.mark.parametrize("which", ["random", "needles", "crowd"])
def test_warp_tags_change_no_pixel(which):
    """The blend with every warp walking every entry (all tag bits set) against the blend
    with binning's tags: the tags skip only entries that reach none of a warp's pixels, so
    the forward is the same to the bit and the gradients to the atomics' noise."""
    from dataclasses import replace

    from gs3lam.rasterizer import stages

    scene = {
        "random": lambda: random_scene(3000, seed=4, isotropic=False, width=203, height=117),
        "needles": lambda: faint_elongated_scene(anisotropic=True),
        "crowd": lambda: single_tile_crowd(3000, seed=2),
    }[which]()
    s = {k: (v.cuda() if isinstance(v, torch.Tensor) else v) for k, v in vars(scene).items()}
    cam = stages.Camera(s["viewmat"], s["K"], s["width"], s["height"], s["near"], s["far"])
    appearance = (s["colors"], s["features"], s["background"])
    proj = stages.project(s["means"], s["quats"], s["scales"], s["opacities"], cam, appearance)
    tagged = stages.bin_gaussians(proj, cam)
    every_warp = replace(tagged, entry_keys=tagged.entry_keys | 0xFF)
    assert not torch.equal(tagged.entry_keys, every_warp.entry_keys)  # some warps skip some
    outs = [stages.blend(proj, b, s["opacities"], *appearance, cam) for b in (tagged, every_warp)]
    for k in ("color", "features", "depth", "transmittance", "n_contrib"):
        assert torch.equal(getattr(outs[0], k), getattr(outs[1], k)), k
    a, b = outs
    ups = [torch.randn_like(t) for t in (a.color, a.features, a.depth, a.transmittance)]
    grads = [
        stages.blend_backward(
            proj,
            bins,
            s["opacities"],
            *appearance,
            out.transmittance,
            out.n_contrib,
            None,
            *ups,
            cam,
        )  # fmt: skip
        for bins, out in ((tagged, a), (every_warp, b))
    ]
    for k in ("means2d", "conics", "depths", "opacities", "colors", "features", "background"):
        assert rel_l2(getattr(grads[0], k), getattr(grads[1], k)) <= 1e-5, k


def sized_scene(n: int, largest: float, seed: int = 6, w: int = 320, h: int = 240):
    """Round Gaussians of a pixel or two up to `largest` of the image across, at opacity
    0.9, most of them in view."""
    import math

    from .scenes import scene_from_camera_space

    g = torch.Generator().manual_seed(seed)
    f = 250.0
    z = 1.0 + 3.0 * torch.rand(n, generator=g, dtype=torch.float64)
    u = -8 + (w + 16) * torch.rand(n, generator=g, dtype=torch.float64)
    v = -8 + (h + 16) * torch.rand(n, generator=g, dtype=torch.float64)
    p = torch.stack([(u - (w - 1) / 2) * z / f, (v - (h - 1) / 2) * z / f, z], dim=-1)
    smallest = 0.004
    scales = torch.exp(math.log(smallest) + math.log(largest / smallest)
                       * torch.rand(n, 1, generator=g, dtype=torch.float64))  # fmt: skip
    return scene_from_camera_space(p, scales, torch.full((n,), 0.9, dtype=torch.float64),
                                   seed=seed, width=w, height=h, focal=f)  # fmt: skip


@pytest.mark.parametrize("largest", [0.01, 0.3])
def test_bins_are_the_cpus_of_the_same_projection(largest):
    """Tile emission writes a warp's entries (32 depth ranks) through shared memory when
    they fit its 512 slots, else straight to global memory (bin.cu): small Gaussians take
    the first way, a scene with large ones the second too. Either way the CUDA bins are
    what the CPU's binning makes of the same projection: the same ids in each tile, in
    the same order."""
    from gs3lam.rasterizer import stages

    scene = sized_scene(4000, largest)
    s = {k: (v.cuda() if isinstance(v, torch.Tensor) else v) for k, v in vars(scene).items()}
    cam = stages.Camera(s["viewmat"], s["K"], s["width"], s["height"], s["near"], s["far"])
    proj = stages.project(s["means"], s["quats"], s["scales"], s["opacities"], cam)
    gpu = stages.bin_gaussians(proj, cam)
    touched = proj.tiles_touched.cpu()
    # The entries of each warp of emission: 32 ranks of the depth order, culled last.
    depth = torch.where(touched > 0, proj.depths.cpu(), torch.inf)
    ranked = touched[torch.sort(depth, stable=True).indices]
    runs = torch.nn.functional.pad(ranked, (0, -ranked.numel() % 32)).view(-1, 32).sum(1)
    assert (int(runs.max()) > 512) == (largest > 0.1), int(runs.max())
    on_cpu = stages.Projection(
        radii=proj.radii.cpu(), opacities=s["opacities"].cpu(), means2d=proj.means2d.cpu(),
        conics=proj.conics.cpu(), depths=proj.depths.cpu(), tiles_touched=touched,
    )  # fmt: skip
    cpu_cam = stages.Camera(scene.viewmat, scene.K, cam.width, cam.height, cam.near, cam.far)
    cpu = stages.bin_gaussians(on_cpu, cpu_cam)
    assert int(gpu.intersections) == int(cpu.intersections) == int(touched.sum())
    assert torch.equal(gpu.tile_starts.cpu(), cpu.tile_starts)
    assert torch.equal(gpu.sorted_ids.cpu(), cpu.sorted_ids)


def test_the_report_brings_the_visible_count_once():
    """The projection's report carries the Gaussians that touch a tile (tile emission visits
    those depth ranks only) besides the intersection count; it is read once per presort."""
    from gs3lam.rasterizer import stages
    from gs3lam.rasterizer._native import native as native_module

    scene = sized_scene(3000, 0.05)
    s = {k: (v.cuda() if isinstance(v, torch.Tensor) else v) for k, v in vars(scene).items()}
    cam = stages.Camera(s["viewmat"], s["K"], s["width"], s["height"], s["near"], s["far"])
    proj = stages.project(s["means"], s["quats"], s["scales"], s["opacities"], cam)
    dev = s["means"].device
    stages.launch_presort(dev, scene.n, proj.presort, proj.report.data_ptr(), None)
    n_isect, status, visible = native_module().read_report_cuda(dev.index)
    touched = proj.tiles_touched.cpu()
    assert (n_isect, status) == (int(touched.sum()), 0)
    assert visible == int((touched > 0).sum()) and 0 < visible < scene.n
    with pytest.raises(RuntimeError, match="read_report without a presort"):
        native_module().read_report_cuda(dev.index)


@pytest.mark.parametrize("capacity", [None, "exact", "short"])
def test_rasterize_is_the_stages_in_turn(capacity):
    """rasterize()'s CUDA forward (cuda_forward.py) makes fewer allocations, in another
    order, for the same kernels: its outputs are those of stages.project, bin_gaussians and
    blend called in turn, to the bit, with or without a capacity (one too small: NaN and
    OVERFLOW in both)."""
    from gs3lam.rasterizer import stages

    scene = random_scene(3000, seed=5, isotropic=False, width=203, height=117)
    s = {k: (v.cuda() if isinstance(v, torch.Tensor) else v) for k, v in vars(scene).items()}
    cam = stages.Camera(s["viewmat"], s["K"], s["width"], s["height"], s["near"], s["far"])
    appearance = (s["colors"], s["features"], s["background"])
    proj = stages.project(s["means"], s["quats"], s["scales"], s["opacities"], cam, appearance)
    count = int(stages.bin_gaussians(proj, cam).intersections)
    given = {None: None, "exact": count, "short": count - 1}[capacity]
    bins = stages.bin_gaussians(proj, cam, capacity=given)
    staged = stages.blend(proj, bins, s["opacities"], *appearance, cam)
    out = gs3lam.rasterize(
        s["means"], s["quats"], s["scales"], s["opacities"], s["colors"], s["viewmat"], s["K"],
        s["width"], s["height"], features=s["features"], background=s["background"],
        max_intersections=given,
    )  # fmt: skip
    pairs = {"color": (out.color, staged.color), "features": (out.features, staged.features),
             "depth": (out.depth[..., 0], staged.depth), "alpha": (out.alpha, staged.alpha),
             "radii": (out.radii, proj.radii)}  # fmt: skip
    for k, (a, b) in pairs.items():
        torch.testing.assert_close(a, b, rtol=0, atol=0, equal_nan=True, msg=k)
    assert int(out.intersections) == count == int(bins.intersections)
    assert int(out.status) == int(bins.status) == (stages.OVERFLOW if capacity == "short" else 0)
    assert torch.isnan(out.color).all() == (capacity == "short")


def _one_float_off(t: torch.Tensor) -> torch.Tensor:
    """A contiguous copy of t whose data starts 4 bytes past a 16-byte boundary."""
    storage = torch.empty(t.numel() + 4, dtype=t.dtype, device=t.device)
    off = storage[1 : 1 + t.numel()].view(t.shape)
    off.copy_(t)
    assert off.data_ptr() % 16 != 0 and off.is_contiguous()
    return off


@pytest.mark.parametrize("c", [16, 12])
def test_feature_rows_off_16_bytes_blend_the_same(c):
    """Feature rows of whole 16-byte vectors move in 128-bit loads and stores, others one
    float at a time (blend_common.cuh whole_vectors): features and their upstream gradient
    one float off 16-byte alignment give the same outputs to the bit and the same gradients
    to the atomics' noise. C = 12 (a padded pass) takes the scalar path either way."""
    from gs3lam.rasterizer import stages

    scene = with_features(random_scene(3000, seed=8, isotropic=False, width=203, height=117), c)
    s = {k: (v.cuda() if isinstance(v, torch.Tensor) else v) for k, v in vars(scene).items()}
    cam = stages.Camera(s["viewmat"], s["K"], s["width"], s["height"], s["near"], s["far"])
    runs = []
    for features in (s["features"], _one_float_off(s["features"])):
        appearance = (s["colors"], features, s["background"])
        proj = stages.project(s["means"], s["quats"], s["scales"], s["opacities"], cam, appearance)
        bins = stages.bin_gaussians(proj, cam)
        out = stages.blend(proj, bins, s["opacities"], *appearance, cam)
        runs.append((proj, bins, appearance, out))
    a, b = runs[0][3], runs[1][3]
    for k in ("color", "features", "depth", "transmittance", "n_contrib"):
        assert torch.equal(getattr(a, k), getattr(b, k)), k
    g = torch.Generator(device="cuda").manual_seed(1)
    outputs = (a.color, a.features, a.depth, a.transmittance)
    ups = [torch.randn(t.shape, generator=g, device="cuda") for t in outputs]
    grads = []
    for (proj, bins, appearance, out), up_features in zip(runs, (ups[1], _one_float_off(ups[1]))):
        upstream = (ups[0], up_features, ups[2], ups[3])
        blended = (out.transmittance, out.n_contrib, None)
        grads.append(
            stages.blend_backward(proj, bins, s["opacities"], *appearance, *blended, *upstream, cam)
        )
    for k in ("means2d", "conics", "depths", "opacities", "colors", "features", "background"):
        assert rel_l2(getattr(grads[0], k), getattr(grads[1], k)) <= 1e-5, k


def test_non_default_stream():
    scene = random_scene(400, seed=3, isotropic=False)
    ref = render(scene, cuda_native)
    stream = torch.cuda.Stream()
    with torch.cuda.stream(stream):
        leaves = {k: v.cuda() for k, v in scene.leaves(torch.float32).items()}
        out = gs3lam.rasterize(
            leaves["means"], leaves["quats"], leaves["scales"], leaves["opacities"],
            leaves["colors"], leaves["viewmat"], scene.K.cuda(), scene.width, scene.height,
            features=leaves["features"], background=leaves["background"],
        )  # fmt: skip
    stream.synchronize()
    assert torch.equal(out.color.cpu(), ref.color)


def test_launches_take_torchs_current_stream():
    dev = torch.device("cuda", torch.cuda.current_device())
    assert cuda_stream(dev) == torch.cuda.current_stream(dev).cuda_stream
    side = torch.cuda.Stream()
    with torch.cuda.stream(side):
        assert cuda_stream(dev) == side.cuda_stream != torch.cuda.default_stream(dev).cuda_stream


def test_a_black_background_made_in_a_graph_capture_is_not_kept():
    means = torch.zeros(1, 3, device="cuda")
    validation._BLACK.clear()
    graph, side = torch.cuda.CUDAGraph(), torch.cuda.Stream()
    with torch.cuda.stream(side):
        graph.capture_begin()
        validation._black(means)  # its zero fill is only recorded
        graph.capture_end()
    assert not validation._BLACK
    black = validation._black(means)
    assert torch.equal(black.cpu(), torch.zeros(3)) and validation._black(means) is black


@pytest.mark.skipif(torch.cuda.device_count() < 2, reason="needs two GPUs")
def test_second_device():
    scene = random_scene(300, seed=4, isotropic=True)
    out = render(scene, on_cuda("cuda:1"))
    errs = forward_errors(out, render(scene, native), ~analyse(scene).risky, 1.0)
    assert all(e <= FWD_TOL * 10 for e in errs.values()), errs


def test_bad_camera_is_reported_on_cuda():
    scene = random_scene(50, seed=0, isotropic=True)
    leaves = {k: v.cuda() for k, v in scene.leaves(torch.float32).items()}
    bad = leaves["viewmat"].clone()
    bad[0, 0] = float("nan")
    with pytest.raises(ValueError, match="viewmat"):
        gs3lam.rasterize(
            leaves["means"], leaves["quats"], leaves["scales"], leaves["opacities"],
            leaves["colors"], bad, scene.K.cuda(), scene.width, scene.height,
        )  # fmt: skip
    with pytest.raises(ValueError, match="K"):
        gs3lam.rasterize(
            leaves["means"], leaves["quats"], leaves["scales"], leaves["opacities"],
            leaves["colors"], leaves["viewmat"], -scene.K.cuda(), scene.width, scene.height,
        )  # fmt: skip


@pytest.mark.parametrize("name", ["opacities", "colors", "features", "background"])
@pytest.mark.parametrize("value", [float("nan"), float("inf")])
def test_non_finite_appearance_is_reported_on_cuda(name, value):
    """Checked in the projection kernel, reported with the intersection count."""
    scene = random_scene(50, seed=0, isotropic=True)
    leaves = {k: v.cuda() for k, v in scene.leaves(torch.float32).items()}
    leaves[name] = leaves[name].clone()
    leaves[name].view(-1)[-1] = value
    with pytest.raises(ValueError, match=name):
        gs3lam.rasterize(
            leaves["means"], leaves["quats"], leaves["scales"], leaves["opacities"],
            leaves["colors"], leaves["viewmat"], scene.K.cuda(), scene.width, scene.height,
            features=leaves["features"], background=leaves["background"],
        )  # fmt: skip
    # The status word is reset per call: good inputs render again.
    leaves[name] = getattr(scene, name).cuda()
    gs3lam.rasterize(
        leaves["means"], leaves["quats"], leaves["scales"], leaves["opacities"],
        leaves["colors"], leaves["viewmat"], scene.K.cuda(), scene.width, scene.height,
        features=leaves["features"], background=leaves["background"],
    )  # fmt: skip


def test_memory_stays_flat_over_10000_calls():
    scene = random_scene(500, seed=6, isotropic=False)
    leaves = {k: v.cuda().requires_grad_() for k, v in scene.leaves(torch.float32).items()}
    K = scene.K.cuda()

    def step():
        out = gs3lam.rasterize(
            leaves["means"], leaves["quats"], leaves["scales"], leaves["opacities"],
            leaves["colors"], leaves["viewmat"], K, scene.width, scene.height,
            features=leaves["features"], background=leaves["background"],
        )  # fmt: skip
        (out.color.sum() + out.depth.sum() + out.features.sum() + out.alpha.sum()).backward()

    for _ in range(20):
        step()
    torch.cuda.synchronize()
    before = torch.cuda.memory_allocated()
    for _ in range(10_000):
        step()
    torch.cuda.synchronize()
    assert torch.cuda.memory_allocated() - before <= 1024 * 1024


def test_pose_only_backward_matches_full_on_cuda():
    from .test_pose_only import pose_gradient

    scene = random_scene(400, seed=21, isotropic=False)
    up = random_upstream(scene, 5)
    full = pose_gradient(scene, up, detach_gaussians=False, fn=cuda_native)
    pose_only = pose_gradient(scene, up, detach_gaussians=True, fn=cuda_native)
    cpu = pose_gradient(scene, up, detach_gaussians=True)
    assert torch.allclose(pose_only, full, rtol=1e-4, atol=1e-4 * full.abs().max())
    assert torch.allclose(pose_only, cpu, rtol=1e-3, atol=1e-3 * cpu.abs().max())
