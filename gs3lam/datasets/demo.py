"""The embedded demo scene: a procedural indoor room, ray-cast in numpy.

``gs3lam-run`` runs on this sequence when no dataset is given, so that the SLAM system works
out of the box with nothing to download. The scene is a closed room of analytic primitives:

* the room itself, 5 m (x) by 4 m (y) by 2.8 m (z), centred at x = y = 0 with the floor at
  z = 0 (world z is up): floor, ceiling and four walls;
* eight objects, each of its own class: a table with a crate and a globe on it, a cabinet
  against a wall, a pillar, a barrel, a stool and a ball. Boxes may be turned about the
  vertical; cylinders are vertical with flat caps.

Every surface has a procedural albedo (tiles, stripes, checkers, two octaves of value noise)
computed from the 3D surface point alone, times a Lambertian shading from a fixed point light
under the ceiling. Nothing depends on the viewing direction, so the colour of a surface point
is the same in every view: exactly what photometric tracking and mapping assume.

The camera orbits the room's vertical axis at 1.2 m radius and about 1.4 m height, looking
inwards (turned some 26 deg ahead of its motion, 17 deg down, with a slow sway) so that the
table and the objects by the walls pass through the view; radius and height wobble gently.
The motion per frame is about 1.6 cm and 0.8 deg by default. Frames are 30 Hz
(``timestamp = index / 30``). Poses are camera-to-world in OpenCV axes (x right, y down,
z forward), exactly rigid.

Rays are cast exactly and vectorised over pixels (slab test for boxes, quadratics for
cylinders and spheres, the nearest hit wins). Ray directions are scaled to unit z in the
camera, so the ray parameter of a hit *is* its z-depth. Depth and labels come from the ray
through the pixel centre (OpenCV convention: pixel (u, v) is centred at integer (u, v),
``cx = (W - 1) / 2``); colour is anti-aliased over ``supersample**2`` sub-pixel samples
(a trapezoid filter over a grid shared by neighbouring pixels for even factors, a box
filter for odd ones). The room is closed, so every pixel has valid depth and a label
other than 0; id 0 ("unlabelled") is the ignore index, kept so that the label map has the
same form as real datasets.

Frames are made lazily in ``__getitem__`` (some 20 ms each at 160 x 120) and kept in a small
LRU cache. ``DemoScene.render(pose)`` renders any other view of the same scene.
"""

from __future__ import annotations

import math
from collections import OrderedDict
from dataclasses import dataclass, replace
from typing import Any

import numpy as np

from gs3lam.datasets.base import RGBDFrame, RGBDSequence

ROOM_SIZE = (5.0, 4.0, 2.8)  # metres along world x, y, z; floor at z = 0, walls at ±x/2, ±y/2
FPS = 30.0  # frame rate of the timestamps

CLASS_NAMES = (
    "unlabelled",
    "floor",
    "ceiling",
    "wall",
    "table",
    "cabinet",
    "crate",
    "pillar",
    "barrel",
    "stool",
    "ball",
    "globe",
)
CLASS_COLORS = np.array(
    [
        (0, 0, 0),
        (128, 64, 128),
        (70, 130, 180),
        (190, 153, 153),
        (250, 170, 30),
        (107, 142, 35),
        (220, 20, 60),
        (0, 0, 142),
        (0, 170, 170),
        (255, 127, 80),
        (152, 251, 152),
        (255, 255, 0),
    ],
    dtype=np.uint8,
)
_LABEL = {name: i for i, name in enumerate(CLASS_NAMES)}

_LIGHT = np.array([0.3, -0.2, 2.55])  # world position of the point light
_AMBIENT = 0.35  # shade = ambient + (1 - ambient) * max(0, n . l)
_EPS = 1e-6  # smallest accepted ray parameter (z-depth, metres)


@dataclass(frozen=True)
class DemoSceneOptions:
    """What the demo sequence looks like; every field is validated on construction."""

    num_frames: int = 60
    width: int = 160
    height: int = 120
    seed: int = 0  # object placement, sizes, colours and noise
    focal_scale: float = 0.9  # fx = fy = focal_scale * width
    supersample: int = 2  # colour samples per pixel along each axis (1 = none)
    depth_noise: float = 0.0  # std (metres) of Gaussian noise added to every frame's depth
    step_deg: float = 0.75  # orbit angle per frame (negative turns the other way)
    start_deg: float = 270.0  # orbit angle of frame 0, about world z from +x
    orbit_radius: float = 1.2  # metres from the room's vertical axis
    camera_height: float = 1.4  # metres above the floor

    def __post_init__(self) -> None:
        _check_int("num_frames", self.num_frames, 1, 1_000_000)
        _check_int("width", self.width, 8, 8192)
        _check_int("height", self.height, 8, 8192)
        _check_int("seed", self.seed, 0, 2**63 - 1)
        _check_float("focal_scale", self.focal_scale, 0.05, 20.0)
        _check_int("supersample", self.supersample, 1, 8)
        _check_float("depth_noise", self.depth_noise, 0.0, 1.0)
        _check_float("step_deg", self.step_deg, -10.0, 10.0)
        _check_float("start_deg", self.start_deg, -1e6, 1e6)
        # keeps the camera (with its wobble) clear of the table and of the objects by the walls
        _check_float("orbit_radius", self.orbit_radius, 0.9, 1.35)
        _check_float("camera_height", self.camera_height, 0.3, ROOM_SIZE[2] - 0.3)


def _check_int(name: str, value: Any, lo: int, hi: int) -> None:
    if isinstance(value, bool) or not isinstance(value, (int, np.integer)):
        raise ValueError(f"{name} must be an integer, got {value!r}")
    if not lo <= value <= hi:
        raise ValueError(f"{name} must be in [{lo}, {hi}], got {value}")


def _check_float(name: str, value: Any, lo: float, hi: float) -> None:
    if isinstance(value, bool) or not isinstance(value, (int, float, np.integer, np.floating)):
        raise ValueError(f"{name} must be a number, got {value!r}")
    if not (math.isfinite(value) and lo <= value <= hi):
        raise ValueError(f"{name} must be finite and in [{lo}, {hi}], got {value}")


# ---------------------------------------------------------------------------------------------
# Procedural textures: functions of surface coordinates only (hence of the 3D point only).


@dataclass(frozen=True)
class _Noise:
    """Value noise: a periodic table of random lattice values, smoothly interpolated.

    Primitives share one table (made from the seed) at different lattice offsets, so each has
    its own pattern; the period (256 lattice cells) is far larger than the room.
    """

    table: np.ndarray  # [256 * 256] float64 uniform in [0, 1), row-major
    offset: tuple[int, int] = (0, 0)

    def shifted(self, k: int) -> _Noise:
        return replace(
            self, offset=((self.offset[0] + 97 * k) % 256, (self.offset[1] + 53 * k) % 256)
        )

    def value(self, u: np.ndarray, v: np.ndarray) -> np.ndarray:
        """Noise in [0, 1] with unit lattice spacing."""
        fu, fv = np.floor(u), np.floor(v)
        iu = (fu.astype(np.int64) + self.offset[0]) & 255
        iv = (fv.astype(np.int64) + self.offset[1]) & 255
        su, sv = u - fu, v - fv
        su = su * su * (3.0 - 2.0 * su)
        sv = sv * sv * (3.0 - 2.0 * sv)
        row0, row1 = iu << 8, ((iu + 1) & 255) << 8
        iv1 = (iv + 1) & 255
        n00, n10 = self.table.take(row0 + iv), self.table.take(row1 + iv)
        n01, n11 = self.table.take(row0 + iv1), self.table.take(row1 + iv1)
        a = n00 + (n10 - n00) * su
        b = n01 + (n11 - n01) * su
        return a + (b - a) * sv

    def fbm(self, u: np.ndarray, v: np.ndarray, scale: float) -> np.ndarray:
        """Two octaves of noise with feature size ``scale`` metres, in [-0.5, 0.5]."""
        coarse = self.value(u / scale, v / scale)
        fine = self.value(u * (2.7 / scale) + 101.0, v * (2.7 / scale) + 37.0)
        return (2.0 * coarse + fine) / 3.0 - 0.5


def _parity(*coords: np.ndarray) -> np.ndarray:
    """True on alternate cells of the integer grid spanned by the given cell coordinates."""
    total = np.floor(coords[0]).astype(np.int64)
    for c in coords[1:]:
        total = total + np.floor(c).astype(np.int64)
    return (total & 1).astype(bool)


def _near_line(x: np.ndarray, period: float, half_width: float) -> np.ndarray:
    """True within ``half_width`` of a multiple of ``period``."""
    r = np.mod(x, period)
    return np.minimum(r, period - r) < half_width


def _mix(mask: np.ndarray, a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """[M, 3] albedo: ``a`` where mask, ``b`` elsewhere."""
    return np.where(mask[:, None], a[None, :], b[None, :])


def _color(rng: np.random.Generator, base: tuple[float, float, float]) -> np.ndarray:
    """A colour near ``base`` (RGB in [0, 1]), varied by the seed."""
    return np.clip(np.asarray(base) + rng.uniform(-0.08, 0.08, 3), 0.03, 0.97)


# ---------------------------------------------------------------------------------------------
# Primitives. intersect() takes the ray origin o [3] (shared by all rays of a view) and the
# direction components, arrays of one shape, and returns the ray parameter of the first hit
# from outside (inf where none). surface() takes hit points [M, 3] and returns albedo [M, 3],
# unit normal [M, 3] (outward: towards where the camera can be) and label [M] int64.


@dataclass(frozen=True)
class _Room:
    """The inside of an axis-aligned box, as six faces: 0..2 at lo x, y, z; 3..5 at hi."""

    lo: np.ndarray  # [3] world
    hi: np.ndarray  # [3] world
    noise: _Noise
    colors: tuple[np.ndarray, ...]  # floor a, floor b, grout, ceiling, 4 walls, wainscot

    FACES = 6

    def intersect(self, o: np.ndarray, dx: np.ndarray, dy: np.ndarray, dz: np.ndarray):
        """Ray parameter and face index where each ray leaves the room (o is inside)."""
        t = face = None
        for axis, d in enumerate((dx, dy, dz)):
            ahead = d > 0
            with np.errstate(divide="ignore"):
                t_axis = np.where(ahead, self.hi[axis] - o[axis], self.lo[axis] - o[axis]) / d
            t_axis[d == 0] = np.inf  # parallel to this pair of faces
            f_axis = np.where(ahead, axis + 3, axis)
            if t is None:
                t, face = t_axis, f_axis
            else:
                closer = t_axis < t
                t = np.where(closer, t_axis, t)
                face = np.where(closer, f_axis, face)
        return t, face

    def label(self, face: int) -> int:
        return _LABEL["floor"] if face == 2 else _LABEL["ceiling"] if face == 5 else _LABEL["wall"]

    def surface(self, p: np.ndarray, face: int):
        """Albedo [M, 3] and normal [3] (into the room) of points p [M, 3] on one face."""
        normal = np.zeros(3)
        normal[face % 3] = 1.0 if face < 3 else -1.0
        x, y, z = p[:, 0], p[:, 1], p[:, 2]
        floor_a, floor_b, grout, ceiling, *walls, wainscot = self.colors
        noise = self.noise.shifted(face)
        if face == 2:  # floor: 0.5 m tiles, grout lines
            albedo = _mix(_parity(x / 0.5, y / 0.5), floor_a, floor_b)
            albedo *= 1.0 + 0.6 * noise.fbm(x, y, 0.09)[:, None]
            albedo[_near_line(x, 0.5, 0.012) | _near_line(y, 0.5, 0.012)] = grout
        elif face == 5:  # ceiling: 0.6 m panels with thin lines
            albedo = np.repeat(ceiling[None, :], len(p), axis=0)
            albedo *= 1.0 + 0.35 * noise.fbm(x, y, 0.15)[:, None]
            albedo[_near_line(x, 0.6, 0.01) | _near_line(y, 0.6, 0.01)] *= 0.55
        else:  # walls: stripes above a wainscot band with a dark rail
            wall = walls[(0, 1, None, 2, 3)[face]]
            u = y if face % 3 == 0 else x  # horizontal coordinate along the wall
            albedo = _mix(_parity(u / 0.2), wall, wall * 0.78)
            band = z < 0.9
            albedo[band] = wainscot
            albedo[band & _parity(u / 0.1, z / 0.3)] *= 0.7
            albedo *= 1.0 + 0.55 * noise.fbm(u, z, 0.07)[:, None]
            albedo[_near_line(z, 0.9, 0.015) & (z < 1.2)] = grout
        return albedo, normal


@dataclass(frozen=True)
class _Box:
    center: np.ndarray  # [3] world
    half: np.ndarray  # [3] half extents along the box's own axes
    yaw: float  # rotation about world z (radians)
    label: int
    noise: _Noise
    colors: tuple[np.ndarray, np.ndarray]
    cell: float  # checker cell size (metres)

    @property
    def rot(self) -> np.ndarray:  # box axes -> world
        c, s = math.cos(self.yaw), math.sin(self.yaw)
        return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])

    @property
    def bounds(self) -> np.ndarray:  # [8, 3] world corners
        signs = np.array([[sx, sy, sz] for sx in (-1, 1) for sy in (-1, 1) for sz in (-1, 1)])
        return self.center + (signs * self.half) @ self.rot.T

    def intersect(self, o, dx, dy, dz):
        r = self.rot
        ol = r.T @ (o - self.center)
        # Directions in box axes (the yaw leaves z alone).
        dirs = (r[0, 0] * dx + r[1, 0] * dy, r[0, 1] * dx + r[1, 1] * dy, dz)
        near = far = None
        for axis, d in enumerate(dirs):
            with np.errstate(divide="ignore", invalid="ignore"):
                inv = 1.0 / d
                t1 = (-self.half[axis] - ol[axis]) * inv
                t2 = (self.half[axis] - ol[axis]) * inv
            lo, hi = np.minimum(t1, t2), np.maximum(t1, t2)
            near = lo if near is None else np.maximum(near, lo)
            far = hi if far is None else np.minimum(far, hi)
        return np.where((near <= far) & (near > _EPS), near, np.inf)

    def surface(self, p):
        r = self.rot
        pl = (p - self.center) @ r  # box axes
        axis = np.argmax(np.abs(pl) / self.half, axis=1)
        rows = np.arange(len(p))
        normal_local = np.zeros_like(p)
        normal_local[rows, axis] = np.sign(pl[rows, axis])
        others = np.array([[1, 2], [0, 2], [0, 1]])[axis]  # in-face coordinates
        u = pl[rows, others[:, 0]]
        v = pl[rows, others[:, 1]]
        face = 2 * axis + (normal_local[rows, axis] > 0)
        albedo = _mix(_parity(*(pl / self.cell).T), *self.colors)
        albedo *= 1.0 + 0.6 * self.noise.shifted(face).fbm(u, v, 0.05)[:, None]
        edge = np.abs(np.abs(pl[rows, others[:, 0]]) - self.half[others[:, 0]]) < 0.012
        edge |= np.abs(np.abs(pl[rows, others[:, 1]]) - self.half[others[:, 1]]) < 0.012
        albedo[edge] *= 0.45  # dark trim along the box's edges
        return albedo, normal_local @ r.T


@dataclass(frozen=True)
class _Cylinder:
    center: np.ndarray  # [2] world x, y of the axis
    radius: float
    z0: float  # bottom
    z1: float  # top
    label: int
    noise: _Noise
    colors: tuple[np.ndarray, np.ndarray]
    stripes: int  # stripes around the circumference
    band: float  # height of the checker bands (metres)

    @property
    def bounds(self):
        cx, cy = self.center
        r = self.radius
        zs = (self.z0, self.z1)
        return np.array(
            [[cx + sx * r, cy + sy * r, z] for sx in (-1, 1) for sy in (-1, 1) for z in zs]
        )

    def intersect(self, o, dx, dy, dz):
        qx, qy = o[0] - self.center[0], o[1] - self.center[1]
        a = dx * dx + dy * dy
        b = qx * dx + qy * dy
        c = qx * qx + qy * qy - self.radius**2
        disc = b * b - a * c
        with np.errstate(divide="ignore", invalid="ignore"):
            t = (-b - np.sqrt(disc)) / a
        z = o[2] + t * dz
        t = np.where((disc >= 0) & (t > _EPS) & (z >= self.z0) & (z <= self.z1), t, np.inf)
        for zc, from_side in ((self.z1, o[2] > self.z1), (self.z0, o[2] < self.z0)):
            if not from_side:
                continue
            with np.errstate(divide="ignore", invalid="ignore"):
                tc = (zc - o[2]) / dz
            inside = (qx + tc * dx) ** 2 + (qy + tc * dy) ** 2 <= self.radius**2
            t = np.where(inside & (tc > _EPS) & (tc < t), tc, t)
        return t

    def surface(self, p):
        x, y, z = p[:, 0] - self.center[0], p[:, 1] - self.center[1], p[:, 2]
        rho = np.hypot(x, y)
        cap = (np.abs(z - self.z1) < 1e-7) | (np.abs(z - self.z0) < 1e-7)
        cap &= rho < self.radius * (1.0 - 1e-7)
        normal = np.zeros_like(p)
        side = ~cap
        normal[side, 0] = x[side] / rho[side]
        normal[side, 1] = y[side] / rho[side]
        normal[cap, 2] = np.where(np.abs(z[cap] - self.z1) < 1e-7, 1.0, -1.0)
        phi = np.arctan2(y, x)
        arc = phi * self.radius
        pattern = _parity(phi * (self.stripes / (2 * math.pi)), z / self.band)
        pattern[cap] = _parity(rho[cap] / 0.05)  # concentric rings on the caps
        albedo = _mix(pattern, *self.colors)
        u = np.where(cap, x + 5.3, arc)
        v = np.where(cap, y, z)
        albedo *= 1.0 + 0.6 * self.noise.fbm(u, v, 0.05)[:, None]
        return albedo, normal


@dataclass(frozen=True)
class _Sphere:
    center: np.ndarray  # [3] world
    radius: float
    label: int
    noise: _Noise
    colors: tuple[np.ndarray, np.ndarray]
    segments: int  # checker cells around the equator

    @property
    def bounds(self):
        signs = np.array([[sx, sy, sz] for sx in (-1, 1) for sy in (-1, 1) for sz in (-1, 1)])
        return self.center + signs * self.radius

    def intersect(self, o, dx, dy, dz):
        qx, qy, qz = o - self.center
        a = dx * dx + dy * dy + dz * dz
        b = qx * dx + qy * dy + qz * dz
        c = qx * qx + qy * qy + qz * qz - self.radius**2
        disc = b * b - a * c
        with np.errstate(invalid="ignore"):
            t = (-b - np.sqrt(disc)) / a
        return np.where((disc >= 0) & (t > _EPS), t, np.inf)

    def surface(self, p):
        normal = (p - self.center) / self.radius
        normal /= np.linalg.norm(normal, axis=1, keepdims=True)
        lon = np.arctan2(normal[:, 1], normal[:, 0])
        lat = np.arcsin(np.clip(normal[:, 2], -1.0, 1.0))
        cells = self.segments / (2 * math.pi)
        albedo = _mix(_parity(lon * cells, lat * cells), *self.colors)
        albedo *= 1.0 + 0.5 * self.noise.fbm(lon * self.radius, lat * self.radius, 0.04)[:, None]
        return albedo, normal


def _build_scene(seed: int) -> list:
    """The room and its objects; the seed jitters placement, sizes and colours."""
    rng = np.random.default_rng(seed)
    noise = _Noise(rng.random(256 * 256))
    sx, sy, sz = ROOM_SIZE
    room = _Room(
        lo=np.array([-sx / 2, -sy / 2, 0.0]),
        hi=np.array([sx / 2, sy / 2, sz]),
        noise=noise.shifted(100),
        colors=(
            _color(rng, (0.62, 0.45, 0.28)),  # floor tiles
            _color(rng, (0.80, 0.70, 0.52)),
            np.array([0.18, 0.16, 0.15]),  # grout and trim
            _color(rng, (0.90, 0.89, 0.86)),  # ceiling
            _color(rng, (0.78, 0.55, 0.50)),  # walls at -x, -y, +x, +y
            _color(rng, (0.55, 0.68, 0.80)),
            _color(rng, (0.70, 0.78, 0.55)),
            _color(rng, (0.85, 0.80, 0.60)),
            _color(rng, (0.42, 0.32, 0.30)),  # wainscot
        ),
    )

    def jitter(scale: float, n: int = 2) -> np.ndarray:
        return rng.uniform(-scale, scale, n)

    table_xy = jitter(0.1)
    table_yaw = float(rng.uniform(-0.4, 0.4))
    table_half = np.array([0.45, 0.3, 0.375]) * rng.uniform(0.92, 1.0)
    table_top = 2 * table_half[2]
    c, s = math.cos(table_yaw), math.sin(table_yaw)

    def on_table(local_xy: tuple[float, float]) -> np.ndarray:
        lx, ly = local_xy
        return table_xy + np.array([c * lx - s * ly, s * lx + c * ly])

    objects = [
        _Box(
            np.array([*table_xy, table_half[2]]),
            table_half,
            table_yaw,
            _LABEL["table"],
            noise.shifted(10),
            (_color(rng, (0.55, 0.33, 0.18)), _color(rng, (0.75, 0.52, 0.30))),
            0.15,
        ),
        _Box(
            np.array([*on_table((0.15, 0.05)), table_top + 0.09]),
            np.array([0.12, 0.1, 0.09]),
            table_yaw + float(rng.uniform(-0.5, 0.5)),
            _LABEL["crate"],
            noise.shifted(20),
            (_color(rng, (0.85, 0.25, 0.20)), _color(rng, (0.95, 0.85, 0.30))),
            0.05,
        ),
        _Sphere(
            np.array([*on_table((-0.22, -0.08)), table_top + 0.1]),
            0.1,
            _LABEL["globe"],
            noise.shifted(30),
            (_color(rng, (0.15, 0.35, 0.75)), _color(rng, (0.30, 0.70, 0.35))),
            12,
        ),
        _Box(
            np.array([sx / 2 - 0.34, -0.9 + jitter(0.1, 1)[0], 0.6]),
            np.array([0.3, 0.5, 0.6]),
            0.0,
            _LABEL["cabinet"],
            noise.shifted(40),
            (_color(rng, (0.30, 0.40, 0.25)), _color(rng, (0.70, 0.72, 0.62))),
            0.2,
        ),
        _Cylinder(
            np.array([-1.95, 1.45]) + jitter(0.05),
            0.18,
            0.0,
            sz,
            _LABEL["pillar"],
            noise.shifted(50),
            (_color(rng, (0.85, 0.85, 0.80)), _color(rng, (0.35, 0.35, 0.40))),
            8,
            0.25,
        ),
        _Cylinder(
            np.array([1.75, 1.45]) + jitter(0.08),
            0.25,
            0.0,
            0.7 * rng.uniform(0.9, 1.1),
            _LABEL["barrel"],
            noise.shifted(60),
            (_color(rng, (0.20, 0.45, 0.60)), _color(rng, (0.85, 0.60, 0.20))),
            10,
            0.12,
        ),
        _Cylinder(
            np.array([-1.6, -1.4]) + jitter(0.08),
            0.2,
            0.0,
            0.45,
            _LABEL["stool"],
            noise.shifted(70),
            (_color(rng, (0.60, 0.20, 0.45)), _color(rng, (0.90, 0.88, 0.85))),
            6,
            0.09,
        ),
        _Sphere(
            np.array([*(np.array([-1.9, 0.35]) + jitter(0.08)), 0.3]),
            0.3,
            _LABEL["ball"],
            noise.shifted(80),
            (_color(rng, (0.90, 0.55, 0.15)), _color(rng, (0.20, 0.20, 0.25))),
            10,
        ),
    ]
    return [room, *objects]


# ---------------------------------------------------------------------------------------------


def _look_at(eye: np.ndarray, target: np.ndarray) -> np.ndarray:
    """[4, 4] camera-to-world, OpenCV axes, looking from eye at target with world z up."""
    forward = target - eye
    forward /= np.linalg.norm(forward)
    right = np.cross(forward, np.array([0.0, 0.0, 1.0]))
    right /= np.linalg.norm(right)
    down = np.cross(forward, right)
    pose = np.eye(4)
    pose[:3, 0], pose[:3, 1], pose[:3, 2], pose[:3, 3] = right, down, forward, eye
    return pose


def _sample_grid(n: int, s: int) -> tuple[np.ndarray, np.ndarray]:
    """Sub-pixel sample positions along one axis of n pixels and the filter weights.

    Returns positions [G] in pixel units and weights [s + 1] (even s: a trapezoid over the
    s + 1 samples from one pixel edge to the other, shared with the neighbours) or [s]
    (odd s: a box over samples inside the pixel). Pixel i's samples start at index s * i and
    its centre is sample s * i + s // 2 in both cases.
    """
    if s % 2 == 0:
        positions = -0.5 + np.arange(s * n + 1) / s
        weights = np.ones(s + 1)
        weights[[0, -1]] = 0.5
    else:
        j = np.arange(s * n)
        positions = (j - (s - 1) / 2) / s
        weights = np.ones(s)
    return positions, weights / weights.sum()


def _filter(grid: np.ndarray, s: int, n: int, weights: np.ndarray, axis: int) -> np.ndarray:
    """Filter the sample grid down to n pixels along axis."""
    out = 0.0
    for k, w in enumerate(weights):
        idx = [slice(None)] * grid.ndim
        idx[axis] = slice(k, k + s * (n - 1) + 1, s)
        out = out + w * grid[tuple(idx)]
    return out


class DemoScene(RGBDSequence):
    """The procedural demo room as an RGB-D sequence with ground-truth poses and labels.

    ``DemoScene(num_frames=60, width=160, height=120, seed=0, ...)`` takes the fields of
    :class:`DemoSceneOptions` as keywords (or an options object, with keywords replacing
    its fields). ``cache_size`` frames are kept after generation (0: none).
    """

    def __init__(
        self, options: DemoSceneOptions | None = None, /, *, cache_size: int = 64, **overrides: Any
    ) -> None:
        base = DemoSceneOptions() if options is None else options
        if not isinstance(base, DemoSceneOptions):
            raise ValueError(f"options must be a DemoSceneOptions, got {type(base).__name__}")
        self._opt = replace(base, **overrides) if overrides else base
        _check_int("cache_size", cache_size, 0, 1_000_000)
        self._cache_size = cache_size
        self._cache: OrderedDict[int, RGBDFrame] = OrderedDict()
        self._primitives = _build_scene(self._opt.seed)

        opt = self._opt
        f = opt.focal_scale * opt.width
        self._K = np.array(
            [[f, 0.0, (opt.width - 1) / 2], [0.0, f, (opt.height - 1) / 2], [0, 0, 1]]
        )
        s = opt.supersample
        self._pu, self._wu = _sample_grid(opt.width, s)
        self._pv, self._wv = _sample_grid(opt.height, s)
        # Camera-space ray directions with unit z: the ray parameter of a hit is its z-depth.
        self._dcam_x = np.broadcast_to(
            (self._pu - self._K[0, 2]) / f, (len(self._pv), len(self._pu))
        )
        self._dcam_y = np.broadcast_to(
            ((self._pv - self._K[1, 2]) / f)[:, None], self._dcam_x.shape
        )
        self._poses = np.stack([self._pose(i) for i in range(opt.num_frames)])

    # -- RGBDSequence ---------------------------------------------------------------------------

    @property
    def options(self) -> DemoSceneOptions:
        return self._opt

    @property
    def K(self) -> np.ndarray:  # noqa: N802
        return self._K.copy()

    @property
    def width(self) -> int:
        return self._opt.width

    @property
    def height(self) -> int:
        return self._opt.height

    @property
    def class_names(self) -> list[str]:
        return list(CLASS_NAMES)

    @property
    def class_colors(self) -> np.ndarray:
        return CLASS_COLORS.copy()

    @property
    def ignore_index(self) -> int:
        return 0

    @property
    def poses_c2w(self) -> np.ndarray:
        """[N, 4, 4] float64 ground-truth camera-to-world poses of all frames (no rendering)."""
        return self._poses.copy()

    def __len__(self) -> int:
        return self._opt.num_frames

    def __getitem__(self, i: int) -> RGBDFrame:
        if isinstance(i, bool) or not isinstance(i, (int, np.integer)):
            raise TypeError(f"frame index must be an integer, got {type(i).__name__}")
        n = len(self)
        if not -n <= i < n:
            raise IndexError(f"frame index {i} out of range for {n} frames")
        i = int(i) % n
        frame = self._cache.get(i)
        if frame is None:
            rgb, depth, labels = self.render(self._poses[i])
            if self._opt.depth_noise > 0:
                rng = np.random.default_rng([self._opt.seed, i])
                noise = rng.normal(0.0, self._opt.depth_noise, depth.shape)
                depth = np.where(depth > 0, np.maximum(depth + noise, 1e-3), 0).astype(np.float32)
            frame = RGBDFrame(i, rgb, depth, self._poses[i].copy(), labels, i / FPS)
            if self._cache_size:
                self._cache[i] = frame
                while len(self._cache) > self._cache_size:
                    self._cache.popitem(last=False)
        else:
            self._cache.move_to_end(i)
        # Copies, so that a caller writing into a frame cannot change the cached one.
        return replace(
            frame,
            rgb=frame.rgb.copy(),
            depth=frame.depth.copy(),
            pose_c2w=frame.pose_c2w.copy(),
            labels=frame.labels.copy(),
        )

    # -- rendering ------------------------------------------------------------------------------

    def _pose(self, i: int) -> np.ndarray:
        opt = self._opt
        a = math.radians(opt.step_deg) * i  # orbit angle travelled so far
        theta = math.radians(opt.start_deg) + a
        radius = opt.orbit_radius * (1.0 + 0.05 * math.sin(1.9 * a + 0.4))
        eye = np.array(
            [
                radius * math.cos(theta),
                radius * math.sin(theta),
                opt.camera_height + 0.06 * math.sin(1.3 * a + 1.0),
            ]
        )
        # Look inwards, turned ahead of the motion, slightly down, with a slow sway.
        heading = theta + math.pi + 0.45 + 0.1 * math.sin(1.2 * a + 0.5)
        pitch = -0.3 + 0.06 * math.sin(0.9 * a + 2.0)
        target = eye + np.array(
            [
                math.cos(heading) * math.cos(pitch),
                math.sin(heading) * math.cos(pitch),
                math.sin(pitch),
            ]
        )
        return _look_at(eye, target)

    def render(self, pose_c2w: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Ray-cast one view (noise-free) from a [4, 4] camera-to-world pose, OpenCV axes.

        Returns rgb [H, W, 3] float32 in [0, 1], z-depth [H, W] float32 metres (0 where a
        ray would leave the room, which the closed room never lets happen from inside) and
        labels [H, W] int64.
        """
        pose = np.asarray(pose_c2w, dtype=np.float64)
        if pose.shape != (4, 4) or not np.isfinite(pose).all():
            raise ValueError(f"pose_c2w must be a finite [4, 4] array, got shape {pose.shape}")
        rot, eye = pose[:3, :3], pose[:3, 3]
        if np.abs(rot.T @ rot - np.eye(3)).max() > 1e-6 or np.linalg.det(rot) < 0:
            raise ValueError("pose_c2w must have a rotation (orthonormal, det +1) block")
        lo, hi = self._primitives[0].lo, self._primitives[0].hi  # camera must be inside
        if not ((eye > lo) & (eye < hi)).all():
            raise ValueError(f"pose_c2w puts the camera at {eye}, outside the room")

        # World ray directions per sample, as three [Gv, Gu] component arrays.
        cx, cy = self._dcam_x, self._dcam_y
        dirs = [rot[k, 0] * cx + rot[k, 1] * cy + rot[k, 2] for k in range(3)]
        room, objects = self._primitives[0], self._primitives[1:]
        t_best, hit = room.intersect(eye, *dirs)  # hit: room face 0..5, or 6 + object index
        for index, prim in enumerate(objects, start=room.FACES):
            window = self._window(prim.bounds, rot, eye)
            if window is None:
                continue
            t = prim.intersect(eye, *(d[window] for d in dirs))
            closer = t < t_best[window]
            t_best[window][closer] = t[closer]
            hit[window][closer] = index

        # Shade the samples grouped by what they hit.
        points = (eye + t_best[..., None] * np.stack(dirs, axis=-1)).reshape(-1, 3)
        hit = hit.ravel()
        order = np.argsort(hit, kind="stable")
        ends = np.cumsum(np.bincount(hit, minlength=room.FACES + len(objects)))
        color = np.empty_like(points)
        labels = np.empty(len(hit), dtype=np.int64)
        for index, end in enumerate(ends):
            start = 0 if index == 0 else ends[index - 1]
            if start == end:
                continue
            idx = order[start:end]
            p = points[idx]
            if index < room.FACES:
                albedo, normal = room.surface(p, index)
                label = room.label(index)
            else:
                prim = objects[index - room.FACES]
                albedo, normal = prim.surface(p)
                label = prim.label
            to_light = _LIGHT - p
            to_light /= np.linalg.norm(to_light, axis=1, keepdims=True)
            if normal.ndim == 1:
                cos = to_light @ normal
            else:
                cos = np.einsum("ij,ij->i", normal, to_light)
            color[idx] = albedo * (_AMBIENT + (1.0 - _AMBIENT) * np.maximum(cos, 0.0))[:, None]
            labels[idx] = label
        color = color.reshape(*t_best.shape, 3)
        labels = labels.reshape(t_best.shape)

        opt, s = self._opt, self._opt.supersample
        rgb = _filter(_filter(color, s, opt.height, self._wv, 0), s, opt.width, self._wu, 1)
        rows = slice(s // 2, s // 2 + s * (opt.height - 1) + 1, s)
        cols = slice(s // 2, s // 2 + s * (opt.width - 1) + 1, s)
        depth = t_best[rows, cols]
        depth = np.where(np.isfinite(depth), depth, 0.0)
        return (
            np.clip(rgb, 0.0, 1.0).astype(np.float32),
            depth.astype(np.float32),
            np.where(depth > 0, labels[rows, cols], 0),
        )

    def _window(self, corners: np.ndarray, rot: np.ndarray, eye: np.ndarray):
        """Sample-grid slices that contain the primitive's projection, or None if off screen.

        The projection of a convex set in front of the camera lies in the convex hull of its
        corners' projections, so testing only these samples changes nothing.
        """
        pc = (corners - eye) @ rot  # camera coordinates
        if (pc[:, 2] <= 0).all():
            return None
        full = slice(None), slice(None)
        if (pc[:, 2] <= 1e-3).any():
            return full
        u = self._K[0, 0] * pc[:, 0] / pc[:, 2] + self._K[0, 2]
        v = self._K[1, 1] * pc[:, 1] / pc[:, 2] + self._K[1, 2]
        u0, u1 = (
            int(np.searchsorted(self._pu, u.min(), "left")),
            int(np.searchsorted(self._pu, u.max(), "right")),
        )
        v0, v1 = (
            int(np.searchsorted(self._pv, v.min(), "left")),
            int(np.searchsorted(self._pv, v.max(), "right")),
        )
        if u0 >= u1 or v0 >= v1:
            return None
        return slice(v0, v1), slice(u0, u1)
