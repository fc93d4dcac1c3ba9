"""Replica in the NICE-SLAM layout (as SplaTAM and GS3LAM read it).

<root>/results/frame%06d.jpg          colour
<root>/results/depth%06d.png          uint16 depth, metres = value / 6553.5
<root>/traj.txt                       one row-major 4x4 camera-to-world per line
<root>/semantic_class/semantic_class_%d.png   optional class ids (Semantic-NeRF style)
cam_params.json in <root> or its parent (else Replica's 1200x680, f = 600)
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from gs3lam.datasets.base import FrameError, RGBDFrame, RGBDSequence
from gs3lam.datasets.images import (
    check_rigid,
    check_size,
    read_labels,
    read_numbers,
    read_rgbd,
)

DEFAULT_CAMERA = {"w": 1200, "h": 680, "fx": 600.0, "fy": 600.0, "cx": 599.5, "cy": 339.5,
                  "scale": 6553.5}  # fmt: skip


def _read_camera(path: Path) -> dict:
    """cam_params.json's "camera" entry: w, h, fx, fy, cx, cy (and scale), checked."""
    try:
        camera = json.loads(path.read_text(encoding="utf-8"))["camera"]
    except (ValueError, UnicodeDecodeError) as exc:
        raise ValueError(f"{path}: not valid JSON ({exc})") from None
    except (KeyError, TypeError):
        raise ValueError(f'{path}: needs a "camera" object with w, h, fx, fy, cx, cy') from None
    if not isinstance(camera, dict):
        raise ValueError(f'{path}: "camera" must be an object with w, h, fx, fy, cx, cy')
    for key in ("w", "h", "fx", "fy", "cx", "cy", "scale"):
        if key in camera:
            v = camera[key]
            if isinstance(v, bool) or not isinstance(v, (int, float)) or not np.isfinite(v):
                raise ValueError(f"{path}: camera.{key} must be a number, got {v!r}")
            if key != "cx" and key != "cy" and v <= 0:
                raise ValueError(f"{path}: camera.{key} must be > 0, got {v!r}")
    return camera


class ReplicaSequence(RGBDSequence):
    def __init__(self, root: str | Path, depth_scale: float | None = None):
        self.root = Path(root)
        if not self.root.is_dir():
            raise ValueError(f"data.root={root}: no such folder")
        self.colors = sorted((self.root / "results").glob("frame*.jpg"))
        self.depths = sorted((self.root / "results").glob("depth*.png"))
        if not self.colors:
            raise ValueError(f"{self.root / 'results'}: no frame*.jpg colour images")
        if len(self.colors) != len(self.depths):
            numbers = {d.stem.replace("depth", "") for d in self.depths}
            alone = [c for c in self.colors if c.stem.replace("frame", "") not in numbers]
            hint = f" ({alone[0]} has no depth image)" if alone else ""
            raise ValueError(f"{self.root / 'results'}: {len(self.colors)} colour images but "
                             f"{len(self.depths)} depth images{hint}")  # fmt: skip
        for c, d in zip(self.colors, self.depths):  # sorted pairs must be the same frame
            if c.stem.replace("frame", "") != d.stem.replace("depth", ""):
                raise ValueError(f"{c}: no matching depth image (depth{c.stem[5:]}.png); "
                                 f"found {d.name} instead")  # fmt: skip
        cam = dict(DEFAULT_CAMERA)
        for candidate in (self.root / "cam_params.json", self.root.parent / "cam_params.json"):
            if candidate.is_file():
                cam.update(_read_camera(candidate))
                break
        self.camera = cam
        self.scale = float(depth_scale or cam["scale"])
        traj = self.root / "traj.txt"
        self.poses = None
        if traj.is_file():
            rows = read_numbers(traj, 16)
            if len(rows) < len(self.colors):
                raise ValueError(f"{traj}: {len(rows)} poses for {len(self.colors)} frames")
            self.poses = rows[: len(self.colors)].reshape(-1, 4, 4)
        self._bad: dict[int, str] = {}
        for i in range(len(self.colors)):
            try:
                if self.poses is not None:
                    check_rigid(Path(f"{traj} line {i + 1}"), self.poses[i])
            except FrameError as e:
                self._bad[i] = str(e)
        sem = self.root / "semantic_class"
        self.label_dir = sem if sem.is_dir() else None
        if self.label_dir is not None:
            for i in range(len(self.colors)):
                path = self._label_path(i)
                if not path.is_file():
                    self._bad.setdefault(i, f"{path}: missing label image")
        self._classes = self._find_classes()

    def _label_path(self, i: int) -> Path:
        index = int(self.colors[i].stem.replace("frame", ""))
        return self.label_dir / f"semantic_class_{index}.png"

    def frame_name(self, i: int) -> str:
        return self.colors[i].stem

    def known_bad_frames(self) -> dict[int, str]:
        return self._bad

    def _find_classes(self):
        """Class names and colours from a *_classes.json next to the scene, if there is one."""
        if self.label_dir is None:
            return None
        for path in sorted(self.root.parent.glob("labels/*classes.json")):
            classes = json.loads(path.read_text()).get("classes")
            if classes:
                classes = sorted(classes, key=lambda c: c["id"])
                colours = [c.get("colour", [0, 0, 0]) for c in classes]
                return [c["name"] for c in classes], np.asarray(colours, np.uint8)
        # No class file: ids up to the largest one found in the label images.
        paths = sorted(self.label_dir.glob("semantic_class_*.png"))
        if not paths:
            raise ValueError(f"{self.label_dir}: no semantic_class_*.png label images (remove "
                             "the empty folder to run without labels)")  # fmt: skip
        top = max(int(read_labels(p).max()) for p in paths)
        return [f"class_{k}" for k in range(top + 1)], None

    @property
    def K(self) -> np.ndarray:  # noqa: N802
        c = self.camera
        return np.array([[c["fx"], 0, c["cx"]], [0, c["fy"], c["cy"]], [0, 0, 1]], np.float64)

    @property
    def width(self) -> int:
        return int(self.camera["w"])

    @property
    def height(self) -> int:
        return int(self.camera["h"])

    def __len__(self) -> int:
        return len(self.colors)

    def __getitem__(self, i: int) -> RGBDFrame:
        if i in self._bad:
            raise FrameError(self._bad[i])
        rgb, depth = read_rgbd(self.colors[i], self.depths[i], self.scale, self.width, self.height)
        labels = None
        if self.label_dir is not None:
            path = self._label_path(i)
            labels = read_labels(path)
            check_size(path, labels, self.width, self.height)
        pose = None if self.poses is None else self.poses[i]
        return RGBDFrame(i, rgb, depth, pose, labels)

    @property
    def class_names(self):
        return None if self._classes is None else self._classes[0]

    @property
    def class_colors(self):
        return None if self._classes is None else self._classes[1]

    @property
    def ignore_index(self):
        return 0 if self._classes is not None else None
