"""Your own RGB-D data: a folder with a camera.yaml, rgb/ and depth/.

<root>/camera.yaml      fx fy cx cy width height depth_scale [distortion] (see camera.py)
<root>/rgb/*.png|jpg    colour images
<root>/depth/*.png      16-bit depth (metres = value / depth_scale, 0 = invalid), or 32-bit
                        float TIFF in metres
<root>/poses.txt        optional camera-to-world poses: TUM lines 't tx ty tz qx qy qz qw', or
                        one 4x4 per frame (16 numbers a line, or 4 lines of 4); detected
<root>/labels/*.png     optional single-channel class ids, named like the colour images
<root>/labels.yaml      optional label map (class names, colours, ignore_index, remap; see
                        labels.py); labels.json works too

Pairing (``data.pairing``): 'name' pairs rgb/x.* with depth/x.*; 'timestamp' reads numeric
stems (1305031102.175304.png) as seconds and pairs each colour image with the nearest depth
image within ``data.time_tolerance``; 'auto' takes 'name' when some stems match, else
'timestamp'. Poses: a 4x4 file (or a TUM file with one line per frame) goes in frame order;
a TUM file with a different count is looked up by timestamp (``data.pose_lookup``).
"""

from __future__ import annotations

import logging
from pathlib import Path

import numpy as np

from gs3lam.datasets.base import ColorDepthFiles, FrameError, RGBDFrame
from gs3lam.datasets.camera import Undistorter, read_camera
from gs3lam.datasets.images import (
    check_rigid,
    check_size,
    read_labels,
)
from gs3lam.datasets.labels import LabelMap, read_label_map
from gs3lam.datasets.poses import poses_at, read_pose_file
from gs3lam.datasets.timestamps import associate, numeric_stems

logger = logging.getLogger(__name__)

RGB_SUFFIXES = (".png", ".jpg", ".jpeg")
DEPTH_SUFFIXES = (".png", ".tif", ".tiff")


def _images(folder: Path, suffixes: tuple[str, ...]) -> list[Path]:
    if not folder.is_dir():
        raise ValueError(f"{folder}: missing folder")
    files = sorted(p for p in folder.iterdir() if p.suffix.lower() in suffixes)
    if not files:
        raise ValueError(f"{folder}: no images ({', '.join(suffixes)})")
    stems = [p.stem for p in files]
    if len(set(stems)) != len(stems):
        dup = next(s for s in stems if stems.count(s) > 1)
        raise ValueError(f"{folder}: two images named {dup!r} (different suffixes)")
    return files


class FolderSequence(ColorDepthFiles):
    def __init__(
        self,
        root: str | Path,
        depth_scale: float | None = None,
        camera: str | Path | None = None,
        pairing: str = "auto",
        time_tolerance: float = 0.02,
        pose_lookup: str = "interpolate",
    ):
        self.root = Path(root)
        if not self.root.is_dir():
            raise ValueError(f"data.root={root}: no such folder")
        self.camera = read_camera(camera if camera is not None else self.root / "camera.yaml")
        self._K, self._width, self._height = self.camera.K, self.camera.width, self.camera.height
        scale = depth_scale or self.camera.depth_scale
        if scale is None:
            raise ValueError(f"{self.root / 'camera.yaml'}: give depth_scale (raw depth units "
                             "per metre, e.g. 1000 for mm) or data.depth_scale")  # fmt: skip
        self.scale = float(scale)
        self._undistort = Undistorter(self.camera) if self.camera.distorted else None
        colors = _images(self.root / "rgb", RGB_SUFFIXES)
        depths = _images(self.root / "depth", DEPTH_SUFFIXES)
        self.colors, self.depths, self.times = self._pair(colors, depths, pairing, time_tolerance)
        self._bad: dict[int, str] = {}
        self.poses = self._read_poses(time_tolerance, pose_lookup)
        self.label_dir = self.root / "labels"
        self.label_map = self._read_label_map() if self.label_dir.is_dir() else None
        self._scanned: list[str] | None = None
        if self.label_dir.is_dir():
            for k, c in enumerate(self.colors):
                path = self.label_dir / f"{c.stem}.png"
                if not path.is_file():
                    self._bad.setdefault(k, f"{path}: missing label image (labels/ exists)")

    def _pair(self, colors, depths, pairing, tolerance):
        by_stem = {p.stem: p for p in depths}
        common = [c for c in colors if c.stem in by_stem]
        if pairing == "auto":
            pairing = "name" if common else "timestamp"
        if pairing == "name":
            unpaired_c = [c for c in colors if c.stem not in by_stem]
            unpaired_d = sorted(set(by_stem) - {c.stem for c in colors})
            if unpaired_c or unpaired_d:
                first = unpaired_c[0] if unpaired_c else by_stem[unpaired_d[0]]
                other = "depth" if unpaired_c else "rgb"
                raise ValueError(
                    f"{self.root}: {len(colors)} colour and {len(depths)} depth "
                    f"images do not pair up by name: {first} has no partner in "
                    f"{other}/ ({len(unpaired_c) + len(unpaired_d)} unpaired)"
                )
            return colors, [by_stem[c.stem] for c in colors], numeric_stems(colors)
        t_rgb, t_depth = numeric_stems(colors), numeric_stems(depths)
        if t_rgb is None or t_depth is None:
            raise ValueError(
                f"{self.root}: data.pairing=timestamp needs numeric file stems "
                "(seconds, e.g. 1305031102.175304.png) in rgb/ and depth/"
            )
        o_rgb, o_depth = np.argsort(t_rgb), np.argsort(t_depth)
        pairs = associate(t_rgb[o_rgb], t_depth[o_depth], tolerance)
        if not pairs:
            raise ValueError(f"{self.root}: no colour image has a depth image within "
                             f"{tolerance} s (data.time_tolerance)")  # fmt: skip
        if len(pairs) < len(colors):
            logger.info("folder %s: %d of %d colour images have a depth image within %g s",
                        self.root, len(pairs), len(colors), tolerance)  # fmt: skip
        c = [colors[o_rgb[i]] for i, _ in pairs]
        d = [depths[o_depth[j]] for _, j in pairs]
        return c, d, np.asarray([t_rgb[o_rgb[i]] for i, _ in pairs])

    def _read_poses(self, tolerance: float, lookup: str) -> list[np.ndarray | None]:
        path = self.root / "poses.txt"
        n = len(self.colors)
        if not path.is_file():
            logger.info("folder %s: no poses.txt, so no ground truth (ATE is skipped)", self.root)
            return [None] * n
        times, poses = read_pose_file(path)
        if len(poses) == n:
            out = list(poses)
        elif times is not None and self.times is not None:
            out = poses_at(self.times, times, poses, tolerance, lookup)
            if all(p is None for p in out):
                raise ValueError(f"{path}: no pose within {tolerance} s of any frame's timestamp")
        else:
            raise ValueError(
                f"{path}: {len(poses)} poses for {n} frames (a TUM file with "
                "timestamps may differ in count when the image names are times)"
            )
        for k, T in enumerate(out):
            if T is not None:
                try:
                    check_rigid(Path(f"{path} pose {k + 1}"), T)
                except FrameError as e:
                    self._bad[k] = str(e)
        return out

    def _read_label_map(self) -> LabelMap | None:
        for name in ("labels.yaml", "labels.yml", "labels.json"):
            if (self.root / name).is_file():
                return read_label_map(self.root / name)
        return None

    def __getitem__(self, i: int) -> RGBDFrame:
        rgb, depth = self.read_color_depth(i)
        labels = None
        if self.label_dir.is_dir():
            path = self.label_dir / f"{self.colors[i].stem}.png"
            labels = read_labels(path)
            check_size(path, labels, self.width, self.height)
            if self.label_map is not None:
                labels = self.label_map.apply(labels)
        if self._undistort is not None:
            rgb, depth = self._undistort.rgb(rgb), self._undistort.depth(depth)
            if labels is not None:
                fill = self.ignore_index if self.ignore_index is not None else 0
                labels = self._undistort.labels(labels, fill)
        t = None if self.times is None else float(self.times[i])
        return RGBDFrame(i, rgb, depth, self.poses[i], labels, t)

    @property
    def class_names(self):
        if not self.label_dir.is_dir():
            return None
        if self.label_map is not None and self.label_map.class_names is not None:
            return list(self.label_map.class_names)
        if self._scanned is None:  # no label map: ids up to the largest one present
            top = max((int(read_labels(p).max()) for p in self.label_dir.glob("*.png")), default=0)
            self._scanned = [f"class_{k}" for k in range(top + 1)]
        return self._scanned

    @property
    def class_colors(self):
        return None if self.label_map is None else self.label_map.colors

    @property
    def ignore_index(self):
        return None if self.label_map is None else self.label_map.ignore
