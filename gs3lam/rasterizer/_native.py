"""Loads the compiled module ``gs3lam._C`` on first use, with an actionable error."""

from __future__ import annotations

import functools
from types import ModuleType


@functools.cache
def native() -> ModuleType:
    try:
        from gs3lam import _C
    except ImportError as exc:
        raise ImportError(
            "gs3lam's native rasterizer (gs3lam._C) is not built or failed to load "
            f"({exc}). Install the package with `pip install .` from the source tree (a C++17 "
            "compiler and CMake are needed), or use gs3lam.rasterizer.reference for the "
            "pure-PyTorch renderer."
        ) from exc
    return _C


@functools.cache
def _raw_stream_getter():
    import torch

    return getattr(torch._C, "_cuda_getCurrentRawStream", None)


def cuda_stream(device) -> int:
    """torch's current stream on a CUDA device, as the handle the native launches take.

    The private one-call form, which torch's own generated code uses, skips building a
    torch.cuda.Stream object at every launch; the public form where a torch lacks it.
    """
    raw = _raw_stream_getter()
    if raw is not None:
        return raw(device.index)
    import torch

    return torch.cuda.current_stream(device).cuda_stream


def backends() -> list[str]:
    """Backends the native module was built with, e.g. ``['cpu']`` or ``['cpu', 'cuda']``."""
    return list(native().backends())


def _arch_list(spec: str) -> tuple[set[int], set[int]]:
    """CMake CUDA_ARCHITECTURES ('75-real,90') -> (SASS archs, PTX archs)."""
    sass, ptx = set(), set()
    for item in filter(None, spec.replace(";", ",").split(",")):
        number, _, kind = item.partition("-")
        arch = int(number)
        if kind in ("", "real"):
            sass.add(arch)
        if kind in ("", "virtual"):
            ptx.add(arch)
    return sass, ptx


@functools.cache
def check_cuda_device(index: int) -> None:
    """Raises an actionable RuntimeError when this build cannot run on CUDA device `index`."""
    import torch

    if "cuda" not in backends():
        raise RuntimeError(
            "gs3lam was built without its CUDA backend (no nvcc at install time), so it cannot "
            "render CUDA tensors. Reinstall from source with the CUDA toolkit on PATH "
            "(GS3LAM_ENABLE_CUDA=ON pip install .), or pass CPU tensors."
        )
    major, minor = torch.cuda.get_device_capability(index)
    arch = 10 * major + minor
    sass, ptx = _arch_list(native().cuda_architectures())
    if arch in sass or any(arch >= p for p in ptx):
        return
    name = torch.cuda.get_device_name(index)
    raise RuntimeError(
        f"gs3lam's CUDA kernels were built for compute capabilities {sorted(sass | ptx)} but "
        f"{name} is sm_{arch}. Reinstall from source on this machine so nvcc targets it, e.g. "
        f'GS3LAM_CUDA_ARCHITECTURES="{arch}" pip install --force-reinstall --no-deps .'
    )
