"""Python wrappers of the native rasterizer stages.

Each wrapper allocates its outputs with torch (so the caching allocator is used
and the native module never needs torch) and calls the ``gs3lam._C`` function
of the tensors' device with their data pointers. Inputs must already be
validated, contiguous float32 tensors on one device (see ``api.py``).
"""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass, replace

import torch

from gs3lam.rasterizer._native import cuda_stream, native


@dataclass(frozen=True)
class Camera:
    viewmat: torch.Tensor  # [4, 4] world-to-camera
    K: torch.Tensor  # [3, 3]
    width: int
    height: int
    near: float
    far: float


@dataclass(frozen=True)
class Projection:
    means2d: torch.Tensor  # [N, 2] pixels
    conics: torch.Tensor  # [N, 3] inverse 2D covariance (a, b, c)
    depths: torch.Tensor  # [N] camera z
    radii: torch.Tensor  # [N] int32, 0 = culled
    tiles_touched: torch.Tensor  # [N] int64, tiles the footprint touches (core/bin.h)
    opacities: torch.Tensor  # [N] the input opacities the footprints were cut with
    # CUDA only: [2] int64, the projection's report (csrc/cuda/stages.h
    # ProjectionReport): the INPUT_STATUS_ERRORS bits in the low word of [0], the
    # intersection count in [1]; read by binning in one transfer (or left on the device).
    report: torch.Tensor | None = None
    # CUDA only: uint8, the depth sort's scratch (see _presort_scratch), its input
    # keys and ids and tile emission's footprint records written by the projection.
    presort: torch.Tensor | None = None
    # CPU only: [N, 2] int64, each Gaussian's touched tiles (core/bin.h TileSet), so
    # binning need not walk the footprints again.
    tile_sets: torch.Tensor | None = None


@dataclass(frozen=True)
class TileBins:
    sorted_ids: torch.Tensor  # [n_isect] int32, front to back within each tile
    tile_starts: torch.Tensor  # [n_tiles + 1] int64
    # The (tile, Gaussian) pairs of the call, and its InputStatus bits (0: the errors of a
    # call without a capacity are raised): ints, except for a call given a capacity, 0-dim
    # tensors on its device (CUDA did not wait for them).
    intersections: int | torch.Tensor
    status: int | torch.Tensor
    # CPU only: the blend's packed records, when binning packed them (see bin_gaussians).
    packed: torch.Tensor | None = None
    # CUDA only: [n_tiles] int32, the tiles longest list first, the order the backward
    # blend takes them in (so that it does not end on a long tile started last); a
    # view of blend_plan.
    tile_order: torch.Tensor | None = None
    # CUDA only: int32, the forward blend's work (csrc/cuda/blend_plan.cuh): a block per
    # tile, or per segment of the longest lists. Its counters serve one blend at a time:
    # do not blend the same bins on two streams at once.
    blend_plan: torch.Tensor | None = None
    # CUDA only: [n_isect] int32 (uint32 bits), each entry's sort key: its tile and which
    # warps of the tile it can reach (csrc/cuda/warp_layout.cuh), read by the blend.
    entry_keys: torch.Tensor | None = None


@dataclass(frozen=True)
class Blended:
    color: torch.Tensor  # [H, W, 3]
    features: torch.Tensor  # [H, W, C]
    depth: torch.Tensor  # [H, W]
    transmittance: torch.Tensor  # [H, W] final T
    n_contrib: torch.Tensor  # [H, W] int32
    alpha: torch.Tensor  # [H, W, 1] 1 - T, written by the blend (no extra op)
    # CPU only: the Gaussians' packed records (csrc/cpu/tile_walk.h), which the
    # backward pass reads again instead of packing them a second time.
    packed: torch.Tensor | None = None


def _ptr(t: torch.Tensor | None) -> int:
    return 0 if t is None or t.numel() == 0 else t.data_ptr()


def _aligned(nbytes: int) -> int:
    return -(-nbytes // 256) * 256


def _rows(t: torch.Tensor) -> list[int]:
    """Data pointers of the rows of a contiguous 2-D tensor (cheaper than indexing)."""
    if t.numel() == 0:
        return [0] * t.shape[0]
    p, step = t.data_ptr(), t.stride(0) * t.element_size()
    return [p + step * i for i in range(t.shape[0])]


def _threads() -> int:
    return max(1, torch.get_num_threads())


def _launch(stage: str, like: torch.Tensor, *args: object) -> object:
    """Calls ``<stage>_cuda(device, stream, *args)`` or ``<stage>_cpu(*args, threads)``."""
    if like.device.type == "cuda":
        fn = getattr(native(), stage + "_cuda")
        return fn(like.device.index, cuda_stream(like.device), *args)
    return getattr(native(), stage + "_cpu")(*args, _threads())


def project(
    means: torch.Tensor,
    quats: torch.Tensor,
    scales: torch.Tensor,
    opacities: torch.Tensor,
    cam: Camera,
    checked: tuple[torch.Tensor, torch.Tensor, torch.Tensor] | None = None,
) -> Projection:
    """checked: (colors, features, background), whose finiteness the CUDA kernel
    checks on the way (the CPU path checks it in Python, where a sync is free)."""
    n = means.shape[0]
    kw = {"device": means.device}
    cuda = means.is_cuda
    out = Projection(
        means2d=torch.empty(n, 2, dtype=torch.float32, **kw),
        conics=torch.empty(n, 3, dtype=torch.float32, **kw),
        depths=torch.empty(n, dtype=torch.float32, **kw),
        radii=torch.empty(n, dtype=torch.int32, **kw),
        tiles_touched=torch.empty(n, dtype=torch.int64, **kw),
        opacities=opacities,
        report=torch.empty(2, dtype=torch.int64, **kw) if cuda else None,
        presort=_presort_scratch(n, means.device) if cuda else None,
        tile_sets=None if cuda else torch.empty(n, 2, dtype=torch.int64),
    )
    if cuda:
        colors, features, background = checked if checked is not None else (None, None, None)
        n_features = 0 if features is None else features.shape[1]
        appearance = (_ptr(colors), _ptr(features), n_features, _ptr(background))
    else:
        appearance = ()
    args = (
        n, _ptr(means), _ptr(quats), _ptr(scales), scales.shape[1] == 1, _ptr(opacities),
        *appearance, _ptr(cam.viewmat), _ptr(cam.K), cam.width, cam.height, cam.near, cam.far,
        _ptr(out.means2d), _ptr(out.conics), _ptr(out.depths), _ptr(out.radii),
        _ptr(out.tiles_touched),
    )  # fmt: skip
    if cuda:
        keys, _, ids, _, _, footprints, *_ = _presort_parts(out.presort, n)
        args = (*args, keys, ids, footprints, _ptr(out.report))
    else:
        args = (*args, _ptr(out.tile_sets))
    _launch("project_forward", means, *args)
    return out


def _presort_layout(n: int) -> tuple[int, int, int]:
    """Byte offsets in the depth sort's scratch of the prefix sums, of the footprint records
    (32 bytes each, csrc/cuda/stages.h FootprintRecord) and of CUB's temporary storage.
    Before them: keys (uint32 bits) in and out, ids (iota, then the depth order) in and out,
    N each; every part 256-byte aligned, as CUB wants its storage."""
    offsets_at = _aligned(16 * n)
    footprints_at = _aligned(offsets_at + 8 * n)
    return offsets_at, footprints_at, _aligned(footprints_at + 32 * n)


def _presort_scratch(n: int, device: torch.device) -> torch.Tensor:
    """The depth sort's scratch in one allocation (_presort_layout). The projection writes
    the keys, ids and footprint records in."""
    temp_bytes = max(1, native().presort_temp_bytes_cuda(n))
    return torch.empty(_presort_layout(n)[-1] + temp_bytes, dtype=torch.uint8, device=device)


def _presort_parts(scratch: torch.Tensor, n: int) -> tuple[int, ...]:
    """Pointers into _presort_scratch: keys in, keys out, ids in, depth order, offsets,
    footprint records, CUB's temporary storage, and that storage's size in bytes."""
    base = scratch.data_ptr()
    offsets_at, footprints_at, temp_at = _presort_layout(n)
    return (base, base + 4 * n, base + 8 * n, base + 12 * n, base + offsets_at,
            base + footprints_at, base + temp_at, scratch.numel() - temp_at)  # fmt: skip


# The CUDA forward blend cuts a call's longest tile lists into segments of at most 4 chunks,
# a chunk at least this many entries (and the call's entries / 8192; rounded up to a multiple
# of 256, at most 65536; csrc/cuda/blend_plan.cuh). Tests raise it to switch splitting off.
SPLIT_MIN_CHUNK = 256


@functools.lru_cache(maxsize=64)
def _blend_plan_layout(width: int, height: int) -> tuple[int, int]:
    """int32 words of the CUDA blend plan and where its tile order starts."""
    return native().blend_plan_layout_cuda(width, height)


@functools.lru_cache(maxsize=64)
def _blend_scratch_floats(n_features: int) -> int:
    return native().blend_scratch_floats_cuda(n_features)


def num_tiles(width: int, height: int) -> int:
    t = native().tile_size
    return ((width + t - 1) // t) * ((height + t - 1) // t)


def bin_gaussians(
    proj: Projection,
    cam: Camera,
    appearance: tuple[torch.Tensor, torch.Tensor] | None = None,
    capacity: int | None = None,
) -> TileBins:
    """appearance: (colors, features) of the blend to come. On the CPU, binning then
    packs the blend's records on the threads its depth sort leaves idle, and checks
    them for non-finite values on the way (ValueError).

    capacity: the most intersections the call may have, its buffers sized for them; on
    CUDA the call then does not wait for the count (no host sync) and reports errors in
    ``status`` instead of raising them; a count above the capacity sets OVERFLOW there
    (the CPU, which has the count anyway, bins everything and reports the same)."""
    if proj.means2d.is_cuda:
        return _bin_gaussians_cuda(proj, cam, capacity)
    n_isect = int(proj.tiles_touched.sum())
    kw = {"device": proj.means2d.device}
    overflow = capacity is not None and n_isect > capacity
    bins = TileBins(
        sorted_ids=torch.empty(n_isect, dtype=torch.int32, **kw),
        tile_starts=torch.empty(num_tiles(cam.width, cam.height) + 1, dtype=torch.int64, **kw),
        intersections=n_isect if capacity is None else torch.tensor(n_isect),
        status=0 if capacity is None else torch.tensor(OVERFLOW * overflow, dtype=torch.int32),
    )
    n = proj.means2d.shape[0]
    colors, features = appearance if appearance is not None else (None, None)
    c = 0 if features is None else features.shape[1]
    packed = None
    if appearance is not None:
        packed = torch.empty(native().blend_record_floats_cpu(n, c), dtype=torch.float32)
    status = native().bin_gaussians_cpu(
        n, _ptr(proj.means2d), _ptr(proj.conics), _ptr(proj.opacities),
        _ptr(proj.depths), _ptr(proj.radii), _ptr(proj.tiles_touched), _ptr(proj.tile_sets),
        cam.width, cam.height, n_isect, _ptr(bins.sorted_ids), _ptr(bins.tile_starts),
        _ptr(colors), _ptr(features), c, _ptr(packed), _threads(),
    )  # fmt: skip
    raise_for_input_status(status)
    return replace(bins, packed=packed)


# Bits of the input status (csrc/core/stage_io.h InputStatus) that the CUDA projection
# and the CPU binning and blend report.
INPUT_STATUS_ERRORS = {
    1: "viewmat has non-finite entries or its last row is not [0, 0, 0, 1]",
    2: "K must be a finite pinhole matrix [[fx, 0, cx], [0, fy, cy], [0, 0, 1]] with fx, fy > 0",
    4: "opacities has non-finite (NaN or infinite) entries",
    8: "colors has non-finite (NaN or infinite) entries",
    16: "features has non-finite (NaN or infinite) entries",
    32: "background has non-finite (NaN or infinite) entries",
}
# Not an input error: a call given max_intersections had more (InputStatus in stage_io.h).
OVERFLOW = 64


def raise_for_input_status(status: int) -> None:
    for bit, message in INPUT_STATUS_ERRORS.items():
        if status & bit:
            raise ValueError(message)


def _bin_gaussians_cuda(proj: Projection, cam: Camera, capacity: int | None) -> TileBins:
    """Depth sort, prefix sum, tile entries, tile sort and tile ranges on the GPU.

    The intersection count and the input status, which the projection summed, come
    back in one transfer: the only host sync of a forward call, queued before the
    depth sort so that the buffers below are made while the GPU sorts. With a
    capacity there is no transfer: both stay on the device (the projection's report).
    """
    c, dev = native(), proj.means2d.device
    n = proj.means2d.shape[0]
    stream = cuda_stream(dev)
    keys_in, keys_out, ids_in, depth_order, offsets, footprints, temp, temp_bytes = _presort_parts(
        proj.presort, n
    )
    n_isect, status = c.presort_cuda(
        dev.index, stream, n, _ptr(proj.tiles_touched), -1 if capacity is None else capacity,
        _ptr(proj.report), keys_in, keys_out, ids_in, depth_order, offsets, temp, temp_bytes,
    )  # fmt: skip
    device_count = 0
    if capacity is None:
        raise_for_input_status(status)
        intersections, status = n_isect, 0
    else:
        n_isect, intersections = capacity, proj.report[1]
        status = proj.report.view(torch.int32)[0]  # the low word (little-endian)
        device_count = intersections.data_ptr()
    sort_temp_bytes = c.tile_sort_temp_bytes_cuda(n_isect, cam.width, cam.height)
    # The tile entries: keys (uint32 bits: tile id and the warps the entry reaches) in and
    # out, then ids in and out.
    entries = torch.empty(4, n_isect, dtype=torch.int32, device=dev)
    more_temp = None  # held until the launch: the tile sort's, where the depth sort's is short
    if sort_temp_bytes > temp_bytes:
        more_temp = torch.empty(sort_temp_bytes, dtype=torch.uint8, device=dev)
        temp = more_temp.data_ptr()
    tiles = num_tiles(cam.width, cam.height)
    starts = torch.empty(tiles + 1, dtype=torch.int64, device=dev)
    plan_words, order_at = _blend_plan_layout(cam.width, cam.height)
    plan = torch.empty(plan_words, dtype=torch.int32, device=dev)
    c.bin_gaussians_cuda(
        dev.index, stream, n, footprints, depth_order, offsets, cam.width, cam.height,
        n_isect, device_count, *_rows(entries), temp, sort_temp_bytes,
        _ptr(starts), _ptr(plan), SPLIT_MIN_CHUNK,
    )  # fmt: skip
    return TileBins(sorted_ids=entries[3], tile_starts=starts, intersections=intersections,
                    status=status, tile_order=plan[order_at : order_at + tiles],
                    blend_plan=plan, entry_keys=entries[1])  # fmt: skip


def blend(
    proj: Projection,
    bins: TileBins,
    opacities: torch.Tensor,
    colors: torch.Tensor,
    features: torch.Tensor,
    background: torch.Tensor,
    cam: Camera,
) -> Blended:
    h, w, c = cam.height, cam.width, features.shape[1]
    kw = {"device": colors.device}
    n = colors.shape[0]
    packed = bins.packed
    if not colors.is_cuda and packed is None:
        packed = torch.empty(native().blend_record_floats_cpu(n, c), dtype=torch.float32)
    size = (w, h) if colors.is_cuda else (w, h, n)
    if colors.is_cuda:  # the status of a call given a capacity: NaN outputs unless zero
        status_ptr = _ptr(bins.status) if isinstance(bins.status, torch.Tensor) else 0
        scratch = torch.empty(_blend_scratch_floats(c), dtype=torch.float32, **kw)
        records = (_ptr(bins.entry_keys), _ptr(bins.blend_plan), _ptr(scratch), status_ptr)
    else:
        records = (_ptr(packed), bins.packed is not None)
    out = Blended(
        color=torch.empty(h, w, 3, dtype=torch.float32, **kw),
        features=torch.empty(h, w, c, dtype=torch.float32, **kw),
        depth=torch.empty(h, w, dtype=torch.float32, **kw),
        transmittance=torch.empty(h, w, dtype=torch.float32, **kw),
        n_contrib=torch.empty(h, w, dtype=torch.int32, **kw),
        alpha=torch.empty(h, w, 1, dtype=torch.float32, **kw),
        packed=packed,
    )
    status = _launch(
        "blend_forward", colors,
        *size, _ptr(proj.means2d), _ptr(proj.conics), _ptr(proj.depths), _ptr(proj.radii),
        _ptr(opacities), _ptr(colors), _ptr(features), c, _ptr(background),
        _ptr(bins.sorted_ids), _ptr(bins.tile_starts), *records,
        _ptr(out.color), _ptr(out.features), _ptr(out.depth), _ptr(out.transmittance),
        _ptr(out.n_contrib), _ptr(out.alpha),
    )  # fmt: skip
    if status:  # the CPU checks the background, and the rest when it packs (see bin_gaussians)
        raise_for_input_status(status)
    if not colors.is_cuda and isinstance(bins.status, torch.Tensor) and bins.status:
        # What a CUDA call over its capacity gives.
        for t in (out.color, out.features, out.depth, out.transmittance, out.alpha):
            t.fill_(float("nan"))
        out.n_contrib.zero_()
    return out


@dataclass(frozen=True)
class BlendGrads:
    means2d: torch.Tensor  # [N, 2]
    conics: torch.Tensor  # [N, 3]
    depths: torch.Tensor  # [N]
    opacities: torch.Tensor  # [N]
    colors: torch.Tensor  # [N, 3]
    features: torch.Tensor  # [N, C]
    background: torch.Tensor  # [3]


def _buffers(device: torch.device, *shapes: tuple[int, ...]) -> list[torch.Tensor]:
    """float32 gradient buffers of these shapes, views of one allocation: on CUDA zeroed
    (the kernels accumulate with atomics; one memset instead of one per buffer), on the CPU
    uninitialised (written whole). Geometry and appearance get separate allocations, so
    that the appearance gradients autograd keeps hold no geometry memory."""
    sizes = [math.prod(shape) for shape in shapes]
    alloc = torch.zeros if device.type == "cuda" else torch.empty
    buffer = alloc(sum(sizes), device=device, dtype=torch.float32)
    return [part.view(shape) for part, shape in zip(buffer.split(sizes), shapes)]


def blend_backward(
    proj: Projection,
    bins: TileBins,
    opacities: torch.Tensor,
    colors: torch.Tensor,
    features: torch.Tensor,
    background: torch.Tensor,
    transmittance: torch.Tensor,
    n_contrib: torch.Tensor,
    packed: torch.Tensor | None,
    grad_color: torch.Tensor,
    grad_features: torch.Tensor,
    grad_depth: torch.Tensor,
    grad_alpha: torch.Tensor,
    cam: Camera,
    geometry_only: bool = False,
) -> BlendGrads:
    """transmittance, n_contrib, packed: from blend() of the same inputs.

    geometry_only: only means2d, conics and depths are computed (pose-only backward).
    """
    n, c = colors.shape[0], features.shape[1]
    if not colors.is_cuda and packed is None:
        raise ValueError("the CPU blend backward needs the packed records blend() returned")
    # Outputs a geometry-only backward never writes stay empty (null pointers).
    m, b = (0, 0) if geometry_only else (n, 3)
    geometry = _buffers(colors.device, (n, 2), (n, 3), (n,))
    appearance = _buffers(colors.device, (m,), (m, 3), (m, c), (b,))
    out = BlendGrads(*geometry, *appearance)
    size = (cam.width, cam.height) if colors.is_cuda else (cam.width, cam.height, n)
    records = (_ptr(bins.entry_keys), _ptr(bins.tile_order)) if colors.is_cuda else (_ptr(packed),)
    _launch(
        "blend_backward", colors,
        *size, _ptr(proj.means2d), _ptr(proj.conics), _ptr(proj.depths),
        _ptr(proj.radii), _ptr(opacities), _ptr(colors), _ptr(features), c, _ptr(background),
        _ptr(bins.sorted_ids), _ptr(bins.tile_starts), *records, _ptr(transmittance),
        _ptr(n_contrib), _ptr(grad_color), _ptr(grad_features), _ptr(grad_depth),
        _ptr(grad_alpha), _ptr(out.means2d), _ptr(out.conics), _ptr(out.depths),
        _ptr(out.opacities), _ptr(out.colors), _ptr(out.features), _ptr(out.background),
        geometry_only,
    )  # fmt: skip
    return out


@dataclass(frozen=True)
class ProjectionGrads:
    means: torch.Tensor  # [N, 3]
    quats: torch.Tensor  # [N, 4]
    scales: torch.Tensor  # [N, 3] or [N, 1]
    viewmat: torch.Tensor  # [4, 4]


def project_backward(
    means: torch.Tensor,
    quats: torch.Tensor,
    scales: torch.Tensor,
    cam: Camera,
    proj: Projection,
    grads: BlendGrads,
) -> ProjectionGrads:
    kw = {"device": means.device, "dtype": torch.float32}
    out = ProjectionGrads(
        means=torch.empty_like(means),
        quats=torch.empty_like(quats),
        scales=torch.empty_like(scales),
        # CUDA adds per-block partial sums; the CPU writes it whole.
        viewmat=torch.zeros(4, 4, **kw),
    )
    _launch(
        "project_backward", means,
        means.shape[0], _ptr(means), _ptr(quats), _ptr(scales), scales.shape[1] == 1,
        _ptr(cam.viewmat), _ptr(cam.K), cam.width, cam.height, cam.near, cam.far,
        _ptr(proj.radii), _ptr(grads.means2d), _ptr(grads.conics), _ptr(grads.depths),
        _ptr(out.means), _ptr(out.quats), _ptr(out.scales), _ptr(out.viewmat),
    )  # fmt: skip
    return out
