"""The dense reference renderer checked by itself: torch.autograd.gradcheck in float64.

Tiny scenes (3-6 Gaussians, 8 x 6 pixels) with respect to every differentiable
input, viewmat included. Each scene is checked to lie at least 1e-3 (in power /
log-alpha / log-T units) from every discontinuity of the renderer at every pixel,
far beyond gradcheck's finite-difference step, and to exercise the branch it is
named after (transmittance stop, 3-sigma cut, 0.99 clamp, clamped Jacobian).
"""

from __future__ import annotations

import pytest
import torch

from gs3lam.rasterizer.reference import rasterize_reference

from .margins import analyse
from .scenes import DIFF_INPUTS, Scene, intrinsics, scene_from_camera_space, unproject

W, H, FOCAL = 8, 6, 8.0
F64 = torch.float64


def tiny_scene(kind: str, isotropic: bool, seed: int = 0) -> Scene:
    g = torch.Generator().manual_seed(seed)

    def rand(*shape):
        return torch.rand(*shape, generator=g, dtype=F64)

    if kind == "smooth":  # large footprints; the last one lies beyond the x/z clamp
        n = 5
        z, u, v = 2 + 2 * rand(n), W * rand(n) - 0.5, H * rand(n) - 0.5
        u[-1] = -4.0  # the widened frustum ends at u = -1.2 px
        sigma, opacity = 2.5 + 1.5 * rand(n), 0.2 + 0.6 * rand(n)
    elif kind == "stop":  # a stack of nearly opaque Gaussians: T falls below 1e-4
        n = 4
        z = 2 + 0.4 * torch.arange(n, dtype=F64) + 0.1 * rand(n)
        u, v = 3.5 + rand(n) - 0.5, 2.5 + rand(n) - 0.5
        sigma, opacity = 3 + rand(n), 0.93 + 0.04 * rand(n)
    elif kind == "cut":  # small footprints: the 3-sigma cut and the 1/255 floor inside the image
        n = 6
        z, u, v = 2 + 2 * rand(n), W * rand(n) - 0.5, H * rand(n) - 0.5
        sigma, opacity = 0.8 + 0.6 * rand(n), 0.4 + 0.5 * rand(n)
    elif kind == "clamp":  # one Gaussian above the 0.99 clamp near its centre
        n = 3
        z, u, v = 2 + 2 * rand(n), W * rand(n) - 0.5, H * rand(n) - 0.5
        u[0], v[0], z[0] = 3.02, 1.97, 1.8  # at a pixel centre: o * G > 0.99 there
        sigma, opacity = 2.0 + rand(n), 0.3 + 0.5 * rand(n)
        opacity[0] = 0.9985
    else:
        raise ValueError(kind)
    p = unproject(intrinsics(W, H, FOCAL), u, v, z)
    scales = (sigma * z / FOCAL)[:, None]
    if not isotropic:
        scales = scales * (0.6 + 0.8 * rand(n, 3))
    return scene_from_camera_space(
        p, scales, opacity, seed=seed, width=W, height=H, focal=FOCAL, n_features=2
    )


EXERCISES = {
    "smooth": lambda m: int((m.jacobian_clamped & m.contributing).sum()),
    "stop": lambda m: m.n_stopped_pixels,
    "cut": lambda m: m.n_cut_pairs,
    "clamp": lambda m: m.n_clamped_pairs,
}


@pytest.mark.parametrize("isotropic", [True, False], ids=["iso", "aniso"])
@pytest.mark.parametrize("kind", list(EXERCISES))
def test_reference_gradcheck(kind, isotropic):
    scene = tiny_scene(kind, isotropic)
    m = analyse(scene)
    assert int(m.risky.sum()) == 0, m.summary()
    assert int(m.contributing.sum()) == scene.n, m.summary()
    assert EXERCISES[kind](m) > 0, m.summary()

    names = [k for k in DIFF_INPUTS if not (k == "quats" and isotropic)]
    leaves = scene.leaves(F64)
    K = scene.K.to(F64)

    def fn(*args):
        x = dict(leaves, **dict(zip(names, args)))
        out = rasterize_reference(
            x["means"],
            x["quats"],
            x["scales"],
            x["opacities"],
            x["colors"],
            x["viewmat"],
            K,
            W,
            H,
            features=x["features"],
            background=x["background"],
        )
        return out.color, out.features, out.depth, out.alpha

    inputs = tuple(leaves[k].clone().requires_grad_() for k in names)
    assert torch.autograd.gradcheck(fn, inputs, eps=1e-6, atol=1e-7, rtol=1e-4)


def test_gradcheck_fails_on_a_wrong_gradient():
    """gradcheck at these tolerances would catch a gradient bug of the reference:
    a custom op that scales the true gradient of the opacities by 1.001 fails it."""

    class Scaled(torch.autograd.Function):
        @staticmethod
        def forward(ctx, x):
            return x.clone()

        @staticmethod
        def backward(ctx, g):
            return 1.001 * g

    scene = tiny_scene("smooth", isotropic=True)
    leaves = scene.leaves(F64)

    def fn(opacities):
        out = rasterize_reference(
            leaves["means"],
            leaves["quats"],
            leaves["scales"],
            Scaled.apply(opacities),
            leaves["colors"],
            leaves["viewmat"],
            scene.K.to(F64),
            W,
            H,
        )
        return out.color, out.alpha

    x = leaves["opacities"].clone().requires_grad_()
    assert not torch.autograd.gradcheck(
        fn, (x,), eps=1e-6, atol=1e-7, rtol=1e-4, raise_exception=False
    )


def test_reference_isotropic_ignores_quats():
    scene = tiny_scene("smooth", isotropic=True)
    leaves = scene.leaves(F64, requires_grad=True)
    out = rasterize_reference(
        leaves["means"],
        leaves["quats"],
        leaves["scales"],
        leaves["opacities"],
        leaves["colors"],
        leaves["viewmat"],
        scene.K.to(F64),
        W,
        H,
    )
    other = rasterize_reference(
        leaves["means"],
        torch.randn_like(leaves["quats"]),
        leaves["scales"],
        leaves["opacities"],
        leaves["colors"],
        leaves["viewmat"],
        scene.K.to(F64),
        W,
        H,
    )
    assert torch.equal(out.color, other.color)
    out.color.sum().backward()
    assert leaves["quats"].grad is None and leaves["means"].grad is not None
