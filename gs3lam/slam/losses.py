"""Loss terms of tracking and mapping (paper §3.3-3.4, Eqs. 12, 15-18, 21)."""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass
from typing import Any

import torch
import torch.nn.functional as F
from torch.autograd.function import once_differentiable

from gs3lam.rasterizer._native import backends, cuda_stream, native


@functools.lru_cache(maxsize=8)
def _window_taps(size: int, sigma: float, dtype: torch.dtype = torch.float64) -> torch.Tensor:
    """The normalised 1-D Gaussian window, [size] on the CPU (computed in float64)."""
    x = torch.arange(size, dtype=torch.float64) - (size - 1) / 2
    g = torch.exp(-(x**2) / (2 * sigma**2))
    return (g / g.sum()).to(dtype)


@functools.lru_cache(maxsize=8)
def _gaussian_windows(size: int, sigma: float, channels: int, device: str, dtype: torch.dtype):
    """The 1-D window as conv2d weights for rows, [channels, 1, 1, size], and for
    columns, [channels, 1, size, 1]."""
    g = _window_taps(size, sigma).to(device=device, dtype=dtype)
    row = g.reshape(1, 1, 1, size).expand(channels, 1, 1, size).contiguous()
    return row, row.transpose(2, 3).contiguous()


def _blur(stats: torch.Tensor, window: int, sigma: float) -> torch.Tensor:
    """[1, K, H, W] -> the same, each channel blurred by the zero-padded Gaussian window.

    The window is separable, and with zero padding the two 1-D passes (rows, then
    columns) equal the 2-D one: 2 x 11 taps instead of 121.
    """
    k = stats.shape[1]
    row, col = _gaussian_windows(window, sigma, k, str(stats.device), stats.dtype)
    pad = window // 2
    blurred = F.conv2d(stats, row, padding=(0, pad), groups=k)
    return F.conv2d(blurred, col, padding=(pad, 0), groups=k)


_C1, _C2 = 0.01**2, 0.03**2  # SSIM's stabilising constants (Wang et al. 2004)


@dataclass(frozen=True)
class SsimTarget:
    """The reference image b of ssim() with its local statistics, blurred once, in the form
    ssim_to uses them: a mapping iteration then blurs only the statistics that involve the
    render, and adds no constants of its own. The factors 2 are powers of two, exact in
    floating point, so 2 b and 2 mu_b give the same SSIM terms as b and mu_b."""

    twice_image: torch.Tensor  # [1, C, H, W] 2 b
    twice_mean: torch.Tensor  # [1, C, H, W] 2 mu_b, mu_b the local mean
    mean_squared_c1: torch.Tensor  # mu_b^2 + C1
    variance_c2: torch.Tensor  # [1, C, H, W] the local variance + C2
    window: int
    sigma: float

    def statistics(self) -> tuple[torch.Tensor, ...]:
        """The four tensors, in the order the native loss takes them."""
        return (self.twice_image, self.twice_mean, self.mean_squared_c1, self.variance_c2)

    def cloned(self) -> SsimTarget:
        """The same target in tensors of its own."""
        return SsimTarget(*(t.clone() for t in self.statistics()), self.window, self.sigma)

    @staticmethod
    def of(img: torch.Tensor, window: int = 11, sigma: float = 1.5) -> SsimTarget:
        """img: [H, W, C] in [0, 1]."""
        b = img.detach().permute(2, 0, 1)[None].contiguous()  # planes, as the native loss reads
        mu, mean_sq = _blur(torch.cat([b, b * b], dim=1), window, sigma).chunk(2, dim=1)
        mu_sq = mu * mu
        return SsimTarget(2 * b, 2 * mu, mu_sq + _C1, mean_sq - mu_sq + _C2, window, sigma)


def ssim(img_a: torch.Tensor, img_b: torch.Tensor, window: int = 11, sigma: float = 1.5):
    """Mean SSIM of two [H, W, C] images in [0, 1] (Gaussian window, Wang et al. 2004)."""
    return ssim_to(img_a, SsimTarget.of(img_b, window, sigma))


def ssim_to(img_a: torch.Tensor, target: SsimTarget) -> torch.Tensor:
    """ssim(img_a, img_b) with img_b's statistics from SsimTarget.of(img_b). The native loss
    (csrc/cpu/ssim.cpp, csrc/cuda/ssim.cu: one pass each way, no intermediate tensors)
    where it can read the buffers, else ssim_to_torch."""
    if _native_fits(img_a, target):
        return _NativeSsim.apply(img_a, target)
    return ssim_to_torch(img_a, target)  # which also reports mismatched shapes


def _native_fits(img_a: torch.Tensor, target: SsimTarget) -> bool:
    """Whether the native loss can read these buffers: a float32 [H, W, C] image on the CPU
    or on a GPU of a CUDA build, and float32 [1, C, H, W] contiguous statistics of the same
    size beside it."""
    device = img_a.device
    if img_a.dtype != torch.float32 or img_a.dim() != 3:
        return False
    if device.type == "cuda":
        if "cuda" not in backends() or target.window // 2 > native().ssim_max_radius_cuda:
            return False
    elif device.type != "cpu":
        return False
    if target.window % 2 != 1:  # the native blur reads 2 (window // 2) + 1 taps
        return False
    h, w, c = img_a.shape
    return all(t.device == device and t.dtype == torch.float32 and t.is_contiguous()
               and t.shape == (1, c, h, w) for t in target.statistics())  # fmt: skip


def ssim_to_torch(img_a: torch.Tensor, target: SsimTarget) -> torch.Tensor:
    """ssim_to in torch ops: the statistics that involve img_a are blurred together in one
    separable pass."""
    a = img_a.permute(2, 0, 1)[None]
    c = a.shape[1]
    stats = torch.cat([a, a * a, a * target.twice_image], dim=1)
    mu_a, mean_aa, twice_mean_ab = _blur(stats, target.window, target.sigma).split(c, dim=1)
    twice_mu_ab = mu_a * target.twice_mean
    mu_aa = mu_a * mu_a
    num = (twice_mu_ab + _C1) * (twice_mean_ab - twice_mu_ab + _C2)
    den = (mu_aa + target.mean_squared_c1) * (mean_aa - mu_aa + target.variance_c2)
    return (num / den).mean()


@functools.lru_cache(maxsize=8)
def _device_taps(size: int, sigma: float, device: str) -> torch.Tensor:
    return _window_taps(size, sigma, torch.float32).to(device)


class _NativeSsim(torch.autograd.Function):
    """ssim_to by the native module: the map's partial derivatives with respect to the
    blurred statistics are kept from the forward, and the backward blurs them back. The
    upstream gradient is read by the native code (no host read: on CUDA, no sync). First
    derivatives only (the SLAM losses need no more; ssim_to_torch has them all)."""

    @staticmethod
    def forward(ctx: Any, img_a: torch.Tensor, target: SsimTarget) -> torch.Tensor:  # type: ignore[override]
        a = img_a.detach().contiguous()
        h, w, c = a.shape
        device = a.device
        taps = _device_taps(target.window, target.sigma, str(device))
        # float32 whatever torch's default dtype
        partials = torch.empty(3 * c, h, w, device=device, dtype=torch.float32)
        args = (h, w, c, a.data_ptr(), *(t.data_ptr() for t in target.statistics()),
                taps.data_ptr(),
                target.window // 2)  # fmt: skip
        if device.type == "cuda":
            sums = torch.empty(native().ssim_blocks_cuda(h, w, c), device=device,
                               dtype=torch.float32)  # fmt: skip
            native().ssim_forward_cuda(device.index, cuda_stream(device), *args,
                                       partials.data_ptr(), sums.data_ptr())  # fmt: skip
            value = (sums.sum(dtype=torch.float64) / (h * w * c)).to(torch.float32)
        else:
            scratch = torch.empty(3 * c, h, w, dtype=torch.float32)
            total = native().ssim_forward_cpu(*args, scratch.data_ptr(), partials.data_ptr(),
                                              torch.get_num_threads())  # fmt: skip
            value = torch.tensor(total / (h * w * c), dtype=torch.float32)
        ctx.save_for_backward(a, partials, target.twice_image, taps)
        ctx.radius = target.window // 2
        return value

    @staticmethod
    def backward(ctx: Any, grad: torch.Tensor) -> tuple[torch.Tensor, None]:  # type: ignore[override]
        a, partials, twice_b, taps = ctx.saved_tensors
        h, w, c = a.shape
        # Named, so that they live through the call.
        out = torch.empty_like(a)
        upstream = grad.detach().to(torch.float32).contiguous()
        args = (h, w, c, a.data_ptr(), twice_b.data_ptr(), taps.data_ptr(), ctx.radius,
                partials.data_ptr(), upstream.data_ptr())  # fmt: skip
        if a.is_cuda:
            native().ssim_backward_cuda(a.device.index, cuda_stream(a.device), *args,
                                        out.data_ptr())  # fmt: skip
        else:
            scratch = torch.empty_like(partials)
            native().ssim_backward_cpu(*args, scratch.data_ptr(), out.data_ptr(),
                                       torch.get_num_threads())  # fmt: skip
        return out, None


LEFT_OUT = -100  # F.cross_entropy's default ignore_index: a pixel without a semantic loss


def semantic_targets(
    labels: torch.Tensor, mask: torch.Tensor, ignore_index: int | None
) -> torch.Tensor:
    """labels [H, W] where mask is True and the label is not ignore_index, else LEFT_OUT.

    Left-out pixels get cross_entropy's own ignore label: no boolean indexing (no host
    sync), and their labels (which may be out of range) are never read.
    """
    keep = mask if ignore_index is None else mask & (labels != ignore_index)
    return torch.where(keep, labels, LEFT_OUT)


def semantic_cross_entropy(logits: torch.Tensor, targets: torch.Tensor) -> torch.Tensor:
    """The per-pixel cross-entropy [H, W] of logits [H, W, K] for targets [H, W]
    (semantic_targets), 0 at LEFT_OUT pixels."""
    k = logits.shape[-1]
    # reduction="none" (summed by the caller): CUDA's reducing NLL kernel runs in a single
    # block, which cost about 1 ms per forward+backward on a 1200x680 frame (H100).
    ce = F.cross_entropy(logits.reshape(-1, k), targets.reshape(-1), ignore_index=LEFT_OUT,
                         reduction="none")  # fmt: skip
    return ce.reshape(targets.shape)


def class_major_cross_entropy(
    features: torch.Tensor, weight: torch.Tensor, bias: torch.Tensor, targets: torch.Tensor
) -> torch.Tensor:
    """semantic_cross_entropy of the logits features @ weight.T + bias (a linear decoder of
    features [H, W, F] into K classes), made class-major, [K, H W]: the log-sum-exp then
    runs along the pixels, where on the CPU torch's log_softmax over a last dimension of a
    few classes is slow (decoder and loss, forward and backward: 2.35 -> 0.97 ms at 160x120,
    12 classes, 2 cores)."""
    f = features.shape[-1]
    logits = torch.addmm(bias[:, None], weight, features.reshape(-1, f).T)  # [K, P]
    flat = targets.reshape(1, -1)
    kept = flat != LEFT_OUT
    # Left-out pixels pick class 0 and are then zeroed: their labels are never read.
    picked = logits.gather(0, torch.where(kept, flat, 0))
    ce = torch.where(kept, torch.logsumexp(logits, 0, keepdim=True) - picked, 0.0)
    return ce.reshape(targets.shape)


def fused_cross_entropy_fits(
    features: torch.Tensor, weight: torch.Tensor, bias: torch.Tensor | None, targets: torch.Tensor
) -> bool:
    """Whether csrc/cuda/decoder_ce.cu can take these: float32 features [H, W, F] on a GPU of a
    CUDA build (16-byte aligned: the kernels read them 4 at a time), a float32 decoder
    [K, F] and [K] beside them with a kernel for F and room for K, and int64 targets [H, W]."""
    if not (features.is_cuda and "cuda" in backends()) or bias is None:
        return False
    device = features.device
    if any(t.dtype != torch.float32 or t.device != device for t in (features, weight, bias)):
        return False
    if features.dim() != 3 or weight.dim() != 2 or features.data_ptr() % 16 != 0:
        return False
    k, f = weight.shape
    return (features.shape[-1] == f and bias.shape == (k,) and targets.dtype == torch.int64
            and targets.shape == features.shape[:2] and targets.device == device
            and native().decoder_ce_supports_cuda(f, k))  # fmt: skip


class FusedDecoderCrossEntropy(torch.autograd.Function):
    """semantic_cross_entropy(features @ weight.T + bias, targets) in two kernels, the logits
    never written (csrc/cuda/decoder_ce.cu): per-pixel [H, W], 0 at LEFT_OUT pixels, NaN at a
    target outside [0, K). The backward skips the decoder's gradient when it is not wanted
    (tracking) and reads the upstream gradient on the device (no host sync)."""

    @staticmethod
    def forward(ctx: Any, features: torch.Tensor, weight: torch.Tensor, bias: torch.Tensor,
                targets: torch.Tensor) -> torch.Tensor:  # type: ignore[override]  # fmt: skip
        f = features.detach().contiguous()
        w, b = weight.detach().contiguous(), bias.detach().contiguous()
        t = targets.contiguous()
        ce = torch.empty(t.shape, device=f.device, dtype=torch.float32)
        lse = torch.empty_like(ce)
        k, n = w.shape
        native().decoder_ce_forward_cuda(
            f.device.index, cuda_stream(f.device), t.numel(), n, k, f.data_ptr(), w.data_ptr(),
            b.data_ptr(), t.data_ptr(), ce.data_ptr(), lse.data_ptr(),
        )  # fmt: skip
        ctx.save_for_backward(f, w, b, t, lse)
        return ce

    @staticmethod
    @once_differentiable
    def backward(ctx: Any, grad: torch.Tensor) -> tuple[torch.Tensor | None, ...]:  # type: ignore[override]
        f, w, b, t, lse = ctx.saved_tensors
        k, n = w.shape
        upstream = grad.detach().to(torch.float32).contiguous()
        d_features = torch.empty_like(f)
        wanted = ctx.needs_input_grad[1] or ctx.needs_input_grad[2]
        # One allocation, zeroed: the blocks add to it.
        d_decoder = torch.zeros(k * (n + 1) if wanted else 0, device=f.device,
                                dtype=torch.float32)  # fmt: skip
        d_weight, d_bias = d_decoder.split([k * n, k]) if wanted else (None, None)
        native().decoder_ce_backward_cuda(
            f.device.index, cuda_stream(f.device), t.numel(), n, k, f.data_ptr(), w.data_ptr(),
            b.data_ptr(), t.data_ptr(), lse.data_ptr(), upstream.data_ptr(),
            d_features.data_ptr(), 0 if d_weight is None else d_weight.data_ptr(),
            0 if d_bias is None else d_bias.data_ptr(),
        )  # fmt: skip
        if not wanted:
            return d_features, None, None, None
        return d_features, d_weight.view(k, n), d_bias, None


def cross_entropy_scale(num_classes: int, normalize: bool) -> float:
    """1 / ln K when `normalize` (a uniform prediction then costs 1 per pixel whatever K
    is), else 1."""
    return 1.0 / math.log(max(num_classes, 2)) if normalize else 1.0


@functools.lru_cache(maxsize=8)
def _band_weights(weight_big: float, weight_small: float, device: str, dtype: torch.dtype):
    """[2] (weight_big, -weight_small): DSR's weights of its two band sums, made once."""
    return torch.tensor([weight_big, -weight_small], dtype=dtype).to(device)


def depth_adaptive_scale_regularization(
    scales: torch.Tensor,
    weight_big: float,
    weight_small: float,
    band_sigmas: float = 2.0,
    in_play: torch.Tensor | None = None,
) -> torch.Tensor:
    """DSR (Eq. 12): mean s of the scales above mu + 2 sigma, mean -log s below mu - 2 sigma.

    scales: activated scales, [N, 1] or [N, 3]; mu and sigma over all of them, or over the
    Gaussians whose in_play ([N] of 1 and 0) is 1: the others (set aside by a pruning)
    count nowhere and get no gradient, as if removed. The moments are summed in two
    passes, the mask multiplied in: all ones give the very values of no mask.
    """
    s = scales.reshape(-1)
    if s.numel() < 2:
        return s.sum() * 0.0
    with torch.no_grad():
        mask = torch.ones_like(s) if in_play is None else in_play[:, None].expand_as(scales)
        mask = mask.reshape(-1)
        n = mask.sum()
        mu = (s * mask).sum() / n
        sigma = ((s - mu).square() * mask).sum().div(n - 1).sqrt()
        band = band_sigmas * sigma
        outside = torch.stack([s > mu + band, s < mu - band]) & (mask > 0)  # [2, N]: big, small
        counts = outside.sum(1).clamp(min=1)
    # Both bands in one pass: masked means without boolean indexing (no host sync), an
    # empty band adding 0; the minus of -log s is in the weights.
    means = torch.where(outside, torch.stack([s, torch.log(s)]), 0.0).sum(1) / counts
    return torch.dot(means, _band_weights(weight_big, weight_small, str(s.device), s.dtype))
