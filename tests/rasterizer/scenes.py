"""Seeded test scenes for the rasterizer and helpers to render and differentiate them.

A :class:`Scene` stores float32 tensors: that is what the native rasterizer sees.
The reference renders the same values cast to float64, so the two differ only by
the arithmetic precision of the renderer, never by the input.

Scenes are built in camera space (depth, pixel position) and moved to world
space with a rotated, translated camera, so every test exercises a non-trivial
world-to-camera transform.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass, replace

import torch

import gs3lam
from gs3lam.rasterizer.api import RasterOutput
from gs3lam.rasterizer.reference import rasterize_reference

# Inputs that receive gradients, in the order of the rasterize() signature plus
# the keyword inputs.
DIFF_INPUTS = (
    "means",
    "quats",
    "scales",
    "opacities",
    "colors",
    "features",
    "background",
    "viewmat",
)
OUTPUTS = ("color", "features", "depth", "alpha")

native = gs3lam.rasterize
reference = rasterize_reference


@dataclass(frozen=True)
class Scene:
    means: torch.Tensor  # [N, 3] world
    quats: torch.Tensor  # [N, 4] (w, x, y, z), not normalised
    scales: torch.Tensor  # [N, 3] or [N, 1]
    opacities: torch.Tensor  # [N]
    colors: torch.Tensor  # [N, 3]
    features: torch.Tensor  # [N, C]
    background: torch.Tensor  # [3]
    viewmat: torch.Tensor  # [4, 4] world-to-camera
    K: torch.Tensor  # [3, 3]
    width: int
    height: int
    near: float = 0.01
    far: float = 1e10

    @property
    def n(self) -> int:
        return self.means.shape[0]

    @property
    def isotropic(self) -> bool:
        return self.scales.shape[1] == 1

    def to(self, dtype: torch.dtype) -> Scene:
        return replace(self, **{k: getattr(self, k).to(dtype) for k in DIFF_INPUTS + ("K",)})

    def leaves(self, dtype: torch.dtype, requires_grad: bool = False) -> dict[str, torch.Tensor]:
        """Fresh leaf tensors of every differentiable input, in ``dtype``."""
        return {
            k: getattr(self, k).detach().to(dtype).clone().requires_grad_(requires_grad)
            for k in DIFF_INPUTS
        }


def call(fn: Callable[..., RasterOutput], scene: Scene, leaves: dict[str, torch.Tensor]):
    dtype = leaves["means"].dtype
    return fn(
        leaves["means"],
        leaves["quats"],
        leaves["scales"],
        leaves["opacities"],
        leaves["colors"],
        leaves["viewmat"],
        scene.K.to(dtype),
        scene.width,
        scene.height,
        features=leaves["features"],
        background=leaves["background"],
        near=scene.near,
        far=scene.far,
    )


def render(scene: Scene, fn: Callable[..., RasterOutput] = native, dtype=torch.float32):
    """Forward only; the reference is meant to be called with dtype=float64."""
    with torch.no_grad():
        return call(fn, scene, scene.leaves(dtype))


def random_upstream(scene: Scene, seed: int, pixel_mask: torch.Tensor | None = None):
    """Random float64 dL/d(output) for every output; zero where pixel_mask [H, W] is False."""
    g = torch.Generator().manual_seed(seed)
    h, w, c = scene.height, scene.width, scene.features.shape[1]
    shapes = {"color": (h, w, 3), "features": (h, w, c), "depth": (h, w, 1), "alpha": (h, w, 1)}
    up = {k: torch.randn(s, generator=g, dtype=torch.float64) for k, s in shapes.items()}
    if pixel_mask is not None:
        up = {k: v * pixel_mask[..., None].to(v.dtype) for k, v in up.items()}
    return up


def loss_of(out: RasterOutput, upstream: dict[str, torch.Tensor]) -> torch.Tensor:
    dtype = out.color.dtype
    return sum((getattr(out, k) * upstream[k].to(dtype)).sum() for k in OUTPUTS)


def gradients(
    scene: Scene,
    fn: Callable[..., RasterOutput],
    dtype: torch.dtype,
    upstream: dict[str, torch.Tensor],
) -> dict[str, torch.Tensor | None]:
    """d(sum_k <upstream_k, output_k>)/d(input) for every input, as float64 (None if unused)."""
    leaves = scene.leaves(dtype, requires_grad=True)
    out = call(fn, scene, leaves)
    loss_of(out, upstream).backward()
    return {k: (None if v.grad is None else v.grad.double()) for k, v in leaves.items()}


# --------------------------------------------------------------------------- cameras


def intrinsics(width: int, height: int, focal: float) -> torch.Tensor:
    """Pinhole K with the principal point in the image middle (OpenCV pixel centres)."""
    return torch.tensor(
        [[focal, 0.0, (width - 1) / 2], [0.0, focal, (height - 1) / 2], [0.0, 0.0, 1.0]],
        dtype=torch.float64,
    )


def look_at(eye: Sequence[float], target: Sequence[float], up=(0.0, 0.0, 1.0)) -> torch.Tensor:
    """World-to-camera [4, 4] float64 of a camera at eye looking at target (OpenCV axes)."""
    eye_t = torch.tensor(eye, dtype=torch.float64)
    f = torch.tensor(target, dtype=torch.float64) - eye_t
    f = f / f.norm()
    x = torch.linalg.cross(f, torch.tensor(up, dtype=torch.float64))
    x = x / x.norm()
    y = torch.linalg.cross(f, x)
    R = torch.stack([x, y, f])
    vm = torch.eye(4, dtype=torch.float64)
    vm[:3, :3] = R
    vm[:3, 3] = -R @ eye_t
    return vm


def random_viewmat(g: torch.Generator) -> torch.Tensor:
    """A camera somewhere around the origin, looking roughly at it, tilted."""
    eye = (torch.rand(3, generator=g, dtype=torch.float64) - 0.5) * 4.0 + torch.tensor(
        [3.0, -2.0, 1.5]
    )
    target = (torch.rand(3, generator=g, dtype=torch.float64) - 0.5) * 0.6
    up = torch.tensor([0.2, 0.1, 1.0], dtype=torch.float64) + 0.3 * torch.randn(
        3, generator=g, dtype=torch.float64
    )
    return look_at(eye.tolist(), target.tolist(), up.tolist())


def camera_to_world(viewmat: torch.Tensor, p_cam: torch.Tensor) -> torch.Tensor:
    R, t = viewmat[:3, :3], viewmat[:3, 3]
    return (p_cam - t) @ R  # R^T (p - t), row-wise


def unproject(K: torch.Tensor, u: torch.Tensor, v: torch.Tensor, z: torch.Tensor) -> torch.Tensor:
    x = (u - K[0, 2]) * z / K[0, 0]
    y = (v - K[1, 2]) * z / K[1, 1]
    return torch.stack([x, y, z], dim=-1)


def rotmat_to_quat(R: torch.Tensor) -> torch.Tensor:
    """[..., 3, 3] proper rotations -> [..., 4] unit (w, x, y, z), via the largest component."""
    m = R.reshape(-1, 3, 3)
    out = []
    for r in m:
        tr = r[0, 0] + r[1, 1] + r[2, 2]
        cands = torch.stack(
            [
                1 + tr,
                1 + r[0, 0] - r[1, 1] - r[2, 2],
                1 - r[0, 0] + r[1, 1] - r[2, 2],
                1 - r[0, 0] - r[1, 1] + r[2, 2],
            ]
        )
        k = int(torch.argmax(cands))
        s = torch.sqrt(cands[k]) * 2  # 4 |q_k|
        if k == 0:
            q = [s / 4, (r[2, 1] - r[1, 2]) / s, (r[0, 2] - r[2, 0]) / s, (r[1, 0] - r[0, 1]) / s]
        elif k == 1:
            q = [(r[2, 1] - r[1, 2]) / s, s / 4, (r[0, 1] + r[1, 0]) / s, (r[0, 2] + r[2, 0]) / s]
        elif k == 2:
            q = [(r[0, 2] - r[2, 0]) / s, (r[0, 1] + r[1, 0]) / s, s / 4, (r[1, 2] + r[2, 1]) / s]
        else:
            q = [(r[1, 0] - r[0, 1]) / s, (r[0, 2] + r[2, 0]) / s, (r[1, 2] + r[2, 1]) / s, s / 4]
        out.append(torch.stack(q))
    return torch.stack(out).reshape(*R.shape[:-2], 4)


def axis_angle_rotmat(axis: Sequence[float], angle: float) -> torch.Tensor:
    a = torch.tensor(axis, dtype=torch.float64)
    a = a / a.norm()
    k = torch.tensor(
        [[0.0, -a[2], a[1]], [a[2], 0.0, -a[0]], [-a[1], a[0], 0.0]], dtype=torch.float64
    )
    return torch.eye(3, dtype=torch.float64) + math.sin(angle) * k + (1 - math.cos(angle)) * k @ k


# --------------------------------------------------------------------------- builders


def _finish(
    p_cam: torch.Tensor,
    quats_cam: torch.Tensor | None,
    scales: torch.Tensor,
    opacities: torch.Tensor,
    g: torch.Generator,
    viewmat: torch.Tensor,
    K: torch.Tensor,
    width: int,
    height: int,
    n_features: int,
    background: Sequence[float],
    near: float = 0.01,
    far: float = 1e10,
    quat_scale: bool = True,
) -> Scene:
    """Move camera-space Gaussians to world space and store everything as float32."""
    n = p_cam.shape[0]
    means = camera_to_world(viewmat, p_cam)
    if quats_cam is None:  # random orientation
        quats = torch.randn(n, 4, generator=g, dtype=torch.float64)
    else:  # camera-frame rotation Rc -> world rotation R^T Rc
        from gs3lam.rasterizer.reference import quat_to_rotmat

        Rc = quat_to_rotmat(quats_cam / quats_cam.norm(dim=1, keepdim=True))
        quats = rotmat_to_quat(viewmat[:3, :3].T @ Rc)
    if quat_scale:  # un-normalised on purpose: the rasterizer normalises with a gradient
        quats = quats * (0.5 + 1.5 * torch.rand(n, 1, generator=g, dtype=torch.float64))
    f32 = torch.float32
    return Scene(
        means=means.to(f32),
        quats=quats.to(f32),
        scales=scales.to(f32),
        opacities=opacities.to(f32),
        colors=torch.rand(n, 3, generator=g, dtype=torch.float64).to(f32),
        features=(2 * torch.rand(n, n_features, generator=g, dtype=torch.float64) - 1).to(f32),
        background=torch.tensor(background, dtype=f32),
        viewmat=viewmat.to(f32),
        K=K.to(f32),
        width=width,
        height=height,
        near=near,
        far=far,
    )


def random_scene(
    n: int = 400,
    seed: int = 0,
    isotropic: bool = False,
    width: int = 64,
    height: int = 48,
    focal: float = 60.0,
    n_features: int = 5,
    saturated_fraction: float = 0.08,
    clamped_fraction: float = 0.05,
) -> Scene:
    """Random Gaussians in front of a rotated camera.

    Most centres project into the image (some a few pixels outside it); a
    ``saturated_fraction`` have opacity above the 0.99 clamp and a
    ``clamped_fraction`` lie beyond the widened frustum (x/z clamp of the EWA
    Jacobian active) but are large enough to reach into the image.
    """
    g = torch.Generator().manual_seed(seed)
    f64 = torch.float64
    K = intrinsics(width, height, focal)
    viewmat = random_viewmat(g)
    n_clamped = int(round(clamped_fraction * n))
    n_in = n - n_clamped
    z = 1.5 + 3.0 * torch.rand(n, generator=g, dtype=f64)
    u = -6 + (width + 11) * torch.rand(n, generator=g, dtype=f64)
    v = -6 + (height + 11) * torch.rand(n, generator=g, dtype=f64)
    # Beyond the widened frustum (15 % of the image size past each border), on
    # a random side, with a footprint large enough to reach the image.
    side = torch.randint(0, 4, (n_clamped,), generator=g)
    beyond_x = 0.15 * width + 2 + 6 * torch.rand(n_clamped, generator=g, dtype=f64)
    beyond_y = 0.15 * height + 2 + 6 * torch.rand(n_clamped, generator=g, dtype=f64)
    uc, vc = u[n_in:].clone(), v[n_in:].clone()
    uc = torch.where(side == 0, -beyond_x, torch.where(side == 1, width - 1 + beyond_x, uc))
    vc = torch.where(side == 2, -beyond_y, torch.where(side == 3, height - 1 + beyond_y, vc))
    u[n_in:], v[n_in:] = uc, vc
    p_cam = unproject(K, u, v, z)
    if isotropic:
        scales = 0.03 + 0.09 * torch.rand(n, 1, generator=g, dtype=f64)
    else:
        scales = 0.01 + 0.14 * torch.rand(n, 3, generator=g, dtype=f64)
    # Clamped ones: about 8-12 px standard deviation on screen.
    big = (8 + 4 * torch.rand(n_clamped, 1, generator=g, dtype=f64)) * z[n_in:, None] / focal
    if isotropic:
        scales[n_in:] = big
    else:  # anisotropic, so that their rotation gradient is not zero
        scales[n_in:] = big * (0.4 + 0.8 * torch.rand(n_clamped, 3, generator=g, dtype=f64))
    opacities = 0.05 + 0.9 * torch.rand(n, generator=g, dtype=f64)
    sat = torch.rand(n, generator=g, dtype=f64) < saturated_fraction
    opacities = torch.where(sat, 0.997 + 0.0029 * torch.rand(n, generator=g, dtype=f64), opacities)
    # Saturated ones are larger, so that o * G > 0.99 holds at a few pixel centres each.
    scales = torch.where(sat[:, None] & (torch.arange(n) < n_in)[:, None], 2.0 * scales, scales)
    return _finish(
        p_cam, None, scales, opacities, g, viewmat, K, width, height, n_features, (0.2, 0.35, 0.5)
    )


def _plane_points(
    g: torch.Generator,
    nx: int,
    ny: int,
    centre: torch.Tensor,
    R_plane: torch.Tensor,
    extent_x: float,
    extent_y: float,
    jitter: float,
) -> torch.Tensor:
    """nx * ny points on the plane spanned by R_plane's first two columns (camera frame)."""
    sx = torch.linspace(-extent_x, extent_x, nx, dtype=torch.float64)
    sy = torch.linspace(-extent_y, extent_y, ny, dtype=torch.float64)
    gy, gx = torch.meshgrid(sy, sx, indexing="ij")
    pts = torch.stack([gx.reshape(-1), gy.reshape(-1)], dim=-1)
    step = min(2 * extent_x / max(nx - 1, 1), 2 * extent_y / max(ny - 1, 1))
    pts = pts + jitter * step * (torch.rand(pts.shape, generator=g, dtype=torch.float64) - 0.5)
    return centre + pts @ R_plane[:, :2].T


def tilted_grid_scene(
    nx: int = 24,
    ny: int = 18,
    seed: int = 0,
    isotropic: bool = False,
    width: int = 64,
    height: int = 48,
    focal: float = 60.0,
    n_features: int = 4,
) -> Scene:
    """A jittered grid of Gaussians on a plane tilted about 35 degrees to the view.

    Anisotropic Gaussians are flat discs in the plane (rotation = the plane's frame).
    """
    g = torch.Generator().manual_seed(seed)
    f64 = torch.float64
    K = intrinsics(width, height, focal)
    viewmat = random_viewmat(g)
    R_plane = axis_angle_rotmat((1.0, 0.43, 0.17), math.radians(35.0))
    p_cam = _plane_points(
        g, nx, ny, torch.tensor([0.05, -0.03, 3.0], dtype=f64), R_plane, 1.9, 1.4, jitter=0.3
    )
    n = p_cam.shape[0]
    spacing = 2 * 1.9 / (nx - 1)
    if isotropic:
        scales = spacing * (0.35 + 0.25 * torch.rand(n, 1, generator=g, dtype=f64))
        quats_cam = None
    else:
        base = spacing * (0.4 + 0.3 * torch.rand(n, 1, generator=g, dtype=f64))
        scales = base * torch.tensor([1.0, 0.6, 0.05], dtype=f64)
        # In-plane random spin, then the plane's frame.
        spin = [
            axis_angle_rotmat((0.0, 0.0, 1.0), float(a))
            for a in 2 * math.pi * torch.rand(n, generator=g, dtype=f64)
        ]
        quats_cam = rotmat_to_quat(R_plane @ torch.stack(spin))
    opacities = 0.4 + 0.5 * torch.rand(n, generator=g, dtype=f64)
    return _finish(
        p_cam,
        quats_cam,
        scales,
        opacities,
        g,
        viewmat,
        K,
        width,
        height,
        n_features,
        (0.6, 0.1, 0.3),
    )


def layered_planes_scene(
    depths: Sequence[float] = (1.7, 2.6, 3.7),
    nx: int = 14,
    ny: int = 11,
    seed: int = 0,
    isotropic: bool = False,
    width: int = 64,
    height: int = 48,
    focal: float = 60.0,
    n_features: int = 3,
) -> Scene:
    """Several planes of opaque-ish Gaussians at different depths, each slightly tilted,
    that together cover the image; deep pixels reach the transmittance stop."""
    g = torch.Generator().manual_seed(seed)
    f64 = torch.float64
    K = intrinsics(width, height, focal)
    viewmat = random_viewmat(g)
    pts, quats, scales = [], [], []
    for i, d in enumerate(depths):
        R_plane = axis_angle_rotmat((0.3 + i, 1.0, 0.2 * i), math.radians(12.0 + 7 * i))
        ex = 1.1 * d * (width / 2) / focal
        ey = 1.1 * d * (height / 2) / focal
        p = _plane_points(g, nx, ny, torch.tensor([0.0, 0.0, d], dtype=f64), R_plane, ex, ey, 0.4)
        n_i = p.shape[0]
        spacing = 2 * ex / (nx - 1)
        base = spacing * (0.45 + 0.3 * torch.rand(n_i, 1, generator=g, dtype=f64))
        if isotropic:
            scales.append(base)
        else:
            scales.append(base * (0.5 + torch.rand(n_i, 3, generator=g, dtype=f64)))
        quats.append(torch.randn(n_i, 4, generator=g, dtype=f64))
        pts.append(p)
    p_cam = torch.cat(pts)
    n = p_cam.shape[0]
    opacities = 0.55 + 0.43 * torch.rand(n, generator=g, dtype=f64)
    scene = _finish(
        p_cam,
        None,
        torch.cat(scales),
        opacities,
        g,
        viewmat,
        K,
        width,
        height,
        n_features,
        (0.1, 0.8, 0.25),
    )
    return scene


def single_tile_crowd(n: int = 6000, seed: int = 0, size: int = 16) -> Scene:
    """``n`` small, faint Gaussians in a ``size`` x ``size`` image (one tile at 16).

    Depths are distinct, on a lattice of 5e-4 (a random permutation), so no two
    Gaussians can swap order in float32; footprints are small (0.5-1.2 px) so a
    pixel sees hundreds of Gaussians spread over the whole list without reaching
    the transmittance stop.
    """
    g = torch.Generator().manual_seed(seed)
    f64 = torch.float64
    focal = 40.0
    K = intrinsics(size, size, focal)
    viewmat = random_viewmat(g)
    z = 1.0 + 5e-4 * torch.randperm(n, generator=g).to(f64)
    u = -0.5 + size * torch.rand(n, generator=g, dtype=f64)
    v = -0.5 + size * torch.rand(n, generator=g, dtype=f64)
    p_cam = unproject(K, u, v, z)
    scales = (0.5 + 0.7 * torch.rand(n, 3, generator=g, dtype=f64)) * z[:, None] / focal
    opacities = 0.01 + 0.05 * torch.rand(n, generator=g, dtype=f64)
    return _finish(p_cam, None, scales, opacities, g, viewmat, K, size, size, 2, (0.3, 0.3, 0.3))


def scene_from_camera_space(
    p_cam: torch.Tensor,
    scales: torch.Tensor,
    opacities: torch.Tensor,
    *,
    seed: int = 0,
    width: int = 64,
    height: int = 48,
    focal: float = 60.0,
    n_features: int = 3,
    viewmat: torch.Tensor | None = None,
    near: float = 0.01,
    far: float = 1e10,
    background: Sequence[float] = (0.25, 0.5, 0.75),
) -> Scene:
    """A scene from explicit camera-space centres (float64), random colours and rotations."""
    g = torch.Generator().manual_seed(seed)
    K = intrinsics(width, height, focal)
    if viewmat is None:
        viewmat = random_viewmat(g)
    return _finish(
        p_cam.to(torch.float64),
        None,
        scales.to(torch.float64),
        opacities.to(torch.float64),
        g,
        viewmat,
        K,
        width,
        height,
        n_features,
        background,
        near=near,
        far=far,
    )


def with_features(scene: Scene, n_features: int, seed: int = 0) -> Scene:
    g = torch.Generator().manual_seed(seed)
    feats = (2 * torch.rand(scene.n, n_features, generator=g, dtype=torch.float64) - 1).float()
    return replace(scene, features=feats)
