"""The autograd.Function that chains the native stages forward and backward."""

from __future__ import annotations

from typing import Any

import torch

from gs3lam.rasterizer import cuda_forward, stages


class RasterizeGaussians(torch.autograd.Function):
    """All outputs in one pass: one projection, one sort, one blend.

    Inputs are validated, contiguous float32 tensors on one device. Returns
    color [H,W,3], features [H,W,C], depth [H,W,1], alpha [H,W,1], radii [N], and the
    intersection count and status (stages.TileBins: ints, or 0-dim tensors that no
    gradient reaches).
    """

    @staticmethod
    def forward(  # type: ignore[override]
        ctx: Any,
        means: torch.Tensor,
        quats: torch.Tensor,
        scales: torch.Tensor,
        opacities: torch.Tensor,
        colors: torch.Tensor,
        features: torch.Tensor,
        background: torch.Tensor,
        viewmat: torch.Tensor,
        cam: stages.Camera,
        capacity: int | None,
    ) -> tuple[torch.Tensor, ...]:
        if means.is_cuda:
            proj, bins, blended = cuda_forward.forward(
                means, quats, scales, opacities, colors, features, background, cam, capacity
            )
        else:
            proj = stages.project(means, quats, scales, opacities, cam)
            bins = stages.bin_gaussians(proj, cam, (colors, features), capacity)
            blended = stages.blend(proj, bins, opacities, colors, features, background, cam)
        ctx.cam = cam
        ctx.proj = proj
        ctx.bins = bins
        # Only buffers that are not returned: holding an output here would make
        # a reference cycle through its grad_fn.
        ctx.transmittance = blended.transmittance
        ctx.n_contrib = blended.n_contrib
        ctx.packed = blended.packed
        ctx.save_for_backward(means, quats, scales, opacities, colors, features, background)
        ctx.mark_non_differentiable(proj.radii)
        depth = blended.depth.unsqueeze(-1)
        return (blended.color, blended.features, depth, blended.alpha, proj.radii,
                bins.intersections, bins.status)  # fmt: skip

    @staticmethod
    def backward(  # type: ignore[override]
        ctx: Any,
        grad_color: torch.Tensor | None,
        grad_features: torch.Tensor | None,
        grad_depth: torch.Tensor | None,
        grad_alpha: torch.Tensor | None,
        *_not_differentiable: torch.Tensor | None,  # radii, intersections, status
    ) -> tuple[torch.Tensor | None, ...]:
        means, quats, scales, opacities, colors, features, background = ctx.saved_tensors
        cam, T = ctx.cam, ctx.transmittance
        h, w = cam.height, cam.width

        def upstream(g: torch.Tensor | None, *shape: int) -> torch.Tensor:
            if g is None:
                return T.new_zeros(shape)
            return g.to(torch.float32).contiguous().view(shape)

        # Only the pose (or the geometry) wanted, e.g. camera tracking: skip the
        # per-Gaussian appearance gradients, the bulk of the backward work.
        appearance = any(ctx.needs_input_grad[3:7])  # opacities, colors, features, background
        g2d = stages.blend_backward(
            ctx.proj, ctx.bins, opacities, colors, features, background, T, ctx.n_contrib,
            ctx.packed,
            upstream(grad_color, h, w, 3),
            upstream(grad_features, h, w, features.shape[1]),
            upstream(grad_depth, h, w),
            upstream(grad_alpha, h, w),  # of alpha = 1 - T, as the native backward expects
            cam,
            geometry_only=not appearance,
        )  # fmt: skip
        g3d = stages.project_backward(means, quats, scales, cam, ctx.proj, g2d)
        if not appearance:
            return (g3d.means, g3d.quats, g3d.scales, None, None, None, None, g3d.viewmat, None,
                    None)  # fmt: skip
        return (
            g3d.means,
            g3d.quats,
            g3d.scales,
            g2d.opacities,
            g2d.colors,
            g2d.features,
            g2d.background,
            g3d.viewmat,
            None,
            None,
        )
