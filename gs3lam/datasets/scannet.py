"""ScanNet, as exported by its SensReader (plus the unzipped 2D labels).

<root>/color/<n>.jpg                    1296x968 colour
<root>/depth/<n>.png                    640x480 uint16 depth in mm (0 = invalid)
<root>/pose/<n>.txt                     4x4 camera-to-world; some frames hold -inf (tracking
                                        lost): those frames have no ground-truth pose
<root>/intrinsic/intrinsic_color.txt    4x4 (or 3x3) intrinsics of the colour camera
<root>/intrinsic/intrinsic_depth.txt    the same for the depth camera
<root>/label-filt/<n>.png               optional uint16 ScanNet label ids (colour resolution)
scannetv2-labels.combined.tsv           in <root> or its parent: maps ids to NYU40 classes

Frames come out at the depth resolution: colour (INTER_AREA) and labels (nearest) are
resized to it. K is intrinsic_color scaled to that size, as the authors' loader does (the
colour image carries the photometric loss); intrinsic_depth is used when there is no colour
file. Labels are mapped to NYU40 by the .tsv; without it (and without ``data.label_map``,
which then applies to the raw ids) they have no classes, so semantics are off.
"""

from __future__ import annotations

import logging
from pathlib import Path

import numpy as np

from gs3lam.datasets.base import FixedCameraSequence, FrameError, RGBDFrame
from gs3lam.datasets.images import check_rigid, check_size, read_depth, read_labels, read_rgb
from gs3lam.datasets.labels import LabelMap, read_scannet_tsv

logger = logging.getLogger(__name__)

LABEL_TABLE = "scannetv2-labels.combined.tsv"


def _numbered(folder: Path, suffix: str) -> dict[int, Path]:
    out = {}
    for p in folder.glob(f"*{suffix}"):
        if p.stem.isdigit():
            out[int(p.stem)] = p
    return out


def _read_intrinsics(path: Path) -> np.ndarray:
    try:
        m = np.loadtxt(path)
    except ValueError as e:
        raise ValueError(f"{path}: not a matrix of numbers: {e}") from None
    if m.shape not in ((4, 4), (3, 3)) or not np.isfinite(m).all() or m[0, 0] <= 0:
        raise ValueError(f"{path}: expected a 4x4 or 3x3 intrinsics matrix, got shape {m.shape}")
    return m[:3, :3].astype(np.float64)


def _size(path: Path) -> tuple[int, int]:
    import cv2

    img = cv2.imread(str(path), cv2.IMREAD_UNCHANGED)
    if img is None:
        raise ValueError(f"{path}: missing or not a readable image")
    return img.shape[1], img.shape[0]


class ScanNetSequence(FixedCameraSequence):
    def __init__(self, root: str | Path, depth_scale: float | None = None):
        self.root = Path(root)
        if not self.root.is_dir():
            raise ValueError(f"data.root={root}: no such folder")
        for sub in ("color", "depth"):
            if not (self.root / sub).is_dir():
                raise ValueError(f"{self.root / sub}: missing folder (a ScanNet export has "
                                 "color/, depth/, pose/, intrinsic/)")  # fmt: skip
        colors = _numbered(self.root / "color", ".jpg")
        depths = _numbered(self.root / "depth", ".png")
        if not colors:
            raise ValueError(f"{self.root / 'color'}: no <n>.jpg colour images")
        if set(colors) != set(depths):
            only_c, only_d = sorted(set(colors) - set(depths)), sorted(set(depths) - set(colors))
            first = colors[only_c[0]] if only_c else depths[only_d[0]]
            raise ValueError(f"{self.root}: {len(colors)} colour and {len(depths)} depth images "
                             f"do not pair up (e.g. {first} has no partner)")  # fmt: skip
        self.ids = sorted(colors)
        self.colors = [colors[n] for n in self.ids]
        self.depths = [depths[n] for n in self.ids]
        self.scale = float(depth_scale or 1000.0)
        self._width, self._height = _size(self.depths[0])
        self.color_size = _size(self.colors[0])
        intr = self.root / "intrinsic"
        if (intr / "intrinsic_color.txt").is_file():
            K = _read_intrinsics(intr / "intrinsic_color.txt")
            sx, sy = self._width / self.color_size[0], self._height / self.color_size[1]
            K[0, 0] *= sx
            K[1, 1] *= sy
            K[0, 2] = (K[0, 2] + 0.5) * sx - 0.5
            K[1, 2] = (K[1, 2] + 0.5) * sy - 0.5
        elif (intr / "intrinsic_depth.txt").is_file():
            K = _read_intrinsics(intr / "intrinsic_depth.txt")
        else:
            raise ValueError(f"{intr}: missing intrinsic_color.txt (or intrinsic_depth.txt)")
        self._K = K
        self._bad: dict[int, str] = {}
        self.poses = self._read_poses()
        self.label_dir = self.root / "label-filt"
        self.label_map: LabelMap | None = None
        if self.label_dir.is_dir():
            for k, n in enumerate(self.ids):
                if not (self.label_dir / f"{n}.png").is_file():
                    self._bad.setdefault(k, f"{self.label_dir / f'{n}.png'}: missing label image")
            for table in (self.root / LABEL_TABLE, self.root.parent / LABEL_TABLE):
                if table.is_file():
                    self.label_map = read_scannet_tsv(table)
                    break
            else:
                logger.info(
                    "ScanNet %s: label-filt/ found but no %s next to it: labels are raw "
                    "ScanNet ids without classes (give data.label_map)",
                    root,
                    LABEL_TABLE,
                )

    def _read_poses(self) -> list[np.ndarray | None]:
        poses: list[np.ndarray | None] = []
        lost = []
        for k, n in enumerate(self.ids):
            path = self.root / "pose" / f"{n}.txt"
            if not path.is_file():
                poses.append(None)
                lost.append(path)
                continue
            try:
                T = np.loadtxt(path).reshape(4, 4)
            except ValueError:
                self._bad[k] = f"{path}: not a 4x4 matrix of numbers"
                poses.append(None)
                continue
            if not np.isfinite(T).all():  # ScanNet marks frames where its tracking failed
                poses.append(None)
                lost.append(path)
                continue
            try:
                check_rigid(path, T)
            except FrameError as e:
                self._bad[k] = str(e)
            poses.append(T)
        if lost:
            logger.warning("ScanNet %s: %d of %d frames have no valid ground-truth pose (missing "
                           "or -inf, e.g. %s); ATE skips them", self.root, len(lost), len(poses),
                           lost[0])  # fmt: skip
        return poses

    def __len__(self) -> int:
        return len(self.ids)

    def frame_name(self, i: int) -> str:
        return str(self.ids[i])

    def _to_depth_size(self, path: Path, image: np.ndarray, interpolation: str) -> np.ndarray:
        import cv2

        size = (image.shape[1], image.shape[0])
        if size == (self.width, self.height):
            return image
        check_size(path, image, *self.color_size)
        flag = cv2.INTER_AREA if interpolation == "area" else cv2.INTER_NEAREST
        return cv2.resize(image, (self.width, self.height), interpolation=flag)

    def __getitem__(self, i: int) -> RGBDFrame:
        if i in self._bad:
            raise FrameError(self._bad[i])
        rgb = self._to_depth_size(self.colors[i], read_rgb(self.colors[i]), "area")
        depth = read_depth(self.depths[i], self.scale)
        check_size(self.depths[i], depth, self.width, self.height)
        labels = None
        if self.label_dir.is_dir():
            path = self.label_dir / f"{self.ids[i]}.png"
            raw = self._to_depth_size(path, read_labels(path).astype(np.int32), "nearest")
            labels = raw.astype(np.int64)
            if self.label_map is not None:
                labels = self.label_map.apply(labels)
        return RGBDFrame(i, rgb, depth, self.poses[i], labels)

    @property
    def class_names(self):
        return None if self.label_map is None else list(self.label_map.names)

    @property
    def ignore_index(self):
        return None if self.label_map is None else self.label_map.ignore_index
