"""Loss terms of tracking and mapping (paper §3.3-3.4, Eq. 9)."""

from __future__ import annotations

import functools
import math

import torch
import torch.nn.functional as F


@functools.lru_cache(maxsize=8)
def _gaussian_row(size: int, sigma: float, channels: int, device: str, dtype: torch.dtype):
    """The 1-D window [channels, 1, 1, size] (normalised); transpose it for columns."""
    x = torch.arange(size, dtype=torch.float64) - (size - 1) / 2
    g = torch.exp(-(x**2) / (2 * sigma**2))
    g = (g / g.sum()).to(device=device, dtype=dtype)
    return g.reshape(1, 1, 1, size).expand(channels, 1, 1, size).contiguous()


def ssim(img_a: torch.Tensor, img_b: torch.Tensor, window: int = 11, sigma: float = 1.5):
    """Mean SSIM of two [H, W, C] images in [0, 1] (Gaussian window, Wang et al. 2004).

    The five local statistics are blurred together, by rows then by columns: the
    Gaussian window is separable, and with zero padding the two 1-D passes equal the
    2-D one (2 x 11 instead of 121 taps, two convolutions instead of five).
    """
    a = img_a.permute(2, 0, 1)[None]
    b = img_b.permute(2, 0, 1)[None]
    c = a.shape[1]
    row = _gaussian_row(window, sigma, 5 * c, str(a.device), a.dtype)
    pad = window // 2
    stats = torch.cat([a, b, a * a, b * b, a * b], dim=1)
    blurred = F.conv2d(stats, row, padding=(0, pad), groups=5 * c)
    blurred = F.conv2d(blurred, row.transpose(2, 3), padding=(pad, 0), groups=5 * c)
    mu_a, mu_b, mean_aa, mean_bb, mean_ab = blurred.split(c, dim=1)
    var_a = mean_aa - mu_a**2
    var_b = mean_bb - mu_b**2
    cov = mean_ab - mu_a * mu_b
    c1, c2 = 0.01**2, 0.03**2
    num = (2 * mu_a * mu_b + c1) * (2 * cov + c2)
    den = (mu_a**2 + mu_b**2 + c1) * (var_a + var_b + c2)
    return (num / den).mean()


def semantic_cross_entropy(
    logits: torch.Tensor,
    labels: torch.Tensor,
    mask: torch.Tensor,
    ignore_index: int | None,
    normalize: bool = True,
) -> torch.Tensor:
    """Per-pixel cross-entropy, [H, W] (0 outside mask or on ignored labels), divided by
    ln K when `normalize` (so a uniform prediction costs 1 whatever K is).

    logits [H, W, K], labels [H, W] int64, mask [H, W] bool.
    """
    k = logits.shape[-1]
    keep = mask if ignore_index is None else mask & (labels != ignore_index)
    # Every pixel, then zero where not kept: no boolean indexing, so no host
    # sync; the labels of dropped pixels (ignored or out of range) become 0.
    safe = torch.where(keep, labels, torch.zeros_like(labels))
    ce = F.cross_entropy(logits.reshape(-1, k), safe.reshape(-1), reduction="none")
    ce = torch.where(keep, ce.reshape(labels.shape), torch.zeros_like(ce.reshape(labels.shape)))
    return ce / math.log(max(k, 2)) if normalize else ce


def depth_adaptive_scale_regularization(
    scales: torch.Tensor, weight_big: float, weight_small: float, band_sigmas: float = 2.0
) -> torch.Tensor:
    """DSR (Eq. 9): mean s of the scales above mu + 2 sigma, mean -log s below mu - 2 sigma.

    scales: activated scales, [N, 1] or [N, 3]; mu and sigma over all of them.
    """
    s = scales.reshape(-1)
    if s.numel() < 2:
        return s.sum() * 0.0
    with torch.no_grad():
        mu, sigma = s.mean(), s.std()
        big = s > mu + band_sigmas * sigma
        small = s < mu - band_sigmas * sigma
    # Masked means without boolean indexing (no host sync); an empty band adds 0.
    zero = torch.zeros_like(s)
    big_mean = torch.where(big, s, zero).sum() / big.sum().clamp(min=1)
    small_mean = torch.where(small, -torch.log(s), zero).sum() / small.sum().clamp(min=1)
    return weight_big * big_mean + weight_small * small_mean
