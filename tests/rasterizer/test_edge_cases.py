"""Edge cases of the native CPU rasterizer, each checked against the reference or a closed form."""

from __future__ import annotations

import math
from dataclasses import replace

import pytest
import torch

from gs3lam.rasterizer import stages

from .margins import analyse
from .scenes import (
    DIFF_INPUTS,
    OUTPUTS,
    Scene,
    call,
    gradients,
    intrinsics,
    native,
    random_scene,
    random_upstream,
    reference,
    render,
    scene_from_camera_space,
    single_tile_crowd,
    unproject,
)
from .test_backward import rel_l2
from .test_forward import compare_forward

F64 = torch.float64


def maxabs(t: torch.Tensor) -> float:
    return float(t.abs().max()) if t.numel() else 0.0


def assert_matches_reference(scene: Scene, max_risky: float = 0.05, seed: int = 5, m=None):
    """Forward (1e-5) and backward (1e-3 relative L2) agreement away from the edges."""
    m = analyse(scene) if m is None else m
    assert m.risky_fraction <= max_risky, m.summary()
    out_n, out_r = render(scene, native), render(scene, reference, F64)
    for k in OUTPUTS:
        assert bool(torch.isfinite(getattr(out_n, k)).all()), k
    errs = compare_forward(out_n, out_r, ~m.risky, m.z_max)
    assert all(v <= 1e-5 for v in errs.values()), (errs, m.summary())
    assert torch.equal(out_n.radii[m.radius_safe], out_r.radii[m.radius_safe])
    up = random_upstream(scene, seed, ~m.risky)
    g_n = gradients(scene, native, torch.float32, up)
    g_r = gradients(scene, reference, F64, up)
    for k in DIFF_INPUTS:
        assert g_n[k].shape == getattr(scene, k).shape
        assert bool(torch.isfinite(g_n[k]).all()), k
        if g_r[k] is None:
            assert maxabs(g_n[k]) == 0.0, k
        elif float(g_r[k].norm()) == 0.0:
            assert maxabs(g_n[k]) == 0.0, k
        else:
            assert rel_l2(g_n[k], g_r[k]) <= 1e-3, (k, rel_l2(g_n[k], g_r[k]))
    return m, out_n, out_r, g_n, g_r


def background_only_checks(scene: Scene):
    """Nothing is drawn: outputs are the background exactly, and only the
    background gets a gradient, equal to the sum of the colour upstream."""
    out = render(scene, native)
    h, w = scene.height, scene.width
    assert torch.equal(out.color, scene.background.expand(h, w, 3))
    assert torch.equal(out.alpha, torch.zeros(h, w, 1))
    assert torch.equal(out.depth, torch.zeros(h, w, 1))
    assert torch.equal(out.features, torch.zeros(h, w, scene.features.shape[1]))
    assert torch.equal(out.radii, torch.zeros(scene.n, dtype=torch.int32))
    up = random_upstream(scene, 3)
    for fn, dtype in ((native, torch.float32), (reference, F64)):
        g = gradients(scene, fn, dtype, up)
        assert torch.allclose(g["background"], up["color"].sum((0, 1)), rtol=1e-5, atol=1e-5)
        for k in DIFF_INPUTS:
            if k != "background" and g[k] is not None:
                assert g[k].shape == getattr(scene, k).shape
                assert maxabs(g[k]) == 0.0, (fn, k)


def test_no_gaussians():
    scene = replace(
        random_scene(5, seed=0),
        means=torch.zeros(0, 3),
        quats=torch.zeros(0, 4),
        scales=torch.zeros(0, 3),
        opacities=torch.zeros(0),
        colors=torch.zeros(0, 3),
        features=torch.zeros(0, 4),
    )
    background_only_checks(scene)
    # Default background (black) and no features at all.
    leaves = scene.leaves(torch.float32, requires_grad=True)
    out = native(
        leaves["means"],
        leaves["quats"],
        leaves["scales"],
        leaves["opacities"],
        leaves["colors"],
        leaves["viewmat"],
        scene.K,
        scene.width,
        scene.height,
    )
    assert torch.equal(out.color, torch.zeros(scene.height, scene.width, 3))
    assert out.features.shape == (scene.height, scene.width, 0)
    (out.color.sum() + out.alpha.sum() + out.depth.sum()).backward()
    assert leaves["means"].grad.shape == (0, 3)
    assert torch.equal(leaves["viewmat"].grad, torch.zeros(4, 4))


def test_all_gaussians_behind_the_camera():
    g = torch.Generator().manual_seed(1)
    n = 60
    z = -0.5 - 3 * torch.rand(n, generator=g, dtype=F64)
    z[:3] = torch.tensor([0.0, -1e-7, 0.005])  # at the camera centre, just behind, before near
    p = unproject(
        intrinsics(64, 48, 60.0),
        64 * torch.rand(n, generator=g, dtype=F64),
        48 * torch.rand(n, generator=g, dtype=F64),
        z,
    )
    p[0] = 0.0
    scene = scene_from_camera_space(
        p,
        0.05 + 0.1 * torch.rand(n, 3, generator=g, dtype=F64),
        0.5 + 0.4 * torch.rand(n, generator=g, dtype=F64),
        seed=1,
    )
    background_only_checks(scene)
    # Not vacuous: the same Gaussians mirrored in front of the camera are drawn.
    mirrored = p * torch.tensor([1.0, 1.0, -1.0], dtype=F64) + torch.tensor([0.0, 0.0, 0.5])
    front = scene_from_camera_space(mirrored, scene.scales, scene.opacities, seed=1)
    assert float(render(front, native).alpha.max()) > 0.5


def test_gaussians_straddling_the_near_plane():
    """Centres just in front of and just behind near = 0.5 (by 0.005-0.05), next to
    ordinary ones farther away: finite outputs, the ones behind near have radius 0,
    and everything matches the reference."""
    g = torch.Generator().manual_seed(2)
    near, n_near, n_far = 0.5, 40, 60
    offset = 0.005 + 0.045 * torch.rand(n_near, generator=g, dtype=F64)
    offset = offset * torch.where(torch.arange(n_near) % 2 == 0, 1.0, -1.0).to(F64)
    z = torch.cat([near + offset, 2 + 2 * torch.rand(n_far, generator=g, dtype=F64)])
    u = 64 * torch.rand(n_near + n_far, generator=g, dtype=F64)
    v = 48 * torch.rand(n_near + n_far, generator=g, dtype=F64)
    p = unproject(intrinsics(64, 48, 60.0), u, v, z)
    sigma_px = 1.0 + 3.0 * torch.rand(n_near + n_far, generator=g, dtype=F64)
    scales = (sigma_px * z / 60.0)[:, None] * (
        0.6 + 0.8 * torch.rand(z.shape[0], 3, generator=g, dtype=F64)
    )
    opacities = 0.3 + 0.6 * torch.rand(z.shape[0], generator=g, dtype=F64)
    scene = scene_from_camera_space(p, scales, opacities, seed=2, near=near)
    m, out_n, _, g_n, _ = assert_matches_reference(scene)
    assert m.clip_margin > 4e-3
    behind = z < near
    assert int(behind.sum()) == n_near // 2
    assert bool((out_n.radii[behind] == 0).all())
    assert bool((out_n.radii[~behind] > 0).all())
    for k in ("means", "scales", "opacities", "colors"):
        assert float(g_n[k][behind].abs().max()) == 0.0
    in_front = (~behind) & (torch.arange(z.shape[0]) < n_near)
    assert bool((g_n["means"][in_front].abs().amax(1) > 0).all())


def test_one_gaussian_covering_the_whole_image():
    scene = scene_from_camera_space(
        torch.tensor([[0.1, -0.05, 2.0]]),
        torch.tensor([[3.0, 2.0, 1.5]]),
        torch.tensor([0.7]),
        seed=3,
    )
    m, out_n, _, g_n, _ = assert_matches_reference(scene, max_risky=0.0)
    assert int(out_n.radii[0]) > math.hypot(scene.width, scene.height)
    assert float(out_n.alpha.min()) > 0.3
    assert float(g_n["means"].norm()) > 0 and float(g_n["viewmat"].norm()) > 0


def test_more_than_5000_gaussians_in_one_tile():
    scene = single_tile_crowd(n=6000, size=16)
    m = analyse(scene, eps=3e-4)  # ~15x the float32 error of the power (see margins.py)
    assert int(m.visible.sum()) > 5000
    # Pixels blend Gaussians from deep in the 6000-long tile list.
    assert float((m.last_rank > 5000).double().mean()) > 0.9
    m, out_n, *_ = assert_matches_reference(scene, max_risky=0.1, m=m)
    assert float(out_n.alpha.min()) > 0.5


@pytest.mark.parametrize("width, height", [(1, 1), (1, 999), (999, 1), (17, 3)])
def test_degenerate_image_sizes(width, height):
    focal = 60.0
    scene = random_scene(
        300 if width * height > 1 else 80,
        seed=7,
        width=width,
        height=height,
        focal=focal,
        n_features=2,
        clamped_fraction=0.0,
    )
    if width * height == 1:  # concentrate the Gaussians on the one pixel
        g = torch.Generator().manual_seed(7)
        n = scene.n
        z = 1.5 + 2 * torch.rand(n, generator=g, dtype=F64)
        uv = 4 * (torch.rand(n, 2, generator=g, dtype=F64) - 0.5)
        p = unproject(intrinsics(1, 1, focal), uv[:, 0], uv[:, 1], z)
        scales = (1 + 2 * torch.rand(n, 3, generator=g, dtype=F64)) * z[:, None] / focal
        scene = scene_from_camera_space(
            p,
            scales,
            0.05 + 0.3 * torch.rand(n, generator=g, dtype=F64),
            seed=7,
            width=1,
            height=1,
            focal=focal,
        )
    m, out_n, out_r, g_n, _ = assert_matches_reference(
        scene, max_risky=0.0 if width * height == 1 else 0.05
    )
    assert out_n.color.shape == (height, width, 3)
    assert int(m.contributing.sum()) >= 5
    assert float((out_r.alpha > 0).double().mean()) > 0.5


@pytest.mark.parametrize("channels", [0, 1, 16, 64, 200])
def test_feature_channels(channels):
    scene = random_scene(200, seed=8, width=32, height=24, focal=30.0, n_features=channels)
    m, out_n, out_r, g_n, g_r = assert_matches_reference(scene)
    assert out_n.features.shape == (24, 32, channels)
    assert g_n["features"].shape == (200, channels)
    if channels:
        assert float(out_r.features.abs().max()) > 0.1
        assert float(g_r["features"].norm()) > 1.0


def _z_rotation_viewmat(angle: float, t=(0.1, -0.2, 0.5)) -> torch.Tensor:
    """Rotation about the optical axis only: camera z = world z + t_z exactly, in any precision."""
    c, s = math.cos(angle), math.sin(angle)
    vm = torch.eye(4, dtype=F64)
    vm[:2, :2] = torch.tensor([[c, -s], [s, c]], dtype=F64)
    vm[:3, 3] = torch.tensor(t, dtype=F64)
    return vm


def _native_depths(scene: Scene) -> torch.Tensor:
    cam = stages.Camera(scene.viewmat, scene.K, scene.width, scene.height, scene.near, scene.far)
    return stages.project(scene.means, scene.quats, scene.scales, scene.opacities, cam).depths


def test_identical_depths_keep_index_order():
    """Gaussians at exactly the same depth are blended in index order (lower index
    in front), like the reference's stable sort, on every pixel of every tile."""
    g = torch.Generator().manual_seed(9)
    n = 150
    vm = _z_rotation_viewmat(0.7)
    K = intrinsics(64, 48, 60.0)
    zc = torch.where(torch.arange(n) % 3 == 0, 2.0, 3.0).to(F64)  # two depth levels
    uv = torch.rand(n, 2, generator=g, dtype=F64) * torch.tensor([64.0, 48.0], dtype=F64)
    p_cam = unproject(K, uv[:, 0], uv[:, 1], zc)
    world = (p_cam - vm[:3, 3]) @ vm[:3, :3]
    world[:, 2] = zc - vm[2, 3]  # exact in float32: z_cam = z_world + t_z
    scene = scene_from_camera_space(
        p_cam,
        0.05 + 0.1 * torch.rand(n, 3, generator=g, dtype=F64),
        0.3 + 0.6 * torch.rand(n, generator=g, dtype=F64),
        seed=9,
        viewmat=vm,
    )
    scene = replace(scene, means=world.to(torch.float32))
    depths = _native_depths(scene)
    assert int(torch.unique(depths).numel()) == 2  # exact ties in float32
    m = analyse(scene, eps_depth=0.0)  # ties are not a risk here: both sides use index order
    out_n, out_r = render(scene, native), render(scene, reference, F64)
    errs = compare_forward(out_n, out_r, ~m.risky, m.z_max)
    assert m.risky_fraction <= 0.05 and all(v <= 1e-5 for v in errs.values()), errs
    # Reversing the index order changes the image: the order is really tested.
    rev = replace(
        scene,
        **{
            k: getattr(scene, k).flip(0)
            for k in ("means", "quats", "scales", "opacities", "colors", "features")
        },
    )
    assert float((render(rev, native).color - out_n.color).abs().max()) > 0.05


def test_stack_at_one_point_lower_index_in_front():
    """Gaussians with identical means (hence identical depth and screen position):
    the pixel under them composites them front to back in index order."""
    n = 4
    colours = torch.eye(4, 3, dtype=torch.float32)  # red, green, blue, black
    colours[3] = 0.5
    opac = torch.tensor([0.6, 0.8, 0.7, 0.9])
    sigma = torch.tensor([2.0, 3.0, 2.5, 4.0])
    z = 2.0
    scene = scene_from_camera_space(
        torch.tensor([[0.0, 0.0, z]] * n),
        (sigma * z / 60.0)[:, None],
        opac,
        width=33,
        height=25,
        viewmat=_z_rotation_viewmat(0.3),
    )
    scene = replace(scene, colors=colours, means=scene.means[:1].expand(n, 3).contiguous())
    assert int(torch.unique(_native_depths(scene)).numel()) == 1

    def expected(order):
        T, c = 1.0, torch.zeros(3, dtype=F64)
        for i in order:  # the pixel at the projected centre: G = 1
            c += T * float(opac[i]) * colours[i].double()
            T *= 1 - float(opac[i])
        return c + T * scene.background.double()

    u, v = 16, 12  # the principal point: the mean is on the optical axis
    out = render(scene, native)
    assert torch.allclose(out.color[v, u].double(), expected(range(n)), atol=1e-5)
    assert torch.allclose(out.color, render(scene, reference, F64).color.float(), atol=1e-5)
    perm = torch.tensor([2, 0, 3, 1])
    shuffled = replace(
        scene,
        **{
            k: getattr(scene, k)[perm]
            for k in ("means", "quats", "scales", "opacities", "colors", "features")
        },
    )
    out_p = render(shuffled, native)
    assert torch.allclose(out_p.color[v, u].double(), expected(perm.tolist()), atol=1e-5)
    assert float((out_p.color[v, u] - out.color[v, u]).abs().max()) > 0.05


def test_background_exact_where_uncovered_and_its_gradient():
    scene = random_scene(150, seed=10, isotropic=True)
    # Keep only Gaussians that project into the left half of the image.
    cam = stages.Camera(scene.viewmat, scene.K, scene.width, scene.height, scene.near, scene.far)
    proj = stages.project(scene.means, scene.quats, scene.scales, scene.opacities, cam)
    left = proj.means2d[:, 0] < 20
    scene = replace(
        scene,
        **{
            k: getattr(scene, k)[left]
            for k in ("means", "quats", "scales", "opacities", "colors", "features")
        },
    )
    out = render(scene, native)
    uncovered = out.alpha[..., 0] == 0
    assert 0.2 < float(uncovered.double().mean()) < 0.8
    bg = scene.background.expand_as(out.color)
    assert torch.equal(out.color[uncovered], bg[uncovered])
    assert bool((out.depth[uncovered] == 0).all()) and bool((out.features[uncovered] == 0).all())

    up = random_upstream(scene, 12)
    g_n = gradients(scene, native, torch.float32, up)
    T_final = 1 - out.alpha.double()
    expect = (T_final * up["color"]).sum((0, 1))
    assert torch.allclose(g_n["background"], expect, rtol=1e-5, atol=1e-4)
    assert float((expect - up["color"].sum((0, 1))).abs().max()) > 1.0  # T matters


@pytest.fixture
def restore_threads():
    n = torch.get_num_threads()
    yield
    torch.set_num_threads(n)


def _run_all(scene: Scene, up):
    leaves = scene.leaves(torch.float32, requires_grad=True)
    out = call(native, scene, leaves)
    sum((getattr(out, k) * up[k].float()).sum() for k in OUTPUTS).backward()
    return (
        [getattr(out, k).detach() for k in OUTPUTS]
        + [out.radii]
        + [leaves[k].grad for k in DIFF_INPUTS]
    )


def test_deterministic_across_runs_and_thread_counts(restore_threads):
    scene = random_scene(600, seed=11)
    up = random_upstream(scene, 13)
    torch.set_num_threads(2)
    first = _run_all(scene, up)
    for _ in range(2):
        again = _run_all(scene, up)
        assert all(torch.equal(a, b) for a, b in zip(first, again))
    torch.set_num_threads(1)
    single = _run_all(scene, up)
    for a, b in zip(first[:4], single[:4]):
        assert float((a - b).abs().max()) <= 1e-6
    assert torch.equal(first[4], single[4])
    for a, b in zip(first[5:], single[5:]):
        assert rel_l2(a, b) <= 1e-6


def test_non_contiguous_inputs_give_the_same_result():
    scene = random_scene(200, seed=12, n_features=6)
    up = random_upstream(scene, 14)
    ref = _run_all(scene, up)

    def strided(t: torch.Tensor) -> torch.Tensor:
        wide = torch.zeros(*t.shape[:-1], 2 * t.shape[-1]) if t.dim() else t
        wide[..., ::2] = t
        return wide[..., ::2]

    leaves = {k: strided(getattr(scene, k).clone()).requires_grad_() for k in DIFF_INPUTS}
    assert not leaves["means"].is_contiguous() and not leaves["viewmat"].is_contiguous()
    out = call(native, scene, leaves)
    sum((getattr(out, k) * up[k].float()).sum() for k in OUTPUTS).backward()
    got = (
        [getattr(out, k).detach() for k in OUTPUTS]
        + [out.radii]
        + [leaves[k].grad for k in DIFF_INPUTS]
    )
    assert all(torch.equal(a, b) for a, b in zip(ref, got))


def test_non_finite_gaussians_are_culled():
    """A NaN or infinite Gaussian (e.g. after a diverged optimiser step) is culled:
    the image is that of the other Gaussians, and all gradients stay finite."""
    scene = random_scene(100, seed=13)
    bad = scene.means.clone()
    bad[0, 0], bad[1, 2], bad[2] = float("nan"), float("inf"), float("-inf")
    scales = scene.scales.clone()
    scales[3] = float("nan")
    broken = replace(scene, means=bad, scales=scales)
    keep = torch.arange(scene.n) >= 4
    clean = replace(
        scene,
        **{
            k: getattr(scene, k)[keep]
            for k in ("means", "quats", "scales", "opacities", "colors", "features")
        },
    )
    out_b, out_c = render(broken, native), render(clean, native)
    assert bool((out_b.radii[:4] == 0).all())
    for k in OUTPUTS:
        assert torch.equal(getattr(out_b, k), getattr(out_c, k)), k
    g = gradients(broken, native, torch.float32, random_upstream(scene, 15))
    for k in DIFF_INPUTS:
        assert bool(torch.isfinite(g[k]).all()), k


@pytest.mark.parametrize("threads", [1, 2, 3])
def test_records_packed_by_binning_or_by_the_blend_blend_alike(threads, restore_threads):
    """rasterize() has binning pack the blend's records while it sorts (CPU); a blend
    after binning without them packs them itself. Both must give the same outputs."""
    torch.set_num_threads(threads)
    scene = random_scene(3000, seed=21, width=70, height=50)
    cam = stages.Camera(scene.viewmat, scene.K, scene.width, scene.height, scene.near, scene.far)
    proj = stages.project(scene.means, scene.quats, scene.scales, scene.opacities, cam)
    appearance = (scene.colors.float(), scene.features.float())
    outs = []
    for given in (appearance, None):
        bins = stages.bin_gaussians(proj, cam, given)
        assert (bins.packed is not None) == (given is not None)
        outs.append(stages.blend(proj, bins, scene.opacities, *appearance, scene.background, cam))
    assert float(outs[0].transmittance.min()) < 0.5  # the Gaussians do cover pixels
    for k in ("color", "features", "depth", "transmittance", "n_contrib"):
        assert torch.equal(getattr(outs[0], k), getattr(outs[1], k)), k
