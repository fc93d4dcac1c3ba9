"""``gs3lam.rasterize``: the public entry point of the native rasterizer."""

from __future__ import annotations

from dataclasses import dataclass

import torch

from gs3lam.rasterizer import stages
from gs3lam.rasterizer._native import check_cuda_device
from gs3lam.rasterizer.function import RasterizeGaussians
from gs3lam.rasterizer.validation import check_camera, check_inputs


@dataclass(frozen=True)
class RasterOutput:
    """What one rasterization returns (H = height, W = width)."""

    color: torch.Tensor  # [H, W, 3] sum_i w_i c_i + T * background
    features: torch.Tensor  # [H, W, C] sum_i w_i f_i
    depth: torch.Tensor  # [H, W, 1] sum_i w_i z_i (divide by alpha for expected depth)
    alpha: torch.Tensor  # [H, W, 1] sum_i w_i = 1 - T
    radii: torch.Tensor  # [N] int32 screen radius in pixels, 0 where culled


def rasterize(
    means: torch.Tensor,
    quats: torch.Tensor,
    scales: torch.Tensor,
    opacities: torch.Tensor,
    colors: torch.Tensor,
    viewmat: torch.Tensor,
    K: torch.Tensor,
    width: int,
    height: int,
    features: torch.Tensor | None = None,
    background: torch.Tensor | None = None,
    near: float = 0.01,
    far: float = 1e10,
) -> RasterOutput:
    """Render 3D Gaussians into colour, features, depth and alpha in one pass.

    Args:
        means: [N, 3] float32 centres in world coordinates.
        quats: [N, 4] float32 rotations (w, x, y, z); normalised inside, with the
            gradient flowing through the normalisation. Ignored for isotropic scales.
        scales: [N, 3] float32 standard deviations along the rotated axes, or [N, 1]
            for isotropic Gaussians; already activated (positive), in world units.
        opacities: [N] (or [N, 1]) float32 in (0, 1), already activated.
        colors: [N, 3] float32 colours.
        viewmat: [4, 4] float32 world-to-camera transform, OpenCV axes (x right,
            y down, z forward); last row [0, 0, 0, 1].
        K: [3, 3] float32 pinhole intrinsics; the centre of pixel (u, v) is at image
            coordinates (u, v), so cx = (width - 1) / 2 is the image middle.
        width, height: image size in pixels.
        features: optional [N, C] float32 features blended like colours (C >= 0).
        background: optional [3] float32 colour added where the image is not opaque
            (to ``color`` only). Defaults to black.
        near, far: Gaussians whose camera-space depth is outside [near, far] are culled.

    Returns:
        A :class:`RasterOutput`. Every float output is differentiable with respect to
        means, quats, scales, opacities, colors, features, background and viewmat
        (the camera pose). K, width and height are not differentiated.

    Bad values (see ``gs3lam/rasterizer/validation.py``; fuzzed by tests/rasterizer/fuzz.py):
        - NaN or infinite means, quats or scales, a zero quaternion, a centre at or
          behind the camera (depth < near) or beyond ``far``: that Gaussian is culled
          (radius 0, no contribution, zero gradients); the rest renders normally.
        - Negative scales are used squared (their sign is ignored); opacities above
          1 saturate at alpha 0.99, those whose alpha falls below 1/255 (including
          negative ones) are skipped.
        - NaN or infinite opacities, colors, features or background: ValueError; for
          CUDA tensors checked on the device (reported with the intersection count),
          so that validation adds no host sync to a call.
        - viewmat's rotation block is not checked for orthonormality: a scaled one
          renders the correspondingly scaled scene (gs3lam's SLAM only passes rigid ones).

    Raises:
        ValueError: naming the argument, for a wrong shape, dtype, device, a
            non-finite camera or appearance input, an invalid size or clip plane,
            or (CPU) a call whose buffers exceed the memory available. On CUDA an
            oversized call raises torch.OutOfMemoryError from torch's allocator.
    """
    x = check_inputs(means, quats, scales, opacities, colors, viewmat, K, width, height,
                     features, background, near, far)  # fmt: skip
    if x.viewmat.is_cuda:
        # Checked on the device and reported with the intersection count, so
        # validation costs no extra host sync (stages.bin_gaussians).
        check_cuda_device(x.viewmat.device.index)
    else:
        check_camera(x.viewmat, x.K)

    cam = stages.Camera(x.viewmat.detach().contiguous(), x.K.detach().contiguous(), x.width,
                        x.height, x.near, x.far)  # fmt: skip
    color, feats, depth, alpha, radii = RasterizeGaussians.apply(
        x.means.contiguous(),
        x.quats.contiguous(),
        x.scales.contiguous(),
        x.opacities.contiguous(),
        x.colors.contiguous(),
        x.features.contiguous(),
        x.background.contiguous(),
        x.viewmat,
        cam,
    )
    return RasterOutput(color=color, features=feats, depth=depth, alpha=alpha, radii=radii)
