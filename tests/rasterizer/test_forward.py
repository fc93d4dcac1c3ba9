"""Forward pass of the native CPU rasterizer against the float64 dense reference.

Errors (native float32 vs reference float64 on the same float32 inputs):
  color, features, alpha: max |native - reference| <= 1e-5;
  depth: max |d_native - d_ref| / z_max <= 1e-5, relative to the depth scale
         z_max = the largest camera depth of a visible Gaussian (depth = sum w_i z_i
         <= z_max). Per-pixel relative error is ill-conditioned where one faint edge
         contribution dominates: there it is the relative error of that alpha, i.e.
         the absolute float32 error of the exponent (up to ~3e-5 near the 3-sigma cut).
Only pixels away from the renderer's discontinuities are compared (see margins.py);
each test asserts that these are at least 95 % of the image.
"""

from __future__ import annotations

import math

import pytest
import torch

from .cases import CASES, MAX_RISKY_FRACTION, check_exercised, prepared
from .scenes import native, reference, render, scene_from_camera_space

TOL = 1e-5


def compare_forward(out_n, out_r, keep: torch.Tensor, z_max: float) -> dict[str, float]:
    """Max errors over pixels where keep [H, W] is True (depth relative to z_max)."""
    errs = {
        k: float((getattr(out_n, k).double() - getattr(out_r, k))[keep].abs().max())
        for k in ("color", "features", "alpha")
        if getattr(out_r, k).shape[-1] > 0
    }
    errs["depth"] = float((out_n.depth.double() - out_r.depth)[keep].abs().max()) / z_max
    return errs


@pytest.mark.parametrize("name", list(CASES))
def test_forward_matches_reference(name):
    scene, m = prepared(name)
    out_n = render(scene, native)
    out_r = render(scene, reference, torch.float64)
    assert m.risky_fraction <= MAX_RISKY_FRACTION, m.summary()
    errs = compare_forward(out_n, out_r, ~m.risky, m.z_max)
    assert all(v <= TOL for v in errs.values()), f"{errs}; {m.summary()}"

    # Shapes and dtypes of the outputs.
    h, w, c = scene.height, scene.width, scene.features.shape[1]
    assert out_n.color.shape == (h, w, 3) and out_n.features.shape == (h, w, c)
    assert out_n.depth.shape == (h, w, 1) and out_n.alpha.shape == (h, w, 1)
    assert out_n.color.dtype == torch.float32 and out_n.radii.dtype == torch.int32


@pytest.mark.parametrize("name", list(CASES))
def test_forward_is_not_trivial(name):
    """The comparison above means something: the image is covered, most Gaussians
    are on screen and contribute, and the scene exercises the edges it is meant to."""
    scene, m = prepared(name)
    out_r = render(scene, reference, torch.float64)
    alpha = out_r.alpha[..., 0]
    assert float((alpha > 0.5).double().mean()) >= CASES[name].min_opaque_fraction
    assert float((alpha > 0).double().mean()) >= 0.8
    assert int(m.visible.sum()) >= 0.8 * scene.n
    assert int(m.contributing.sum()) >= 0.75 * scene.n
    check_exercised(m, CASES[name].exercises)
    # Colours, features and depth vary across the image (not a constant fill).
    assert float(out_r.color.std()) > 0.05 and float(out_r.depth.std()) > 0.1
    # No Gaussian sits near the near/far cut (that would flip it on or off).
    assert m.clip_margin > 1e-2


@pytest.mark.parametrize("name", list(CASES))
def test_radii_equal_reference(name):
    scene, m = prepared(name)
    out_n = render(scene, native)
    out_r = render(scene, reference, torch.float64)
    assert out_n.radii.shape == (scene.n,)
    # ceil(3 sqrt(lambda)) within 1e-3 of an integer could round either way in float32.
    assert int((~m.radius_safe).sum()) <= max(2, scene.n // 100), m.summary()
    safe = m.radius_safe
    assert torch.equal(out_n.radii[safe], out_r.radii[safe])
    assert int((out_n.radii[safe] > 0).sum()) >= 0.8 * scene.n


def test_single_gaussian_matches_closed_form():
    """An isotropic Gaussian on the optical axis of an unrotated camera: the screen
    covariance is (f s / z)^2 + 0.3 px^2 in both axes, so every output has a closed
    form, independent of both implementations."""
    w, h, f, z, s, o = 33, 25, 50.0, 2.0, 0.1, 0.8
    scene = scene_from_camera_space(
        torch.tensor([[0.0, 0.0, z]]),
        torch.tensor([[s]]),
        torch.tensor([o]),
        width=w,
        height=h,
        focal=f,
        viewmat=torch.eye(4, dtype=torch.float64),
    )
    var = (f * s / z) ** 2 + 0.3
    ys, xs = torch.meshgrid(
        torch.arange(h, dtype=torch.float64), torch.arange(w, dtype=torch.float64), indexing="ij"
    )
    power = -0.5 * ((xs - (w - 1) / 2) ** 2 + (ys - (h - 1) / 2) ** 2) / var
    alpha = torch.clamp(o * torch.exp(power), max=0.99)
    alpha = torch.where((power >= -4.5) & (alpha >= 1 / 255), alpha, torch.zeros_like(alpha))
    colour = scene.colors[0].double()
    bg = scene.background.double()
    for fn in (native, reference):
        out = render(scene, fn, torch.float32)
        assert torch.allclose(out.alpha[..., 0].double(), alpha, atol=1e-6, rtol=0)
        assert torch.allclose(out.depth[..., 0].double(), alpha * z, atol=1e-6, rtol=0)
        expect = alpha[..., None] * colour + (1 - alpha[..., None]) * bg
        assert torch.allclose(out.color.double(), expect, atol=1e-6, rtol=0)
        assert int(out.radii[0]) == math.ceil(3 * math.sqrt(var))
    # Pixel-centre convention: the peak is at the middle pixel, the image symmetric.
    out = render(scene, native)
    a = out.alpha[..., 0]
    assert int(a.argmax()) == (h // 2) * w + w // 2
    assert torch.allclose(a, a.flip(0).flip(1), atol=1e-6)
    assert int((a > 0).sum()) > 50
