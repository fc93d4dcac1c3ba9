"""Torch ops per tracking and per mapping iteration, on the CPU: the proxy for the CUDA
kernel launches (and host time) of a GPU run, whose loops are host-bound.

A map of embedded demo frame 0, then frame 1 tracked (from its true pose) and mapped
with frame 0 as a keyframe (RSKM), with the demo config's settings. Each iteration is
delimited by the loops' on_iteration hook. Per iteration, the median of:

- ops: aten ops called from Python or autograd (those not nested in another aten op),
  split into the rasterizer's (gs3lam.rasterize and its backward: out of the loops'
  scope) and the rest;
- all: every aten op event, nested ones and the rasterizer's included;
- op ms: the profiled CPU time of those ops outside the rasterizer (profiler overhead
  included): the host cost this script is about, without the CPU rasterizer's compute;
- host ms: wall time of an iteration without the profiler (the CPU rasterizer included),
  the least over --repeats runs.

    python benchmarks/count_slam_ops.py [--iterations 10] [--size 64x48] [--by-name]
"""

from __future__ import annotations

import argparse
import dataclasses
import statistics
import time
from collections import Counter

import torch
from torch.profiler import ProfilerActivity, profile, record_function

import gs3lam
from gs3lam.config import load_config
from gs3lam.datasets.demo import DemoScene
from gs3lam.slam.field import SGField, gaussians_from_pixels
from gs3lam.slam.frame import FrameTensors
from gs3lam.slam.keyframes import Keyframe
from gs3lam.slam.mapping import map_frame
from gs3lam.slam.render import SemanticDecoder
from gs3lam.slam.settings import mapping_settings, tracking_settings
from gs3lam.slam.tracking import track_frame

BOUNDARY = "count_slam_ops::boundary"
RASTERIZE = "count_slam_ops::rasterize"


def rasterize_marked(*args, **kwargs):
    """gs3lam.rasterize inside a named range, so that its forward ops can be told apart."""
    with record_function(RASTERIZE):
        return _rasterize(*args, **kwargs)


_rasterize = gs3lam.rasterize


def mark_boundary() -> None:
    with record_function(BOUNDARY):
        pass


def ancestors(event):
    parent = event.cpu_parent
    while parent is not None:
        yield parent
        parent = parent.cpu_parent


def per_iteration_counts(prof, by_name: Counter) -> list[dict[str, int]]:
    """Ops between consecutive boundary markers, per iteration: {"ops", "rasterizer", "all",
    "op_us" (the profiled CPU time of the "ops")}; by_name counts the "ops" (over all
    iterations) by op name."""
    events = sorted(prof.events(), key=lambda e: e.time_range.start)
    bounds = [e.time_range.start for e in events if e.name == BOUNDARY]
    counts = [{"ops": 0, "rasterizer": 0, "all": 0, "op_us": 0.0} for _ in bounds[1:]]
    slot = -1
    for e in events:
        while slot + 1 < len(bounds) and e.time_range.start >= bounds[slot + 1]:
            slot += 1
        if not e.name.startswith("aten::") or not 0 <= slot < len(counts):
            continue
        counts[slot]["all"] += 1
        names = [a.name for a in ancestors(e)]
        if any(n.startswith("aten::") for n in names):
            continue  # nested: part of the op that called it
        in_rasterizer = any(n == RASTERIZE or "RasterizeGaussians" in n for n in names)
        counts[slot]["rasterizer" if in_rasterizer else "ops"] += 1
        if not in_rasterizer:
            counts[slot]["op_us"] += e.cpu_time_total
            by_name[e.name] += 1
    return counts


def build(size: tuple[int, int], iterations: int):
    """(field, decoder, frame 1, its start pose, keyframes, tracking and mapping settings)."""
    cfg = load_config("demo", ["run.device=cpu"])
    scene = DemoScene(num_frames=2, width=size[0], height=size[1])
    f0, f1 = (FrameTensors.from_frame(scene[i], scene.K, torch.device("cpu")) for i in (0, 1))
    gen = torch.Generator().manual_seed(0)
    field = SGField(gaussians_from_pixels(f0.rgb, f0.depth, f0.depth > 0, f0.K,
                                          f0.gt_c2w.float(), 16, True, gen))  # fmt: skip
    torch.manual_seed(0)
    decoder = SemanticDecoder(16, scene.num_classes)
    track = dataclasses.replace(tracking_settings(cfg), iterations=iterations)
    mapping = mapping_settings(cfg)
    radius = float(f0.depth.max()) / cfg.mapping.scene_radius_depth_ratio
    map_frame(field, decoder, f0, f0.gt_c2w, [], mapping, 50, radius, gen, scene.ignore_index)
    keyframes = [Keyframe(f0, f0.gt_c2w)]
    return field, decoder, f1, keyframes, track, mapping, radius, gen, scene.ignore_index


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    p.add_argument("--iterations", type=int, default=10, help="per stage and run")
    p.add_argument("--size", default="64x48", help="frame width x height")
    p.add_argument("--repeats", type=int, default=5, help="unprofiled runs for the host time")
    p.add_argument("--threads", type=int, default=1,
                   help="torch threads (1: steadier times on a shared machine)")  # fmt: skip
    p.add_argument("--by-name", action="store_true", help="list the ops by name")
    a = p.parse_args()
    torch.set_num_threads(a.threads)
    size = tuple(int(x) for x in a.size.split("x"))
    field, decoder, frame, keyframes, track, mapping, radius, gen, ignore = build(
        size, a.iterations
    )

    def run_tracking(hook):
        track_frame(field, decoder, frame, frame.gt_c2w, track, ignore, hook)

    def run_mapping(hook):
        # A copy of the map each time: every run starts from the same state.
        copy = SGField({k: v.detach() for k, v in field.params.items()})
        map_frame(copy, decoder, frame, frame.gt_c2w, keyframes, mapping, a.iterations,
                  radius, gen, ignore, hook)  # fmt: skip

    gs3lam.rasterize = rasterize_marked
    print(f"{size[0]}x{size[1]}, {field.num_gaussians} Gaussians, {a.iterations} iterations, "
          f"{torch.get_num_threads()} threads; medians per iteration:")  # fmt: skip
    for name, run in (("tracking", run_tracking), ("mapping", run_mapping)):
        run(None)  # warm-up
        with profile(activities=[ProfilerActivity.CPU]) as prof:
            run(mark_boundary)
        by_name: Counter = Counter()
        counts = per_iteration_counts(prof, by_name)
        host_ms = float("inf")  # the least of the runs' medians: the least disturbed run
        for _ in range(a.repeats):
            stamps: list[float] = []
            run(lambda stamps=stamps: stamps.append(time.perf_counter()))
            times = [1e3 * (t1 - t0) for t0, t1 in zip(stamps, stamps[1:])]
            host_ms = min(host_ms, statistics.median(times))
        median = {k: statistics.median(c[k] for c in counts) for k in counts[0]}
        print(f"  {name:8s} ops {median['ops']:4.0f} (+ rasterizer {median['rasterizer']:3.0f}),"
              f" all {median['all']:4.0f}, op {median['op_us'] / 1e3:5.2f} ms,"
              f" host {host_ms:6.2f} ms")  # fmt: skip
        if a.by_name:
            for op, n in by_name.most_common():
                print(f"    {n / len(counts):6.1f}  {op}")


if __name__ == "__main__":
    main()
