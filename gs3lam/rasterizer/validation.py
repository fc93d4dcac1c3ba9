"""Argument checks shared by the native rasterizer and the reference renderer.

Every problem is a ValueError that names the argument, raised before any
native code runs, so bad input can never crash the interpreter.

Non-finite geometry (means, quats, scales) is not an error: the native projection
culls such a Gaussian (radius 0, zero gradients), as it does one behind the camera,
so a single diverged Gaussian does not stop a long optimisation. Non-finite
appearance (opacities, colors, features, background) cannot be culled without
changing the image, so it is a ValueError (here for CPU tensors; for CUDA ones checking
here would make every call wait for the GPU, so the device checks them and reports
with the intersection count). On CPU, a call whose buffers would not
fit in the memory available is a ValueError too, before anything is allocated
(Linux may otherwise grant the memory and kill the process when it is touched).
"""

from __future__ import annotations

import math
import operator
import os
from collections.abc import Sequence
from dataclasses import dataclass

import torch


def check_tensor(
    name: str,
    value: object,
    shape: Sequence[int | None],
    *,
    device: torch.device | None = None,
    dtypes: Sequence[torch.dtype] = (torch.float32,),
) -> torch.Tensor:
    """``shape`` entries of None accept any size; returns the tensor. Written for speed
    (every rasterize call checks nine tensors): plain loops, no generator."""
    if not isinstance(value, torch.Tensor):
        raise ValueError(f"{name} must be a torch.Tensor, got {type(value).__name__}")
    got = value.shape
    fits = len(got) == len(shape)
    if fits:
        for d, s in zip(got, shape):
            if s is not None and d != s:
                fits = False
    if not fits:
        want = "[" + ", ".join("*" if s is None else str(s) for s in shape) + "]"
        raise ValueError(f"{name} must have shape {want}, got {list(got)}")
    if value.dtype not in dtypes:
        names = " or ".join(str(d).replace("torch.", "") for d in dtypes)
        raise ValueError(f"{name} must be {names}, got {str(value.dtype).replace('torch.', '')}")
    if device is not None and value.device != device:
        raise ValueError(f"{name} is on {value.device} but means is on {device}: use one device")
    return value


def _as_int(name: str, v: object, expected: str = "an int") -> int:
    """v as an int (ints, numpy integers, 0-d integer tensors; not bools), else a
    ValueError naming the argument."""
    try:
        if isinstance(v, bool):
            raise TypeError
        return operator.index(v)
    except TypeError:
        raise ValueError(f"{name} must be {expected}, got {type(v).__name__}") from None


def check_image_size(width: object, height: object) -> tuple[int, int]:
    sizes = []
    for name, v in (("width", width), ("height", height)):
        size = _as_int(name, v)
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
    """Value checks of the camera; reads the (small) tensors on the host, as Python floats
    (a tenth of the time of the same checks as tensor ops, once per rasterize call)."""
    vm = viewmat.detach().to("cpu", torch.float64).tolist()
    if not all(math.isfinite(v) for row in vm for v in row):
        raise ValueError("viewmat has non-finite entries")
    if vm[3] != [0.0, 0.0, 0.0, 1.0]:
        raise ValueError(f"viewmat's last row must be [0, 0, 0, 1], got {vm[3]}")
    k = K.detach().to("cpu", torch.float64).tolist()
    if not all(math.isfinite(v) for row in k for v in row):
        raise ValueError("K has non-finite entries")
    if not (k[0][0] > 0 and k[1][1] > 0):
        raise ValueError(f"K's focal lengths must be positive, got fx={k[0][0]}, fy={k[1][1]}")
    if not (k[0][1] == 0 and k[2] == [0.0, 0.0, 1.0]):
        raise ValueError("K must be a pinhole matrix [[fx, 0, cx], [0, fy, cy], [0, 0, 1]]")


def check_finite(named: dict[str, torch.Tensor]) -> None:
    """ValueError naming the first tensor with a NaN or infinite entry (one host sync)."""
    names = [k for k, v in named.items() if v.numel() > 0]
    if not names:
        return
    # min and max in one pass propagate NaN and show +-inf; ~10x faster than isfinite().all()
    extremes = torch.stack([torch.stack(torch.aminmax(named[k].detach())) for k in names])
    flags = torch.isfinite(extremes).all(dim=1).tolist()
    for name, ok in zip(names, flags):
        if not ok:
            bad = int((~torch.isfinite(named[name].detach())).sum())
            raise ValueError(f"{name} has {bad} non-finite (NaN or infinite) entries")


# Bytes a call allocates besides its inputs (stages.py): per Gaussian for the projection,
# binning and both backward passes, per pixel for the blended outputs and their gradients;
# plus 4 per feature channel in each, and each Gaussian's packed blend record (CPU). Tile
# intersections come on top (known after projection).
BYTES_PER_GAUSSIAN = 124
BYTES_PER_PIXEL = 56
# Below this estimate the check is skipped: reading the free memory costs a file read.
MEMORY_CHECK_FROM_BYTES = 256 * 2**20


def available_cpu_memory() -> int | None:
    """Bytes the process may still allocate: MemAvailable, capped by RLIMIT_AS; None if unknown."""
    avail = None
    try:
        with open("/proc/meminfo", encoding="ascii") as f:
            for line in f:
                if line.startswith("MemAvailable:"):
                    avail = int(line.split()[1]) * 1024
                    break
    except OSError:
        try:
            avail = os.sysconf("SC_AVPHYS_PAGES") * os.sysconf("SC_PAGE_SIZE")
        except (ValueError, OSError, AttributeError):
            pass
    try:
        import resource

        limit = resource.getrlimit(resource.RLIMIT_AS)[0]
        if limit != resource.RLIM_INFINITY:
            with open("/proc/self/statm", encoding="ascii") as f:
                used = int(f.read().split()[0]) * os.sysconf("SC_PAGE_SIZE")
            room = max(0, limit - used)
            avail = room if avail is None else min(avail, room)
    except (ImportError, OSError, ValueError):
        pass
    return avail


def packed_record_bytes(channels: int) -> int:
    """Bytes of a Gaussian's blend record (csrc/cpu/tile_walk.h PackedGaussians): 8 geometry
    floats, then colour, depth and the features, padded to whole 64-byte cache lines."""
    return 64 * -(-(8 + 4 + channels) * 4 // 64)


def check_memory(n: int, channels: int, width: int, height: int, device: torch.device) -> None:
    """ValueError when a CPU call's buffers cannot fit in the memory available.

    CUDA needs no such check: its allocator never over-commits, so a call that does not
    fit raises torch.OutOfMemoryError.
    """
    if device.type != "cpu":
        return
    need = n * (BYTES_PER_GAUSSIAN + 8 * channels + packed_record_bytes(channels)) + (
        width * height * (BYTES_PER_PIXEL + 8 * channels)
    )
    if need < MEMORY_CHECK_FROM_BYTES:
        return
    avail = available_cpu_memory()
    if avail is not None and need > avail:
        raise ValueError(
            f"means has {n} Gaussians and the image is {width}x{height} with {channels} feature "
            f"channels: rendering needs about {need / 2**30:.2f} GiB but only "
            f"{avail / 2**30:.2f} GiB of memory is available; render fewer Gaussians, "
            "fewer features or a smaller image"
        )


@dataclass  # not frozen: a frozen one is several times slower to build
class RasterInputs:
    """The checked tensors of a rasterize() call (features [N, C] and background [3] filled in)."""

    means: torch.Tensor
    quats: torch.Tensor
    scales: torch.Tensor
    opacities: torch.Tensor  # [N]
    colors: torch.Tensor
    features: torch.Tensor
    background: torch.Tensor
    viewmat: torch.Tensor
    K: torch.Tensor
    width: int
    height: int
    near: float
    far: float


def check_capacity(max_intersections: object) -> int | None:
    """max_intersections of rasterize(): None or an int >= 0 (not a bool)."""
    if max_intersections is None:
        return None
    if isinstance(max_intersections, torch.Tensor) and max_intersections.device.type != "cpu":
        raise ValueError(
            "max_intersections must be a host int, not a tensor on "
            f"{max_intersections.device}: reading it would make the call wait for the GPU"
        )
    value = _as_int("max_intersections", max_intersections, "None or an int")
    if value < 0:
        raise ValueError(f"max_intersections must be >= 0, got {value}")
    return value


_BLACK: dict[tuple[torch.device, torch.dtype], torch.Tensor] = {}


def _black(like: torch.Tensor) -> torch.Tensor:
    """The background of calls given none, made once per device and dtype (nothing writes
    it), so that such a call launches no fill. Not kept when made during a CUDA graph
    capture, where the fill is only recorded."""
    key = (like.device, like.dtype)
    black = _BLACK.get(key)
    if black is None:
        black = like.new_zeros(3)
        if not (like.is_cuda and torch.cuda.is_current_stream_capturing()):
            _BLACK[key] = black
    return black


def check_inputs(
    means, quats, scales, opacities, colors, viewmat, K, width, height, features, background,
    near, far, means_dtypes: Sequence[torch.dtype] = (torch.float32,), check_values: bool = True,
) -> RasterInputs:  # fmt: skip
    """Checks every argument of rasterize(); all tensors must share means' device and dtype.

    check_values: also that opacities, colors, features and background are finite (on the
    CPU; on CUDA a host read per call). The native stages check them on the way instead.
    """
    means = check_tensor("means", means, (None, 3), dtypes=means_dtypes)
    n = means.shape[0]
    kw = {"device": check_device("means", means), "dtypes": (means.dtype,)}
    quats = check_tensor("quats", quats, (n, 4), **kw)
    scales = check_tensor("scales", scales, (n, None), **kw)
    if scales.shape[1] not in (1, 3):
        raise ValueError(f"scales must have shape [{n}, 3] or [{n}, 1], got {list(scales.shape)}")
    if isinstance(opacities, torch.Tensor) and opacities.dim() == 2:
        opacities = check_tensor("opacities", opacities, (n, 1), **kw).squeeze(1)
    opacities = check_tensor("opacities", opacities, (n,), **kw)
    colors = check_tensor("colors", colors, (n, 3), **kw)
    features = check_tensor("features", means.new_zeros(n, 0) if features is None else features,
                            (n, None), **kw)  # fmt: skip
    background = check_tensor("background", _black(means) if background is None
                              else background, (3,), **kw)  # fmt: skip
    viewmat = check_tensor("viewmat", viewmat, (4, 4), **kw)
    K = check_tensor("K", K, (3, 3), **kw)
    width, height = check_image_size(width, height)
    near, far = check_clip_planes(near, far)
    if check_values and means.device.type == "cpu":
        check_finite({"opacities": opacities, "colors": colors, "features": features,
                      "background": background})  # fmt: skip
    check_memory(n, features.shape[1], width, height, means.device)
    return RasterInputs(means, quats, scales, opacities, colors, features, background, viewmat, K,
                        width, height, near, far)  # fmt: skip
