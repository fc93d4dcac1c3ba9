"""Dense pure-PyTorch Gaussian rasterizer: the oracle the native backends are tested against.

Every Gaussian is evaluated at every pixel, with the numerics of the native
code (``csrc/core``): EWA projection with a 0.3 px^2 dilation and the x/z, y/z
clamp of the Jacobian, a 3-sigma Mahalanobis cut, alpha = min(0.99, o * G)
skipped below 1/255, front-to-back order by view depth (ties by index), and
each pixel stopping before its transmittance would fall below 1e-4.
Autograd differentiates it; it runs in float32 or float64. Memory grows as
pixels x Gaussians, so it is meant for small scenes.
"""

from __future__ import annotations

import torch

from gs3lam.rasterizer.api import RasterOutput
from gs3lam.rasterizer.validation import check_inputs

# Mirror csrc/core/common.h.
EWA_DILATION = 0.3
SIGMA_EXTENT = 3.0
ALPHA_MAX = 0.99
ALPHA_MIN = 1.0 / 255.0
TRANSMITTANCE_MIN = 1e-4
FRUSTUM_MARGIN = 0.15

_FLOATS = (torch.float32, torch.float64)


def quat_to_rotmat(q: torch.Tensor) -> torch.Tensor:
    """[N, 4] unit (w, x, y, z) -> [N, 3, 3]."""
    w, x, y, z = q.unbind(-1)
    return torch.stack(
        [
            1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y),
            2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x),
            2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y),
        ],
        dim=-1,
    ).reshape(*q.shape[:-1], 3, 3)  # fmt: skip


def project_reference(
    means: torch.Tensor,
    quats: torch.Tensor,
    scales: torch.Tensor,
    viewmat: torch.Tensor,
    K: torch.Tensor,
    width: int,
    height: int,
    near: float,
    far: float,
) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor, torch.Tensor]:
    """Returns means2d [N,2], conics [N,3] (a, b, c), depths [N] and radii [N] (0 = culled)."""
    R, t = viewmat[:3, :3], viewmat[:3, 3]
    fx, fy, cx, cy = K[0, 0], K[1, 1], K[0, 2], K[1, 2]
    p = means @ R.T + t
    z = p[:, 2]
    valid = (z >= near) & (z <= far)
    isotropic = scales.shape[1] == 1
    eye = torch.eye(3, dtype=means.dtype, device=means.device)
    if isotropic:
        cov3 = (scales[:, 0] ** 2)[:, None, None] * eye
    else:
        norm2 = (quats * quats).sum(-1)
        valid = valid & (norm2 > 0)
        q = quats / torch.where(norm2 > 0, norm2, torch.ones_like(norm2)).sqrt()[:, None]
        M = quat_to_rotmat(q) * scales[:, None, :]
        cov3 = M @ M.transpose(1, 2)
    # Culled Gaussians get a harmless depth so nothing below divides by ~0.
    zs = torch.where(valid, z, torch.ones_like(z))
    rz = 1.0 / zs
    rx = torch.clamp(p[:, 0] * rz, -(cx + FRUSTUM_MARGIN * width) / fx,
                     (width - 1 - cx + FRUSTUM_MARGIN * width) / fx)  # fmt: skip
    ry = torch.clamp(p[:, 1] * rz, -(cy + FRUSTUM_MARGIN * height) / fy,
                     (height - 1 - cy + FRUSTUM_MARGIN * height) / fy)  # fmt: skip
    zero = torch.zeros_like(rz)
    J = torch.stack([fx * rz, zero, -fx * rx * rz, zero, fy * rz, -fy * ry * rz], dim=-1).reshape(
        -1, 2, 3
    )
    T = J @ R
    cov2 = T @ cov3 @ T.transpose(1, 2)
    a = cov2[:, 0, 0] + EWA_DILATION
    b = cov2[:, 0, 1]
    c = cov2[:, 1, 1] + EWA_DILATION
    det = a * c - b * b
    valid = valid & (det > 0)
    det = torch.where(valid, det, torch.ones_like(det))
    conics = torch.stack([c / det, -b / det, a / det], dim=-1)
    means2d = torch.stack([fx * p[:, 0] * rz + cx, fy * p[:, 1] * rz + cy], dim=-1)
    with torch.no_grad():
        mid = 0.5 * (a + c)
        lam = mid + torch.sqrt(torch.clamp(mid * mid - det, min=0.0))
        r = torch.ceil(SIGMA_EXTENT * torch.sqrt(lam))
        u, v = means2d[:, 0], means2d[:, 1]
        on_image = (u + r >= 0) & (u - r <= width - 1) & (v + r >= 0) & (v - r <= height - 1)
        valid = valid & on_image
        radii = torch.where(valid, torch.clamp(r, max=1e6), torch.zeros_like(r)).to(torch.int32)
    return means2d, conics, z, radii


def rasterize_reference(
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
    """Same signature and outputs as :func:`gs3lam.rasterize`; float32 or float64."""
    x = check_inputs(means, quats, scales, opacities, colors, viewmat, K, width, height,
                     features, background, near, far, means_dtypes=_FLOATS)  # fmt: skip
    means, quats, scales, opacities, colors = x.means, x.quats, x.scales, x.opacities, x.colors
    features, background, viewmat, K = x.features, x.background, x.viewmat, x.K
    width, height, near, far = x.width, x.height, x.near, x.far
    dt, dev = means.dtype, means.device

    means2d, conics, depths, radii = project_reference(
        means, quats, scales, viewmat, K, width, height, near, far
    )
    # Front to back; a stable sort keeps equal depths in index order.
    keep = torch.nonzero(radii > 0).squeeze(1)
    keep = keep[torch.sort(depths[keep], stable=True).indices]

    ys, xs = torch.meshgrid(
        torch.arange(height, dtype=dt, device=dev),
        torch.arange(width, dtype=dt, device=dev),
        indexing="ij",
    )
    dx = xs.reshape(-1, 1) - means2d[keep, 0]  # [P, G]
    dy = ys.reshape(-1, 1) - means2d[keep, 1]
    a, b, c = conics[keep].unbind(-1)
    power = -0.5 * (a * dx * dx + c * dy * dy) - b * dx * dy
    alpha = torch.clamp(opacities[keep] * torch.exp(power), max=ALPHA_MAX)
    alpha = torch.where(
        (power >= -0.5 * SIGMA_EXTENT**2) & (alpha >= ALPHA_MIN), alpha, torch.zeros_like(alpha)
    )
    # A pixel takes Gaussians while the transmittance after them stays >= 1e-4.
    T_after = torch.cumprod(1.0 - alpha, dim=1)
    alpha = torch.where(T_after.detach() >= TRANSMITTANCE_MIN, alpha, torch.zeros_like(alpha))
    one_minus = 1.0 - alpha
    T_after = torch.cumprod(one_minus, dim=1)
    T_before = torch.cat([torch.ones_like(T_after[:, :1]), T_after[:, :-1]], dim=1)
    weights = alpha * T_before  # [P, G]
    T_final = T_after[:, -1] if keep.numel() else torch.ones_like(xs.reshape(-1))

    channels = torch.cat([colors[keep], depths[keep, None], features[keep]], dim=1)
    blended = weights @ channels  # [P, 4 + C]
    color = blended[:, :3] + T_final[:, None] * background
    return RasterOutput(
        color=color.reshape(height, width, 3),
        features=blended[:, 4:].reshape(height, width, -1),
        depth=blended[:, 3].reshape(height, width, 1),
        alpha=(1.0 - T_final).reshape(height, width, 1),
        radii=radii,
    )


def reference_memory_bytes(n: int, width: int, height: int, itemsize: int = 8) -> int:
    """Rough peak memory of rasterize_reference (about a dozen [pixels, N] buffers)."""
    return 12 * n * width * height * itemsize
