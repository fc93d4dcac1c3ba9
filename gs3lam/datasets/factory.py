"""Opens the sequence a run configuration names, with its frame selection applied.

The chain: format loader -> Relabelled (label map, remap, pseudo-labels, id range check) ->
Subsequence (range, stride, colour registration, crop, resize, depth truncation) ->
SkipBadFrames (only with ``data.skip_bad_frames``). Without it, a frame known to be bad at
open time stops the run there, with the file named.
"""

from __future__ import annotations

import logging

import numpy as np

from gs3lam.config import DataConfig
from gs3lam.datasets.base import RGBDFrame, RGBDSequence, WrappedSequence

logger = logging.getLogger(__name__)


class Subsequence(WrappedSequence):
    """Frames first..last (inclusive, -1 = to the end) every `stride`, renumbered from 0;
    colour resampled into the depth camera when `color_intrinsics` (fx, fy, cx, cy) are
    given; `crop` pixels cut from each side, then optionally resized to (width, height), and
    depth beyond `depth_trunc` dropped."""

    def __init__(
        self,
        base: RGBDSequence,
        first: int = 0,
        last: int = -1,
        stride: int = 1,
        resize: tuple[int, int] | None = None,
        depth_trunc: float | None = None,
        crop: int = 0,
        color_intrinsics: tuple[float, float, float, float] | None = None,
    ):
        n = len(base)
        last = n - 1 if last < 0 else last
        if not 0 <= first < n:
            raise ValueError(f"data.first_frame={first} is outside the sequence's {n} frames")
        if last < first:
            raise ValueError(f"data.last_frame={last} is before data.first_frame={first}")
        if 2 * crop >= min(base.width, base.height):
            raise ValueError(f"data.crop={crop} leaves nothing of the {base.width}x{base.height} "
                             "frames")  # fmt: skip
        super().__init__(base)
        self.indices = list(range(first, min(last, n - 1) + 1, stride))
        self.crop = crop
        self.cropped = (base.width - 2 * crop, base.height - 2 * crop)
        self.size = self.cropped if resize is None else tuple(resize)
        self.depth_trunc = depth_trunc
        self.color_to_depth = None
        if color_intrinsics is not None:
            self.color_to_depth = color_to_depth_map(base.K, color_intrinsics)

    @property
    def K(self) -> np.ndarray:  # noqa: N802
        """Intrinsics moved by the crop and scaled with the image; pixel centres stay at
        integer coordinates."""
        K = np.array(self.base.K, dtype=np.float64)
        K[0, 2] -= self.crop
        K[1, 2] -= self.crop
        sx, sy = self.size[0] / self.cropped[0], self.size[1] / self.cropped[1]
        K[0, 0] *= sx
        K[1, 1] *= sy
        K[0, 2] = (K[0, 2] + 0.5) * sx - 0.5
        K[1, 2] = (K[1, 2] + 0.5) * sy - 0.5
        return K

    @property
    def width(self) -> int:
        return self.size[0]

    @property
    def height(self) -> int:
        return self.size[1]

    def __len__(self) -> int:
        return len(self.indices)

    def frame_name(self, i: int) -> str:
        return self.base.frame_name(self.indices[i])

    def known_bad_frames(self) -> dict[int, str]:
        bad = self.base.known_bad_frames()
        return {k: bad[j] for k, j in enumerate(self.indices) if j in bad}

    def __getitem__(self, i: int) -> RGBDFrame:
        f = self.base[self.indices[i]]
        rgb, depth, labels = f.rgb, f.depth, f.labels
        if self.color_to_depth is not None:
            import cv2

            rgb = cv2.warpAffine(rgb, self.color_to_depth, (rgb.shape[1], rgb.shape[0]),
                                 flags=cv2.INTER_LINEAR | cv2.WARP_INVERSE_MAP,
                                 borderMode=cv2.BORDER_REPLICATE)  # fmt: skip
        if self.crop:
            c = self.crop
            rgb, depth = rgb[c:-c, c:-c], depth[c:-c, c:-c]
            labels = None if labels is None else labels[c:-c, c:-c]
        if self.size != self.cropped:
            import cv2

            rgb = cv2.resize(rgb, self.size, interpolation=cv2.INTER_AREA)
            # Depth and labels are not averaged across edges: nearest neighbour.
            depth = cv2.resize(depth, self.size, interpolation=cv2.INTER_NEAREST)
            if labels is not None:
                labels = cv2.resize(labels.astype(np.int32), self.size,
                                    interpolation=cv2.INTER_NEAREST).astype(np.int64)  # fmt: skip
        if self.depth_trunc is not None:
            depth = np.where(depth > self.depth_trunc, 0.0, depth).astype(np.float32)
        return RGBDFrame(
            i,
            np.ascontiguousarray(rgb),
            np.ascontiguousarray(depth),
            f.pose_c2w,
            None if labels is None else np.ascontiguousarray(labels),
            f.timestamp,
        )


def color_to_depth_map(
    depth_K: np.ndarray, color_intrinsics: tuple[float, float, float, float]
) -> np.ndarray:
    """[2, 3] affine map from a depth pixel to the colour pixel that sees the same ray, for
    cameras with one optical centre and parallel axes: u_c = fx_c (u - cx) / fx + cx_c."""
    fx, fy, cx, cy = color_intrinsics
    sx, sy = fx / depth_K[0, 0], fy / depth_K[1, 1]
    return np.array([[sx, 0.0, cx - sx * depth_K[0, 2]], [0.0, sy, cy - sy * depth_K[1, 2]]])


def _open_format(data: DataConfig) -> RGBDSequence:
    if data.dataset != "demo" and not data.root:
        raise ValueError(f"data.root is not set: give the folder of the {data.dataset} sequence "
                         "(data.root=/path/to/it)")  # fmt: skip
    if data.camera is not None and data.dataset not in ("tum", "folder"):
        raise ValueError(f"data.camera is read by the tum and folder formats only, not by "
                         f"{data.dataset} (which has its own intrinsics files)")  # fmt: skip
    if data.dataset == "demo":
        from gs3lam.datasets.demo import DemoScene

        return DemoScene()
    if data.dataset == "replica":
        from gs3lam.datasets.replica import ReplicaSequence

        return ReplicaSequence(data.root, depth_scale=data.depth_scale)
    if data.dataset == "7scenes":
        from gs3lam.datasets.sevenscenes import SevenScenesSequence

        return SevenScenesSequence(data.root, depth_scale=data.depth_scale)
    if data.dataset == "scannet":
        from gs3lam.datasets.scannet import ScanNetSequence

        return ScanNetSequence(data.root, depth_scale=data.depth_scale)
    if data.dataset == "tum":
        from gs3lam.datasets.tum import TUMSequence

        return TUMSequence(data.root, data.depth_scale, data.camera, data.time_tolerance,
                           data.pose_lookup)  # fmt: skip
    if data.dataset == "folder":
        from gs3lam.datasets.folder import FolderSequence

        return FolderSequence(data.root, data.depth_scale, data.camera, data.pairing,
                              data.time_tolerance, data.pose_lookup)  # fmt: skip
    raise ValueError(f"data.dataset={data.dataset!r} has no loader")


def open_sequence(data: DataConfig) -> RGBDSequence:
    from gs3lam.datasets.labels import LabelMap, Relabelled, read_label_map
    from gs3lam.datasets.skipping import SkipBadFrames

    base = _open_format(data)
    label_map = None if data.label_map is None else read_label_map(data.label_map)
    if data.label_remap is not None:
        remap = dict(data.label_remap)
        label_map = LabelMap(None, None, None, remap) if label_map is None else LabelMap(
            label_map.names, label_map.colors, label_map.ignore_index, remap)  # fmt: skip
    if label_map is not None or data.label_dir is not None:
        base = Relabelled(base, label_map, data.label_dir)
    elif base.num_classes > 0:
        base = Relabelled(base)  # the id range check
    seq: RGBDSequence = Subsequence(base, data.first_frame, data.last_frame, data.stride,
                                    data.resize, data.depth_trunc, data.crop,
                                    data.color_intrinsics)  # fmt: skip
    bad = seq.known_bad_frames()
    if data.skip_bad_frames:
        return SkipBadFrames(seq)
    if bad:
        first = min(bad)
        more = f" (and {len(bad) - 1} more bad frames)" if len(bad) > 1 else ""
        raise ValueError(f"{bad[first]}{more}; data.skip_bad_frames=true skips such frames")
    return seq
