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


def backends() -> list[str]:
    """Backends the native module was built with, e.g. ``['cpu']`` or ``['cpu', 'cuda']``."""
    return list(native().backends())
