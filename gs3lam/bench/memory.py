"""Peak memory of a block of work, on CUDA exactly and on the CPU approximately.

CUDA: ``torch.cuda.max_memory_allocated`` after resetting the peak counter, i.e. the most
bytes the caching allocator had handed out at once (tensors, not the allocator's reserve).

CPU: there is no allocator counter to reset, so a background thread samples the process's
resident set size (``/proc/self/statm``) every millisecond while the block runs and reports
the highest sample minus the RSS just before it. Native code and torch ops release the GIL,
so the sampler keeps running during them; a spike shorter than a millisecond can be missed,
and memory the allocator keeps from earlier work is not counted again. Linux only (``None``
elsewhere).
"""

from __future__ import annotations

import contextlib
import os
import threading
from collections.abc import Iterator
from dataclasses import dataclass

import torch

CPU_SAMPLE_INTERVAL_S = 1e-3

CUDA_METHOD = "torch.cuda.max_memory_allocated (peak bytes of live tensors)"
CPU_METHOD = "peak resident set size sampled every 1 ms, minus the RSS before (approximate)"


@dataclass
class PeakMemory:
    """Filled in when the `measure_peak_memory` block ends; None where not measurable."""

    bytes: int | None = None


def memory_method(device: torch.device) -> str:
    if device.type == "cuda":
        return CUDA_METHOD
    return CPU_METHOD if _rss_bytes() is not None else "not measured (no /proc/self/statm)"


@contextlib.contextmanager
def measure_peak_memory(device: torch.device) -> Iterator[PeakMemory]:
    """``with measure_peak_memory(dev) as peak: work()`` then ``peak.bytes``."""
    result = PeakMemory()
    if device.type == "cuda":
        torch.cuda.synchronize(device)
        torch.cuda.reset_peak_memory_stats(device)
        yield result
        torch.cuda.synchronize(device)
        result.bytes = int(torch.cuda.max_memory_allocated(device))
        return
    baseline = _rss_bytes()
    if baseline is None:
        yield result
        return
    sampler = _RssSampler(baseline)
    sampler.start()
    try:
        yield result
    finally:
        sampler.stop()
    result.bytes = max(0, sampler.peak - baseline)


class _RssSampler(threading.Thread):
    def __init__(self, baseline: int):
        super().__init__(daemon=True)
        self.peak = baseline
        self._stop_event = threading.Event()

    def run(self) -> None:
        while not self._stop_event.wait(CPU_SAMPLE_INTERVAL_S):
            self._sample()

    def stop(self) -> None:
        self._sample()  # the state at the very end counts too
        self._stop_event.set()
        self.join()

    def _sample(self) -> None:
        rss = _rss_bytes()
        if rss is not None and rss > self.peak:
            self.peak = rss


_PAGE_SIZE = os.sysconf("SC_PAGE_SIZE") if hasattr(os, "sysconf") else 4096


def _rss_bytes() -> int | None:
    try:
        with open("/proc/self/statm", encoding="ascii") as statm:
            return int(statm.read().split()[1]) * _PAGE_SIZE
    except (OSError, ValueError, IndexError):
        return None
