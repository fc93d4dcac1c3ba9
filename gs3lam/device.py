"""Which device gs3lam computes on: CUDA only where this build can render on the GPU.

What a user gets on a machine whose GPU this build cannot use (built without its CUDA
backend, or for other GPU architectures):

- ``gs3lam.rasterize`` with CUDA tensors: one RuntimeError saying why and how to rebuild
  (the library never moves a caller's tensors to another device behind their back);
- ``run.device=auto`` (``gs3lam-run --device auto``, the default): the run falls back to
  the CPU with one warning;
- ``run.device=cuda``: the run stops before any work with that same reason.
"""

from __future__ import annotations

import logging

import torch

from gs3lam.rasterizer import _native

logger = logging.getLogger(__name__)
_warned: set[str] = set()


def cuda_problem(index: int = 0) -> str | None:
    """None when gs3lam can render on CUDA device `index`, else a sentence saying why not."""
    if not torch.cuda.is_available():
        return "torch sees no CUDA device (no NVIDIA GPU or driver, or a CPU-only torch)"
    if index >= torch.cuda.device_count():
        return f"there is no CUDA device {index} (torch sees {torch.cuda.device_count()})"
    try:
        _native.check_cuda_device(index)
    except (RuntimeError, ImportError) as exc:
        return str(exc)
    return None


def resolve_device(name: str) -> torch.device:
    """'auto', 'cpu', 'cuda' or 'cuda:N' -> the device to run on (see the module docstring)."""
    if name == "auto":
        if not torch.cuda.is_available():
            return torch.device("cpu")  # no GPU at all: nothing to warn about
        problem = cuda_problem(0)
        if problem is None:
            return torch.device("cuda", 0)
        if problem not in _warned:  # one warning per process, however many runs
            _warned.add(problem)
            logger.warning("a CUDA GPU is present but gs3lam cannot render on it, so this run "
                           "uses the CPU (much slower): %s", problem)  # fmt: skip
        return torch.device("cpu")
    device = torch.device(name)
    if device.type == "cuda":
        problem = cuda_problem(device.index or 0)
        if problem is not None:
            raise ValueError(f"run.device is {name!r} but {problem}")
    return device
