"""Loss terms of tracking and mapping (paper §3.3-3.4, Eq. 9)."""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass

import torch
import torch.nn.functional as F


@functools.lru_cache(maxsize=8)
def _gaussian_row(size: int, sigma: float, channels: int, device: str, dtype: torch.dtype):
    """The 1-D window [channels, 1, 1, size] (normalised); transpose it for columns."""
    x = torch.arange(size, dtype=torch.float64) - (size - 1) / 2
    g = torch.exp(-(x**2) / (2 * sigma**2))
    g = (g / g.sum()).to(device=device, dtype=dtype)
    return g.reshape(1, 1, 1, size).expand(channels, 1, 1, size).contiguous()


def _blur(stats: torch.Tensor, window: int, sigma: float) -> torch.Tensor:
    """[1, K, H, W] -> the same, each channel blurred by the zero-padded Gaussian window.

    The window is separable, and with zero padding the two 1-D passes (rows, then
    columns) equal the 2-D one: 2 x 11 taps instead of 121.
    """
    row = _gaussian_row(window, sigma, stats.shape[1], str(stats.device), stats.dtype)
    pad = window // 2
    blurred = F.conv2d(stats, row, padding=(0, pad), groups=stats.shape[1])
    return F.conv2d(blurred, row.transpose(2, 3), padding=(pad, 0), groups=stats.shape[1])


@dataclass(frozen=True)
class SsimTarget:
    """The reference image of ssim() with its local statistics, blurred once: a mapping
    iteration then blurs only the statistics that involve the render."""

    image: torch.Tensor  # [1, C, H, W]
    mean: torch.Tensor  # [1, C, H, W] local mean
    mean_squared: torch.Tensor  # its square
    variance: torch.Tensor  # [1, C, H, W] local variance
    window: int
    sigma: float

    @staticmethod
    def of(img: torch.Tensor, window: int = 11, sigma: float = 1.5) -> SsimTarget:
        """img: [H, W, C] in [0, 1]."""
        b = img.detach().permute(2, 0, 1)[None]
        mu, mean_sq = _blur(torch.cat([b, b * b], dim=1), window, sigma).chunk(2, dim=1)
        mu_sq = mu * mu
        return SsimTarget(b, mu, mu_sq, mean_sq - mu_sq, window, sigma)


def ssim(img_a: torch.Tensor, img_b: torch.Tensor, window: int = 11, sigma: float = 1.5):
    """Mean SSIM of two [H, W, C] images in [0, 1] (Gaussian window, Wang et al. 2004)."""
    return ssim_to(img_a, SsimTarget.of(img_b, window, sigma))


def ssim_to(img_a: torch.Tensor, target: SsimTarget) -> torch.Tensor:
    """ssim(img_a, img_b) with img_b's statistics from SsimTarget.of(img_b): the local
    statistics that involve img_a are blurred together in one separable pass."""
    a, b = img_a.permute(2, 0, 1)[None], target.image
    c = a.shape[1]
    stats = torch.cat([a, a * a, a * b], dim=1)
    mu_a, mean_aa, mean_ab = _blur(stats, target.window, target.sigma).split(c, dim=1)
    mu_ab = mu_a * target.mean
    mu_aa = mu_a * mu_a
    c1, c2 = 0.01**2, 0.03**2
    num = (2 * mu_ab + c1) * (2 * (mean_ab - mu_ab) + c2)
    den = (mu_aa + target.mean_squared + c1) * (mean_aa - mu_aa + target.variance + c2)
    return (num / den).mean()


_LEFT_OUT = -100  # F.cross_entropy's default ignore_index


def semantic_cross_entropy_sum(
    logits: torch.Tensor,
    labels: torch.Tensor,
    mask: torch.Tensor,
    ignore_index: int | None,
    normalize: bool = True,
) -> torch.Tensor:
    """The per-pixel cross-entropy summed over the pixels of mask whose label is not
    ignore_index, divided by ln K when `normalize` (so a uniform prediction costs 1 per
    pixel whatever K is). A 0-dim tensor.

    logits [H, W, K], labels [H, W] int64, mask [H, W] bool.
    """
    k = logits.shape[-1]
    keep = mask if ignore_index is None else mask & (labels != ignore_index)
    # Left-out pixels get cross_entropy's own ignore label: no boolean indexing (no host
    # sync), and their labels (which may be out of range) are never read.
    target = torch.where(keep, labels, _LEFT_OUT)
    # reduction="none", then sum: CUDA's reducing NLL kernel runs in a single block, which
    # cost about 1 ms per forward+backward on a 1200x680 frame (H100).
    ce = F.cross_entropy(logits.reshape(-1, k), target.reshape(-1), ignore_index=_LEFT_OUT,
                         reduction="none").sum()  # fmt: skip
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
        sigma, mu = torch.std_mean(s)
        big = s > mu + band_sigmas * sigma
        small = s < mu - band_sigmas * sigma
    # Masked means without boolean indexing (no host sync); an empty band adds 0.
    big_mean = torch.where(big, s, 0.0).sum() / big.sum().clamp(min=1)
    small_mean = torch.where(small, -torch.log(s), 0.0).sum() / small.sum().clamp(min=1)
    return weight_big * big_mean + weight_small * small_mean
