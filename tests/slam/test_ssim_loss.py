"""The mapping loss's SSIM (zero-padded Gaussian window, separable) against a direct sum."""

import math

import numpy as np
import torch

from gs3lam.slam.losses import SsimTarget, ssim, ssim_to


def direct_ssim(a: np.ndarray, b: np.ndarray, window: int = 11, sigma: float = 1.5) -> float:
    """Per pixel and channel, the 2-D Gaussian-weighted statistics over the window, pixels
    outside the image counting as zero (what zero-padded convolution computes)."""
    h, w, c = a.shape
    r = window // 2
    x = np.arange(window) - (window - 1) / 2
    g = np.exp(-(x**2) / (2 * sigma**2))
    g /= g.sum()
    weights = np.outer(g, g)
    pad = ((r, r), (r, r), (0, 0))
    pa, pb = np.pad(a, pad), np.pad(b, pad)
    values = []
    for y in range(h):
        for xx in range(w):
            wa, wb = pa[y : y + window, xx : xx + window], pb[y : y + window, xx : xx + window]
            for k in range(c):
                s = lambda v: float((weights * v).sum())  # noqa: E731
                mu_a, mu_b = s(wa[..., k]), s(wb[..., k])
                var_a = s(wa[..., k] ** 2) - mu_a**2
                var_b = s(wb[..., k] ** 2) - mu_b**2
                cov = s(wa[..., k] * wb[..., k]) - mu_a * mu_b
                c1, c2 = 0.01**2, 0.03**2
                values.append(
                    (2 * mu_a * mu_b + c1)
                    * (2 * cov + c2)
                    / ((mu_a**2 + mu_b**2 + c1) * (var_a + var_b + c2))
                )
    return float(np.mean(values))


def test_separable_ssim_equals_the_direct_windowed_sum():
    rng = np.random.default_rng(0)
    a = rng.random((17, 23, 3))
    b = np.clip(0.7 * a + 0.3 * rng.random((17, 23, 3)), 0, 1)
    got = float(ssim(torch.from_numpy(a), torch.from_numpy(b)))
    want = direct_ssim(a, b)
    assert math.isclose(got, want, rel_tol=1e-12, abs_tol=1e-12), (got, want)
    assert 0.3 < want < 0.99  # a comparison that can fail: neither identical nor unrelated
    # float32, the precision mapping runs at
    got32 = float(ssim(torch.from_numpy(a).float(), torch.from_numpy(b).float()))
    assert abs(got32 - want) < 1e-5


def test_ssim_of_an_image_with_itself_is_one_and_its_gradient_is_right():
    rng = np.random.default_rng(1)
    a = torch.from_numpy(rng.random((12, 14, 3)))
    assert abs(float(ssim(a, a)) - 1.0) < 1e-12
    b = torch.from_numpy(rng.random((12, 14, 3))).requires_grad_(True)
    assert torch.autograd.gradcheck(lambda x: ssim(x, a), (b,), eps=1e-6, atol=1e-7)


def test_a_kept_target_gives_the_same_value_and_gradient():
    """Mapping blurs the reference image's statistics once per frame (SsimTarget)."""
    rng = np.random.default_rng(2)
    a = torch.from_numpy(rng.random((20, 9, 3))).float().requires_grad_(True)
    b = torch.from_numpy(rng.random((20, 9, 3))).float()
    direct = ssim(a, b, 7, 1.2)
    (grad_direct,) = torch.autograd.grad(direct, a)
    target = SsimTarget.of(b, 7, 1.2)
    for _ in range(2):  # reused
        kept = ssim_to(a, target)
        (grad_kept,) = torch.autograd.grad(kept, a)
        assert float(kept.detach()) == float(direct.detach())
        assert torch.equal(grad_kept, grad_direct)
    # A different window is a different target.
    assert float(ssim_to(a, SsimTarget.of(b)).detach()) != float(direct.detach())
