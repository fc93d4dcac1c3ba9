"""Where a rasterize() call spends its time: each native stage timed with CUDA
events (or the CPU clock), plus the host-side cost of a whole call.

    python benchmarks/profile_stages.py --device cuda --n 300000 --res 1200x680
    python benchmarks/profile_stages.py --device cuda --host   # + where the host time goes
    python benchmarks/profile_stages.py --device cuda --timeline   # + one call, event by event
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import torch


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__)
    p.add_argument("--device", default="cuda")
    p.add_argument("--n", type=int, default=300_000)
    p.add_argument("--res", default="1200x680")
    p.add_argument("--iters", type=int, default=20)
    p.add_argument("--json", default="bench_results/profile_stages.json")
    p.add_argument(
        "--kernels",
        action="store_true",
        help="also print per-kernel GPU times of forward+backward (torch.profiler)",
    )
    p.add_argument(
        "--host",
        action="store_true",
        help="also print where a forward call's host time goes: torch ops and CUDA runtime "
        "calls (torch.profiler), and Python functions with the native calls (cProfile)",
    )
    p.add_argument(
        "--timeline",
        action="store_true",
        help="also print one forward call event by event: host ops, CUDA runtime calls and "
        "GPU kernels, in us from the call's start (torch.profiler), to see where the GPU "
        "waits for the host",
    )
    a = p.parse_args()
    import gs3lam
    from gs3lam.bench.boxroom import make_boxroom
    from gs3lam.bench.timing import forward_backward_call
    from gs3lam.rasterizer import stages

    w, h = (int(v) for v in a.res.split("x"))
    dev = torch.device(a.device)
    s = make_boxroom(a.n, w, h, device=dev)
    cam = stages.Camera(s.viewmat, s.K, w, h, 0.01, 1e10)
    bg = torch.zeros(3, device=dev)
    cuda = dev.type == "cuda"

    def timed(fn):
        times, out = [], None
        for i in range(a.iters + 3):
            if cuda:
                torch.cuda.synchronize()
                start, end = (
                    torch.cuda.Event(enable_timing=True),
                    torch.cuda.Event(enable_timing=True),
                )
                start.record()
                out = fn()
                end.record()
                torch.cuda.synchronize()
                ms = start.elapsed_time(end)
            else:
                t = time.perf_counter()
                out = fn()
                ms = 1e3 * (time.perf_counter() - t)
            if i >= 3:
                times.append(ms)
        return out, sorted(times)[len(times) // 2]

    def queued_ms(fn, until_done=False):
        """ms per call of `iters` calls queued back to back (until the GPU is done, or
        until the host is)."""
        t = time.perf_counter()
        for _ in range(a.iters):
            fn()
        if until_done and cuda:
            torch.cuda.synchronize()
        return 1e3 * (time.perf_counter() - t) / a.iters

    res = {}
    proj, res["project"] = timed(
        lambda: stages.project(
            s.means, s.quats, s.scales, s.opacities, cam, (s.colors, s.features, bg)
        )
    )
    bins, res["bin (scan, sync, keys, sort, ranges)"] = timed(
        lambda: stages.bin_gaussians(proj, cam)
    )
    count = int(bins.intersections)
    _, res["bin, given the count (no sync)"] = timed(
        lambda: stages.bin_gaussians(proj, cam, capacity=count)
    )
    bl, res["blend"] = timed(
        lambda: stages.blend(proj, bins, s.opacities, s.colors, s.features, bg, cam)
    )
    ups = [torch.randn_like(x) for x in (bl.color, bl.features, bl.depth, bl.transmittance)]

    def blend_backward(geometry_only: bool):
        return stages.blend_backward(
            proj, bins, s.opacities, s.colors, s.features, bg, bl.transmittance, bl.n_contrib,
            bl.packed, *ups, cam, geometry_only=geometry_only,
        )  # fmt: skip

    g2, res["blend backward"] = timed(lambda: blend_backward(False))
    _, res["blend backward (pose only)"] = timed(lambda: blend_backward(True))
    _, res["project backward"] = timed(
        lambda: stages.project_backward(s.means, s.quats, s.scales, cam, proj, g2)
    )
    kw = s.as_kwargs()
    with torch.no_grad():
        _, res["rasterize() forward"] = timed(lambda: gs3lam.rasterize(**kw))
        # Host time of one call with the GPU already busy: what Python costs.
        res["host ms per forward call (incl. sync)"] = queued_ms(lambda: gs3lam.rasterize(**kw))
        _, res["rasterize() forward, no sync"] = timed(
            lambda: gs3lam.rasterize(**kw, max_intersections=count)
        )
        res["host ms per forward call, no sync"] = queued_ms(
            lambda: gs3lam.rasterize(**kw, max_intersections=count)
        )
        if cuda:
            torch.cuda.synchronize()
    fwd_bwd = forward_backward_call(gs3lam.rasterize, kw)
    _, res["rasterize() forward+backward"] = timed(fwd_bwd)
    # Calls queued back to back without a sync: the host's pace, or the GPU's if slower.
    res["ms per forward+backward call, no sync"] = queued_ms(
        lambda: fwd_bwd(max_intersections=count), until_done=True
    )
    if a.kernels and cuda:
        print_kernel_table(fwd_bwd, a.iters)
    if a.host:
        print_host_tables(kw, a.iters, cuda)
    if a.timeline:
        print_timeline(kw, cuda)
    res["intersections"] = int(bins.sorted_ids.numel())
    res["visible"] = int((proj.radii > 0).sum())
    res["mean n_contrib"] = float(bl.n_contrib.float().mean())
    for k, v in res.items():
        print(f"{k:42s} {v:10.3f}" if isinstance(v, float) else f"{k:42s} {v:10d}")
    Path(a.json).parent.mkdir(parents=True, exist_ok=True)
    Path(a.json).write_text(json.dumps(res, indent=2))


def print_kernel_table(fwd_bwd, iters: int) -> None:
    """Per-kernel device time of `iters` forward+backward calls (CUPTI sees our kernels too)."""
    from torch.profiler import ProfilerActivity, profile

    fwd_bwd()
    torch.cuda.synchronize()
    with profile(activities=[ProfilerActivity.CPU, ProfilerActivity.CUDA]) as prof:
        for _ in range(iters):
            fwd_bwd()
        torch.cuda.synchronize()
    print(prof.key_averages().table(sort_by="cuda_time_total", row_limit=25))
    print(
        f"{iters} calls: their 'Self CUDA time total' / {iters} is one call's GPU time, to set "
        "beside 'ms per forward+backward call, no sync' (the larger sets the pace)"
    )


def print_host_tables(kw: dict, iters: int, cuda: bool) -> None:
    """Host time of `iters` forward calls: by torch op and CUDA runtime call (self CPU time),
    then by Python function, the native stage calls among them (cProfile; a call that
    waits for the GPU counts the wait)."""
    import cProfile
    import pstats

    from torch.profiler import ProfilerActivity, profile

    import gs3lam

    activities = [ProfilerActivity.CPU] + ([ProfilerActivity.CUDA] if cuda else [])
    with torch.no_grad():
        gs3lam.rasterize(**kw)
        with profile(activities=activities) as prof:
            for _ in range(iters):
                gs3lam.rasterize(**kw)
            if cuda:
                torch.cuda.synchronize()
        print(prof.key_averages().table(sort_by="self_cpu_time_total", row_limit=20))
        profiler = cProfile.Profile()
        profiler.enable()
        for _ in range(iters):
            gs3lam.rasterize(**kw)
        profiler.disable()
    stats = pstats.Stats(profiler).stats  # (file, line, name) -> (cc, calls, tt, ct, callers)
    rows = sorted(stats.items(), key=lambda kv: -kv[1][2])[:20]
    print(f"{'function':<56} {'calls':>6} {'self us':>9} {'total us':>9}  (per forward call)")
    for (file, line, name), (_, calls, tt, ct, _) in rows:
        where = name if file == "~" else f"{Path(file).name}:{line}({name})"
        per_call = (calls / iters, 1e6 * tt / iters, 1e6 * ct / iters)
        print(f"{where[:56]:<56} {per_call[0]:6.1f} {per_call[1]:9.1f} {per_call[2]:9.1f}")


# Runtime calls too small or too many to read in a timeline.
_TIMELINE_SKIPS = (
    "cudaPeekAtLastError",
    "cudaGetLastError",
    "cudaDeviceGetAttribute",
    "cudaOccupancyMaxActiveBlocksPerMultiprocessorWithFlags",
    "aten::as_strided",
)


def print_timeline(kw: dict, cuda: bool) -> None:
    """The second of three forward calls (each alone on the device, as the benchmark times
    them) as its host and GPU events, from a torch.profiler trace. The profiler slows the
    host several-fold: read the order and the gaps, not the durations."""
    import tempfile

    from torch.profiler import ProfilerActivity, profile, record_function

    import gs3lam

    def sync() -> None:
        if cuda:
            torch.cuda.synchronize()

    activities = [ProfilerActivity.CPU] + ([ProfilerActivity.CUDA] if cuda else [])
    with torch.no_grad():
        gs3lam.rasterize(**kw)
        sync()
        with profile(activities=activities) as prof:
            for i in range(3):
                with record_function(f"timeline call {i}"):
                    gs3lam.rasterize(**kw)
                sync()
    with tempfile.TemporaryDirectory() as tmp:
        trace = Path(tmp) / "trace.json"
        prof.export_chrome_trace(str(trace))
        events = [e for e in json.loads(trace.read_text())["traceEvents"] if e.get("ph") == "X"]
    marks = {e["name"]: e for e in events if e["name"].startswith("timeline call")}
    start = marks["timeline call 1"]["ts"]
    end = marks["timeline call 2"]["ts"]  # the GPU's work of call 1 ends before it (sync)
    gpu_kinds = ("kernel", "gpu_memcpy", "gpu_memset")
    rows = sorted(
        (e for e in events if start <= e["ts"] < end and e.get("cat") != "user_annotation"
         and e["name"] not in _TIMELINE_SKIPS),
        key=lambda e: e["ts"],
    )  # fmt: skip
    print(f"{'at us':>8} {'us':>7}  {'where':4}  event (one forward call, under the profiler)")
    for e in rows:
        where = "GPU" if e.get("cat") in gpu_kinds else "host"
        print(f"{e['ts'] - start:8.1f} {e.get('dur', 0):7.1f}  {where:4}  {e['name'][:90]}")


if __name__ == "__main__":
    main()
