"""Opens the sequence a run configuration names, with its frame selection applied."""

from __future__ import annotations

import numpy as np

from gs3lam.config import DataConfig
from gs3lam.datasets.base import RGBDFrame, RGBDSequence


class Subsequence(RGBDSequence):
    """Frames first..last (inclusive, -1 = to the end) every `stride`, renumbered from 0,
    optionally resized to (width, height) and with depth beyond `depth_trunc` dropped."""

    def __init__(
        self,
        base: RGBDSequence,
        first: int = 0,
        last: int = -1,
        stride: int = 1,
        resize: tuple[int, int] | None = None,
        depth_trunc: float | None = None,
    ):
        n = len(base)
        last = n - 1 if last < 0 else last
        if not 0 <= first < n:
            raise ValueError(f"data.first_frame={first} is outside the sequence's {n} frames")
        if last < first:
            raise ValueError(f"data.last_frame={last} is before data.first_frame={first}")
        self.base = base
        self.indices = list(range(first, min(last, n - 1) + 1, stride))
        self.size = (base.width, base.height) if resize is None else tuple(resize)
        self.depth_trunc = depth_trunc

    @property
    def K(self) -> np.ndarray:  # noqa: N802
        """Intrinsics scaled with the image; pixel centres stay at integer coordinates."""
        sx, sy = self.size[0] / self.base.width, self.size[1] / self.base.height
        K = np.array(self.base.K, dtype=np.float64)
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

    def __getitem__(self, i: int) -> RGBDFrame:
        f = self.base[self.indices[i]]
        rgb, depth, labels = f.rgb, f.depth, f.labels
        if self.size != (self.base.width, self.base.height):
            import cv2

            rgb = cv2.resize(rgb, self.size, interpolation=cv2.INTER_AREA)
            # Depth and labels are not averaged across edges: nearest neighbour.
            depth = cv2.resize(depth, self.size, interpolation=cv2.INTER_NEAREST)
            if labels is not None:
                labels = cv2.resize(labels.astype(np.int32), self.size,
                                    interpolation=cv2.INTER_NEAREST).astype(np.int64)  # fmt: skip
        if self.depth_trunc is not None:
            depth = np.where(depth > self.depth_trunc, 0.0, depth).astype(np.float32)
        return RGBDFrame(i, rgb, depth, f.pose_c2w, labels, f.timestamp)

    @property
    def class_names(self):
        return self.base.class_names

    @property
    def class_colors(self):
        return self.base.class_colors

    @property
    def ignore_index(self):
        return self.base.ignore_index


def open_sequence(data: DataConfig) -> RGBDSequence:
    if data.dataset == "demo":
        from gs3lam.datasets.demo import DemoScene

        base: RGBDSequence = DemoScene()
    elif data.dataset == "replica":
        from gs3lam.datasets.replica import ReplicaSequence

        base = ReplicaSequence(data.root, depth_scale=data.depth_scale)
    elif data.dataset == "7scenes":
        from gs3lam.datasets.sevenscenes import SevenScenesSequence

        base = SevenScenesSequence(data.root, depth_scale=data.depth_scale)
    else:
        raise ValueError(
            f"data.dataset={data.dataset!r} has no loader yet (demo, replica, 7scenes)"
        )
    return Subsequence(
        base, data.first_frame, data.last_frame, data.stride, data.resize, data.depth_trunc
    )
