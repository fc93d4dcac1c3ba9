"""Python wrappers of the native rasterizer stages.

Each wrapper allocates its outputs with torch (so the caching allocator is used
and the native module never needs torch) and calls the ``gs3lam._C`` function
of the tensors' device with their data pointers. Inputs must already be
validated, contiguous float32 tensors on one device (see ``api.py``).
"""

from __future__ import annotations

from dataclasses import dataclass

import torch

from gs3lam.rasterizer._native import native


@dataclass(frozen=True)
class Camera:
    viewmat: torch.Tensor  # [4, 4] world-to-camera
    K: torch.Tensor  # [3, 3]
    width: int
    height: int
    near: float
    far: float


@dataclass(frozen=True)
class Projection:
    means2d: torch.Tensor  # [N, 2] pixels
    conics: torch.Tensor  # [N, 3] inverse 2D covariance (a, b, c)
    depths: torch.Tensor  # [N] camera z
    radii: torch.Tensor  # [N] int32, 0 = culled
    tiles_touched: torch.Tensor  # [N] int32


@dataclass(frozen=True)
class TileBins:
    sorted_ids: torch.Tensor  # [n_isect] int32, front to back within each tile
    tile_starts: torch.Tensor  # [n_tiles + 1] int64


@dataclass(frozen=True)
class Blended:
    color: torch.Tensor  # [H, W, 3]
    features: torch.Tensor  # [H, W, C]
    depth: torch.Tensor  # [H, W]
    transmittance: torch.Tensor  # [H, W] final T (alpha = 1 - T)
    n_contrib: torch.Tensor  # [H, W] int32


def _ptr(t: torch.Tensor | None) -> int:
    return 0 if t is None or t.numel() == 0 else t.data_ptr()


def _threads() -> int:
    return max(1, torch.get_num_threads())


def _require_cpu(t: torch.Tensor) -> None:
    if t.device.type != "cpu":
        raise NotImplementedError(
            f"this build of gs3lam has no {t.device.type} backend (built: {native().backends()})"
        )


def project(
    means: torch.Tensor, quats: torch.Tensor, scales: torch.Tensor, cam: Camera
) -> Projection:
    _require_cpu(means)
    n = means.shape[0]
    kw = {"device": means.device}
    out = Projection(
        means2d=torch.empty(n, 2, dtype=torch.float32, **kw),
        conics=torch.empty(n, 3, dtype=torch.float32, **kw),
        depths=torch.empty(n, dtype=torch.float32, **kw),
        radii=torch.empty(n, dtype=torch.int32, **kw),
        tiles_touched=torch.empty(n, dtype=torch.int32, **kw),
    )
    native().project_forward_cpu(
        n, _ptr(means), _ptr(quats), _ptr(scales), scales.shape[1] == 1,
        _ptr(cam.viewmat), _ptr(cam.K), cam.width, cam.height, cam.near, cam.far,
        _ptr(out.means2d), _ptr(out.conics), _ptr(out.depths), _ptr(out.radii),
        _ptr(out.tiles_touched), _threads(),
    )  # fmt: skip
    return out


def num_tiles(width: int, height: int) -> int:
    t = native().tile_size
    return ((width + t - 1) // t) * ((height + t - 1) // t)


def bin_gaussians(proj: Projection, cam: Camera) -> TileBins:
    n_isect = int(proj.tiles_touched.sum(dtype=torch.int64))
    kw = {"device": proj.means2d.device}
    bins = TileBins(
        sorted_ids=torch.empty(n_isect, dtype=torch.int32, **kw),
        tile_starts=torch.empty(num_tiles(cam.width, cam.height) + 1, dtype=torch.int64, **kw),
    )
    native().bin_gaussians_cpu(
        proj.means2d.shape[0], _ptr(proj.means2d), _ptr(proj.depths), _ptr(proj.radii),
        cam.width, cam.height, n_isect, _ptr(bins.sorted_ids), _ptr(bins.tile_starts),
        _threads(),
    )  # fmt: skip
    return bins


def blend(
    proj: Projection,
    bins: TileBins,
    opacities: torch.Tensor,
    colors: torch.Tensor,
    features: torch.Tensor,
    background: torch.Tensor,
    cam: Camera,
) -> Blended:
    h, w, c = cam.height, cam.width, features.shape[1]
    kw = {"device": colors.device}
    out = Blended(
        color=torch.empty(h, w, 3, dtype=torch.float32, **kw),
        features=torch.empty(h, w, c, dtype=torch.float32, **kw),
        depth=torch.empty(h, w, dtype=torch.float32, **kw),
        transmittance=torch.empty(h, w, dtype=torch.float32, **kw),
        n_contrib=torch.empty(h, w, dtype=torch.int32, **kw),
    )
    native().blend_forward_cpu(
        w, h, _ptr(proj.means2d), _ptr(proj.conics), _ptr(proj.depths), _ptr(proj.radii),
        _ptr(opacities), _ptr(colors), _ptr(features), c, _ptr(background),
        _ptr(bins.sorted_ids), _ptr(bins.tile_starts),
        _ptr(out.color), _ptr(out.features), _ptr(out.depth), _ptr(out.transmittance),
        _ptr(out.n_contrib), _threads(),
    )  # fmt: skip
    return out


@dataclass(frozen=True)
class BlendGrads:
    means2d: torch.Tensor  # [N, 2]
    conics: torch.Tensor  # [N, 3]
    depths: torch.Tensor  # [N]
    opacities: torch.Tensor  # [N]
    colors: torch.Tensor  # [N, 3]
    features: torch.Tensor  # [N, C]
    background: torch.Tensor  # [3]


def blend_backward(
    proj: Projection,
    bins: TileBins,
    opacities: torch.Tensor,
    colors: torch.Tensor,
    features: torch.Tensor,
    background: torch.Tensor,
    transmittance: torch.Tensor,
    n_contrib: torch.Tensor,
    grad_color: torch.Tensor,
    grad_features: torch.Tensor,
    grad_depth: torch.Tensor,
    grad_alpha: torch.Tensor,
    cam: Camera,
) -> BlendGrads:
    n, c = colors.shape[0], features.shape[1]
    kw = {"device": colors.device, "dtype": torch.float32}
    out = BlendGrads(
        means2d=torch.empty(n, 2, **kw),
        conics=torch.empty(n, 3, **kw),
        depths=torch.empty(n, **kw),
        opacities=torch.empty(n, **kw),
        colors=torch.empty(n, 3, **kw),
        features=torch.empty(n, c, **kw),
        background=torch.empty(3, **kw),
    )
    native().blend_backward_cpu(
        cam.width, cam.height, n, _ptr(proj.means2d), _ptr(proj.conics), _ptr(proj.depths),
        _ptr(proj.radii), _ptr(opacities), _ptr(colors), _ptr(features), c, _ptr(background),
        _ptr(bins.sorted_ids), _ptr(bins.tile_starts), _ptr(transmittance),
        _ptr(n_contrib), _ptr(grad_color), _ptr(grad_features), _ptr(grad_depth),
        _ptr(grad_alpha), _ptr(out.means2d), _ptr(out.conics), _ptr(out.depths),
        _ptr(out.opacities), _ptr(out.colors), _ptr(out.features), _ptr(out.background),
        _threads(),
    )  # fmt: skip
    return out


@dataclass(frozen=True)
class ProjectionGrads:
    means: torch.Tensor  # [N, 3]
    quats: torch.Tensor  # [N, 4]
    scales: torch.Tensor  # [N, 3] or [N, 1]
    viewmat: torch.Tensor  # [4, 4]


def project_backward(
    means: torch.Tensor,
    quats: torch.Tensor,
    scales: torch.Tensor,
    cam: Camera,
    proj: Projection,
    grads: BlendGrads,
) -> ProjectionGrads:
    kw = {"device": means.device, "dtype": torch.float32}
    out = ProjectionGrads(
        means=torch.empty_like(means),
        quats=torch.empty_like(quats),
        scales=torch.empty_like(scales),
        viewmat=torch.empty(4, 4, **kw),
    )
    native().project_backward_cpu(
        means.shape[0], _ptr(means), _ptr(quats), _ptr(scales), scales.shape[1] == 1,
        _ptr(cam.viewmat), _ptr(cam.K), cam.width, cam.height, cam.near, cam.far,
        _ptr(proj.radii), _ptr(grads.means2d), _ptr(grads.conics), _ptr(grads.depths),
        _ptr(out.means), _ptr(out.quats), _ptr(out.scales), _ptr(out.viewmat), _threads(),
    )  # fmt: skip
    return out
