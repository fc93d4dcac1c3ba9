"""PSNR, SSIM, depth L1 and IoU against values worked out by hand."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch

from gs3lam.eval.image import (
    SemanticTally,
    confusion_matrix,
    depth_l1,
    iou_from_confusion,
    near_class_boundary,
    psnr,
    ssim,
)

C1, C2 = 0.01**2, 0.03**2


def image(h: int, w: int, seed: int) -> torch.Tensor:
    return torch.rand(h, w, 3, generator=torch.Generator().manual_seed(seed), dtype=torch.float64)


def test_psnr_of_a_known_error_and_its_mask():
    target = torch.full((4, 5, 3), 0.5)
    rendered = target + 0.1  # MSE 0.01 -> 20 dB
    mask = torch.ones(4, 5, dtype=torch.bool)
    rendered[0, 0] = 1.0  # a bad pixel outside the mask
    mask[0, 0] = False
    assert psnr(rendered, target, mask) == pytest.approx(20.0, abs=1e-4)
    assert math.isnan(psnr(rendered, target, torch.zeros_like(mask)))


def test_ssim_of_identical_images_is_one():
    img = image(24, 30, 0)
    assert ssim(img, img) == pytest.approx(1.0, abs=1e-12)


def test_ssim_of_two_constant_images():
    """No variance: SSIM = (2 a b + C1) / (a^2 + b^2 + C1) at every window."""
    a, b = 0.3, 0.7
    img_a = torch.full((16, 20, 3), a, dtype=torch.float64)  # double, like the formula
    img_b = torch.full((16, 20, 3), b, dtype=torch.float64)
    value = ssim(img_a, img_b)
    assert value == pytest.approx((2 * a * b + C1) / (a * a + b * b + C1), rel=1e-9)


def test_ssim_of_one_window_matches_the_formula():
    """An 11x11 image holds exactly one window: Gaussian-weighted means, variances and
    covariance written out per channel."""
    x, y = image(11, 11, 1), image(11, 11, 2)
    g = np.exp(-((np.arange(11) - 5.0) ** 2) / (2 * 1.5**2))
    w = np.outer(g, g) / np.outer(g, g).sum()
    values = []
    for c in range(3):
        a, b = x[..., c].numpy(), y[..., c].numpy()
        ma, mb = (w * a).sum(), (w * b).sum()
        va, vb = (w * a * a).sum() - ma**2, (w * b * b).sum() - mb**2
        cov = (w * a * b).sum() - ma * mb
        values.append((2 * ma * mb + C1) * (2 * cov + C2) / ((ma**2 + mb**2 + C1) * (va + vb + C2)))
    assert ssim(x, y) == pytest.approx(np.mean(values), rel=1e-9)
    assert ssim(x, y) < 0.5  # independent noise images are dissimilar


def test_ssim_rejects_images_smaller_than_its_window():
    with pytest.raises(ValueError, match="11x11"):
        ssim(image(8, 20, 0), image(8, 20, 1))


def test_depth_l1_over_valid_pixels_only():
    target = torch.tensor([[1.0, 2.0], [0.0, 4.0]])  # one invalid pixel
    rendered = torch.tensor([[1.5, 2.0], [9.0, 3.0]])
    assert depth_l1(rendered, target) == pytest.approx((0.5 + 0.0 + 1.0) / 3)


def test_iou_over_present_classes_with_ignored_and_absent_ones():
    """K = 4, ignore index 0. Ground truth 1 1 1 1 2 2 0 0, prediction 1 1 3 2 2 2 1 3.
    Class 1: TP 2, FN 2, FP 0 -> 1/2. Class 2: TP 2, FP 1 -> 2/3. Class 3 is predicted but
    absent from the ground truth, class 0 is ignored: neither enters the mean."""
    labels = torch.tensor([1, 1, 1, 1, 2, 2, 0, 0])
    pred = torch.tensor([1, 1, 3, 2, 2, 2, 1, 3])
    conf = confusion_matrix(pred, labels, 4, ignore_index=0)
    assert int(conf.sum()) == 6 and int(conf[1, 3]) == 1 and int(conf[1, 2]) == 1
    miou, per_class = iou_from_confusion(conf)
    assert set(per_class) == {1, 2}
    assert per_class[1] == pytest.approx(0.5) and per_class[2] == pytest.approx(2 / 3)
    assert miou == pytest.approx((0.5 + 2 / 3) / 2)
    # Without an ignore index, class 0 is present and never predicted: IoU 0.
    miou_all, per_all = iou_from_confusion(confusion_matrix(pred, labels, 4, None))
    assert per_all[0] == 0.0 and len(per_all) == 3
    assert math.isnan(iou_from_confusion(torch.zeros(3, 3, dtype=torch.int64))[0])


def test_near_class_boundary_is_the_edge_and_its_neighbours():
    """A vertical boundary between columns 3 and 4 of an 8 x 8 image: the edge pixels are
    columns 3 and 4, and within 1 px of them columns 2-5. A lone pixel of another class marks
    itself, its 4 neighbours and their 4 neighbours (a diamond of radius 2)."""
    labels = torch.zeros(8, 8, dtype=torch.int64)
    labels[:, 4:] = 1
    near = near_class_boundary(labels)
    assert near[:, 2:6].all() and not near[:, :2].any() and not near[:, 6:].any()
    dot = torch.zeros(9, 9, dtype=torch.int64)
    dot[4, 4] = 3
    near = near_class_boundary(dot)
    rows, cols = torch.meshgrid(torch.arange(9), torch.arange(9), indexing="ij")
    assert torch.equal(near, (rows - 4).abs() + (cols - 4).abs() <= 2)
    assert not near_class_boundary(torch.full((5, 7), 2)).any()


def test_semantic_tally_splits_errors_at_boundaries_from_the_rest():
    """Two classes split at column 4 of 8 x 8 frames, ignore label 9 in one corner. Frame 1
    moves the boundary one column (8 wrong pixels, all within 1 px of it); frame 2 also gets
    a 2 x 2 wrong block far from it (4 more) and a wrong ignored pixel (not counted)."""
    labels = torch.zeros(8, 8, dtype=torch.int64)
    labels[:, 4:] = 1
    labels[7, 0] = 9
    shifted = labels.clone()
    shifted[:, 3] = 1
    tally = SemanticTally(num_classes=10, ignore_index=9)
    tally.add(shifted, labels)
    assert (tally.wrong_pixels, tally.wrong_pixels_near_boundary) == (8, 8)
    # 63 labelled pixels; in the band: columns 2-5 (32) and, around the ignored corner pixel
    # (whose edge counts too), (6, 0), (7, 1), (5, 0) and (6, 1).
    assert (tally.labelled_pixels, tally.labelled_pixels_near_boundary) == (63, 36)
    # Away from the boundary every pixel is right: mIoU 1 there, less over all pixels.
    assert iou_from_confusion(tally.confusion_away)[0] == 1.0
    assert iou_from_confusion(tally.confusion)[0] < 1.0
    blotched = shifted.clone()
    blotched[0:2, 6:8] = 0
    blotched[7, 0] = 1
    tally.add(blotched, labels)
    assert (tally.wrong_pixels, tally.wrong_pixels_near_boundary) == (8 + 12, 8 + 8)
    assert int(tally.confusion.sum()) == 2 * 63
    assert int(tally.confusion_away[1, 0]) == 4
    assert iou_from_confusion(tally.confusion_away)[0] < 1.0
