"""Intersection capacities for the SLAM loops' renders, so that on CUDA they skip the
rasterizer's one host sync (``rasterize(max_intersections=...)``) and the host queues the
next iterations while the GPU renders.

A view (a frame index) is given its last intersection count times a margin. The counts
come back with the loops' one host read per frame; a view never counted, or whose
count was lost, renders once with the sync and is counted from then on.
"""

from __future__ import annotations

import math

import torch

MIN_ROOM = 1024  # intersections a capacity has over its count at the least


class IntersectionBudget:
    def __init__(self, enabled: bool, margin: float = 1.5):
        if margin < 1.0:
            raise ValueError(f"intersection margin must be >= 1, got {margin}")
        self.enabled = enabled
        self.margin = margin
        self.counts: dict[int, int] = {}  # view -> its last intersection count
        self.last_view: int | None = None  # the newest view counted (the latest frame)
        self.overflows = 0  # renders that needed more than their capacity

    def capacity(self, view: int, nearby: bool = False) -> int | None:
        """max_intersections for a render of `view`: None (render with the sync) when
        disabled or when the view has no count yet. nearby: a new view close to the last
        counted one (the next frame of a sequence) takes that one's count."""
        if not self.enabled:
            return None
        count = self.counts.get(view)
        if count is None and nearby and self.last_view is not None:
            count = self.counts[self.last_view]
        # Some room even for a view that had (almost) none.
        return None if count is None else max(math.ceil(count * self.margin), count + MIN_ROOM)

    def observe(self, view: int, intersections: int | torch.Tensor, latest: bool = True) -> bool:
        """Keeps a count known on the host (a render without a capacity gives an int);
        returns False, keeping nothing, for one still on the GPU. latest: as in settle."""
        if isinstance(intersections, torch.Tensor) and intersections.is_cuda:
            return False
        self.counts[view] = int(intersections)
        if latest:
            self.last_view = view
        return True

    def settle(self, view: int, peak: int, capacity: int | None, latest: bool) -> bool:
        """After the host read: the largest count of `view`'s renders given `capacity`;
        True (and counted) when it exceeded it, i.e. those renders failed. latest: the
        view is the newest one (the tracked frame), whose count a next frame takes."""
        self.counts[view] = peak
        if latest:
            self.last_view = view
        failed = capacity is not None and peak > capacity
        self.overflows += failed
        return failed
