"""How the CUDA blending kernels' warps meet a scene's Gaussians. A block blends one 16 x 16
tile, its 8 warps of 32 pixels walking the tile's list in lockstep; for each warp and entry this
counts the warp's pixels that take the entry (alpha >= 1/255, before the pixel stops). A warp
step without one costs the alpha test alone; one with a contributor costs the whole
contribution in the forward, and a reduce-scatter of the gradient in the backward. Two ways of
laying a warp on the tile are compared: two rows of 16 pixels, or an 8 x 4 block. A second
table models the forward blend's barriers: its warps wait for the block's slowest after each
batch of staged entries, so a block walks as long as the sum of its slowest warps' batches.
Runs the native stages on any device (the CPU's tile lists are the CUDA ones); no timing.

    python benchmarks/warp_stats.py --n 300000 1000000 --res 1200x680
"""

from __future__ import annotations

import argparse
import json
import math
from pathlib import Path

import torch

from gs3lam.rasterizer.reference import ALPHA_MAX, ALPHA_MIN, SIGMA_EXTENT

TILE = 16
WARP = 32


def layouts() -> dict[str, torch.Tensor]:
    """Per layout, the pixel (row-major index in the tile) of each of the block's 256 threads."""
    t = torch.arange(TILE * TILE)
    warp, lane = t // WARP, t % WARP
    blocks_x, blocks_y = (warp % 2) * 8 + lane % 8, (warp // 2) * 4 + lane // 8
    return {"rows 16x2": t, "blocks 8x4": blocks_y * TILE + blocks_x}


def tile_takes(proj, bins, n_contrib, width, height):
    """Per tile with entries, takes [entries, 256] bool: whether each of the tile's pixels
    (row-major) takes each entry (alpha >= 1/255 within the 3-sigma cut, before the pixel's
    n_contrib). Alpha as the blend computes it, with torch's exp (the kernels' exponential
    differs in the last bits, so a pixel at the 1/255 threshold may count differently)."""
    ids, starts = bins.sorted_ids.long().cpu(), bins.tile_starts.cpu()
    mean, conic = proj.means2d.cpu(), proj.conics.cpu()
    opacity, last = proj.opacities.reshape(-1).cpu(), n_contrib.cpu()
    tiles_x = math.ceil(width / TILE)
    pixel = torch.arange(TILE * TILE)
    for tile in range(starts.numel() - 1):
        a, b = int(starts[tile]), int(starts[tile + 1])
        if a == b:
            continue
        g = ids[a:b]
        px = (tile % tiles_x) * TILE + pixel % TILE
        py = (tile // tiles_x) * TILE + pixel // TILE
        inside = (px < width) & (py < height)
        dx = px.float()[None] - mean[g, 0, None]
        dy = py.float()[None] - mean[g, 1, None]
        power = (-0.5 * (conic[g, 0, None] * dx * dx + conic[g, 2, None] * dy * dy)
                 - conic[g, 1, None] * dx * dy)  # fmt: skip
        alpha = torch.clamp(opacity[g, None] * torch.exp(power.clamp(max=0)), max=ALPHA_MAX)
        stop = last[py.clamp(max=height - 1), px.clamp(max=width - 1)]
        yield ((power >= -0.5 * SIGMA_EXTENT**2) & (alpha >= ALPHA_MIN) & inside[None]
               & (torch.arange(b - a)[:, None] < stop[None]))  # fmt: skip


def by_warp(takes: torch.Tensor, of_thread: torch.Tensor) -> torch.Tensor:
    """takes [entries, 256] grouped into a layout's warps: [entries, 8, 32]."""
    return takes[:, of_thread].reshape(len(takes), -1, WARP)


def contributing_lanes(proj, bins, n_contrib, width, height) -> dict[str, torch.Tensor]:
    """Per layout, a histogram over warp steps (tile entries x warps) of how many of the
    warp's lanes take the entry: [33] int64, index = lanes."""
    threads = layouts()
    hist = {name: torch.zeros(WARP + 1, dtype=torch.int64) for name in threads}
    for takes in tile_takes(proj, bins, n_contrib, width, height):
        # Each layout groups the same pixels into its own warps.
        for name, of_thread in threads.items():
            lanes = by_warp(takes, of_thread).sum(-1).reshape(-1)
            hist[name] += torch.bincount(lanes, minlength=WARP + 1)
    return hist


def batch_barriers(proj, bins, n_contrib, width, height, batch: int = 256) -> dict[str, float]:
    """The forward blend's 8 warps (8 x 4 blocks) walk a batch of `batch` staged entries,
    then wait at a barrier for the block's slowest. With a warp's steps counted as the
    entries with a contributor among its lanes, summed over the tiles: the average warp's
    steps, the slowest warp's per tile (a walk with no barrier) and per batch (what the
    barriers make each block wait for). Their ratios say how much longer a block walks than
    its average warp."""
    of_thread = layouts()["blocks 8x4"]
    mean = tile = per_batch = 0.0
    for takes in tile_takes(proj, bins, n_contrib, width, height):
        steps = by_warp(takes, of_thread).any(-1).float()  # [entries, warps]
        batches = math.ceil(len(takes) / batch)
        padded = torch.zeros(batches * batch, steps.shape[1])
        padded[: len(takes)] = steps
        mean += float(steps.sum()) / steps.shape[1]
        tile += float(steps.sum(0).max())
        per_batch += float(padded.reshape(batches, batch, -1).sum(1).max(1).values.sum())
    return {"batch": batch, "mean_warp_steps": mean, "tile_slowest_warp_steps": tile,
            "batch_slowest_warp_steps": per_batch}  # fmt: skip


def tile_walk(n: int, width: int, height: int, device: torch.device):
    """The box room of n Gaussians through the native stages: (projection, bins, n_contrib)."""
    from gs3lam.bench.boxroom import make_boxroom
    from gs3lam.rasterizer import stages

    s = make_boxroom(n, width, height, device=device)
    cam = stages.Camera(s.viewmat, s.K, width, height, 0.01, 1e10)
    bg = torch.zeros(3, device=device)
    proj = stages.project(s.means, s.quats, s.scales, s.opacities, cam,
                          (s.colors, s.features, bg))  # fmt: skip
    bins = stages.bin_gaussians(proj, cam)
    blended = stages.blend(proj, bins, s.opacities, s.colors, s.features, bg, cam)
    return proj, bins, blended.n_contrib


def summary(hist: torch.Tensor) -> dict[str, float]:
    steps = int(hist.sum())
    busy = int(hist[1:].sum())
    lanes = int((hist * torch.arange(WARP + 1)).sum())

    def share(most_lanes: int) -> float:  # of the steps with a contributor
        return float(hist[1 : most_lanes + 1].sum()) / busy if busy else 0.0

    return {
        "warp_steps": steps,
        "with_contributor": busy,
        "with_contributor_share": busy / steps if steps else 0.0,
        "contributions": lanes,
        "mean_lanes": lanes / busy if busy else 0.0,
        "at_most_2_lanes_share": share(2),
        "at_most_8_lanes_share": share(8),
        "full_warp_share": float(hist[WARP]) / busy if busy else 0.0,
    }


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    p.add_argument("--n", type=int, nargs="+", default=[300_000, 1_000_000])
    p.add_argument("--res", default="1200x680")
    p.add_argument("--device", default="cpu")
    p.add_argument(
        "--batches",
        type=int,
        nargs="+",
        default=[256],
        help="staged entries per barrier to model (the forward blend: 256)",
    )
    p.add_argument("--json", default="bench_results/warp_stats.json")
    a = p.parse_args()
    w, h = (int(v) for v in a.res.split("x"))
    rows = []
    print(f"{'N':>9} {'layout':>11} {'warp steps':>11} {'with any':>9} {'lanes':>6} "
          f"{'<=2':>6} {'<=8':>6} {'full':>6}")  # fmt: skip
    barriers = []  # the blocks' walks against their average warp's (8 x 4 blocks)
    for n in a.n:
        walk = tile_walk(n, w, h, torch.device(a.device))
        for name, hist in contributing_lanes(*walk, w, h).items():
            r = {"n": n, "width": w, "height": h, "layout": name, **summary(hist)}
            rows.append(r)
            print(f"{n:>9} {name:>11} {r['warp_steps']:>11} {r['with_contributor_share']:>9.1%} "
                  f"{r['mean_lanes']:>6.1f} {r['at_most_2_lanes_share']:>6.1%} "
                  f"{r['at_most_8_lanes_share']:>6.1%} {r['full_warp_share']:>6.1%}")  # fmt: skip
        barriers += [{"n": n, "width": w, "height": h, **batch_barriers(*walk, w, h, batch=b)}
                     for b in a.batches]  # fmt: skip
    print(f"\n{'N':>9} {'batch':>6} {'mean warp steps':>16} {'slowest/tile':>13} "
          f"{'slowest/batch':>14}")  # fmt: skip
    for r in barriers:
        m = r["mean_warp_steps"]
        print(f"{r['n']:>9} {r['batch']:>6} {m:>16.0f} {r['tile_slowest_warp_steps'] / m:>12.2f}x "
              f"{r['batch_slowest_warp_steps'] / m:>13.2f}x")  # fmt: skip
    Path(a.json).parent.mkdir(parents=True, exist_ok=True)
    Path(a.json).write_text(json.dumps(
        {"benchmark": "warp_stats", "results": rows, "barriers": barriers}, indent=2))  # fmt: skip
    print(f"wrote {a.json}")


if __name__ == "__main__":
    main()
