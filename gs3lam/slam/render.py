"""Rendering the SG-Field from a camera pose, and the semantic decoder (paper §3.1)."""

from __future__ import annotations

from dataclasses import dataclass
from typing import NamedTuple

import torch

import gs3lam
from gs3lam.slam.field import SGField
from gs3lam.slam.losses import (
    FusedDecoderCrossEntropy,
    class_major_cross_entropy,
    fused_cross_entropy_fits,
    semantic_cross_entropy,
)


class SemanticDecoder(torch.nn.Module):
    """The 1x1 convolution F_cnn from rendered N_sem features to K class logits (Eq. 8)."""

    def __init__(self, n_features: int, num_classes: int):
        super().__init__()
        self.conv = torch.nn.Linear(n_features, num_classes)  # a 1x1 conv over pixels

    def forward(self, features: torch.Tensor) -> torch.Tensor:
        """[H, W, N_sem] -> [H, W, K] logits."""
        return self.conv(features)

    @property
    def num_classes(self) -> int:
        return self.conv.out_features

    def cross_entropy(self, features: torch.Tensor, targets: torch.Tensor) -> torch.Tensor:
        """semantic_cross_entropy(self(features), targets): the per-pixel cross-entropy
        [H, W], 0 at LEFT_OUT pixels. On the CPU with class-major logits, on a GPU fused
        into two kernels that never write the logits (both faster there)."""
        w, b = self.conv.weight, self.conv.bias
        if features.device.type == "cpu":
            return class_major_cross_entropy(features, w, b, targets)
        if fused_cross_entropy_fits(features, w, b, targets):
            return FusedDecoderCrossEntropy.apply(features, w, b, targets)
        return semantic_cross_entropy(self(features), targets)


class RenderLoss(NamedTuple):
    """A loss and what its render reported (RasterOutput): the intersection count and
    the status, ints or, for a render given max_intersections, 0-dim device tensors."""

    loss: torch.Tensor
    intersections: int | torch.Tensor | None
    status: int | torch.Tensor | None


@dataclass(frozen=True)
class Render:
    color: torch.Tensor  # [H, W, 3]
    depth: torch.Tensor  # [H, W] sum of w_i z_i (expected depth where alpha ~ 1)
    alpha: torch.Tensor  # [H, W]
    features: torch.Tensor  # [H, W, N_sem]
    # RasterOutput's: ints, or after a render given max_intersections 0-dim device tensors
    intersections: int | torch.Tensor | None = None
    status: int | torch.Tensor | None = None


def render_field(
    field: SGField,
    viewmat: torch.Tensor,
    K: torch.Tensor,
    width: int,
    height: int,
    *,
    detach_field: bool = False,
    semantics: bool = True,
    inputs: dict[str, torch.Tensor] | None = None,
    max_intersections: int | None = None,
) -> Render:
    """Renders colour, depth, alpha and (optionally) features with one rasterizer call.

    detach_field: the map is frozen (tracking); only viewmat receives gradients.
    inputs: ``field.render_inputs()`` computed by the caller (reused across calls).
    max_intersections: rasterize()'s (see budget.py): no host sync on CUDA.
    """
    if inputs is None:
        inputs = field.render_inputs()
    if detach_field:
        inputs = {k: v.detach() if v.requires_grad else v for k, v in inputs.items()}
    out = gs3lam.rasterize(
        inputs["means"], inputs["quats"], inputs["scales"], inputs["opacities"], inputs["colors"],
        viewmat, K, width, height, features=inputs["features"] if semantics else None,
        max_intersections=max_intersections,
    )  # fmt: skip
    return Render(color=out.color, depth=out.depth[..., 0], alpha=out.alpha[..., 0],
                  features=out.features, intersections=out.intersections,
                  status=out.status)  # fmt: skip
