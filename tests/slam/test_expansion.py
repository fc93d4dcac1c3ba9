"""Adaptive expansion (paper §3.3, Eq. 11): new Gaussians only where the map does not explain
the frame, initialised as the paper says (opacity 0.5, scale d / f, identity rotation, the
pixel's colour, random features in about [-1.77, 1.77]).

The map covers the left half of a 64x48 demo frame (one Gaussian per pixel, as frame 0
initialisation makes them); expansion with the whole frame must fill the right half only.
"""

from __future__ import annotations

import dataclasses
import math

import pytest
import torch

from gs3lam.slam.field import SGField, gaussians_from_pixels
from gs3lam.slam.mapping import ExpansionSettings, expand, unobserved_mask
from gs3lam.slam.pose import invert_rigid
from gs3lam.slam.render import render_field

from .helpers import demo_scene, frame_tensors, left_half_field, project

W, H = 64, 48
SETTINGS = ExpansionSettings(
    enabled=True, use_unobserved_mask=True, tau_unobs=0.5, depth_error_factor=50.0,
    random_fraction=0.05,
)  # fmt: skip
FEATURE_BOUND = math.sqrt(math.pi)  # 0.5 / C0 = 1.7725: the authors' (u - 0.5) / C0


@pytest.fixture()
def frame():
    """Demo frame 0 with a 6x6 depth hole in the right half (rows 10-15, columns 45-50)."""
    f = frame_tensors(demo_scene(1, W, H), 0)
    depth = f.depth.clone()
    depth[10:16, 45:51] = 0.0
    return dataclasses.replace(f, depth=depth)


def columns() -> torch.Tensor:
    return torch.arange(W)[None].expand(H, W)


def render_unobserved(field, frame, s=SETTINGS) -> torch.Tensor:
    with torch.no_grad():
        r = render_field(field, invert_rigid(frame.gt_c2w).float(), frame.K, W, H, semantics=False)
    return unobserved_mask(r.alpha, r.depth, frame.depth, s.tau_unobs, s.depth_error_factor)


def new_pixels(field, start: int, frame):
    """Integer pixel (v, u) of each Gaussian from row `start` on, checked to be a pixel centre."""
    u, v, z = project(field.params["means"].detach()[start:], frame.K, frame.gt_c2w)
    assert (z > 0).all()
    assert (u - u.round()).abs().max() < 1e-3 and (v - v.round()).abs().max() < 1e-3
    return v.round().long(), u.round().long(), z


def test_expansion_adds_one_gaussian_per_unobserved_pixel(frame):
    field = left_half_field(frame)
    before = {k: t.detach().clone() for k, t in field.params.items()}
    n0 = field.num_gaussians
    m_unobs = render_unobserved(field, frame)
    right_valid = (frame.depth > 0) & (columns() >= W // 2)
    # M_unobs itself: the uncovered half (but a column or two next to the covered half,
    # which the left Gaussians' footprints reach) and never the depth hole.
    assert not m_unobs[:, : W // 2].any()
    assert not m_unobs[10:16, 45:51].any()
    assert int(m_unobs.sum()) >= 0.9 * int(right_valid.sum())

    added = expand(field, frame, frame.gt_c2w, SETTINGS, torch.Generator().manual_seed(0))

    assert added == int(m_unobs.sum()) == field.num_gaussians - n0
    for k, t in before.items():  # the existing Gaussians are untouched
        assert torch.equal(field.params[k].detach()[:n0], t), k
    # Each new Gaussian back-projects onto its own pixel of M_unobs, at that pixel's depth.
    v, u, z = new_pixels(field, n0, frame)
    hit = torch.zeros(H, W, dtype=torch.bool)
    hit[v, u] = True
    assert int(hit.sum()) == added  # one per pixel, no two on the same pixel
    assert torch.equal(hit, m_unobs)
    assert torch.allclose(z, frame.depth[v, u].double(), rtol=1e-5, atol=1e-5)


def test_new_gaussians_are_initialised_as_in_the_paper(frame):
    field = left_half_field(frame)
    n0 = field.num_gaussians
    expand(field, frame, frame.gt_c2w, SETTINGS, torch.Generator().manual_seed(0))
    p = {k: t.detach()[n0:] for k, t in field.params.items()}
    v, u, _ = new_pixels(field, n0, frame)
    d = frame.depth[v, u]
    f = 0.5 * (frame.K[0, 0] + frame.K[1, 1])
    assert torch.equal(p["opacity_logits"], torch.zeros_like(p["opacity_logits"]))  # 0.5
    assert p["log_scales"].shape == (len(d), 1)  # isotropic, like the field
    assert torch.allclose(p["log_scales"][:, 0], torch.log(d / f), atol=1e-6)
    assert torch.equal(p["quats"], torch.tensor([1.0, 0, 0, 0]).expand_as(p["quats"]))
    assert torch.equal(p["colors"], frame.rgb[v, u])
    feats = p["features"]
    assert feats.shape == (len(d), 16)
    assert feats.abs().max() <= FEATURE_BOUND + 1e-5
    # Uniform on [-1.77, 1.77]: mean ~0, std 1.77 / sqrt(3) = 1.02 (thousands of samples).
    assert abs(float(feats.mean())) < 0.05
    assert abs(float(feats.std()) - FEATURE_BOUND / math.sqrt(3)) < 0.05


def test_anisotropic_field_gets_three_equal_log_scales(frame):
    left = (frame.depth > 0) & (columns() < W // 2)
    params = gaussians_from_pixels(frame.rgb, frame.depth, left, frame.K, frame.gt_c2w.float(),
                                   16, False, torch.Generator().manual_seed(1))  # fmt: skip
    field = SGField(params)
    n0 = field.num_gaussians
    added = expand(field, frame, frame.gt_c2w, SETTINGS, torch.Generator().manual_seed(0))
    s = field.params["log_scales"].detach()[n0:]
    assert added > 0 and s.shape == (added, 3)
    assert torch.equal(s[:, 0], s[:, 1]) and torch.equal(s[:, 0], s[:, 2])


def test_expansion_of_a_fully_covered_view_adds_almost_nothing(frame):
    gen = torch.Generator().manual_seed(1)
    field = SGField(gaussians_from_pixels(frame.rgb, frame.depth, frame.depth > 0, frame.K,
                                          frame.gt_c2w.float(), 16, True, gen))  # fmt: skip
    added = expand(field, frame, frame.gt_c2w, SETTINGS, torch.Generator().manual_seed(0))
    assert added <= 0.01 * W * H


def test_disabled_expansion_adds_nothing(frame):
    field = left_half_field(frame)
    n0 = field.num_gaussians
    off = dataclasses.replace(SETTINGS, enabled=False)
    assert expand(field, frame, frame.gt_c2w, off, torch.Generator().manual_seed(0)) == 0
    assert field.num_gaussians == n0


def test_without_unobserved_mask_a_random_share_of_valid_pixels_is_used(frame):
    """The 'w/o M_unobs' ablation: about random_fraction of the valid pixels, anywhere."""
    fraction = 0.25
    s = dataclasses.replace(SETTINGS, use_unobserved_mask=False, random_fraction=fraction)
    field = left_half_field(frame)
    n0 = field.num_gaussians
    added = expand(field, frame, frame.gt_c2w, s, torch.Generator().manual_seed(0))
    valid = int((frame.depth > 0).sum())
    mean, std = fraction * valid, math.sqrt(valid * fraction * (1 - fraction))
    assert abs(added - mean) < 5 * std, (added, mean, std)
    v, u, _ = new_pixels(field, n0, frame)
    assert (frame.depth[v, u] > 0).all()  # never in the depth hole
    assert len(set(zip(v.tolist(), u.tolist()))) == added
    # Covered or not does not matter: both halves get their share.
    in_left = int((u < W // 2).sum())
    half_std = math.sqrt(added * 0.25)
    assert abs(in_left - added * (W // 2) * H / valid) < 5 * half_std
