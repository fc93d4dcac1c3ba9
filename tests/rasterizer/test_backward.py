"""Backward pass of the native CPU rasterizer against the float64 dense reference.

Random upstream gradients on every output at once (color, features, depth, alpha);
the gradient of every input (means, quats, scales, opacities, colors, features,
background, viewmat) must match with relative L2 error ||g_n - g_r|| / ||g_r|| <= 1e-3.

The renderer is discontinuous where a (pixel, Gaussian) pair sits on one of its
edges (margins.py). Upstream gradients are zeroed on the pixels within a margin of
an edge, which removes them from both sides exactly; every test asserts that this
drops at most 5 % of the pixels, that the remaining gradients are large and cover
most Gaussians, and that the comparison does detect small errors.
"""

from __future__ import annotations

import functools
from dataclasses import replace

import pytest
import torch

from .cases import CASES, MAX_RISKY_FRACTION, check_exercised, prepared
from .scenes import (
    DIFF_INPUTS,
    OUTPUTS,
    call,
    gradients,
    loss_of,
    native,
    random_upstream,
    reference,
)

TOL = 1e-3
PER_GAUSSIAN = ("means", "quats", "scales", "opacities", "colors", "features")


def rel_l2(a: torch.Tensor, b: torch.Tensor) -> float:
    return float((a.double() - b.double()).norm() / b.double().norm())


@functools.cache
def grads_pair(name: str):
    """Scene, margins, masked upstream, native float32 and reference float64 gradients."""
    scene, m = prepared(name)
    assert m.risky_fraction <= MAX_RISKY_FRACTION, m.summary()
    up = random_upstream(scene, 7, ~m.risky)
    g_n = gradients(scene, native, torch.float32, up)
    g_r = gradients(scene, reference, torch.float64, up)
    return scene, m, up, g_n, g_r


def differentiable(scene, g_r) -> list[str]:
    return [k for k in DIFF_INPUTS if not (k == "quats" and scene.isotropic)]


@pytest.mark.parametrize("name", list(CASES))
def test_gradients_match_reference(name):
    scene, m, _, g_n, g_r = grads_pair(name)
    errs = {k: rel_l2(g_n[k], g_r[k]) for k in differentiable(scene, g_r)}
    assert all(e <= TOL for e in errs.values()), f"{errs}; {m.summary()}"
    for k in DIFF_INPUTS:
        assert g_n[k].shape == getattr(scene, k).shape, k


@pytest.mark.parametrize("name", list(CASES))
def test_gradients_match_per_gaussian(name):
    """A bug confined to a few Gaussians hides in a global L2 norm: check each
    Gaussian's row, and the groups that take special code paths (x/z clamp of the
    Jacobian, alpha clamped at 0.99) on their own."""
    scene, m, _, g_n, g_r = grads_pair(name)
    groups = {
        "jacobian-clamped": m.jacobian_clamped & m.contributing,
        "saturated": (scene.opacities > 0.99) & m.contributing,
    }
    for k in differentiable(scene, g_r):
        if k not in PER_GAUSSIAN:
            continue
        a, b = g_n[k].reshape(scene.n, -1), g_r[k].reshape(scene.n, -1)
        rms = b.norm() / scene.n**0.5
        row_err = (a - b).norm(dim=1) / (b.norm(dim=1) + 1e-2 * rms)
        assert float(row_err.max()) <= 1e-2, (k, int(row_err.argmax()), float(row_err.max()))
        for group, sel in groups.items():
            if int(sel.sum()) >= 3:
                assert rel_l2(a[sel], b[sel]) <= TOL, (k, group)


@pytest.mark.parametrize("name", list(CASES))
def test_gradients_are_substantial(name):
    """Not vacuous: large norms, every Gaussian that contributes to a compared
    pixel gets a nonzero gradient, culled ones get exactly zero."""
    scene, m, _, g_n, g_r = grads_pair(name)
    check_exercised(m, CASES[name].exercises)
    assert int(m.contributing.sum()) >= 0.75 * scene.n, m.summary()
    for k in differentiable(scene, g_r):
        assert float(g_r[k].norm()) > 0.5, k  # upstream ~N(0,1) on thousands of pixels
    for k in PER_GAUSSIAN:
        if k == "quats" and scene.isotropic:
            continue
        rows = g_n[k].reshape(scene.n, -1).abs().amax(1)
        assert bool((rows[m.contributing] > 0).all()), k
        assert bool((rows[~m.visible] == 0).all()), k
    if scene.isotropic:
        assert g_r["quats"] is None
        assert torch.equal(g_n["quats"], torch.zeros_like(g_n["quats"]))


@pytest.mark.parametrize("name", ["random-aniso", "layers-iso"])
def test_comparison_detects_small_errors(name):
    """The tolerance is tight: a 0.3 % scaling of the native gradient, a shift of
    the means by ~0.005 px, or dropping any one output's upstream gradient all fail it."""
    scene, m, up, g_n, g_r = grads_pair(name)
    keys = differentiable(scene, g_r)
    for k in keys:
        assert rel_l2(1.003 * g_n[k], g_r[k]) > TOL, k

    shift = 2e-4 * torch.randn(scene.means.shape, generator=torch.Generator().manual_seed(3))
    g_p = gradients(replace(scene, means=scene.means + shift), reference, torch.float64, up)
    for k in ("means", "scales", "opacities", "viewmat") + (() if scene.isotropic else ("quats",)):
        assert rel_l2(g_p[k], g_r[k]) > TOL, k

    for dropped in OUTPUTS:
        up_d = dict(up, **{dropped: torch.zeros_like(up[dropped])})
        g_d = gradients(scene, reference, torch.float64, up_d)
        for k in ("means", "opacities", "viewmat"):
            assert rel_l2(g_d[k], g_r[k]) > 3 * TOL, (dropped, k)
        if dropped == "color":
            assert rel_l2(g_d["colors"], g_r["colors"]) > 10 * TOL
        if dropped == "features":
            assert rel_l2(g_d["features"], g_r["features"]) > 10 * TOL


def test_partial_upstream_matches_reference():
    """Outputs the loss does not use get no upstream gradient (None in backward)."""
    scene, m = prepared("random-aniso")
    up = random_upstream(scene, 11, ~m.risky)
    for used in (("color",), ("depth", "alpha"), ("features",)):
        res = {}
        for fn, dtype in ((native, torch.float32), (reference, torch.float64)):
            leaves = scene.leaves(dtype, requires_grad=True)
            out = call(fn, scene, leaves)
            sum((getattr(out, k) * up[k].to(dtype)).sum() for k in used).backward()
            res[fn] = {k: (None if v.grad is None else v.grad.double()) for k, v in leaves.items()}
        for k in DIFF_INPUTS:
            ref = res[reference][k]
            if ref is None or float(ref.norm()) == 0.0:
                assert float(res[native][k].abs().max()) == 0.0, (used, k)
            else:
                assert rel_l2(res[native][k], ref) <= TOL, (used, k)


def _se3_hat(xi: torch.Tensor) -> torch.Tensor:
    w, v = xi[:3], xi[3:]
    X = torch.zeros(4, 4, dtype=torch.float64)
    X[:3, :3] = torch.tensor([[0.0, -w[2], w[1]], [w[2], 0.0, -w[0]], [-w[1], w[0], 0.0]])
    X[:3, 3] = v
    return X


@pytest.mark.parametrize("name", ["random-aniso", "grid-iso"])
def test_viewmat_gradient_matches_finite_differences(name):
    """Camera pose: central differences of the float64 reference along rigid
    motions V(e) = expm(e X) V agree with <dL/dV, X V> of both implementations."""
    scene, m, up, g_n, g_r = grads_pair(name)
    V = scene.viewmat.double()
    assert float((V[:3, :3] - torch.eye(3, dtype=torch.float64)).abs().max()) > 0.3

    def loss(vm: torch.Tensor) -> float:
        leaves = scene.leaves(torch.float64)
        leaves["viewmat"] = vm
        with torch.no_grad():
            return float(loss_of(call(reference, scene, leaves), up))

    h = 1e-6  # moves pixels by < 1e-3 px: no pair crosses an edge outside the mask
    directions = {
        "rotation": torch.tensor([0.3, -0.5, 0.8, 0.0, 0.0, 0.0]),
        "translation": torch.tensor([0.0, 0.0, 0.0, 0.6, 0.2, -0.7]),
        "screw": torch.tensor([-0.4, 0.2, 0.1, 0.3, -0.5, 0.4]),
    }
    for label, xi in directions.items():
        X = _se3_hat(xi.double())
        fd = (loss(torch.matrix_exp(h * X) @ V) - loss(torch.matrix_exp(-h * X) @ V)) / (2 * h)
        dV = X @ V
        d_ref = float((g_r["viewmat"] * dV).sum())
        d_nat = float((g_n["viewmat"] * dV).sum())
        assert abs(fd) > 1.0, label
        assert abs(d_ref - fd) <= 1e-6 * abs(fd), (label, fd, d_ref)
        assert abs(d_nat - fd) <= TOL * abs(fd), (label, fd, d_nat)
    # The last row of viewmat is constant [0, 0, 0, 1]: no gradient there.
    assert torch.equal(g_n["viewmat"][3], torch.zeros(4, dtype=torch.float64))
