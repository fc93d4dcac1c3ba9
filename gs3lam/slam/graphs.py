"""A loop body replayed as one CUDA graph: the SLAM loops launch a few hundred small
kernels per iteration, and on a GPU their host cost, not the GPU, sets the pace.

The body must keep its state in tensors it updates in place (a replay re-runs the very
kernels of the capture, on the same memory), make no host read, and have shapes that do
not change between calls: a tracking iteration on a frozen map, rendered with an
intersection capacity (budget.py), is such a body; so is a mapping iteration, whose view is
copied into fixed buffers before each call (a pruning amid the graphed steps sets Gaussians
aside instead of removing them, mapping.py).
"""

from __future__ import annotations

import logging
from collections.abc import Callable
from typing import Generic, TypeVar

import torch

logger = logging.getLogger(__name__)
T = TypeVar("T")


class _CaptureContext:
    """What every capture on one device shares: a capture stream and a warm-up stream, the
    same ones for every loop (a fresh side stream per warm-up would, one time in torch's 32,
    be the capture stream, and eager work there outlives a graph's workspaces), and one
    memory pool, held open by a graph that is never replayed (`keeper`): torch refuses a
    pool to a capture once no graph holds it, and the loops' graphs come and go."""

    def __init__(self, index: int):
        self.capture_stream = torch.cuda.Stream(index)
        self.warmup_stream = torch.cuda.Stream(index)
        self.pool = torch.cuda.graph_pool_handle()
        self.keeper = torch.cuda.CUDAGraph()
        with torch.cuda.stream(self.capture_stream):
            self.keeper.capture_begin(self.pool)
            torch.zeros(1, device=torch.device("cuda", index))  # a graph of one node
            self.keeper.capture_end()


class GraphedLoop(Generic[T]):
    """Calls `body()` eagerly for its first `warmup` calls (on a side stream, as torch
    asks before a capture), then captures one call as a CUDA graph and replays it for
    every call after; returns what an eager call returned (None for a replay).
    `enabled` False, or a device other than CUDA: always eager. on_capture: called just
    before the capture. A capture that fails (an op that cannot be captured) is logged,
    and every loop of the process stays eager from then on; one that runs out of memory
    is tried once more after the allocator has released its cache, then leaves this
    loop eager.

    warmup 0 captures the first call: for a body whose lazily made state (an optimizer's
    moments) an eager call before the loop has made already.

    The SLAM loops capture a graph or two per frame, so a capture must be cheap. Unlike
    `torch.cuda.graph`, this one neither waits for the device nor empties the allocator's
    cache, and every capture on a device draws from one memory pool, which the previous
    captures' freed memory returns to: none needs fresh device memory of its own. That is
    safe because a loop's graph is never replayed after a newer capture (torch's rule for
    shared pools: replays in capture order)."""

    broken = False  # a capture failed: no more tries in this process (each costs a call)
    _contexts: dict[int, _CaptureContext] = {}  # per device index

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

    def _index(self) -> int:
        return self.device.index if self.device.index is not None else torch.cuda.current_device()

    def _context(self) -> _CaptureContext:
        index = self._index()
        if index not in GraphedLoop._contexts:
            GraphedLoop._contexts[index] = _CaptureContext(index)
        return GraphedLoop._contexts[index]

    def _on_side_stream(self) -> T:
        main = torch.cuda.current_stream(self.device)
        side = self._context().warmup_stream
        side.wait_stream(main)
        with torch.cuda.stream(side):
            out = self.body()
        main.wait_stream(side)
        return out

    def _record(self) -> torch.cuda.CUDAGraph:
        """One call of the body captured (nothing runs)."""
        context = self._context()
        graph = torch.cuda.CUDAGraph()
        try:
            with torch.cuda.stream(context.capture_stream):
                graph.capture_begin(context.pool)
                try:
                    self.body()
                finally:
                    graph.capture_end()
        except RuntimeError:
            # A failed capture may leave its pool unusable (still marked as recording, in
            # some torch versions): the next capture starts a new context.
            GraphedLoop._contexts.pop(self._index(), None)
            raise
        return graph

    def _capture(self) -> T | None:
        if self.on_capture is not None:
            self.on_capture()
        try:
            try:
                graph = self._record()
            except torch.cuda.OutOfMemoryError:
                # Mid-capture the allocator cannot hand its cached memory back to the
                # driver (torch.cuda.graph empties the cache first for this): do it now,
                # and try once more.
                torch.cuda.empty_cache()
                graph = self._record()
        except torch.cuda.OutOfMemoryError as why:
            logger.warning("CUDA graph capture ran out of memory, this loop runs eagerly: %s",
                           why)  # fmt: skip
            self.enabled = False
            return self.body()  # this call's iteration, which the failed capture did not run
        except RuntimeError as why:
            logger.warning("CUDA graph capture failed, running eagerly from now on: %s", why)
            GraphedLoop.broken = True
            self.enabled = False
            return self.body()
        self.graph = graph
        graph.replay()  # a capture runs nothing: this is the call's iteration
        return None


def capturable(optimizer: torch.optim.Optimizer) -> None:
    """Lets the optimizer's step be captured (torch refuses otherwise; for a fused Adam,
    whose step counts are already on the device, the flag changes nothing else)."""
    for group in optimizer.param_groups:
        group["capturable"] = True
