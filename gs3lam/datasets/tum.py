"""TUM RGB-D: rgb.txt and depth.txt ('timestamp file' lines), groundtruth.txt (TUM poses).

<root>/rgb.txt, <root>/depth.txt      lists of rgb/*.png and depth/*.png (uint16, metres =
                                      value / 5000, 0 = invalid)
<root>/groundtruth.txt                optional 't tx ty tz qx qy qz qw' camera-to-world (mocap)

Colour and depth are paired one-to-one by the nearest timestamp within ``time_tolerance``
(colour frames without a partner are dropped, as TUM's associate.py does). A frame's time is
its colour image's; its ground-truth pose is interpolated between the two mocap poses around
that time (or the nearest, ``pose_lookup``), None when no mocap pose lies within the
tolerance (then ATE uses the frames that have one).

Intrinsics: a camera.yaml (``data.camera`` or <root>/camera.yaml) when given, else TUM's
published calibration of freiburg1/2/3 picked from the folder name, without undistortion
(as the authors' configs do; fr3 images are undistorted already). A camera.yaml with
distortion turns undistortion on.
"""

from __future__ import annotations

import logging
import re
from pathlib import Path

import numpy as np

from gs3lam.datasets.base import ColorDepthFiles, RGBDFrame
from gs3lam.datasets.camera import Camera, Undistorter, read_camera
from gs3lam.datasets.images import check_rigid
from gs3lam.datasets.poses import poses_at, read_pose_file
from gs3lam.datasets.timestamps import associate, read_file_list

logger = logging.getLogger(__name__)

# fx, fy, cx, cy of the TUM RGB-D cameras (the dataset's "calibrated" values), 640x480.
FREIBURG_INTRINSICS = {
    1: (517.3, 516.5, 318.6, 255.3),
    2: (520.9, 521.0, 325.1, 249.7),
    3: (535.4, 539.2, 320.1, 247.6),
}
DEPTH_SCALE = 5000.0


def default_camera(root: Path) -> Camera:
    m = re.search(r"freiburg(\d)", root.resolve().name)
    if m is None or int(m.group(1)) not in FREIBURG_INTRINSICS:
        raise ValueError(f"data.root={root}: cannot tell the TUM camera (freiburg1/2/3) from the "
                         "folder name; give data.camera=camera.yaml")  # fmt: skip
    fx, fy, cx, cy = FREIBURG_INTRINSICS[int(m.group(1))]
    return Camera(fx, fy, cx, cy, 640, 480, DEPTH_SCALE)


class TUMSequence(ColorDepthFiles):
    def __init__(
        self,
        root: str | Path,
        depth_scale: float | None = None,
        camera: str | Path | None = None,
        time_tolerance: float = 0.02,
        pose_lookup: str = "interpolate",
    ):
        self.root = Path(root)
        if not self.root.is_dir():
            raise ValueError(f"data.root={root}: no such folder")
        if camera is None and (self.root / "camera.yaml").is_file():
            camera = self.root / "camera.yaml"
        self.camera = default_camera(self.root) if camera is None else read_camera(camera)
        self._K, self._width, self._height = self.camera.K, self.camera.width, self.camera.height
        self.scale = float(depth_scale or self.camera.depth_scale or DEPTH_SCALE)
        self._undistort = Undistorter(self.camera) if self.camera.distorted else None
        rgb_t, rgb_names = read_file_list(self.root / "rgb.txt")
        depth_t, depth_names = read_file_list(self.root / "depth.txt")
        pairs = associate(rgb_t, depth_t, time_tolerance)
        if not pairs:
            raise ValueError(
                f"{self.root}: no colour image of rgb.txt has a depth image of "
                f"depth.txt within {time_tolerance} s (data.time_tolerance)"
            )
        if len(pairs) < len(rgb_t):
            logger.info("TUM %s: %d of %d colour frames have a depth image within %g s", root,
                        len(pairs), len(rgb_t), time_tolerance)  # fmt: skip
        self.times = rgb_t[[i for i, _ in pairs]]
        self.colors = [self.root / rgb_names[i] for i, _ in pairs]
        self.depths = [self.root / depth_names[j] for _, j in pairs]
        self._bad: dict[int, str] = {}
        for k, (c, d) in enumerate(zip(self.colors, self.depths)):
            for path in (c, d):
                if not path.is_file():
                    self._bad.setdefault(k, f"{path}: missing (listed in rgb.txt/depth.txt)")
        self.poses: list[np.ndarray | None] = [None] * len(self.colors)
        gt = self.root / "groundtruth.txt"
        if gt.is_file():
            gt_t, gt_poses = read_pose_file(gt)
            if gt_t is None:
                raise ValueError(f"{gt}: expected TUM lines 't tx ty tz qx qy qz qw'")
            self.poses = poses_at(self.times, gt_t, gt_poses, time_tolerance, pose_lookup)
            missing = sum(p is None for p in self.poses)
            if missing:
                logger.info("TUM %s: %d of %d frames have no ground-truth pose within %g s",
                            root, missing, len(self.poses), time_tolerance)  # fmt: skip

    def __getitem__(self, i: int) -> RGBDFrame:
        rgb, depth = self.read_color_depth(i)
        if self._undistort is not None:
            rgb, depth = self._undistort.rgb(rgb), self._undistort.depth(depth)
        pose = self.poses[i]
        if pose is not None:
            check_rigid(Path(f"{self.root / 'groundtruth.txt'} at t={self.times[i]:.6f}"), pose)
        return RGBDFrame(i, rgb, depth, pose, None, float(self.times[i]))
