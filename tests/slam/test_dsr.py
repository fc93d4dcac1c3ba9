"""Depth-adaptive scale regularisation (paper Eq. 12):

    L = w_big * mean(s_i : s_i > mu + 2 sigma) + w_small * mean(-log s_i : s_i < mu - 2 sigma)

with mu and sigma over all scales and taken as constants (the band does not move with the
gradient). So only scales outside the band get a gradient: w_big / n_big for each big one,
-w_small / (n_small s_i) for each small one, exactly zero inside.
"""

from __future__ import annotations

import math

import pytest
import torch

from gs3lam.slam.losses import depth_adaptive_scale_regularization as dsr

W_BIG, W_SMALL = 0.01, 0.001  # the paper's lambda_big, lambda_small


def clustered_scales() -> tuple[torch.Tensor, list[int], list[int]]:
    """100 scales evenly in [0.9, 1.1], two big (1.5, 1.6) and two small (0.4, 0.5) ones.

    mu ~ 1.0, sigma ~ 0.12 (population or sample: the band is ~[0.76, 1.24] either way),
    so the outliers are far outside and the cluster far inside.
    """
    cluster = torch.linspace(0.9, 1.1, 100, dtype=torch.float64)
    s = torch.cat([cluster, torch.tensor([1.5, 0.4, 1.6, 0.5], dtype=torch.float64)])
    return s[:, None], [100, 102], [101, 103]


def test_value_matches_hand_computation():
    s, big, small = clustered_scales()
    mu, sigma = float(s.mean()), float(s.std())
    assert mu + 2 * sigma < 1.3 and mu - 2 * sigma > 0.7  # the premise of the case
    expected = W_BIG * (1.5 + 1.6) / 2 + W_SMALL * (-math.log(0.4) - math.log(0.5)) / 2
    assert float(dsr(s, W_BIG, W_SMALL, 2.0)) == pytest.approx(expected, rel=1e-12)


def test_only_scales_outside_the_band_get_gradient():
    s, big, small = clustered_scales()
    s = s.clone().requires_grad_(True)
    dsr(s, W_BIG, W_SMALL, 2.0).backward()
    g = s.grad[:, 0]
    inside = [i for i in range(len(g)) if i not in big + small]
    assert torch.equal(g[inside], torch.zeros(len(inside), dtype=g.dtype))
    # d/ds of 0.01 * mean(s over 2 big ones) = 0.01 / 2 each: positive (shrinks them).
    assert torch.allclose(g[big], torch.full((2,), W_BIG / 2, dtype=g.dtype), rtol=1e-12)
    # d/ds of 0.001 * mean(-log s over 2 small ones) = -0.001 / (2 s): negative (grows them).
    want = torch.tensor([-W_SMALL / (2 * 0.4), -W_SMALL / (2 * 0.5)], dtype=g.dtype)
    assert torch.allclose(g[small], want, rtol=1e-12)


def test_weights_and_band_width_are_used():
    s, _, _ = clustered_scales()
    only_big = float(dsr(s, 1.0, 0.0, 2.0))
    only_small = float(dsr(s, 0.0, 1.0, 2.0))
    assert only_big == pytest.approx(1.55) and only_small == pytest.approx(
        (-math.log(0.4) - math.log(0.5)) / 2
    )
    # A band of 10 sigma contains everything.
    assert float(dsr(s, W_BIG, W_SMALL, 10.0)) == 0.0


def test_zero_and_differentiable_when_nothing_is_outside_the_band():
    for values in ([1.0, 2.0], [0.5] * 10, torch.linspace(0.01, 0.05, 50).tolist()):
        s = torch.tensor(values, dtype=torch.float32)[:, None].requires_grad_(True)
        loss = dsr(s, W_BIG, W_SMALL, 2.0)
        assert float(loss.detach()) == 0.0
        loss.backward()  # still part of the graph: mapping can always backpropagate
        assert torch.equal(s.grad, torch.zeros_like(s))


def test_small_inputs():
    for n in (0, 1):
        s = torch.ones(n, 1, requires_grad=True)
        assert float(dsr(s, W_BIG, W_SMALL, 2.0).detach()) == 0.0


def test_anisotropic_scales_are_pooled_over_all_axes():
    """[N, 3] scales: mu, sigma and the outliers over all 3N values, as the flat [3N, 1]."""
    s, _, _ = clustered_scales()
    flat = torch.cat([s, torch.ones(1, 1, dtype=s.dtype)])  # 105 values
    aniso = flat.reshape(35, 3)
    value = float(dsr(aniso, W_BIG, W_SMALL, 2.0))
    assert value == pytest.approx(float(dsr(flat, W_BIG, W_SMALL, 2.0)), rel=1e-12)
    assert value == pytest.approx(float(dsr(s, W_BIG, W_SMALL, 2.0)), rel=1e-3)


def test_gaussians_out_of_play_count_nowhere():
    """A mapping pruning in the middle of a frame's CUDA graph sets Gaussians aside (in_play
    0) instead of removing them: the loss and the others' gradients are those of the map
    without them, theirs are zero; all in play is no mask at all, to the bit."""
    s, big, small = clustered_scales()
    s = torch.cat([s, torch.tensor([[9.0], [0.01], [1.0]], dtype=s.dtype)])  # set aside
    in_play = torch.ones(len(s), dtype=s.dtype)
    in_play[-3:] = 0
    leaf = s.clone().requires_grad_(True)
    value = dsr(leaf, W_BIG, W_SMALL, 2.0, in_play)
    value.backward()
    kept = s[:-3].clone().requires_grad_(True)
    expected = dsr(kept, W_BIG, W_SMALL, 2.0)
    expected.backward()
    assert value.item() == pytest.approx(expected.item(), rel=1e-12)
    assert torch.allclose(leaf.grad[:-3], kept.grad, rtol=1e-12, atol=0.0)
    assert torch.equal(leaf.grad[-3:], torch.zeros_like(leaf.grad[-3:]))
    everyone = dsr(s, W_BIG, W_SMALL, 2.0, torch.ones(len(s), dtype=s.dtype))
    assert torch.equal(everyone, dsr(s, W_BIG, W_SMALL, 2.0))


def test_anisotropic_scales_are_set_aside_by_row():
    s = torch.rand(50, 3, dtype=torch.float64) + 0.5
    s[7] = torch.tensor([20.0, 0.001, 1.0], dtype=s.dtype)  # far outside the band: set aside
    in_play = torch.ones(50, dtype=s.dtype)
    in_play[7] = 0
    kept = torch.cat([s[:7], s[8:]])
    assert float(dsr(s, W_BIG, W_SMALL, 2.0, in_play)) == pytest.approx(
        float(dsr(kept, W_BIG, W_SMALL, 2.0)), rel=1e-12
    )
