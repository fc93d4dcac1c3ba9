"""Does a peer draw the same image as gs3lam? Checked before a peer is timed.

A peer whose colour image differs from ours beyond the tolerance is not timed: either the
scene was converted to its conventions wrongly, or it renders something else, and in both
cases the timing would not compare the same work. Two numbers decide: the mean absolute
difference over all pixels and channels (catches any systematic error: a half-pixel shift,
a wrong focal length, swapped quaternion components), and the share of pixels whose largest
channel difference exceeds `OUTLIER_ABS` (catches local errors while allowing the handful of
pixels where float rounding flips whether a Gaussian is the last one before the
transmittance cut-off).
"""

from __future__ import annotations

from dataclasses import asdict, dataclass

import torch

DEFAULT_MEAN_TOLERANCE = 1e-3  # a half-pixel shift of the box room gives 2.5e-3 to 6e-3
DEFAULT_OUTLIER_FRACTION = 1e-3
OUTLIER_ABS = 0.1


@dataclass(frozen=True)
class ImageCheck:
    max_abs: float
    mean_abs: float
    outlier_fraction: float  # share of pixels with a channel differing by more than OUTLIER_ABS
    mean_tolerance: float
    outlier_tolerance: float
    passed: bool

    def as_dict(self) -> dict:
        return asdict(self)

    def summary(self) -> str:
        verdict = "same image" if self.passed else "DIFFERENT image"
        return (
            f"{verdict}: mean |diff| {self.mean_abs:.2e} (tol {self.mean_tolerance:.0e}), "
            f"max {self.max_abs:.3f}, {100 * self.outlier_fraction:.3f}% of pixels off by "
            f">{OUTLIER_ABS} (tol {100 * self.outlier_tolerance:.3f}%)"
        )


def compare_images(
    ours: torch.Tensor,
    theirs: torch.Tensor,
    mean_tolerance: float = DEFAULT_MEAN_TOLERANCE,
    outlier_tolerance: float = DEFAULT_OUTLIER_FRACTION,
) -> ImageCheck:
    """Both [H, W, 3]."""
    if ours.shape != theirs.shape:
        raise ValueError(f"peer image has shape {tuple(theirs.shape)}, ours {tuple(ours.shape)}")
    diff = (theirs.detach().double() - ours.detach().double()).abs()
    if not bool(torch.isfinite(diff).all()):
        nan = float("nan")
        return ImageCheck(nan, nan, 1.0, mean_tolerance, outlier_tolerance, False)
    per_pixel = diff.amax(dim=-1)
    max_abs = float(diff.max()) if diff.numel() else 0.0
    mean_abs = float(diff.mean()) if diff.numel() else 0.0
    outliers = float((per_pixel > OUTLIER_ABS).double().mean()) if diff.numel() else 0.0
    passed = mean_abs <= mean_tolerance and outliers <= outlier_tolerance
    return ImageCheck(max_abs, mean_abs, outliers, mean_tolerance, outlier_tolerance, passed)


def side_by_side(ours: torch.Tensor, theirs: torch.Tensor, gain: float = 10.0):
    """uint8 [H, 3W, 3] RGB: ours | theirs | gain x |difference|, for a failed check."""
    import numpy as np

    diff = (theirs.detach().float() - ours.detach().float()).abs() * gain
    strip = torch.cat([ours.detach().float(), theirs.detach().float(), diff], dim=1)
    return (strip.clamp(0, 1).cpu().numpy() * 255 + 0.5).astype(np.uint8)
