"""A procedural box room: a benchmark scene with realistic depth structure.

The camera stands inside a 6 x 4 x 3 m room with about twenty boxes on the floor.
Gaussians are spread uniformly by area over every surface the camera could see (the room's
inner faces and the boxes' faces except their bottoms), sized so that each covers about
two pixels on screen wherever it is. That gives what a SLAM map looks like to the
rasterizer: many small splats at depths from ~0.5 m to ~5 m, heavy overlap per tile, and a
share of Gaussians behind the camera that culling has to discard.

World frame: x along the room's long axis, y across it, z up, floor at z = 0. The room
layout (boxes, surface colours) depends only on the seed, not on n or the image size.
"""

import logging
import math
import operator
from collections.abc import Sequence
from dataclasses import dataclass, replace
from typing import Any, Union

import torch

logger = logging.getLogger(__name__)

ROOM_MIN: tuple[float, float, float] = (-3.0, -2.0, 0.0)
ROOM_MAX: tuple[float, float, float] = (3.0, 2.0, 3.0)

# Near the back wall, slightly off the centre line so the view is not mirror-symmetric.
CAMERA_POSITION: tuple[float, float, float] = (-2.3, 0.25, 1.5)
CAMERA_TILT_DOWN_DEG = 10.0

NUM_BOXES = 20
BOX_SIZE_RANGE_M = (0.2, 1.2)
BOX_WALL_GAP_M = 0.05  # boxes never touch a wall, so no two sampled surfaces coincide
BOX_GAP_M = 0.1  # nor each other
BOX_CAMERA_CLEARANCE_M = 0.75  # free floor radius around the camera
BOX_CANDIDATES = 2000  # rejection-sampling budget; far more than 20 boxes need

SPLAT_SIZE_PX = 2.0
SCALE_LOG_SIGMA = 0.3
OPACITY_LOGIT_MEAN = 1.0
OPACITY_LOGIT_STD = 1.0
OPACITY_LOGIT_CLAMP = 8.0  # keeps opacities strictly inside (0, 1) even in half precision
COLOR_NOISE_STD = 0.03

# floor, ceiling, back (x min), front (x max), right (y min), left (y max)
ROOM_FACE_COLORS: tuple[tuple[float, float, float], ...] = (
    (0.55, 0.42, 0.30),
    (0.92, 0.92, 0.88),
    (0.70, 0.75, 0.80),
    (0.80, 0.72, 0.60),
    (0.65, 0.78, 0.68),
    (0.85, 0.80, 0.70),
)
# top, x min, x max, y min, y max: fixed shading so box edges show in the image
BOX_FACE_SHADING = (1.0, 0.75, 0.85, 0.65, 0.9)


@dataclass(frozen=True, eq=False)
class BoxRoomScene:
    """Gaussians and a camera, in the layout `gs3lam.rasterize` takes."""

    means: torch.Tensor  # [N, 3] world, metres
    quats: torch.Tensor  # [N, 4] (w, x, y, z), unit
    scales: torch.Tensor  # [N, 3] or [N, 1] (isotropic), activated, metres
    opacities: torch.Tensor  # [N] in (0, 1)
    colors: torch.Tensor  # [N, 3] in [0, 1]
    features: torch.Tensor  # [N, C], N(0, 1)
    viewmat: torch.Tensor  # [4, 4] world-to-camera, OpenCV axes (x right, y down, z forward)
    K: torch.Tensor  # [3, 3] pinhole, centre of pixel (u, v) at (u, v)
    width: int
    height: int

    @property
    def num_gaussians(self) -> int:
        return int(self.means.shape[0])

    def to(
        self,
        device: Union[str, torch.device, None] = None,
        dtype: Union[torch.dtype, None] = None,
    ) -> "BoxRoomScene":
        """A copy with every tensor moved to `device` and/or cast to `dtype`."""
        tensors = {
            name: getattr(self, name).to(device=device, dtype=dtype)
            for name in (
                "means",
                "quats",
                "scales",
                "opacities",
                "colors",
                "features",
                "viewmat",
                "K",
            )
        }
        return replace(self, **tensors)

    def as_kwargs(self) -> dict[str, Any]:
        """Keyword arguments for `gs3lam.rasterize(**scene.as_kwargs())`."""
        return {
            "means": self.means,
            "quats": self.quats,
            "scales": self.scales,
            "opacities": self.opacities,
            "colors": self.colors,
            "viewmat": self.viewmat,
            "K": self.K,
            "width": self.width,
            "height": self.height,
            "features": self.features,
        }


def make_boxroom(
    n: int,
    width: int,
    height: int,
    n_features: int = 16,
    *,
    seed: int = 0,
    device: Union[str, torch.device] = "cpu",
    dtype: torch.dtype = torch.float32,
    isotropic: bool = False,
) -> BoxRoomScene:
    """Build the box-room scene with `n` Gaussians for a `width` x `height` camera.

    Deterministic for a seed: everything is drawn on the CPU in float64 from one generator,
    in a fixed order, and converted to `dtype` on `device` at the end. Isotropic and
    anisotropic scenes of the same seed differ only in their scales.
    """
    n = _check_int("n", n, minimum=0)
    width = _check_int("width", width, minimum=1)
    height = _check_int("height", height, minimum=1)
    n_features = _check_int("n_features", n_features, minimum=0)
    seed = _check_int("seed", seed, minimum=None)
    if not isinstance(dtype, torch.dtype) or not dtype.is_floating_point:
        raise ValueError(f"dtype must be a floating-point torch.dtype, got {dtype!r}")

    f64 = torch.float64
    generator = torch.Generator(device="cpu")
    generator.manual_seed(seed)

    boxes = _place_boxes(generator)
    box_colors = 0.15 + 0.75 * torch.rand(len(boxes), 3, generator=generator, dtype=f64)
    origins, edges_u, edges_v, face_colors = _surface_rectangles(boxes, box_colors)
    logger.debug("box room: %d boxes, %d surface rectangles", len(boxes), origins.shape[0])

    # Uniform by area: pick a rectangle with probability proportional to its area (inverse
    # CDF over the cumulative areas), then a uniform point on it.
    areas = torch.linalg.cross(edges_u, edges_v).norm(dim=1)
    cumulative_areas = torch.cumsum(areas, dim=0)
    picks = torch.rand(n, generator=generator, dtype=f64) * cumulative_areas[-1]
    face = torch.searchsorted(cumulative_areas, picks, right=True).clamp_(max=areas.numel() - 1)
    uv = torch.rand(n, 2, generator=generator, dtype=f64)
    means = origins[face] + uv[:, :1] * edges_u[face] + uv[:, 1:] * edges_v[face]

    # Normalised 4D Gaussians are uniformly distributed rotations.
    quats = torch.randn(n, 4, generator=generator, dtype=f64)
    quats = quats / quats.norm(dim=1, keepdim=True).clamp_min(1e-12)

    opacity_logits = OPACITY_LOGIT_MEAN + OPACITY_LOGIT_STD * torch.randn(
        n, generator=generator, dtype=f64
    )
    opacities = torch.sigmoid(opacity_logits.clamp(-OPACITY_LOGIT_CLAMP, OPACITY_LOGIT_CLAMP))

    colors = face_colors[face] + COLOR_NOISE_STD * torch.randn(n, 3, generator=generator, dtype=f64)
    colors = colors.clamp_(0.0, 1.0)

    features = torch.randn(n, n_features, generator=generator, dtype=f64)

    # Drawn last so that `isotropic` changes nothing else. scale = size_px * depth / f makes
    # every Gaussian ~SPLAT_SIZE_PX wide on screen, whatever its distance.
    K = _intrinsics(width, height)
    focal = K[0, 0]
    distance = (means - torch.tensor(CAMERA_POSITION, dtype=f64)).norm(dim=1, keepdim=True)
    jitter = torch.randn(n, 1 if isotropic else 3, generator=generator, dtype=f64)
    scales = SPLAT_SIZE_PX * distance / focal * torch.exp(SCALE_LOG_SIGMA * jitter)

    scene = BoxRoomScene(
        means=means,
        quats=quats,
        scales=scales,
        opacities=opacities,
        colors=colors,
        features=features,
        viewmat=_world_to_camera(),
        K=K,
        width=width,
        height=height,
    )
    return scene.to(device=device, dtype=dtype)


def _check_int(name: str, value: Any, minimum: Union[int, None]) -> int:
    if isinstance(value, bool):
        raise ValueError(f"{name} must be an integer, got {value!r}")
    try:
        as_int = operator.index(value)
    except TypeError:
        raise ValueError(f"{name} must be an integer, got {value!r}") from None
    if minimum is not None and as_int < minimum:
        raise ValueError(f"{name} must be >= {minimum}, got {as_int}")
    return as_int


Box = tuple[float, float, float, float, float]  # x_min, y_min, x_max, y_max, height


def _place_boxes(generator: torch.Generator) -> list[Box]:
    """Rejection-sample non-overlapping boxes on the floor, away from walls and camera."""
    room_min_x, room_min_y, _ = ROOM_MIN
    room_max_x, room_max_y, _ = ROOM_MAX
    size_lo, size_hi = BOX_SIZE_RANGE_M
    # One batch of candidates, consumed in order: the draw count does not depend on how
    # many are accepted, which keeps the rest of the scene's random stream stable.
    sizes = size_lo + (size_hi - size_lo) * torch.rand(
        BOX_CANDIDATES, 3, generator=generator, dtype=torch.float64
    )
    positions = torch.rand(BOX_CANDIDATES, 2, generator=generator, dtype=torch.float64)
    camera_x, camera_y, _ = CAMERA_POSITION

    boxes: list[Box] = []
    for (size_x, size_y, size_z), (pos_x, pos_y) in zip(sizes.tolist(), positions.tolist()):
        x_min = (
            room_min_x
            + BOX_WALL_GAP_M
            + pos_x * (room_max_x - room_min_x - 2 * BOX_WALL_GAP_M - size_x)
        )
        y_min = (
            room_min_y
            + BOX_WALL_GAP_M
            + pos_y * (room_max_y - room_min_y - 2 * BOX_WALL_GAP_M - size_y)
        )
        candidate = (x_min, y_min, x_min + size_x, y_min + size_y, size_z)
        if _footprint_distance(candidate, camera_x, camera_y) < BOX_CAMERA_CLEARANCE_M:
            continue
        if any(_footprints_overlap(candidate, other, BOX_GAP_M) for other in boxes):
            continue
        boxes.append(candidate)
        if len(boxes) == NUM_BOXES:
            break
    if len(boxes) < NUM_BOXES:
        logger.debug("placed only %d of %d boxes", len(boxes), NUM_BOXES)
    return boxes


def _footprint_distance(box: Box, x: float, y: float) -> float:
    dx = max(box[0] - x, 0.0, x - box[2])
    dy = max(box[1] - y, 0.0, y - box[3])
    return math.hypot(dx, dy)


def _footprints_overlap(a: Box, b: Box, gap: float) -> bool:
    return a[0] < b[2] + gap and b[0] < a[2] + gap and a[1] < b[3] + gap and b[1] < a[3] + gap


def _surface_rectangles(
    boxes: Sequence[Box], box_colors: torch.Tensor
) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor, torch.Tensor]:
    """Every visible surface as a rectangle: origin + s * edge_u + t * edge_v, s, t in [0, 1].

    Returns origins, edges_u, edges_v and colours, each [F, 3].
    """
    x0, y0, z0 = ROOM_MIN
    x1, y1, z1 = ROOM_MAX
    lx, ly, lz = x1 - x0, y1 - y0, z1 - z0
    rectangles: list[tuple[tuple[float, ...], tuple[float, ...], tuple[float, ...]]] = [
        ((x0, y0, z0), (lx, 0, 0), (0, ly, 0)),  # floor
        ((x0, y0, z1), (lx, 0, 0), (0, ly, 0)),  # ceiling
        ((x0, y0, z0), (0, ly, 0), (0, 0, lz)),  # back wall
        ((x1, y0, z0), (0, ly, 0), (0, 0, lz)),  # front wall
        ((x0, y0, z0), (lx, 0, 0), (0, 0, lz)),  # right wall
        ((x0, y1, z0), (lx, 0, 0), (0, 0, lz)),  # left wall
    ]
    colors: list[Sequence[float]] = list(ROOM_FACE_COLORS)
    for (bx0, by0, bx1, by1, height), base_color in zip(boxes, box_colors.tolist()):
        sx, sy = bx1 - bx0, by1 - by0
        rectangles += [
            ((bx0, by0, height), (sx, 0, 0), (0, sy, 0)),  # top (bottoms rest on the floor)
            ((bx0, by0, 0), (0, sy, 0), (0, 0, height)),
            ((bx1, by0, 0), (0, sy, 0), (0, 0, height)),
            ((bx0, by0, 0), (sx, 0, 0), (0, 0, height)),
            ((bx0, by1, 0), (sx, 0, 0), (0, 0, height)),
        ]
        colors += [[shade * c for c in base_color] for shade in BOX_FACE_SHADING]
    origins, edges_u, edges_v = (
        torch.tensor([rect[i] for rect in rectangles], dtype=torch.float64) for i in range(3)
    )
    return origins, edges_u, edges_v, torch.tensor(colors, dtype=torch.float64)


def _intrinsics(width: int, height: int) -> torch.Tensor:
    """Pinhole with fx = fy = width / 2 (90 degree horizontal field of view), centred."""
    focal = width / 2.0
    return torch.tensor(
        [[focal, 0.0, (width - 1) / 2.0], [0.0, focal, (height - 1) / 2.0], [0.0, 0.0, 1.0]],
        dtype=torch.float64,
    )


def _world_to_camera() -> torch.Tensor:
    """Camera looking along +x, tilted down; rows of R are the camera axes in world frame."""
    tilt = math.radians(CAMERA_TILT_DOWN_DEG)
    forward = torch.tensor([math.cos(tilt), 0.0, -math.sin(tilt)], dtype=torch.float64)
    right = torch.tensor([0.0, -1.0, 0.0], dtype=torch.float64)
    down = torch.linalg.cross(forward, right)  # OpenCV: right x down = forward
    rotation = torch.stack([right, down, forward])
    viewmat = torch.eye(4, dtype=torch.float64)
    viewmat[:3, :3] = rotation
    viewmat[:3, 3] = -rotation @ torch.tensor(CAMERA_POSITION, dtype=torch.float64)
    return viewmat
