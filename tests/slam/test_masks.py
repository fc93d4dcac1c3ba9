"""The tracking mask M_obs (paper Eq. 21) and the expansion mask M_unobs (Eq. 11), pixel by pixel.

Every case is a small constructed image whose answer is known for each pixel: measured
depth (0 = invalid), rendered alpha and rendered depth. The thresholds use values exact in
float32 (alpha 0.25 / 0.5 / 0.75, tau 0.5) so that the strict inequalities of the paper
(alpha > tau_obs, alpha < tau_unobs) are tested at their ties too.
"""

from __future__ import annotations

import torch

from gs3lam.slam.mapping import unobserved_mask
from gs3lam.slam.tracking import masked_median, observed_mask, sorted_masked_median

D = 2.0  # measured depth of every valid pixel, metres


def pixels(rows):
    """[(measured depth, alpha, rendered depth, expected)] -> [2, n/2] tensors and expectation."""
    depth, alpha, rendered, expected = (list(col) for col in zip(*rows))
    shape = (2, len(rows) // 2)
    as_f32 = lambda x: torch.tensor(x, dtype=torch.float32).reshape(shape)  # noqa: E731
    return as_f32(depth), as_f32(alpha), as_f32(rendered), torch.tensor(expected).reshape(shape)


# --- M_obs -----------------------------------------------------------------------------------

# tau_obs = 0.5, outlier factor 10. Candidates (valid, alpha > tau) have depth errors
# .01 .01 .02 .01 .5 .09 .01: median .01, so errors < .1 pass. The eight invalid pixels
# under an opaque map render 2 m where nothing was measured (error 2): were they counted in
# the median (over all pixels or over alpha > tau) it would become .09 and the .5 outlier
# would pass.
OBS_CASES = [
    # measured, alpha, rendered, in M_obs
    (D, 0.75, D + 0.01, True),
    (D, 0.75, D + 0.01, True),
    (D, 0.75, D + 0.02, True),
    (D, 0.75, D - 0.01, True),  # the sign of the error does not matter
    (D, 0.75, D + 0.50, False),  # depth outlier: 50 x median
    (D, 0.75, D - 0.09, True),  # 9 x median: kept
    (D, 0.75, D + 0.01, True),
    (D, 0.25, D + 0.01, False),  # not observed: alpha below tau
    (D, 0.50, D + 0.01, False),  # alpha == tau is not "> tau"
    *[(0.0, 0.75, D, False)] * 8,  # invalid depth: never, whatever the render
    (0.0, 0.00, 0.0, False),
]


def test_observed_mask_pixel_by_pixel():
    depth, alpha, rendered, expected = pixels(OBS_CASES)
    mask = observed_mask(alpha, rendered, depth, tau_obs=0.5, outlier_factor=10.0)
    assert mask.dtype == torch.bool and mask.shape == depth.shape
    assert torch.equal(mask, expected), f"got\n{mask}\nexpected\n{expected}"


def test_observed_mask_outlier_factor_is_relative_to_the_median():
    depth, alpha, rendered, expected = pixels(OBS_CASES)
    # The same errors scaled by 3: the median scales with them, so nothing changes.
    rendered3 = depth + 3 * (rendered - depth) * (depth > 0)
    rendered3 = torch.where(depth > 0, rendered3, rendered)
    assert torch.equal(observed_mask(alpha, rendered3, depth, 0.5, 10.0), expected)
    # A factor of 60 lets the 50x outlier in; a factor of 5 drops the 9x pixel.
    loose = observed_mask(alpha, rendered, depth, 0.5, 60.0)
    tight = observed_mask(alpha, rendered, depth, 0.5, 5.0)
    assert bool(loose.flatten()[4]) and int(loose.sum()) == int(expected.sum()) + 1
    assert not bool(tight.flatten()[5]) and int(tight.sum()) == int(expected.sum()) - 1


def test_observed_mask_without_alpha_test_still_requires_valid_depth():
    """use_alpha=False is the 'w/o M_obs' ablation: every valid pixel but depth outliers."""
    depth, alpha, rendered, _ = pixels(OBS_CASES)
    mask = observed_mask(alpha, rendered, depth, 0.5, 10.0, use_alpha=False)
    expected = torch.tensor([c[0] > 0 for c in OBS_CASES]).reshape(depth.shape)
    expected.view(-1)[4] = False  # the depth outlier (median over the 9 valid pixels is .01)
    assert torch.equal(mask, expected)


def test_observed_mask_empty_cases():
    shape = (3, 4)
    zeros = torch.zeros(shape)
    ones = torch.ones(shape)
    # No valid depth at all: nothing, even where the map is opaque and renders depth.
    assert not observed_mask(ones, 2 * ones, zeros, 0.5, 10.0).any()
    # Valid depth but a transparent map: nothing observed.
    assert not observed_mask(zeros, zeros, 2 * ones, 0.5, 10.0).any()


# --- M_unobs ---------------------------------------------------------------------------------

# tau_unobs = 0.5, factor 50. Valid errors: six of .001, .03, .2, .2: median .001, so
# "behind by more than .05" selects. The eight invalid pixels render 2 m (error 2): were
# they in the median it would be .2 and the pixel rendered .2 behind would not be selected.
UNOBS_CASES = [
    # measured, alpha, rendered, in M_unobs
    (D, 0.75, D + 0.001, False),  # well represented
    (D, 0.25, D + 0.001, True),  # thin map: alpha < tau_unobs
    (D, 0.50, D + 0.001, False),  # alpha == tau is not "< tau"
    (D, 0.75, D + 0.2, True),  # map surface behind the measurement: new geometry in front
    (D, 0.75, D - 0.2, False),  # map surface in front of the measurement: no expansion
    (D, 0.75, D + 0.03, False),  # behind, but only 30 x median
    (D, 0.75, D - 0.001, False),
    (D, 0.75, D + 0.001, False),
    (D, 0.75, D + 0.001, False),
    (0.0, 0.00, 0.0, False),  # depth hole, empty map: never (the authors' code adds here)
    (0.0, 0.75, D, False),  # depth hole under an opaque map
    (0.0, 0.10, D, False),
    (0.0, 0.75, D, False),
    (0.0, 0.75, D, False),
    (0.0, 0.75, D, False),
    (0.0, 0.75, D, False),
    (0.0, 0.75, D, False),
    (0.0, 0.00, D, False),
]


def test_unobserved_mask_pixel_by_pixel():
    depth, alpha, rendered, expected = pixels(UNOBS_CASES)
    mask = unobserved_mask(alpha, rendered, depth, tau_unobs=0.5, depth_error_factor=50.0)
    assert mask.dtype == torch.bool and mask.shape == depth.shape
    assert torch.equal(mask, expected), f"got\n{mask}\nexpected\n{expected}"


def test_unobserved_mask_thresholds():
    depth, alpha, rendered, expected = pixels(UNOBS_CASES)
    # tau_unobs 0.6 also takes the alpha 0.5 pixel; factor 20 also the one 30x behind.
    mask = unobserved_mask(alpha, rendered, depth, 0.6, 20.0)
    more = expected.clone()
    more.view(-1)[2] = True
    more.view(-1)[5] = True
    assert torch.equal(mask, more)
    # A huge factor: only thin-map pixels remain.
    thin = unobserved_mask(alpha, rendered, depth, 0.5, 1e6)
    assert torch.equal(thin, (alpha < 0.5) & (depth > 0))


def test_unobserved_mask_empty_map_and_no_depth():
    shape = (4, 5)
    depth = torch.full(shape, D)
    depth[0, :3] = 0.0
    empty = torch.zeros(shape)
    # An empty map: every valid pixel and only those.
    assert torch.equal(unobserved_mask(empty, empty, depth, 0.1, 50.0), depth > 0)
    # A frame without valid depth: nothing, and no error.
    assert not unobserved_mask(empty, empty, torch.zeros(shape), 0.1, 50.0).any()


# --- the median of M_obs's outlier test ------------------------------------------------------


def test_the_cpu_median_is_the_sorted_one():
    """masked_median on the CPU (nanmedian's selection) against the sort CUDA uses: odd and
    even counts, ties, infinities and NaN (as +inf), one value, none."""
    gen = torch.Generator().manual_seed(0)
    values = torch.rand(40, 30, generator=gen)
    values[0, :5] = float("inf")
    values[1, :3] = float("nan")
    values[2, :4] = 0.25  # ties
    for share in (0.0, 0.001, 0.3, 0.5, 0.9, 1.0):
        for offset in (0, 1):
            mask = torch.rand(40, 30, generator=gen) < share
            mask[3, 0] = bool(offset) or mask[3, 0]
            got, want = masked_median(values, mask), sorted_masked_median(values, mask)
            assert got.shape == () and torch.equal(got, want), (share, offset, got, want)
    # Mostly NaN: the median is one of them, +inf on both paths.
    mostly_nan = torch.tensor([1.0, float("nan"), float("nan")])
    everywhere = torch.ones(3, dtype=torch.bool)
    assert masked_median(mostly_nan, everywhere) == float("inf")
    assert sorted_masked_median(mostly_nan, everywhere) == float("inf")
    assert masked_median(values, torch.zeros_like(values, dtype=torch.bool)) == float("inf")
    only_nan = torch.zeros_like(values, dtype=torch.bool)
    only_nan[1, 0] = True
    assert masked_median(values, only_nan) == float("inf")
