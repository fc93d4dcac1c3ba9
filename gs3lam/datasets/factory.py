"""Opens the sequence a run configuration names, with its frame selection applied."""

from __future__ import annotations

import numpy as np

from gs3lam.config import DataConfig
from gs3lam.datasets.base import RGBDFrame, RGBDSequence


class Subsequence(RGBDSequence):
    """Frames first..last (inclusive, -1 = to the end) every `stride`, renumbered from 0."""

    def __init__(self, base: RGBDSequence, first: int = 0, last: int = -1, stride: int = 1):
        n = len(base)
        last = n - 1 if last < 0 else last
        if not 0 <= first < n:
            raise ValueError(f"data.first_frame={first} is outside the sequence's {n} frames")
        if last < first:
            raise ValueError(f"data.last_frame={last} is before data.first_frame={first}")
        self.base = base
        self.indices = list(range(first, min(last, n - 1) + 1, stride))

    @property
    def K(self) -> np.ndarray:  # noqa: N802
        return self.base.K

    @property
    def width(self) -> int:
        return self.base.width

    @property
    def height(self) -> int:
        return self.base.height

    def __len__(self) -> int:
        return len(self.indices)

    def __getitem__(self, i: int) -> RGBDFrame:
        f = self.base[self.indices[i]]
        return RGBDFrame(i, f.rgb, f.depth, f.pose_c2w, f.labels, f.timestamp)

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
    return Subsequence(base, data.first_frame, data.last_frame, data.stride)
