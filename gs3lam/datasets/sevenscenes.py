"""Microsoft 7-Scenes: frame-%06d.color.jpg / .depth.png (mm; 0 or 65535 invalid) /
.pose.txt (4x4 camera-to-world) in one folder, camera-intrinsics.txt optional
(the depth camera's fx = fy = 585, cx = 320, cy = 240 otherwise)."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from gs3lam.datasets.base import FixedCameraSequence, FrameError, RGBDFrame
from gs3lam.datasets.images import (
    check_rigid,
    read_matrix,
    read_rgb,
    read_rgbd,
)

DEFAULT_K = np.array([[585.0, 0, 320.0], [0, 585.0, 240.0], [0, 0, 1]])


class SevenScenesSequence(FixedCameraSequence):
    def __init__(self, root: str | Path, depth_scale: float | None = None):
        self.root = Path(root)
        if not self.root.is_dir():
            raise ValueError(f"data.root={root}: no such folder")
        self.colors = sorted(self.root.glob("frame-*.color.*"))
        if not self.colors:
            raise ValueError(f"{self.root}: no frame-*.color.* images")
        self.scale = float(depth_scale or 1000.0)
        intr = self.root / "camera-intrinsics.txt"
        self._K = read_matrix(intr, (3, 3)) if intr.is_file() else DEFAULT_K.copy()
        if not (np.isfinite(self._K).all() and self._K[0, 0] > 0 and self._K[1, 1] > 0):
            raise ValueError(f"{intr}: intrinsics must be finite with positive focal lengths")
        first = read_rgb(self.colors[0])
        self._height, self._width = first.shape[:2]
        self._bad: dict[int, str] = {}
        for i in range(len(self.colors)):
            depth = self._path(i, ".depth.png")
            if not depth.is_file():
                self._bad[i] = f"{depth}: missing depth image for {self.colors[i].name}"

    def frame_name(self, i: int) -> str:
        return self.colors[i].name.split(".")[0]

    def _path(self, i: int, suffix: str) -> Path:
        """frame-000012.color.jpg -> frame-000012<suffix>."""
        return self.root / f"{self.colors[i].name.split('.')[0]}{suffix}"

    def __len__(self) -> int:
        return len(self.colors)

    def __getitem__(self, i: int) -> RGBDFrame:
        if i in self._bad:
            raise FrameError(self._bad[i])
        rgb, depth = read_rgbd(self.colors[i], self._path(i, ".depth.png"), self.scale, self.width,
                               self.height, invalid_values=(0, 65535))  # fmt: skip
        pose_path = self._path(i, ".pose.txt")
        pose = None
        if pose_path.is_file():
            pose = read_matrix(pose_path, (4, 4), error=FrameError)
            check_rigid(pose_path, pose)
        return RGBDFrame(i, rgb, depth, pose)
