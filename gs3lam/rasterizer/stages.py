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
    radii: torch.Tensor  # [N] int32, 0 = culled
    opacities: torch.Tensor  # [N] the input opacities the footprints were cut with
    # None only in what rasterize()'s CUDA forward keeps for its backward, which reads
    # the records instead.
    means2d: torch.Tensor | None = None  # [N, 2] pixels
    conics: torch.Tensor | None = None  # [N, 3] inverse 2D covariance (a, b, c)
    depths: torch.Tensor | None = None  # [N] camera z
    tiles_touched: torch.Tensor | None = None  # [N] int64, tiles the footprint touches (bin.h)
    # CUDA only: [2] int64, the projection's report (csrc/cuda/stages.h
    # ProjectionReport): the INPUT_STATUS_ERRORS bits in the low word of [0], the
    # visible Gaussians in its high word, the intersection count in [1]; read by binning
    # in one transfer (or left on the device).
    report: torch.Tensor | None = None
    # CUDA only: uint8, means2d, conics, depths and tiles_touched, the tile boxes and
    # the binning's scratch (presort_layout).
    presort: torch.Tensor | None = None
    # CUDA only: [N, 8] float32, what the blends (and tile emission, for a footprint of
    # over 64 tiles) read of a Gaussian that touches a tile, in one 32-byte record
    # (csrc/cuda/stages.h FootprintRecord); the rows of the others are not written.
    records: torch.Tensor | None = None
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
    if means.is_cuda:
        outputs = allocate(projection_layout(n), means.device)
        presort = allocate(presort_layout(n), means.device)
        launch_projection(means, quats, scales, opacities, cam, checked, outputs, presort)
        return cuda_projection(outputs, opacities, presort)
    cpu = {"device": means.device}
    out = Projection(
        means2d=torch.empty(n, 2, dtype=torch.float32, **cpu),
        conics=torch.empty(n, 3, dtype=torch.float32, **cpu),
        depths=torch.empty(n, dtype=torch.float32, **cpu),
        radii=torch.empty(n, dtype=torch.int32, **cpu),
        tiles_touched=torch.empty(n, dtype=torch.int64, **cpu),
        opacities=opacities,
        tile_sets=torch.empty(n, 2, dtype=torch.int64, **cpu),
    )
    native().project_forward_cpu(
        n, _ptr(means), _ptr(quats), _ptr(scales), scales.shape[1] == 1, _ptr(opacities),
        _ptr(cam.viewmat), _ptr(cam.K), cam.width, cam.height, cam.near, cam.far,
        _ptr(out.means2d), _ptr(out.conics), _ptr(out.depths), _ptr(out.radii),
        _ptr(out.tiles_touched), _ptr(out.tile_sets), _threads(),
    )  # fmt: skip
    return out


# A CUDA call's buffers are few allocations of named parts (a layout: each part's byte
# offset, 256-byte aligned as CUB wants its storage, and "size"), so that few are made
# before its kernels are queued; the views of them are made after. Those the backward
# keeps (projection_layout, bins_layout) are apart from the forward's scratch
# (presort_layout), which is freed when the forward returns.


def _layout(**sizes: int) -> dict[str, int]:
    out, at = {}, 0
    for name, size in sizes.items():
        out[name] = at
        at += _aligned(size)
    out["size"] = at
    return out


def allocate(layout: dict[str, int], device: torch.device) -> torch.Tensor:
    return torch.empty(layout["size"], dtype=torch.uint8, device=device)


def part_pointers(buffer: torch.Tensor, layout: dict[str, int]) -> dict[str, int]:
    base = buffer.data_ptr()
    return {name: base + at for name, at in layout.items()}


def part(buffer: torch.Tensor, layout: dict[str, int], name: str, dtype: torch.dtype,
          *shape: int) -> torch.Tensor:  # fmt: skip
    """A view of a part (of math.prod(shape) elements of dtype)."""
    at = layout[name]
    return buffer[at : at + math.prod(shape) * dtype.itemsize].view(dtype).view(shape)


@functools.lru_cache(maxsize=16)
def projection_layout(n: int) -> dict[str, int]:
    """What a CUDA projection writes that the backward reads: radii [N] (int32), the report
    [2] (int64; csrc/cuda/stages.h ProjectionReport) and the records [N, 8] (float32;
    FootprintRecord)."""
    return _layout(radii=4 * n, report=16, records=32 * n)


@functools.lru_cache(maxsize=16)
def _presort_temp_bytes(n: int) -> int:
    return max(1, native().presort_temp_bytes_cuda(n))


@functools.lru_cache(maxsize=16)
def presort_layout(n: int, blend_floats: int = 0, projected: bool = True) -> dict[str, int]:
    """The rest of a CUDA projection's outputs and the binning's scratch: tiles_touched [N]
    (int64); the depth sort's keys (uint32 bits, written by the projection) and
    keys_sorted, its ids (iota, written by the projection) and depth_order (int32); the
    prefix sums (offsets, int64); the boxes tile emission reads ([N] x 16 bytes,
    csrc/cuda/stages.h TileBox, written by the projection); CUB's temporary storage
    (temp); `blend_floats` floats of the blend's scratch (rasterize() takes it from here)
    and, when `projected`, means2d [N, 2], conics [N, 3] and depths [N] (float32;
    rasterize()'s blends read the records instead). The parts before `blend` lie where
    they do in every such layout of n."""
    more = {"means2d": 8 * n, "conics": 12 * n, "depths": 4 * n} if projected else {}
    return _layout(tiles_touched=8 * n, keys=4 * n, keys_sorted=4 * n, ids=4 * n,
                   depth_order=4 * n, offsets=8 * n, boxes=16 * n, temp=_presort_temp_bytes(n),
                   blend=4 * blend_floats, **more)  # fmt: skip


def launch_projection(
    means: torch.Tensor,
    quats: torch.Tensor,
    scales: torch.Tensor,
    opacities: torch.Tensor,
    cam: Camera,
    checked: tuple[torch.Tensor, torch.Tensor, torch.Tensor] | None,
    outputs: torch.Tensor,
    presort: torch.Tensor,
    projected: bool = True,
) -> None:
    """The CUDA projection into `outputs` (projection_layout) and `presort`
    (presort_layout; without `projected`, one that has no means2d, conics or depths, which
    are then not written)."""
    n = means.shape[0]
    colors, features, background = checked if checked is not None else (None, None, None)
    n_features = 0 if features is None else features.shape[1]
    o = part_pointers(outputs, projection_layout(n))
    p = part_pointers(presort, presort_layout(n))
    if not projected:
        p.update(means2d=0, conics=0, depths=0)
    native().project_forward_cuda(
        means.device.index, cuda_stream(means.device), n, _ptr(means), _ptr(quats),
        _ptr(scales), scales.shape[1] == 1, _ptr(opacities), _ptr(colors), _ptr(features),
        n_features, _ptr(background), _ptr(cam.viewmat), _ptr(cam.K), cam.width, cam.height,
        cam.near, cam.far, p["means2d"], p["conics"], p["depths"], o["radii"],
        p["tiles_touched"], p["keys"], p["ids"], o["records"], p["boxes"], o["report"],
    )  # fmt: skip


def cuda_projection(outputs: torch.Tensor, opacities: torch.Tensor,
                    presort: torch.Tensor | None) -> Projection:  # fmt: skip
    """The Projection of a CUDA projection (views of its buffers). Without `presort`, what
    rasterize()'s backward keeps: no means2d, conics, depths or tiles_touched."""
    n = opacities.shape[0]
    o, p = projection_layout(n), presort_layout(n)
    scratch = {}
    if presort is not None:
        scratch = {"means2d": part(presort, p, "means2d", torch.float32, n, 2),
                   "conics": part(presort, p, "conics", torch.float32, n, 3),
                   "depths": part(presort, p, "depths", torch.float32, n),
                   "tiles_touched": part(presort, p, "tiles_touched", torch.int64, n)}  # fmt: skip
    return Projection(
        **scratch,
        radii=part(outputs, o, "radii", torch.int32, n),
        opacities=opacities,
        report=part(outputs, o, "report", torch.int64, 2),
        presort=presort,
        records=part(outputs, o, "records", torch.float32, n, 8),
    )


# The CUDA forward blend cuts a call's longest tile lists into segments of at most 4 chunks,
# a chunk at least this many entries (and the call's entries / 8192; rounded up to a multiple
# of 256, at most 65536; csrc/cuda/blend_plan.cuh). Tests raise it to switch splitting off.
SPLIT_MIN_CHUNK = 256


@functools.lru_cache(maxsize=64)
def _blend_plan_layout(width: int, height: int) -> tuple[int, int]:
    """int32 words of the CUDA blend plan and where its tile order starts."""
    return native().blend_plan_layout_cuda(width, height)


@functools.lru_cache(maxsize=64)
def blend_scratch_floats(n_features: int) -> int:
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
    if proj.radii.is_cuda:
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
    """Depth sort, prefix sum, tile entries, tile sort and tile ranges on the GPU."""
    dev, n = proj.radii.device, proj.radii.shape[0]
    report = _ptr(proj.report)
    launch_presort(dev, n, proj.presort, report, capacity)
    n_isect, ranks = read_count(dev, n, capacity)
    layout = bins_layout(n_isect, cam.width, cam.height, 0)
    entries = allocate(layout, dev)
    pair = launch_binning(dev, n, ranks, proj.presort, _ptr(proj.records), report, n_isect,
                          capacity, cam, entries, layout)  # fmt: skip
    report_kept = None if capacity is None else proj.report
    return cuda_bins(entries, layout, pair, n_isect, cam, report_kept)


def launch_presort(device: torch.device, n: int, presort: torch.Tensor, report: int,
                   capacity: int | None) -> None:  # fmt: skip
    """Queues the depth sort and the prefix sum (report: the projection's).

    Without a capacity the projection's report (the intersection count and the input
    status, which the projection summed) is copied to the host first, for read_count: the
    call's one host sync, which waits for the projection but not for the sort, so that
    the host makes the later buffers while the GPU sorts. With a capacity there is no
    copy: both stay on the device."""
    p = part_pointers(presort, presort_layout(n))
    native().presort_cuda(
        device.index, cuda_stream(device), n, p["tiles_touched"],
        -1 if capacity is None else capacity, report, p["keys"], p["keys_sorted"], p["ids"],
        p["depth_order"], p["offsets"], p["temp"], _presort_temp_bytes(n),
    )  # fmt: skip


def read_count(device: torch.device, n: int, capacity: int | None) -> tuple[int, int]:
    """The intersections to make room for and the depth ranks of n Gaussians that tile
    emission visits: the counts the report brings (the intersections and the visible
    Gaussians; waiting for them; ValueError for an input the projection found non-finite),
    or the capacity and all n."""
    if capacity is not None:
        return capacity, n
    n_isect, status, visible = native().read_report_cuda(device.index)
    raise_for_input_status(status)
    return n_isect, visible


@functools.lru_cache(maxsize=64)
def _tile_sort_temp_query(n_isect: int, width: int, height: int) -> int:
    return native().tile_sort_temp_bytes_cuda(n_isect, width, height)


def _tile_sort_temp_bytes(n_isect: int, width: int, height: int) -> int:
    """CUB's storage for the tile sort, asked for at the count rounded up to a multiple of
    2^(b - 4), b its bit length (at most an eighth more; CUB's size grows with the count),
    so that the answer can be cached."""
    step = 1 << max(0, n_isect.bit_length() - 4)
    return _tile_sort_temp_query(-(-n_isect // step) * step, width, height)


def bins_layout(n_isect: int, width: int, height: int, pixels: int) -> dict[str, int]:
    """A CUDA binning's buffer, kept for the backward: two pairs of n_isect entry keys (uint32
    bits: the tile id and the warps the entry reaches) and ids (int32), keys0 and ids0
    emitted and the tile sort moving them between the pairs (launch_binning says which
    pair it left them in), the tile starts (int64), the blend plan (int32) and, for
    rasterize(), the blend's transmittance (float32) and n_contrib (int32) of `pixels`
    pixels."""
    tiles, words = num_tiles(width, height), _blend_plan_layout(width, height)[0]
    e = 4 * n_isect
    return _layout(keys0=e, keys1=e, ids0=e, ids1=e, starts=8 * (tiles + 1), plan=4 * words,
                   transmittance=4 * pixels, n_contrib=4 * pixels)  # fmt: skip


def launch_binning(device: torch.device, n: int, ranks: int, presort: torch.Tensor,
                   records: int, report: int, n_isect: int, capacity: int | None, cam: Camera,
                   entries: torch.Tensor, layout: dict[str, int]) -> int:  # fmt: skip
    """Queues tile emission (for the first `ranks` of the n Gaussians in depth order; see
    read_count), the tile sort, the tile ranges and the blend plan into `entries`
    (bins_layout); returns which of its pairs (0 or 1) the sorted entries are in. records,
    report: pointers of the projection's."""
    p = part_pointers(presort, presort_layout(n))
    temp, sort_bytes = p["temp"], _tile_sort_temp_bytes(n_isect, cam.width, cam.height)
    more_temp = None  # the tile sort's storage, where the depth sort's is short
    if sort_bytes > _presort_temp_bytes(n):
        more_temp = torch.empty(sort_bytes, dtype=torch.uint8, device=device)
        temp = more_temp.data_ptr()
    e = part_pointers(entries, layout)
    device_count = 0 if capacity is None else report + 8  # ProjectionReport::intersections
    return native().bin_gaussians_cuda(
        device.index, cuda_stream(device), ranks, records, p["boxes"], p["depth_order"],
        p["offsets"], cam.width, cam.height, n_isect, device_count, e["keys0"], e["keys1"],
        e["ids0"], e["ids1"], temp, sort_bytes, e["starts"], e["plan"], SPLIT_MIN_CHUNK,
    )  # fmt: skip


def cuda_bins(entries: torch.Tensor, layout: dict[str, int], sorted_pair: int, n_isect: int,
              cam: Camera, report: torch.Tensor | None) -> TileBins:  # fmt: skip
    """The TileBins of a CUDA binning into `entries` (views of it; sorted_pair: what
    launch_binning returned). report: the projection's, for a call given a capacity (None:
    n_isect is the count)."""
    tiles = num_tiles(cam.width, cam.height)
    words, order_at = _blend_plan_layout(cam.width, cam.height)
    plan = part(entries, layout, "plan", torch.int32, words)
    intersections, status = n_isect, 0
    if report is not None:
        intersections, status = report[1], report.view(torch.int32)[0]  # the low word
    return TileBins(
        sorted_ids=part(entries, layout, f"ids{sorted_pair}", torch.int32, n_isect),
        tile_starts=part(entries, layout, "starts", torch.int64, tiles + 1),
        intersections=intersections,
        status=status,
        tile_order=plan[order_at : order_at + tiles],
        blend_plan=plan,
        entry_keys=part(entries, layout, f"keys{sorted_pair}", torch.int32, n_isect),
    )


def _projected(proj: Projection, opacities: torch.Tensor) -> tuple[int, ...]:
    """Pointers of what the blends read of a projection: on CUDA its records (which hold the
    opacities too), on the CPU means2d, conics, depths, radii and the opacities."""
    if proj.records is not None:
        return (_ptr(proj.records),)
    return (_ptr(proj.means2d), _ptr(proj.conics), _ptr(proj.depths), _ptr(proj.radii),
            _ptr(opacities))  # fmt: skip


def blend(
    proj: Projection,
    bins: TileBins,
    opacities: torch.Tensor,
    colors: torch.Tensor,
    features: torch.Tensor,
    background: torch.Tensor,
    cam: Camera,
) -> Blended:
    """opacities: those the projection was given (proj.opacities). On CUDA the blends read
    them from the projection's records and do not read this argument (nor blend_backward's)."""
    h, w, c = cam.height, cam.width, features.shape[1]
    kw = {"device": colors.device}
    n = colors.shape[0]
    packed = bins.packed
    if not colors.is_cuda and packed is None:
        packed = torch.empty(native().blend_record_floats_cpu(n, c), dtype=torch.float32)
    out = Blended(
        color=torch.empty(h, w, 3, dtype=torch.float32, **kw),
        features=torch.empty(h, w, c, dtype=torch.float32, **kw),
        depth=torch.empty(h, w, dtype=torch.float32, **kw),
        transmittance=torch.empty(h, w, dtype=torch.float32, **kw),
        n_contrib=torch.empty(h, w, dtype=torch.int32, **kw),
        alpha=torch.empty(h, w, 1, dtype=torch.float32, **kw),
        packed=packed,
    )
    outputs = (_ptr(out.color), _ptr(out.features), _ptr(out.depth), _ptr(out.transmittance),
               _ptr(out.n_contrib), _ptr(out.alpha))  # fmt: skip
    geometry = _projected(proj, opacities)
    if colors.is_cuda:
        scratch = torch.empty(blend_scratch_floats(c), dtype=torch.float32, **kw)
        # The status of a call given a capacity: NaN outputs unless zero.
        status = _ptr(bins.status) if isinstance(bins.status, torch.Tensor) else 0
        tiles = (_ptr(bins.sorted_ids), _ptr(bins.tile_starts), _ptr(bins.entry_keys),
                 _ptr(bins.blend_plan))  # fmt: skip
        launch_blend(cam, geometry, colors, features, background, tiles, scratch.data_ptr(),
                     status, outputs)  # fmt: skip
        return out
    status = native().blend_forward_cpu(
        w, h, n, *geometry, _ptr(colors), _ptr(features), c, _ptr(background),
        _ptr(bins.sorted_ids), _ptr(bins.tile_starts), _ptr(packed), bins.packed is not None,
        *outputs, _threads(),
    )  # fmt: skip
    if status:  # the CPU checks the background, and the rest when it packs (see bin_gaussians)
        raise_for_input_status(status)
    if isinstance(bins.status, torch.Tensor) and bins.status:
        # What a CUDA call over its capacity gives.
        for t in (out.color, out.features, out.depth, out.transmittance, out.alpha):
            t.fill_(float("nan"))
        out.n_contrib.zero_()
    return out


def launch_blend(cam: Camera, records: tuple[int], colors: torch.Tensor,
                 features: torch.Tensor, background: torch.Tensor, tiles: tuple[int, ...],
                 scratch: int, status: int, outputs: tuple[int, ...]) -> None:  # fmt: skip
    """Queues the CUDA forward blend. records: a pointer of the projection's records (in a
    tuple, as _projected gives it); tiles: of the bins' sorted ids, tile starts, entry keys
    and blend plan; scratch: blend_scratch_floats floats; status: the report of a call given
    a capacity, else 0; outputs: of color, features, depth, transmittance, n_contrib,
    alpha."""
    native().blend_forward_cuda(
        colors.device.index, cuda_stream(colors.device), cam.width, cam.height, *records,
        _ptr(colors), _ptr(features), features.shape[1], _ptr(background), *tiles, scratch,
        status, *outputs,
    )  # fmt: skip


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
    projected = _projected(proj, opacities)
    if colors.is_cuda:
        records = (_ptr(bins.entry_keys), _ptr(bins.tile_order))
    else:
        records = (_ptr(packed),)
    _launch(
        "blend_backward", colors,
        *size, *projected, _ptr(colors), _ptr(features), c, _ptr(background),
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
