import math

import pytest
import torch

from gs3lam.bench.image_check import OUTLIER_ABS, compare_images


def test_identical_images_pass():
    image = torch.rand(20, 30, 3)
    check = compare_images(image, image.clone())
    assert check.passed and check.max_abs == 0 and check.mean_abs == 0


def test_a_small_uniform_offset_passes_a_large_one_fails():
    image = torch.rand(20, 30, 3)
    assert compare_images(image, image + 5e-4).passed
    failed = compare_images(image, image + 5e-3)
    assert not failed.passed
    assert failed.mean_abs == pytest.approx(5e-3, rel=1e-3)


def test_a_few_far_off_pixels_fail_though_the_mean_is_small():
    image = torch.zeros(100, 100, 3)
    theirs = image.clone()
    theirs[:4, :5] = 2 * OUTLIER_ABS  # 20 of 10,000 pixels: 0.2 % > 0.1 %
    check = compare_images(image, theirs, mean_tolerance=1.0)
    assert check.outlier_fraction == pytest.approx(0.002)
    assert not check.passed


def test_non_finite_and_mismatched_images():
    image = torch.rand(4, 5, 3)
    bad = image.clone()
    bad[0, 0, 0] = float("nan")
    check = compare_images(image, bad)
    assert not check.passed and math.isnan(check.mean_abs)
    with pytest.raises(ValueError, match="shape"):
        compare_images(image, image[:, :4])
