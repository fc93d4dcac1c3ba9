"""Per-frame rendering metrics: PSNR, depth L1 and the semantic confusion matrix."""

from __future__ import annotations

import math

import torch


def psnr(rendered: torch.Tensor, target: torch.Tensor, mask: torch.Tensor) -> float:
    """PSNR in dB over the pixels of mask [H, W], colours [H, W, 3] clipped to [0, 1]."""
    if not mask.any():
        return float("nan")
    err = ((rendered.clamp(0, 1) - target) ** 2).mean(-1)[mask].mean()
    return float(-10.0 * math.log10(max(float(err), 1e-12)))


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
