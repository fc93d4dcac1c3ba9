"""Where a SLAM iteration spends its time: the first frames of a run configuration, then one
more frame (tracking, expansion, mapping) under torch.profiler: on CUDA the kernels ranked by
GPU time, on the CPU the ops by CPU time, with the share of gs3lam's rasterizer.

    python benchmarks/profile_slam.py replica data.root=/data/Replica/office0 --frames 3

--checkpoint RUN_DIR starts from that run's last checkpoint (gs3lam-run --output RUN_DIR,
with the same config), so a frame late in a sequence, with a grown map, is profiled without
running the frames before it again.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import torch
from torch.autograd import DeviceType


def ranked_events(averages, cuda: bool) -> list:
    """The profiled events that took time, longest first. On CUDA only the device's own
    (kernels, copies, memsets): an operator's self device time is that of the kernels it
    launched, which are listed too, so counting both would count the GPU's work twice."""
    time_of = "self_device_time_total" if cuda else "self_cpu_time_total"
    events = [e for e in averages if getattr(e, time_of, 0) > 0
              and not (cuda and e.device_type == DeviceType.CPU)]  # fmt: skip
    return sorted(events, key=lambda e: getattr(e, time_of), reverse=True)


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    p.add_argument("config", help="YAML path or packaged config name")
    p.add_argument("overrides", nargs="*", help="config overrides key.sub=value")
    p.add_argument("--frames", type=int, default=3,
                   help="frames before the profiled one (the last timed unprofiled)")  # fmt: skip
    p.add_argument("--checkpoint", metavar="RUN_DIR",
                   help="start from the last checkpoint of this run (same config)")  # fmt: skip
    p.add_argument("--rows", type=int, default=30, help="ops listed")
    p.add_argument("--json", default="bench_results/profile_slam.json")
    a = p.parse_intermixed_args()  # overrides may come before or after the options
    from torch.profiler import ProfilerActivity, profile

    from gs3lam.config import load_config
    from gs3lam.datasets.factory import open_sequence
    from gs3lam.io.checkpoint import load_checkpoint
    from gs3lam.slam.system import Slam, resolve_device, seed_everything

    cfg = load_config(a.config, a.overrides)
    device = resolve_device(cfg.run.device)
    seed_everything(cfg.run.seed)
    sequence = open_sequence(cfg.data)
    slam = Slam(cfg, sequence, device)
    if a.checkpoint:
        slam.load_state_dict(load_checkpoint(Path(a.checkpoint) / "checkpoint"))
    if len(sequence) < slam.state.next_frame + a.frames + 1:
        raise SystemExit(f"the sequence has {len(sequence)} frames; --frames {a.frames} from "
                         f"frame {slam.state.next_frame} needs more")  # fmt: skip
    wall = None
    for _ in range(a.frames):
        wall = slam.step()  # the last one: wall-clock ms per iteration without the profiler
    cuda = device.type == "cuda"
    activities = [ProfilerActivity.CPU] + ([ProfilerActivity.CUDA] if cuda else [])
    with profile(activities=activities) as prof:
        log = slam.step()
        if cuda:
            torch.cuda.synchronize(device)
    time_of = "self_device_time_total" if cuda else "self_cpu_time_total"
    events = ranked_events(prof.key_averages(), cuda)
    total_us = sum(getattr(e, time_of) for e in events)
    # The rasterizer: its CUDA kernels, or on the CPU its autograd nodes (native code inside).
    ours_us = sum(getattr(e, time_of) for e in events
                  if "gs3lam" in e.key or e.key.startswith("RasterizeGaussians"))  # fmt: skip
    iterations = cfg.tracking.iterations + cfg.mapping.iterations
    print(f"frame {log.index} on {device}: {log.gaussians} Gaussians, "
          f"{total_us / 1e3:.1f} ms of {'GPU' if cuda else 'CPU'} time over {iterations} "
          f"iterations ({total_us / 1e3 / max(iterations, 1):.2f} ms each); "
          f"rasterizer {100 * ours_us / max(total_us, 1):.0f} %")  # fmt: skip
    if wall is not None:  # far above the GPU time per iteration: the host is the bottleneck
        print(f"frame {wall.index} unprofiled: tracking {wall.tracking_ms_per_iteration:.2f}, "
              f"mapping {wall.mapping_ms_per_iteration:.2f} ms per iteration (wall)")  # fmt: skip
    rows = []
    for e in events[: a.rows]:
        us = getattr(e, time_of)
        rows.append({"op": e.key, "calls": e.count, "ms": us / 1e3, "percent": 100 * us / total_us})
        print(f"{100 * us / total_us:6.1f} % {us / 1e3:9.2f} ms {e.count:7d}x  {e.key[:90]}")
    host_rows = []
    if cuda:  # where the host spends its time (launch overhead, Python-side ops)
        by_host = sorted(prof.key_averages(), key=lambda e: e.self_cpu_time_total, reverse=True)
        print("host (CPU) self time:")
        for e in by_host[: min(a.rows, 15)]:
            host_rows.append({"op": e.key, "calls": e.count, "ms": e.self_cpu_time_total / 1e3})
            print(f"  {e.self_cpu_time_total / 1e3:9.2f} ms {e.count:7d}x  {e.key[:90]}")
    Path(a.json).parent.mkdir(parents=True, exist_ok=True)
    Path(a.json).write_text(json.dumps({
        "config": a.config, "overrides": a.overrides, "device": str(device), "frame": log.index,
        "gaussians": log.gaussians, "total_ms": total_us / 1e3, "gs3lam_percent":
        100 * ours_us / max(total_us, 1), "ops": rows, "host_ops": host_rows,
        "iterations": iterations,
        "wall_ms_per_iteration": None if wall is None else {
            "tracking": wall.tracking_ms_per_iteration, "mapping": wall.mapping_ms_per_iteration},
    }, indent=2))  # fmt: skip


if __name__ == "__main__":
    main()
