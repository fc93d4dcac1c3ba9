"""A loop body replayed as one CUDA graph: the SLAM loops launch a few hundred small
kernels per iteration, and on a GPU their host cost, not the GPU, sets the pace.

The body must keep its state in tensors it updates in place (a replay re-runs the very
kernels of the capture, on the same memory), make no host read, and have shapes that do
not change between calls: a tracking iteration on a frozen map, rendered with an
intersection capacity (budget.py), is such a body; so is a mapping iteration between two
prunings, whose view is copied into fixed buffers before each call.
"""

from __future__ import annotations

import logging
from collections.abc import Callable
from typing import Generic, TypeVar

import torch

logger = logging.getLogger(__name__)
T = TypeVar("T")


class GraphedLoop(Generic[T]):
    """Calls `body()` eagerly for its first `warmup` calls (on a side stream, as torch
    asks before a capture), then captures one call as a CUDA graph and replays it for
    every call after; returns what an eager call returned (None for a replay).
    `enabled` False, or a device other than CUDA: always eager. on_capture: called just
    before the capture. A capture that fails (an op that cannot be captured) is logged,
    and every loop of the process stays eager from then on.

    warmup 0 captures the first call: for a body whose lazily made state (an optimizer's
    moments) an eager call before the loop has made already.

    The SLAM loops capture a graph or two per frame, so a capture must be cheap. Unlike
    `torch.cuda.graph`, this one neither waits for the device nor empties the allocator's
    cache, and every capture on a device draws from one memory pool, which the previous
    captures' freed memory returns to: none needs fresh device memory of its own. That is
    safe because a loop's graph is never replayed after a newer capture (torch's rule for
    shared pools: replays in capture order)."""

    broken = False  # a capture failed: no more tries in this process (each costs a call)
    # Per device index: the capture stream and the memory pool that every capture shares,
    # and the newest graph, kept alive: torch refuses a pool to a capture once every graph
    # that used it is gone (its use count back to zero).
    _capture_streams: dict[int, torch.cuda.Stream] = {}
    _pools: dict[int, tuple] = {}
    _newest: dict[int, torch.cuda.CUDAGraph] = {}

    def __init__(
        self,
        body: Callable[[], T],
        device: torch.device,
        enabled: bool,
        warmup: int = 2,
        on_capture: Callable[[], None] | None = None,
    ):
        self.body = body
        self.device = device
        self.enabled = enabled and device.type == "cuda" and not GraphedLoop.broken
        self.warmup = max(0, warmup)
        self.on_capture = on_capture
        self.calls = 0
        self.graph: torch.cuda.CUDAGraph | None = None

    def __call__(self) -> T | None:
        self.calls += 1
        if not self.enabled:
            return self.body()
        if self.graph is not None:
            self.graph.replay()
            return None
        if self.calls <= self.warmup:
            return self._on_side_stream()
        return self._capture()

    def _on_side_stream(self) -> T:
        main = torch.cuda.current_stream(self.device)
        side = torch.cuda.Stream(self.device)
        side.wait_stream(main)
        with torch.cuda.stream(side):
            out = self.body()
        main.wait_stream(side)
        return out

    def _capture(self) -> T | None:
        if self.on_capture is not None:
            self.on_capture()
        graph = torch.cuda.CUDAGraph()
        index = torch.device(self.device).index
        index = torch.cuda.current_device() if index is None else index
        if index not in GraphedLoop._pools:
            GraphedLoop._capture_streams[index] = torch.cuda.Stream(index)
            GraphedLoop._pools[index] = torch.cuda.graph_pool_handle()
        try:
            with torch.cuda.stream(GraphedLoop._capture_streams[index]):
                graph.capture_begin(GraphedLoop._pools[index])
                try:
                    self.body()
                finally:
                    graph.capture_end()
        except RuntimeError as why:
            logger.warning("CUDA graph capture failed, running eagerly from now on: %s", why)
            GraphedLoop.broken = True
            self.enabled = False
            return self.body()  # this call's iteration, which the failed capture did not run
        self.graph = GraphedLoop._newest[index] = graph
        graph.replay()  # a capture runs nothing: this is the call's iteration
        return None


def capturable(optimizer: torch.optim.Optimizer) -> None:
    """Lets the optimizer's step be captured (torch refuses otherwise; for a fused Adam,
    whose step counts are already on the device, the flag changes nothing else)."""
    for group in optimizer.param_groups:
        group["capturable"] = True
