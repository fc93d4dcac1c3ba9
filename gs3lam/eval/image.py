"""Per-frame rendering metrics: PSNR, SSIM, depth L1, the semantic confusion matrix and its
split at ground-truth class boundaries."""

from __future__ import annotations

import math
from dataclasses import dataclass

import torch
import torch.nn.functional as F


def psnr(rendered: torch.Tensor, target: torch.Tensor, mask: torch.Tensor) -> float:
    """PSNR in dB over the pixels of mask [H, W], colours [H, W, 3] clipped to [0, 1]."""
    if not mask.any():
        return float("nan")
    err = ((rendered.clamp(0, 1) - target) ** 2).mean(-1)[mask].mean()
    return float(-10.0 * math.log10(max(float(err), 1e-12)))


def ssim(rendered: torch.Tensor, target: torch.Tensor, window: int = 11, sigma: float = 1.5):
    """Mean SSIM (Wang et al. 2004) of two [H, W, 3] images in [0, 1], clipped.

    Gaussian window (11 x 11, sigma 1.5) statistics, C1 = 0.01^2, C2 = 0.03^2, averaged
    over the window positions that fit inside the image (no padding) and over channels:
    the convention of scikit-image (gaussian_weights=True) and pytorch-msssim's ssim.
    """
    h, w = target.shape[:2]
    if min(h, w) < window:
        raise ValueError(f"SSIM needs images of at least {window}x{window} pixels, got {w}x{h}")
    a = rendered.clamp(0, 1).permute(2, 0, 1)[None].to(torch.float64)
    b = target.clamp(0, 1).permute(2, 0, 1)[None].to(torch.float64)
    x = torch.arange(window, dtype=torch.float64, device=a.device) - (window - 1) / 2
    g = torch.exp(-(x**2) / (2 * sigma**2))
    g = g / g.sum()
    c = a.shape[1]
    kernel = (g[:, None] * g[None, :]).expand(c, 1, window, window)

    def blur(img: torch.Tensor) -> torch.Tensor:
        return F.conv2d(img, kernel, groups=c)

    mu_a, mu_b = blur(a), blur(b)
    var_a = blur(a * a) - mu_a**2
    var_b = blur(b * b) - mu_b**2
    cov = blur(a * b) - mu_a * mu_b
    c1, c2 = 0.01**2, 0.03**2
    num = (2 * mu_a * mu_b + c1) * (2 * cov + c2)
    den = (mu_a**2 + mu_b**2 + c1) * (var_a + var_b + c2)
    return float((num / den).mean())


def depth_l1(rendered: torch.Tensor, target: torch.Tensor) -> float:
    """Mean |rendered - target| in metres over pixels with valid (positive) target depth."""
    valid = target > 0
    return float((rendered - target).abs()[valid].mean()) if valid.any() else float("nan")


def confusion_matrix(
    predicted: torch.Tensor, labels: torch.Tensor, num_classes: int, ignore_index: int | None
) -> torch.Tensor:
    """[K, K] int64 counts, rows = ground truth, columns = prediction."""
    keep = torch.ones_like(labels, dtype=torch.bool)
    if ignore_index is not None:
        keep &= labels != ignore_index
    idx = labels[keep] * num_classes + predicted[keep]
    return torch.bincount(idx.cpu(), minlength=num_classes * num_classes).reshape(
        num_classes, num_classes
    )


def iou_from_confusion(conf: torch.Tensor) -> tuple[float, dict[int, float]]:
    """mIoU over the classes present in the ground truth, and per-class IoU."""
    conf = conf.to(torch.float64)
    tp = conf.diag()
    gt = conf.sum(1)
    union = gt + conf.sum(0) - tp
    present = torch.nonzero(gt > 0).squeeze(1).tolist()
    per_class = {int(c): float(tp[c] / union[c]) for c in present}
    miou = sum(per_class.values()) / len(per_class) if per_class else float("nan")
    return miou, per_class


def near_class_boundary(labels: torch.Tensor) -> torch.Tensor:
    """[H, W] bool: the pixels at a class boundary of the label image, those with a
    4-neighbour of another label (the ignore label counts as one), and their 4-neighbours: a
    band about 4 px wide across a straight boundary."""
    edge = torch.zeros_like(labels, dtype=torch.bool)
    across = labels[:, 1:] != labels[:, :-1]
    down = labels[1:, :] != labels[:-1, :]
    edge[:, 1:] |= across
    edge[:, :-1] |= across
    edge[1:, :] |= down
    edge[:-1, :] |= down
    near = edge.clone()
    near[:, 1:] |= edge[:, :-1]
    near[:, :-1] |= edge[:, 1:]
    near[1:, :] |= edge[:-1, :]
    near[:-1, :] |= edge[1:, :]
    return near


@dataclass
class SemanticTally:
    """Semantic counts summed over frames: the confusion matrix of all labelled pixels and of
    those outside near_class_boundary's band, and how many labelled and how many wrongly
    labelled pixels lie inside it (where a boundary drawn a pixel or two off shows)."""

    num_classes: int
    ignore_index: int | None
    confusion: torch.Tensor | None = None
    confusion_away: torch.Tensor | None = None
    labelled_pixels: int = 0
    labelled_pixels_near_boundary: int = 0
    wrong_pixels: int = 0
    wrong_pixels_near_boundary: int = 0

    def add(self, predicted: torch.Tensor, labels: torch.Tensor) -> None:
        near = near_class_boundary(labels)
        k, ignore = self.num_classes, self.ignore_index
        conf = confusion_matrix(predicted, labels, k, ignore)
        away = confusion_matrix(predicted[~near], labels[~near], k, ignore)
        self.confusion = conf if self.confusion is None else self.confusion + conf
        self.confusion_away = away if self.confusion_away is None else self.confusion_away + away
        labelled = torch.ones_like(near) if ignore is None else labels != ignore
        wrong = labelled & (predicted != labels)
        self.labelled_pixels += int(labelled.sum())
        self.labelled_pixels_near_boundary += int((labelled & near).sum())
        self.wrong_pixels += int(wrong.sum())
        self.wrong_pixels_near_boundary += int((wrong & near).sum())
