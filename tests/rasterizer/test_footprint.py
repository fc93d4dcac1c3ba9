"""Tile lists: a Gaussian is listed in exactly the tiles its footprint reaches.

The binning cuts each Gaussian to the pixels where it can contribute (3-sigma
ellipse and alpha >= 1/255, csrc/core/bin.h). These tests check that the cut
never drops a pixel the blend would use, and that it is tighter than the
3-sigma square, which is what it is for.
"""

from __future__ import annotations

import dataclasses
import math

import pytest
import torch

from gs3lam.rasterizer import stages

from .scenes import native, reference, render, scene_from_camera_space

TILE = 16


def faint_elongated_scene(n: int = 300, seed: int = 3, anisotropic: bool = True):
    """Needle-like Gaussians at every angle, opacities from below 1/255 to 1."""
    g = torch.Generator().manual_seed(seed)
    w, h, f = 96, 64, 70.0
    z = 2.0 + 2.0 * torch.rand(n, generator=g, dtype=torch.float64)
    u = -4 + (w + 8) * torch.rand(n, generator=g, dtype=torch.float64)
    v = -4 + (h + 8) * torch.rand(n, generator=g, dtype=torch.float64)
    p = torch.stack([(u - (w - 1) / 2) * z / f, (v - (h - 1) / 2) * z / f, z], dim=-1)
    if anisotropic:
        long = 0.05 + 0.4 * torch.rand(n, 1, generator=g, dtype=torch.float64)
        scales = torch.cat([long, long / 30, long / 30], dim=1)
    else:
        scales = 0.02 + 0.1 * torch.rand(n, 1, generator=g, dtype=torch.float64)
    # Log-uniform opacities between 0.5/255 and 1.
    opacities = torch.exp(
        math.log(0.5 / 255) * torch.rand(n, generator=g, dtype=torch.float64)
    ).clamp(max=0.999)
    return scene_from_camera_space(p, scales, opacities, seed=seed, width=w, height=h, focal=f)


def listed_tiles(scene) -> tuple[list[set[int]], stages.Projection]:
    cam = stages.Camera(scene.viewmat, scene.K, scene.width, scene.height, scene.near, scene.far)
    proj = stages.project(scene.means, scene.quats, scene.scales, scene.opacities, cam)
    bins = stages.bin_gaussians(proj, cam)
    tiles: list[set[int]] = [set() for _ in range(scene.n)]
    starts = bins.tile_starts.tolist()
    ids = bins.sorted_ids.tolist()
    for t in range(len(starts) - 1):
        for k in range(starts[t], starts[t + 1]):
            tiles[ids[k]].add(t)
    return tiles, proj


@pytest.mark.parametrize("anisotropic", [True, False])
def test_every_contributing_pixel_is_in_a_listed_tile(anisotropic):
    scene = faint_elongated_scene(anisotropic=anisotropic)
    tiles, proj = listed_tiles(scene)
    w, h = scene.width, scene.height
    tiles_x = (w + TILE - 1) // TILE
    ys, xs = torch.meshgrid(torch.arange(h), torch.arange(w), indexing="ij")
    pixel_tile = (ys // TILE) * tiles_x + xs // TILE
    checked = 0
    for i in torch.nonzero(proj.radii > 0).squeeze(1).tolist():
        a, b, c = proj.conics[i].double()
        dx = xs.double() - proj.means2d[i, 0].double()
        dy = ys.double() - proj.means2d[i, 1].double()
        power = -0.5 * (a * dx * dx + c * dy * dy) - b * dx * dy
        alpha = float(scene.opacities[i]) * torch.exp(power)
        # Slightly wider than the blend's own test, so rounding cannot hide a miss.
        reach = (power >= -4.5 - 1e-5) & (alpha >= (1 - 1e-5) / 255)
        needed = set(pixel_tile[reach].unique().tolist())
        assert needed <= tiles[i], f"Gaussian {i}: tiles {sorted(needed - tiles[i])} missing"
        checked += bool(needed)
    assert checked > 50  # the scene does reach the image


def test_footprint_is_tighter_than_the_three_sigma_square():
    scene = faint_elongated_scene()
    tiles, proj = listed_tiles(scene)
    square = 0
    for i in torch.nonzero(proj.radii > 0).squeeze(1).tolist():
        r = int(proj.radii[i])
        u, v = proj.means2d[i].tolist()
        x0, x1 = max(math.ceil(u - r), 0), min(math.floor(u + r), scene.width - 1)
        y0, y1 = max(math.ceil(v - r), 0), min(math.floor(v + r), scene.height - 1)
        if x0 <= x1 and y0 <= y1:
            square += (x1 // TILE - x0 // TILE + 1) * (y1 // TILE - y0 // TILE + 1)
    listed = sum(len(t) for t in tiles)
    assert listed == int(proj.tiles_touched.sum())
    assert listed < 0.6 * square, (listed, square)


def test_too_faint_gaussians_are_listed_nowhere():
    scene = faint_elongated_scene(anisotropic=False)
    tiles, proj = listed_tiles(scene)
    faint = (scene.opacities < 0.99 / 255) & (proj.radii > 0)
    assert int(faint.sum()) > 5
    assert all(not tiles[i] for i in torch.nonzero(faint).squeeze(1).tolist())
    assert int(proj.tiles_touched[faint].sum()) == 0


def test_faint_elongated_scene_renders_like_the_reference():
    scene = faint_elongated_scene()
    out_n, out_r = render(scene, native), render(scene, reference, torch.float64)
    for k in ("color", "features", "alpha"):
        err = float((getattr(out_n, k).double() - getattr(out_r, k)).abs().max())
        assert err <= 1e-5, (k, err)
    assert float(out_r.alpha.max()) > 0.3  # not an empty image


def test_binning_from_the_projections_tile_sets_equals_walking_the_footprints():
    """The CPU projection hands binning each footprint's tiles (a 64-bit set over its tile
    rectangle; larger rectangles are walked again): both ways give the same lists."""
    g = torch.Generator().manual_seed(5)
    n, w, h, f = 400, 320, 240, 250.0
    z = 1.0 + 3.0 * torch.rand(n, generator=g, dtype=torch.float64)
    u, v = (
        w * torch.rand(n, generator=g, dtype=torch.float64),
        h * torch.rand(n, generator=g, dtype=torch.float64),
    )
    p = torch.stack([(u - (w - 1) / 2) * z / f, (v - (h - 1) / 2) * z / f, z], dim=-1)
    # From a pixel or two to a third of the image across.
    scales = torch.exp(
        math.log(0.004) + math.log(100.0) * torch.rand(n, 1, generator=g, dtype=torch.float64)
    )
    scene = scene_from_camera_space(p, scales, torch.full((n,), 0.9, dtype=torch.float64), seed=5,
                                    width=w, height=h, focal=f)  # fmt: skip
    cam = stages.Camera(scene.viewmat, scene.K, w, h, scene.near, scene.far)
    proj = stages.project(scene.means, scene.quats, scene.scales, scene.opacities, cam)
    width = proj.tile_sets[:, 1] >> 32  # TileSet {mask, first_tile, width}, little-endian
    listed = proj.tiles_touched > 0
    assert bool((listed & (width > 0)).any()), "no Gaussian took the tile-set path"
    assert bool((listed & (width == 0)).any()), "no footprint rectangle exceeded 64 tiles"
    walked = stages.bin_gaussians(dataclasses.replace(proj, tile_sets=None), cam)
    from_sets = stages.bin_gaussians(proj, cam)
    assert walked.sorted_ids.numel() == int(proj.tiles_touched.sum())
    assert torch.equal(from_sets.tile_starts, walked.tile_starts)
    assert torch.equal(from_sets.sorted_ids, walked.sorted_ids)
