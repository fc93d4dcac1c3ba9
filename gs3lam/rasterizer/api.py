"""``gs3lam.rasterize``: the public entry point of the native rasterizer."""

from __future__ import annotations

from dataclasses import dataclass

import torch

from gs3lam.rasterizer import stages
from gs3lam.rasterizer._native import check_cuda_device
from gs3lam.rasterizer.function import RasterizeGaussians
from gs3lam.rasterizer.validation import (
    check_camera,
    check_clip_planes,
    check_device,
    check_image_size,
    check_tensor,
)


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

    Raises:
        ValueError: naming the argument, for a wrong shape, dtype, device, a
            non-finite camera or an invalid size.
    """
    means = check_tensor("means", means, (None, 3))
    n, device = means.shape[0], check_device("means", means)
    quats = check_tensor("quats", quats, (n, 4), device=device)
    scales = check_tensor("scales", scales, (n, None), device=device)
    if scales.shape[1] not in (1, 3):
        raise ValueError(f"scales must have shape [{n}, 3] or [{n}, 1], got {list(scales.shape)}")
    if opacities is not None and isinstance(opacities, torch.Tensor) and opacities.dim() == 2:
        opacities = check_tensor("opacities", opacities, (n, 1), device=device).squeeze(1)
    opacities = check_tensor("opacities", opacities, (n,), device=device)
    colors = check_tensor("colors", colors, (n, 3), device=device)
    if features is None:
        features = means.new_zeros(n, 0)
    features = check_tensor("features", features, (n, None), device=device)
    if background is None:
        background = means.new_zeros(3)
    background = check_tensor("background", background, (3,), device=device)
    viewmat = check_tensor("viewmat", viewmat, (4, 4), device=device)
    K = check_tensor("K", K, (3, 3), device=device)
    width, height = check_image_size(width, height)
    near, far = check_clip_planes(near, far)
    if viewmat.is_cuda:
        # Checked on the device and reported with the intersection count, so
        # validation costs no extra host sync (stages.bin_gaussians).
        check_cuda_device(viewmat.device.index)
    else:
        check_camera(viewmat, K)

    cam = stages.Camera(
        viewmat.detach().contiguous(), K.detach().contiguous(), width, height, near, far
    )
    color, feats, depth, alpha, radii = RasterizeGaussians.apply(
        means.contiguous(),
        quats.contiguous(),
        scales.contiguous(),
        opacities.contiguous(),
        colors.contiguous(),
        features.contiguous(),
        background.contiguous(),
        viewmat,
        cam,
    )
    return RasterOutput(color=color, features=feats, depth=depth, alpha=alpha, radii=radii)
