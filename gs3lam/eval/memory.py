"""Peak memory of this process: CPU resident set and, on CUDA, the caching allocator's peak."""

from __future__ import annotations

import sys

import torch


def peak_rss_mib() -> float:
    """Largest resident set size of this process so far, MiB (nan where not measurable)."""
    try:
        import resource
    except ImportError:  # Windows
        return float("nan")
    peak = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
    # Linux reports KiB, macOS bytes.
    return peak / 2**20 if sys.platform == "darwin" else peak / 2**10


def cuda_max_allocated_mib(device: torch.device) -> float:
    """torch.cuda.max_memory_allocated on device, MiB; nan off CUDA."""
    if device.type != "cuda":
        return float("nan")
    return torch.cuda.max_memory_allocated(device) / 2**20
