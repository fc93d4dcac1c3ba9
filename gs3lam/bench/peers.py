"""The renderers a benchmark compares: gs3lam itself, its dense reference, and the peers.

Every backend is turned into a function with the signature of ``gs3lam.rasterize`` (our
scene conventions in, outputs named color/features/depth/alpha out), so that one timing
routine (`gs3lam.bench.timing.time_rasterize`) runs them all on the same Gaussians. Each
peer function converts the scene to the peer's conventions inside the call, where the
conversion depends on a differentiable input (so its cost is timed, as it is paid in a SLAM
loop), and once up front where it only depends on the camera.

Peers are imported only when asked for and are never a dependency: a missing one is reported
as "not installed".

* SplaTAM's rasterizer (``diff_gaussian_rasterization``, the Inria 3DGS rasterizer with
  SplaTAM's settings): SplaTAM moves the Gaussian centres into the camera frame in torch (its
  ``transform_to_frame``, which is where its pose gradient comes from), then renders twice
  with a fixed identity camera: once with RGB colours, once with (z, 1, z^2) as colours for
  depth and silhouette. It only moves centres, so it only handles isotropic Gaussians (as
  SplaTAM's map is). Its camera: ``viewmatrix`` is the world-to-camera matrix transposed
  (column-major), ``projmatrix`` is viewmatrix @ the transposed OpenGL-style projection built
  from fx, fy, cx, cy and znear/zfar; scales are activated (std devs), opacities [N, 1],
  quaternions (w, x, y, z) normalised by the caller (the Inria kernel does not normalise).
  Its pixel (u, v) is centred at (u + 0.5, v + 0.5) of the projection's pixel frame, so the
  principal point gets +0.5. It culls z <= 0.2 in its kernel.
* gsplat (``gsplat.rasterization``, 1.x): world-frame means, (w, x, y, z) quaternions, scales
  [N, 3] (activated), opacities [N], batched viewmats [C, 4, 4] (world-to-camera) and Ks
  [C, 3, 3]; pixel (u, v) is centred at (u + 0.5, v + 0.5), so again +0.5 on the principal
  point. The 16 features are appended to the colours as extra channels, and
  ``render_mode="RGB+ED"`` adds the expected depth as the last channel.

Every backend renders with the same near plane (`NEAR_PLANE`, the Inria kernel's fixed 0.2)
and the scene's opacities are capped at `MAX_OPACITY` (0.99) before any backend sees them, so
that neither the peers' alpha clamps (0.99 in Inria, 0.999 in gsplat) nor ours ever apply:
every backend then does the same work and draws the same image.
"""

from __future__ import annotations

import dataclasses
import functools
import importlib
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import torch
import torch.nn.functional as F

from gs3lam.bench.boxroom import BoxRoomScene

NEAR_PLANE = 0.2  # the Inria kernel culls z <= 0.2 whatever it is told; all backends do
MAX_OPACITY = 0.99
SPLATAM_ZNEAR, SPLATAM_ZFAR = 0.01, 100.0  # SplaTAM's setup_camera defaults
# Our pixel (u, v) is centred at (u, v); both peers centre it at (u + 0.5, v + 0.5).
PEER_PIXEL_CENTRE_OFFSET = 0.5

# Settings fields of later Inria versions than SplaTAM's, off as SplaTAM's version has them.
LATER_INRIA_FIELDS = ("debug", "antialiasing")

RasterizeFn = Callable[..., Any]


class PeerUnavailable(Exception):
    """The peer cannot run here; the message says why (shown in the table)."""


@dataclass(frozen=True)
class PeerRender:
    """A peer's outputs under our names: every tensor here goes into the benchmark's loss."""

    color: torch.Tensor  # [H, W, 3]
    features: torch.Tensor  # [H, W, C] (C = 0 where the peer renders none)
    depth: torch.Tensor  # [H, W, k]: the depth-like channels the peer renders
    alpha: torch.Tensor  # [H, W, 1]: alpha or silhouette


def benchmark_scene(scene: BoxRoomScene) -> BoxRoomScene:
    """The scene every backend renders: opacities capped so no alpha clamp applies."""
    return dataclasses.replace(scene, opacities=scene.opacities.clamp(max=MAX_OPACITY))


@dataclass(frozen=True)
class Backend:
    name: str
    description: str
    # scene -> a function with gs3lam.rasterize's signature; raises PeerUnavailable.
    make: Callable[[BoxRoomScene], RasterizeFn]
    is_peer: bool = True


def gs3lam_backend() -> Backend:
    def make(scene: BoxRoomScene) -> RasterizeFn:
        import gs3lam

        return functools.partial(gs3lam.rasterize, near=NEAR_PLANE)

    return Backend(
        "gs3lam",
        "gs3lam.rasterize: colour, features, depth, alpha in one pass",
        make,
        is_peer=False,
    )


def sync_free_backend() -> Backend:
    """gs3lam.rasterize given the scene's intersection count as max_intersections: on CUDA
    no call waits for the GPU (what the SLAM loops do, run.sync_free_renders)."""

    def make(scene: BoxRoomScene) -> RasterizeFn:
        import gs3lam

        with torch.no_grad():
            count = int(gs3lam.rasterize(**scene.as_kwargs(), near=NEAR_PLANE).intersections)
        return functools.partial(gs3lam.rasterize, near=NEAR_PLANE, max_intersections=count)

    return Backend(
        "gs3lam-nosync",
        "gs3lam.rasterize(max_intersections=count): no host sync",
        make,
    )


def reference_backend(max_elements: int) -> Backend:
    def make(scene: BoxRoomScene) -> RasterizeFn:
        elements = scene.num_gaussians * scene.width * scene.height
        if elements > max_elements:
            raise PeerUnavailable(
                f"skipped: N*W*H = {elements:,} > --reference-max-elements {max_elements:,}"
            )
        from gs3lam.rasterizer.reference import rasterize_reference

        return functools.partial(rasterize_reference, near=NEAR_PLANE)

    return Backend("reference", "gs3lam.rasterizer.reference (dense pure PyTorch)", make)


# ----------------------------------------------------------------------------------------
# SplaTAM's rasterizer


def inria_projection(K: torch.Tensor, width: int, height: int, znear: float, zfar: float):
    """SplaTAM's OpenGL-style projection [4, 4] from our K (principal point shifted +0.5)."""
    fx, fy = float(K[0, 0]), float(K[1, 1])
    cx = float(K[0, 2]) + PEER_PIXEL_CENTRE_OFFSET
    cy = float(K[1, 2]) + PEER_PIXEL_CENTRE_OFFSET
    w, h = float(width), float(height)
    return torch.tensor(
        [
            [2 * fx / w, 0.0, -(w - 2 * cx) / w, 0.0],
            [0.0, 2 * fy / h, -(h - 2 * cy) / h, 0.0],
            [0.0, 0.0, zfar / (zfar - znear), -(zfar * znear) / (zfar - znear)],
            [0.0, 0.0, 1.0, 0.0],
        ],
        dtype=torch.float32,
    )


def inria_settings_values(K: torch.Tensor, width: int, height: int, device) -> dict[str, Any]:
    """Every field SplaTAM's setup_camera fills, for its identity-pose camera."""
    view = torch.eye(4, dtype=torch.float32)[None].transpose(1, 2)  # w2c^T, [1, 4, 4]
    proj = inria_projection(K, width, height, SPLATAM_ZNEAR, SPLATAM_ZFAR)[None].transpose(1, 2)
    return {
        "image_height": int(height),
        "image_width": int(width),
        "tanfovx": width / (2 * float(K[0, 0])),
        "tanfovy": height / (2 * float(K[1, 1])),
        "bg": torch.zeros(3, dtype=torch.float32, device=device),
        "scale_modifier": 1.0,
        "viewmatrix": view.contiguous().to(device),
        "projmatrix": view.bmm(proj).contiguous().to(device),
        "sh_degree": 0,
        "campos": torch.zeros(3, dtype=torch.float32, device=device),
        "prefiltered": False,
        **dict.fromkeys(LATER_INRIA_FIELDS, False),
    }


def _make_settings(settings_cls: Any, values: dict[str, Any]) -> Any:
    fields = getattr(settings_cls, "_fields", None)
    if fields is None:
        return settings_cls(**{k: v for k, v in values.items() if k not in LATER_INRIA_FIELDS})
    defaults = getattr(settings_cls, "_field_defaults", {})
    unknown = [f for f in fields if f not in values and f not in defaults]
    if unknown:
        raise PeerUnavailable(
            "unsupported diff_gaussian_rasterization version: GaussianRasterizationSettings "
            f"has fields {unknown} that SplaTAM does not set"
        )
    return settings_cls(**{f: values[f] for f in fields if f in values})


def splatam_backend() -> Backend:
    def make(scene: BoxRoomScene) -> RasterizeFn:
        module = _import_peer("diff_gaussian_rasterization")
        if scene.scales.shape[1] != 1:
            raise PeerUnavailable(
                "skipped: SplaTAM's Gaussians are isotropic (it moves only the centres into "
                "the camera frame); use --scales iso"
            )
        values = inria_settings_values(scene.K, scene.width, scene.height, scene.means.device)
        settings = _make_settings(module.GaussianRasterizationSettings, values)
        return functools.partial(_splatam_render, module.GaussianRasterizer, settings)

    return Backend(
        "splatam",
        "SplaTAM's diff_gaussian_rasterization: RGB pass + depth/silhouette pass",
        make,
    )


def _splatam_render(
    rasterizer_cls,
    settings,
    means,
    quats,
    scales,
    opacities,
    colors,
    viewmat,
    K,
    width,
    height,
    features=None,
) -> PeerRender:
    # SplaTAM's transform_to_frame: centres into the camera frame, differentiable in the pose.
    points = means @ viewmat[:3, :3].T + viewmat[:3, 3]
    common = {
        "means3D": points,
        "rotations": F.normalize(quats),
        "opacities": opacities.reshape(-1, 1),
        "scales": torch.tile(scales, (1, 3)),
    }
    rasterizer = rasterizer_cls(raster_settings=settings)
    screen = torch.zeros_like(points, requires_grad=True) + 0  # SplaTAM's means2D
    image = rasterizer(means2D=screen, colors_precomp=colors, **common)[0]  # [3, H, W]
    z = points[:, 2:3]
    depth_silhouette = torch.cat([z, torch.ones_like(z), z * z], dim=1)
    screen = torch.zeros_like(points, requires_grad=True) + 0
    depth_sil = rasterizer(means2D=screen, colors_precomp=depth_silhouette, **common)[0]
    return PeerRender(
        color=image.permute(1, 2, 0),
        features=image.new_zeros(int(height), int(width), 0),
        depth=depth_sil[0::2].permute(1, 2, 0),  # sum w z, sum w z^2
        alpha=depth_sil[1:2].permute(1, 2, 0),  # silhouette
    )


# ----------------------------------------------------------------------------------------
# gsplat


def gsplat_intrinsics(K: torch.Tensor) -> torch.Tensor:
    """Our K with the principal point moved to gsplat's pixel-centre convention, [1, 3, 3]."""
    shifted = K.clone()
    shifted[0, 2] += PEER_PIXEL_CENTRE_OFFSET
    shifted[1, 2] += PEER_PIXEL_CENTRE_OFFSET
    return shifted[None]


def gsplat_backend() -> Backend:
    def make(scene: BoxRoomScene) -> RasterizeFn:
        module = _import_peer("gsplat")
        if not hasattr(module, "rasterization"):
            raise PeerUnavailable("unsupported gsplat version: no gsplat.rasterization")
        Ks = gsplat_intrinsics(scene.K)
        return functools.partial(_gsplat_render, module.rasterization, Ks)

    return Backend(
        "gsplat",
        'gsplat.rasterization, features as extra colour channels, render_mode="RGB+ED"',
        make,
    )


def _gsplat_render(
    rasterization,
    Ks,
    means,
    quats,
    scales,
    opacities,
    colors,
    viewmat,
    K,
    width,
    height,
    features=None,
) -> PeerRender:
    channels = colors if features is None else torch.cat([colors, features], dim=1)
    rendered, alphas, _ = rasterization(
        means=means,
        quats=quats,
        scales=scales.expand(-1, 3).contiguous(),
        opacities=opacities.reshape(-1),
        colors=channels,
        viewmats=viewmat[None],
        Ks=Ks,
        width=int(width),
        height=int(height),
        near_plane=NEAR_PLANE,
        render_mode="RGB+ED",
    )
    image = rendered[0]  # [H, W, 3 + C + 1]
    n_channels = channels.shape[1]
    return PeerRender(
        color=image[..., :3],
        features=image[..., 3:n_channels],
        depth=image[..., n_channels:],
        alpha=alphas[0],
    )


# ----------------------------------------------------------------------------------------


def _import_peer(module_name: str) -> Any:
    try:
        return importlib.import_module(module_name)
    except ImportError:
        raise PeerUnavailable("not installed") from None
    except Exception as exc:  # a broken install (missing CUDA library, ABI mismatch)
        raise PeerUnavailable(f"import failed: {type(exc).__name__}: {exc}") from None


PEER_NAMES = ("splatam", "gsplat", "reference", "gs3lam-nosync")


def peer_backend(name: str, reference_max_elements: int) -> Backend:
    if name == "splatam":
        return splatam_backend()
    if name == "gsplat":
        return gsplat_backend()
    if name == "reference":
        return reference_backend(reference_max_elements)
    if name == "gs3lam-nosync":
        return sync_free_backend()
    raise ValueError(f"unknown peer {name!r}; choose from {', '.join(PEER_NAMES)}")
