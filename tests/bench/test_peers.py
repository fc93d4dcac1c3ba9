"""The peer adapters against fake peer modules (tests/bench/fake_peers.py) that render with
gs3lam after undoing the peer's conventions: a right conversion gives our image, a wrong one
is caught by the image check and the peer is not timed."""

import dataclasses
import sys
from typing import NamedTuple

import pytest
import torch

import gs3lam
from gs3lam.bench import peers
from gs3lam.bench.boxroom import make_boxroom
from gs3lam.bench.image_check import compare_images
from gs3lam.bench.peers import (
    MAX_OPACITY,
    NEAR_PLANE,
    PeerUnavailable,
    benchmark_scene,
    gsplat_backend,
    splatam_backend,
)
from gs3lam.bench.raster import RasterSettings, run_raster_benchmark

from .fake_peers import GaussianRasterizer, fake_gsplat_module, fake_inria_module

CPU = torch.device("cpu")


@pytest.fixture
def fake_peers(monkeypatch):
    monkeypatch.setitem(sys.modules, "diff_gaussian_rasterization", fake_inria_module())
    monkeypatch.setitem(sys.modules, "gsplat", fake_gsplat_module())


@pytest.fixture
def no_peers(monkeypatch):
    monkeypatch.setitem(sys.modules, "diff_gaussian_rasterization", None)  # import fails
    monkeypatch.setitem(sys.modules, "gsplat", None)


def settings(tmp_path=None, isotropic=True, **kw):
    return RasterSettings(
        sizes=[3000],
        resolutions=[(64, 48)],
        device=CPU,
        isotropic=isotropic,
        warmup=0,
        iters=1,
        check_image_dir=tmp_path,
        **kw,
    )


def by_backend(rows):
    return {row["backend"]: row for row in rows}


def test_absent_peers_are_reported_not_installed(no_peers):
    rows = by_backend(run_raster_benchmark(settings(), [splatam_backend(), gsplat_backend()]))
    assert rows["gs3lam"]["status"] == "ok"
    assert rows["splatam"]["status"] == "not installed"
    assert rows["gsplat"]["status"] == "not installed"
    assert "forward" not in rows["splatam"]


@pytest.mark.parametrize("isotropic", [True, False])
def test_converted_peers_draw_our_image_and_are_timed(fake_peers, isotropic):
    GaussianRasterizer.calls = 0
    rows = by_backend(
        run_raster_benchmark(settings(isotropic=isotropic), [splatam_backend(), gsplat_backend()])
    )
    ours = rows["gs3lam"]
    assert ours["status"] == "ok" and "image_check" not in ours
    names = ["gsplat"] + (["splatam"] if isotropic else [])
    for name in names:
        row = rows[name]
        assert row["status"] == "ok", row["status"]
        assert row["image_check"]["passed"]
        assert row["image_check"]["mean_abs"] < 1e-5
        assert row["forward"]["median_ms"] > 0 and row["forward_backward"]["median_ms"] > 0
        speedup = row["gs3lam_speedup"]
        assert speedup["forward"] == pytest.approx(
            row["forward"]["median_ms"] / ours["forward"]["median_ms"]
        )
    if isotropic:
        # SplaTAM's way: an RGB pass and a depth/silhouette pass per render.
        # check (2) + warm-up 0 + one forward (2) + one forward+backward (2)
        assert GaussianRasterizer.calls == 6
    else:
        assert "isotropic" in rows["splatam"]["status"]


def test_a_missing_half_pixel_shift_is_caught_and_not_timed(fake_peers, monkeypatch, tmp_path):
    monkeypatch.setattr(peers, "PEER_PIXEL_CENTRE_OFFSET", 0.0)  # forget the +0.5 on cx, cy
    rows = by_backend(
        run_raster_benchmark(settings(tmp_path), [splatam_backend(), gsplat_backend()])
    )
    for name in ("splatam", "gsplat"):
        row = rows[name]
        assert row["status"].startswith("not timed: image differs"), row["status"]
        assert not row["image_check"]["passed"]
        assert row["image_check"]["mean_abs"] > 2 * row["image_check"]["mean_tolerance"]
        assert "forward" not in row and "gs3lam_speedup" not in row
        assert (tmp_path / f"check_{name}_3000_64x48.png").is_file()


def test_a_wrong_quaternion_order_is_caught(fake_peers, monkeypatch):
    render = peers._gsplat_render

    def xyzw_render(rasterization, Ks, means, quats, *args, **kw):
        return render(rasterization, Ks, means, quats[:, [1, 2, 3, 0]], *args, **kw)

    monkeypatch.setattr(peers, "_gsplat_render", xyzw_render)
    rows = by_backend(run_raster_benchmark(settings(isotropic=False), [gsplat_backend()]))
    assert rows["gsplat"]["status"].startswith("not timed: image differs")


def test_a_transposed_projection_is_caught(fake_peers, monkeypatch):
    values = peers.inria_settings_values

    def untransposed(*args):
        v = values(*args)
        return {**v, "projmatrix": v["projmatrix"].transpose(1, 2).contiguous()}

    monkeypatch.setattr(peers, "inria_settings_values", untransposed)
    rows = by_backend(run_raster_benchmark(settings(), [splatam_backend()]))
    assert rows["splatam"]["status"].startswith(("not timed", "error"))
    assert "forward" not in rows["splatam"]


def test_splatam_adapter_gives_gradients_to_the_map_and_the_pose(fake_peers):
    scene = benchmark_scene(make_boxroom(2000, 48, 36, 4, isotropic=True))
    render = splatam_backend().make(scene)
    kw = scene.as_kwargs()
    leaves = {
        k: kw[k].clone().requires_grad_(True)
        for k in ("means", "scales", "opacities", "colors", "viewmat")
    }
    out = render(**{**kw, **leaves})
    assert out.color.shape == (36, 48, 3) and out.depth.shape == (36, 48, 2)
    assert out.alpha.shape == (36, 48, 1) and out.features.shape == (36, 48, 0)
    (out.color.abs().mean() + out.depth.abs().mean() + out.alpha.abs().mean()).backward()
    for name, leaf in leaves.items():
        assert leaf.grad is not None and leaf.grad.abs().sum() > 0, name
    # The depth/silhouette pass renders (sum w z, 1 - T, sum w z^2): its alpha is ours.
    ours = gs3lam.rasterize(**kw, near=NEAR_PLANE)
    torch.testing.assert_close(out.alpha.detach(), ours.alpha, atol=1e-5, rtol=0)
    torch.testing.assert_close(out.depth[..., :1].detach(), ours.depth, atol=1e-4, rtol=1e-4)


def test_gsplat_adapter_renders_features_and_expected_depth(fake_peers):
    scene = benchmark_scene(make_boxroom(2000, 48, 36, 5))
    out = gsplat_backend().make(scene)(**scene.as_kwargs())
    ours = gs3lam.rasterize(**scene.as_kwargs(), near=NEAR_PLANE)
    torch.testing.assert_close(out.features, ours.features, atol=1e-5, rtol=1e-5)
    expected_depth = ours.depth / ours.alpha.clamp_min(1e-10)
    torch.testing.assert_close(out.depth, expected_depth, atol=1e-4, rtol=1e-4)


def test_benchmark_scene_caps_opacity_below_every_alpha_clamp():
    scene = make_boxroom(20_000, 32, 24)
    assert float(scene.opacities.max()) > MAX_OPACITY  # the cap does something here
    capped = benchmark_scene(scene)
    assert capped.opacities.max() <= torch.tensor(MAX_OPACITY)  # both float32
    assert torch.equal(capped.means, scene.means)


def test_settings_of_later_inria_versions_are_filled_and_unknown_fields_refused():
    class WithDebug(NamedTuple):
        image_height: int
        image_width: int
        bg: torch.Tensor
        scale_modifier: float
        viewmatrix: torch.Tensor
        projmatrix: torch.Tensor
        sh_degree: int
        campos: torch.Tensor
        prefiltered: bool
        debug: bool

    values = peers.inria_settings_values(torch.eye(3) * 50, 64, 48, CPU)
    made = peers._make_settings(WithDebug, values)
    assert made.debug is False and made.image_width == 64

    class Unknown(NamedTuple):
        image_height: int
        mystery: float

    with pytest.raises(PeerUnavailable, match="mystery"):
        peers._make_settings(Unknown, values)


def test_a_broken_peer_install_is_reported(monkeypatch):
    def broken_import(name):
        raise OSError("libcudart.so.12: cannot open shared object file")

    monkeypatch.setattr(peers.importlib, "import_module", broken_import)
    with pytest.raises(PeerUnavailable, match="import failed: OSError: libcudart"):
        gsplat_backend().make(make_boxroom(10, 8, 6))


def off_centre(scene):
    K = scene.K.clone()
    K[0, 2] += 7.3
    K[1, 2] -= 4.1
    return dataclasses.replace(scene, K=K)


def test_an_off_centre_principal_point_is_converted_too(fake_peers):
    scene = off_centre(benchmark_scene(make_boxroom(3000, 64, 48, 4, isotropic=True)))
    ours = gs3lam.rasterize(**scene.as_kwargs(), near=NEAR_PLANE).color
    for backend in (splatam_backend(), gsplat_backend()):
        theirs = backend.make(scene)(**scene.as_kwargs()).color
        torch.testing.assert_close(theirs, ours, atol=1e-5, rtol=0)


def test_a_mirrored_principal_point_is_caught(fake_peers, monkeypatch):
    projection = peers.inria_projection

    def mirrored(K, width, height, znear, zfar):
        P = projection(K, width, height, znear, zfar)
        P[0, 2] = -P[0, 2]  # cx measured from the right edge
        return P

    monkeypatch.setattr(peers, "inria_projection", mirrored)
    scene = off_centre(benchmark_scene(make_boxroom(3000, 64, 48, 4, isotropic=True)))
    ours = gs3lam.rasterize(**scene.as_kwargs(), near=NEAR_PLANE).color
    theirs = splatam_backend().make(scene)(**scene.as_kwargs()).color
    assert not compare_images(ours, theirs).passed


def test_the_sync_free_variant_renders_our_image_within_its_capacity():
    rows = by_backend(run_raster_benchmark(settings(), [peers.sync_free_backend()]))
    row = rows["gs3lam-nosync"]
    assert row["status"] == "ok"
    assert row["image_check"]["passed"] and row["image_check"]["max_abs"] == 0.0
    scene = benchmark_scene(make_boxroom(3000, 64, 48, 16, seed=0, device=CPU))
    fn = peers.sync_free_backend().make(scene)
    out = fn(**scene.as_kwargs())
    assert fn.keywords["max_intersections"] == int(out.intersections) and int(out.status) == 0
