"""Argument checks shared by the native rasterizer and the reference renderer.

Every problem is a ValueError that names the argument, raised before any
native code runs, so bad input can never crash the interpreter.
"""

from __future__ import annotations

import math
import operator
from collections.abc import Sequence

import torch


def check_tensor(
    name: str,
    value: object,
    shape: Sequence[int | None],
    *,
    device: torch.device | None = None,
    dtypes: Sequence[torch.dtype] = (torch.float32,),
) -> torch.Tensor:
    """``shape`` entries of None accept any size; returns the tensor."""
    if not isinstance(value, torch.Tensor):
        raise ValueError(f"{name} must be a torch.Tensor, got {type(value).__name__}")
    if value.dim() != len(shape) or any(
        s is not None and d != s for d, s in zip(value.shape, shape)
    ):
        want = "[" + ", ".join("*" if s is None else str(s) for s in shape) + "]"
        raise ValueError(f"{name} must have shape {want}, got {list(value.shape)}")
    if value.dtype not in dtypes:
        names = " or ".join(str(d).replace("torch.", "") for d in dtypes)
        raise ValueError(f"{name} must be {names}, got {str(value.dtype).replace('torch.', '')}")
    if device is not None and value.device != device:
        raise ValueError(f"{name} is on {value.device} but means is on {device}: use one device")
    return value


def check_image_size(width: object, height: object) -> tuple[int, int]:
    sizes = []
    for name, v in (("width", width), ("height", height)):
        try:
            if isinstance(v, bool):
                raise TypeError
            size = operator.index(v)  # int, numpy integers, 0-d integer tensors
        except TypeError:
            raise ValueError(f"{name} must be an int, got {type(v).__name__}") from None
        if size <= 0:
            raise ValueError(f"{name} must be positive, got {size}")
        if size > 1 << 15:
            raise ValueError(f"{name} must be at most {1 << 15} pixels, got {size}")
        sizes.append(size)
    return sizes[0], sizes[1]


def check_device(name: str, t: torch.Tensor) -> torch.device:
    if t.device.type not in ("cpu", "cuda"):
        raise ValueError(f"{name} is on {t.device}: gs3lam renders CPU or CUDA tensors")
    return t.device


def check_clip_planes(near: object, far: object) -> tuple[float, float]:
    try:
        near_f, far_f = float(near), float(far)  # type: ignore[arg-type]
    except (TypeError, ValueError):
        raise ValueError(f"near and far must be numbers, got {near!r} and {far!r}") from None
    if not (math.isfinite(near_f) and near_f > 0.0):
        raise ValueError(f"near must be a finite number > 0, got {near!r}")
    if not far_f > near_f:
        raise ValueError(f"far must be greater than near ({near_f}), got {far!r}")
    return near_f, far_f


def check_camera(viewmat: torch.Tensor, K: torch.Tensor) -> None:
    """Value checks of the camera; reads the (small) tensors on the host."""
    vm = viewmat.detach().to("cpu", torch.float64)
    if not torch.isfinite(vm).all():
        raise ValueError("viewmat has non-finite entries")
    if not torch.equal(vm[3], torch.tensor([0.0, 0.0, 0.0, 1.0], dtype=torch.float64)):
        raise ValueError(f"viewmat's last row must be [0, 0, 0, 1], got {vm[3].tolist()}")
    k = K.detach().to("cpu", torch.float64)
    if not torch.isfinite(k).all():
        raise ValueError("K has non-finite entries")
    if not (k[0, 0] > 0 and k[1, 1] > 0):
        raise ValueError(f"K's focal lengths must be positive, got fx={k[0, 0]}, fy={k[1, 1]}")
    if not (k[0, 1] == 0 and torch.equal(k[2], torch.tensor([0.0, 0.0, 1.0], dtype=torch.float64))):
        raise ValueError("K must be a pinhole matrix [[fx, 0, cx], [0, fy, cy], [0, 0, 1]]")
