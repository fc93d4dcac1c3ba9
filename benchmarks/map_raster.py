"""Rasterizer time on a finished run's own map, seen from its own camera poses: forward
alone; forward+backward with gradients to every Gaussian input and the pose (what a mapping
step renders); forward+backward to the pose alone (a tracking step). A SLAM map is denser and
finer than the box room of benchmarks/rasterizer.py, and this is the workload of the SLAM
loops' per-iteration times. The loss is the box-room benchmark's (mean |output| summed over
colour, features, depth and alpha).

    python benchmarks/map_raster.py outputs/replica_office0 --frames 20 --reps 5
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np
import torch

MODES = ("forward", "forward_backward", "pose_backward")


def main() -> None:
    p = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    p.add_argument("run_dir", help="output folder of gs3lam-run (checkpoint/ or map.ply)")
    p.add_argument("overrides", nargs="*", help="config overrides, e.g. data.root=... if moved")
    p.add_argument("--device", default="cuda")
    p.add_argument("--frames", type=int, default=20, help="poses, spread evenly over the run's")
    p.add_argument("--reps", type=int, default=5, help="timed passes over those poses")
    p.add_argument("--modes", nargs="+", choices=MODES, default=list(MODES),
                   help="what to time (one mode alone, e.g. under a kernel profiler)")  # fmt: skip
    p.add_argument("--json", default="bench_results/map_raster.json")
    a = p.parse_intermixed_args()  # overrides may come before or after the options
    if a.frames < 1 or a.reps < 1:
        p.error("--frames and --reps must be >= 1")
    modes = list(dict.fromkeys(a.modes))  # a mode named twice is timed once
    import gs3lam
    from gs3lam.bench.map_fps import load_run_map
    from gs3lam.bench.timing import DIFFERENTIABLE_INPUTS, l1_of_outputs, stats_of, time_calls
    from gs3lam.slam.pose import invert_rigid

    device = torch.device(a.device)
    m = load_run_map(a.run_dir, a.overrides, device)
    n = len(m.poses_c2w)
    picks = sorted({int(i) for i in np.linspace(0, n - 1, min(a.frames, n)).round()})
    viewmats = [invert_rigid(m.poses_c2w[i]).to(torch.float32).to(device) for i in picks]
    fixed = {k: v.detach() for k, v in m.inputs.items()}
    leaves = {k: v.clone().requires_grad_(True) for k, v in fixed.items()
              if k in DIFFERENTIABLE_INPUTS}  # fmt: skip

    def render(inputs: dict, viewmat: torch.Tensor):
        return gs3lam.rasterize(**inputs, viewmat=viewmat, K=m.K, width=m.width, height=m.height)

    def step(mode: str, viewmat: torch.Tensor):
        def run() -> None:
            if mode == "forward":
                with torch.no_grad():
                    render(fixed, viewmat)
                return
            for leaf in leaves.values():
                leaf.grad = None
            inputs = {**fixed, **leaves} if mode == "forward_backward" else fixed
            l1_of_outputs(render(inputs, viewmat.clone().requires_grad_(True))).backward()

        return run

    result = {"run_dir": str(a.run_dir), "device": str(device), "gaussians": m.num_gaussians,
              "width": m.width, "height": m.height, "pose_indices": picks,
              "reps": a.reps}  # fmt: skip
    for mode in modes:
        for viewmat in viewmats[:2]:  # warm-up: allocations, kernel loading
            step(mode, viewmat)()
        times = []
        for _ in range(a.reps):
            for viewmat in viewmats:
                times += time_calls(step(mode, viewmat), 1, device)
        result[mode] = stats_of(times).as_dict()
    print(f"{m.num_gaussians:,} Gaussians at {m.width}x{m.height} on {device}, "
          f"{len(picks)} poses x {a.reps} passes ({m.source})")  # fmt: skip
    print(f"{'':18}{'median ms':>11}{'p10':>9}{'p90':>9}")
    for mode in modes:
        r = result[mode]
        print(f"{mode:18}{r['median_ms']:11.3f}{r['p10_ms']:9.3f}{r['p90_ms']:9.3f}")
    out = Path(a.json)
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(json.dumps(result, indent=1))


if __name__ == "__main__":
    main()
