"""A pinhole camera described by a camera.yaml, and undistortion of its images.

camera.yaml (flat keys)::

    fx: 525.0          # focal lengths and principal point in pixels (OpenCV convention:
    fy: 525.0          # the centre of pixel (u, v) is at (u, v), so cx = (width - 1) / 2
    cx: 319.5          # for a centred principal point)
    cy: 239.5
    width: 640
    height: 480
    depth_scale: 1000.0                   # raw 16-bit depth units per metre (1000 = mm)
    distortion: [0.1, -0.2, 0.0, 0.0, 0.0]  # optional: OpenCV k1 k2 p1 p2 [k3 [k4 k5 k6]]

With a non-zero distortion, frames are undistorted to the same K (OpenCV remap: colour
bilinear; depth and labels nearest, so no depth is blended across an edge).
"""

from __future__ import annotations

import difflib
import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import yaml

_REQUIRED = ("fx", "fy", "cx", "cy", "width", "height")
_OPTIONAL = ("depth_scale", "distortion")


@dataclass(frozen=True)
class Camera:
    fx: float
    fy: float
    cx: float
    cy: float
    width: int
    height: int
    depth_scale: float | None = None  # raw depth units per metre
    distortion: tuple[float, ...] = ()  # OpenCV order; empty = none

    @property
    def K(self) -> np.ndarray:  # noqa: N802
        return np.array([[self.fx, 0, self.cx], [0, self.fy, self.cy], [0, 0, 1]], np.float64)

    @property
    def distorted(self) -> bool:
        return any(d != 0 for d in self.distortion)


def read_camera(path: str | Path) -> Camera:
    """Reads and checks a camera.yaml; every problem is a ValueError naming the file and key."""
    path = Path(path)
    if not path.is_file():
        raise ValueError(f"{path}: camera file not found (fx fy cx cy width height depth_scale)")
    try:
        data = yaml.safe_load(path.read_text(encoding="utf-8"))
    except (OSError, yaml.YAMLError) as e:
        where = getattr(e, "problem_mark", None)
        at = f" (line {where.line + 1})" if where is not None else ""
        raise ValueError(f"{path}: not a readable YAML file{at}: "
                         f"{getattr(e, 'problem', None) or e}") from None  # fmt: skip
    if not isinstance(data, dict):
        raise ValueError(f"{path}: must be a mapping of fx fy cx cy width height depth_scale")
    for key in data:
        if key not in _REQUIRED + _OPTIONAL:
            close = difflib.get_close_matches(str(key), _REQUIRED + _OPTIONAL, n=1)
            hint = f"; did you mean {close[0]!r}?" if close else ""
            raise ValueError(f"{path}: unknown key {key!r}{hint}")
    missing = [k for k in _REQUIRED if k not in data]
    if missing:
        raise ValueError(f"{path}: missing {', '.join(missing)}")

    def number(key: str, positive: bool = False) -> float:
        v = data[key]
        if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
            raise ValueError(f"{path}: {key} must be a finite number, got {v!r}")
        if positive and v <= 0:
            raise ValueError(f"{path}: {key} must be > 0, got {v!r}")
        return float(v)

    for key in ("width", "height"):
        if isinstance(data[key], bool) or not isinstance(data[key], int) or data[key] < 1:
            raise ValueError(f"{path}: {key} must be a positive integer, got {data[key]!r}")
    scale = number("depth_scale", positive=True) if data.get("depth_scale") is not None else None
    dist = data.get("distortion") or []
    if (
        not isinstance(dist, list)
        or len(dist) not in (0, 4, 5, 8)
        or not all(
            isinstance(d, (int, float)) and not isinstance(d, bool) and math.isfinite(d)
            for d in dist
        )
    ):
        raise ValueError(f"{path}: distortion must be a list of 4, 5 or 8 numbers (OpenCV "
                         f"k1 k2 p1 p2 [k3 [k4 k5 k6]]), got {dist!r}")  # fmt: skip
    return Camera(
        fx=number("fx", True), fy=number("fy", True), cx=number("cx"), cy=number("cy"),
        width=int(data["width"]), height=int(data["height"]), depth_scale=scale,
        distortion=tuple(float(d) for d in dist),
    )  # fmt: skip


class Undistorter:
    """Remaps images of a distorted camera to the undistorted pinhole camera of the same K."""

    def __init__(self, camera: Camera):
        import cv2

        self._cv2 = cv2
        self.maps = cv2.initUndistortRectifyMap(
            camera.K, np.asarray(camera.distortion), None, camera.K,
            (camera.width, camera.height), cv2.CV_32FC1,
        )  # fmt: skip

    def _remap(self, image: np.ndarray, interpolation: int, fill: float = 0) -> np.ndarray:
        cv2 = self._cv2
        return cv2.remap(image, *self.maps, interpolation, borderMode=cv2.BORDER_CONSTANT,
                         borderValue=fill)  # fmt: skip

    def rgb(self, image: np.ndarray) -> np.ndarray:
        return self._remap(image, self._cv2.INTER_LINEAR)

    def depth(self, depth: np.ndarray) -> np.ndarray:
        return self._remap(depth, self._cv2.INTER_NEAREST)  # outside the source: 0 = invalid

    def labels(self, labels: np.ndarray, fill: int) -> np.ndarray:
        """Pixels that see outside the source image get ``fill`` (the ignore index)."""
        out = self._remap(labels.astype(np.int32), self._cv2.INTER_NEAREST, fill)
        return out.astype(np.int64)
