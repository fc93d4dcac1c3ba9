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
from gs3lam.datasets.images import check_rigid, check_size, read_depth, read_labels, read_rgb

DEFAULT_CAMERA = {"w": 1200, "h": 680, "fx": 600.0, "fy": 600.0, "cx": 599.5, "cy": 339.5,
                  "scale": 6553.5}  # fmt: skip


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
        cam = dict(DEFAULT_CAMERA)
        for candidate in (self.root / "cam_params.json", self.root.parent / "cam_params.json"):
            if candidate.is_file():
                cam.update(json.loads(candidate.read_text())["camera"])
                break
        self.camera = cam
        self.scale = float(depth_scale or cam["scale"])
        traj = self.root / "traj.txt"
        self.poses = None
        if traj.is_file():
            try:
                rows = np.loadtxt(traj, ndmin=2)
            except ValueError as e:
                raise ValueError(f"{traj}: not lines of 16 numbers: {e}") from None
            if rows.shape[1] != 16:
                raise ValueError(f"{traj}: each line must hold 16 numbers (a 4x4 matrix)")
            if len(rows) < len(self.colors):
                raise ValueError(f"{traj}: {len(rows)} poses for {len(self.colors)} frames")
            self.poses = rows[: len(self.colors)].reshape(-1, 4, 4)
        self._bad: dict[int, str] = {}
        for i, (c, d) in enumerate(zip(self.colors, self.depths)):
            if c.stem.replace("frame", "") != d.stem.replace("depth", ""):
                raise ValueError(f"{c} and {d}: colour and depth images do not pair up by number")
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
        top = max(int(read_labels(p).max()) for p in self.label_dir.glob("semantic_class_*.png"))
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
        rgb = read_rgb(self.colors[i])
        depth = read_depth(self.depths[i], self.scale)
        check_size(self.colors[i], rgb, self.width, self.height)
        check_size(self.depths[i], depth, self.width, self.height)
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
