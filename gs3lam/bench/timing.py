"""Timing helpers for the rasterizer benchmarks.

Each iteration is timed on its own, with the device synchronised before and after, so that
the numbers are per-call latencies (what a SLAM loop waits for), not throughput of a queue
of asynchronous launches.
"""

import logging
import time
from dataclasses import dataclass
from typing import Any, Callable, Optional, Union

import torch

from gs3lam.bench.boxroom import BoxRoomScene
from gs3lam.bench.memory import measure_peak_memory

logger = logging.getLogger(__name__)

DeviceLike = Union[str, torch.device]

# Every float input the rasterizer differentiates, the camera pose included.
DIFFERENTIABLE_INPUTS = ("means", "quats", "scales", "opacities", "colors", "features", "viewmat")
RENDERED_OUTPUTS = ("color", "features", "depth", "alpha")


@dataclass(frozen=True)
class TimingStats:
    """Per-call wall time over the timed iterations, in milliseconds."""

    median_ms: float
    p10_ms: float
    p90_ms: float
    iters: int

    def as_dict(self) -> dict[str, float]:
        return {
            "median_ms": self.median_ms,
            "p10_ms": self.p10_ms,
            "p90_ms": self.p90_ms,
            "iters": self.iters,
        }


@dataclass(frozen=True)
class RasterizeTiming:
    """Forward-only and forward+backward timings of one scene, with peak memory (see
    `gs3lam.bench.memory` for how it is measured on each device; it is the first warm-up
    call's, and None without warm-up or where it cannot be measured)."""

    forward: TimingStats
    forward_backward: TimingStats
    peak_memory_forward_bytes: Optional[int]
    peak_memory_forward_backward_bytes: Optional[int]

    def as_dict(self) -> dict[str, Any]:
        return {
            "forward": self.forward.as_dict(),
            "forward_backward": self.forward_backward.as_dict(),
            "peak_memory_forward_bytes": self.peak_memory_forward_bytes,
            "peak_memory_forward_backward_bytes": self.peak_memory_forward_backward_bytes,
        }


def median_ms(fn: Callable[[], Any], warmup: int, iters: int, device: DeviceLike) -> TimingStats:
    """Call `fn` `warmup` times untimed, then time `iters` calls one by one.

    On CUDA each call is bracketed by CUDA events on the current stream and the device is
    synchronised around it; on CPU `time.perf_counter` is used.
    """
    if isinstance(warmup, bool) or not isinstance(warmup, int) or warmup < 0:
        raise ValueError(f"warmup must be an int >= 0, got {warmup!r}")
    if isinstance(iters, bool) or not isinstance(iters, int) or iters < 1:
        raise ValueError(f"iters must be an int >= 1, got {iters!r}")
    device = torch.device(device)
    for _ in range(warmup):
        fn()
    return stats_of(time_calls(fn, iters, device))


def time_calls(fn: Callable[[], Any], iters: int, device: DeviceLike) -> list[float]:
    """`iters` calls of `fn`, each timed on its own (ms): CUDA events or the host clock."""
    device = torch.device(device)
    if device.type == "cuda":
        return _time_cuda(fn, iters, device)
    return _time_host(fn, iters)


def stats_of(times_ms: list[float]) -> TimingStats:
    """Median and 10th/90th percentiles of a non-empty list of times in ms."""
    if not times_ms:
        raise ValueError("no times to summarise")
    ordered = sorted(times_ms)
    return TimingStats(
        median_ms=_quantile(ordered, 0.5),
        p10_ms=_quantile(ordered, 0.1),
        p90_ms=_quantile(ordered, 0.9),
        iters=len(ordered),
    )


def time_rasterize(
    scene: BoxRoomScene,
    device: DeviceLike,
    warmup: int,
    iters: int,
    rasterize_fn: Callable[..., Any],
) -> RasterizeTiming:
    """Time `rasterize_fn(**scene.as_kwargs())` forward alone and forward+backward.

    Forward runs under `torch.no_grad()` (pure rendering, as when measuring FPS).
    Forward+backward makes every differentiable input a leaf that requires grad, renders,
    takes loss = sum over colour, features, depth and alpha of `output.abs().mean()` (an L1
    against zero; the mean keeps every output's weight independent of resolution) and calls
    `loss.backward()`. `rasterize_fn` must return an object with those attributes, as
    `gs3lam.rasterize` does.
    """
    device = torch.device(device)
    logger.debug(
        "timing %d Gaussians at %dx%d on %s", scene.num_gaussians, scene.width, scene.height, device
    )
    inputs = scene.to(device=device).as_kwargs()

    def forward() -> None:
        with torch.no_grad():
            rasterize_fn(**inputs)

    forward_backward = forward_backward_call(rasterize_fn, inputs)
    forward_stats, forward_peak = _timed_with_peak_memory(forward, warmup, iters, device)
    backward_stats, backward_peak = _timed_with_peak_memory(forward_backward, warmup, iters, device)
    return RasterizeTiming(
        forward=forward_stats,
        forward_backward=backward_stats,
        peak_memory_forward_bytes=forward_peak,
        peak_memory_forward_backward_bytes=backward_peak,
    )


def forward_backward_call(
    rasterize_fn: Callable[..., Any], inputs: dict[str, Any]
) -> Callable[..., None]:
    """The timed forward+backward: every differentiable input a leaf that requires grad
    (its gradient reset before each call), loss = l1_of_outputs, then backward. Keyword
    arguments of a call (e.g. max_intersections) go to rasterize_fn."""
    leaves = {
        name: inputs[name].detach().clone().requires_grad_(True) for name in DIFFERENTIABLE_INPUTS
    }
    grad_inputs = {**inputs, **leaves}

    def forward_backward(**extra: Any) -> None:
        for leaf in leaves.values():
            leaf.grad = None
        l1_of_outputs(rasterize_fn(**grad_inputs, **extra)).backward()

    return forward_backward


def l1_of_outputs(output: Any) -> torch.Tensor:
    """The benchmarks' loss: sum over colour, features, depth and alpha of mean |output|."""
    terms = []
    for name in RENDERED_OUTPUTS:
        rendered = getattr(output, name, None)
        if rendered is not None and rendered.numel() > 0:  # features may have C = 0
            terms.append(rendered.abs().mean())
    if not terms:
        raise ValueError("rasterize_fn returned none of " + ", ".join(RENDERED_OUTPUTS))
    return torch.stack(terms).sum()


def _timed_with_peak_memory(
    fn: Callable[[], Any], warmup: int, iters: int, device: torch.device
) -> tuple[TimingStats, Optional[int]]:
    """Peak memory of the first warm-up call (None without warm-up), then the timing.

    The timed calls run without the memory sampler: on the CPU it is a thread that wakes
    every millisecond, and on a 2-core machine it preempted OpenMP workers mid-region,
    slowing and spreading the calls it was meant only to watch.
    """
    if warmup == 0:
        return median_ms(fn, 0, iters, device), None
    with measure_peak_memory(device) as peak:
        fn()
    return median_ms(fn, warmup - 1, iters, device), peak.bytes


def _time_cuda(fn: Callable[[], Any], iters: int, device: torch.device) -> list[float]:
    times = []
    with torch.cuda.device(device):
        for _ in range(iters):
            start = torch.cuda.Event(enable_timing=True)
            end = torch.cuda.Event(enable_timing=True)
            torch.cuda.synchronize(device)
            start.record()
            fn()
            end.record()
            end.synchronize()
            times.append(float(start.elapsed_time(end)))
    return times


def _time_host(fn: Callable[[], Any], iters: int) -> list[float]:
    times = []
    for _ in range(iters):
        start = time.perf_counter()
        fn()
        times.append((time.perf_counter() - start) * 1e3)
    return times


def _quantile(sorted_values: list[float], q: float) -> float:
    """Linear interpolation between closest ranks (numpy's default)."""
    position = q * (len(sorted_values) - 1)
    lower = int(position)
    upper = min(lower + 1, len(sorted_values) - 1)
    weight = position - lower
    return sorted_values[lower] * (1.0 - weight) + sorted_values[upper] * weight
