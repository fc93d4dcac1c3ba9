"""benchmarks/warp_stats.py: the lanes it counts per warp, on a Gaussian placed by hand and
against a pixel-by-pixel count on the box room."""

import importlib.util
import json
import math
import subprocess
import sys
from pathlib import Path
from types import SimpleNamespace

import torch

SCRIPT = Path(__file__).resolve().parents[2] / "benchmarks" / "warp_stats.py"
spec = importlib.util.spec_from_file_location("warp_stats", SCRIPT)
warp_stats = importlib.util.module_from_spec(spec)
spec.loader.exec_module(warp_stats)


def test_a_small_gaussian_meets_one_8x4_block_but_two_16x2_rows():
    # sigma 0.5 px at pixel (4, 2): alpha >= 1/255 on its 3 x 3 pixels only (q <= 8 there).
    proj = SimpleNamespace(
        means2d=torch.tensor([[4.0, 2.0]]), conics=torch.tensor([[4.0, 0.0, 4.0]]),
        opacities=torch.tensor([0.9]),
    )  # fmt: skip
    bins = SimpleNamespace(sorted_ids=torch.tensor([0], dtype=torch.int32),
                           tile_starts=torch.tensor([0, 1]))  # fmt: skip
    n_contrib = torch.ones(16, 16, dtype=torch.int32)
    hist = warp_stats.contributing_lanes(proj, bins, n_contrib, 16, 16)
    rows = torch.zeros(33, dtype=torch.int64)
    rows[0], rows[3], rows[6] = 6, 1, 1  # pixel row 1 in warp 0; rows 2 and 3 in warp 1
    blocks = torch.zeros(33, dtype=torch.int64)
    blocks[0], blocks[9] = 7, 1  # columns 3-5, rows 1-3: all in the first 8 x 4 block
    assert torch.equal(hist["rows 16x2"], rows)
    assert torch.equal(hist["blocks 8x4"], blocks)
    # A pixel past its n_contrib takes nothing.
    n_contrib[2, 4] = 0
    assert warp_stats.summary(warp_stats.contributing_lanes(
        proj, bins, n_contrib, 16, 16)["blocks 8x4"])["contributions"] == 8  # fmt: skip


def test_counts_match_a_pixel_by_pixel_count_on_the_box_room():
    w, h = 40, 24  # partial tiles on both axes
    proj, bins, n_contrib = warp_stats.tile_walk(400, w, h, torch.device("cpu"))
    hist = warp_stats.contributing_lanes(proj, bins, n_contrib, w, h)

    expected = 0
    ids, starts = bins.sorted_ids.long(), bins.tile_starts
    for y in range(h):
        for x in range(w):
            tile = (y // 16) * 3 + x // 16
            entries = ids[int(starts[tile]) : int(starts[tile + 1])][: n_contrib[y, x]]
            for g in entries.tolist():
                dx, dy = x - float(proj.means2d[g, 0]), y - float(proj.means2d[g, 1])
                a, b, c = proj.conics[g].tolist()
                power = -0.5 * (a * dx * dx + c * dy * dy) - b * dx * dy
                alpha = min(0.99, float(proj.opacities[g]) * math.exp(min(power, 0.0)))
                expected += power >= -4.5 and alpha >= 1 / 255
    assert expected > 100  # the scene is seen
    entries = int(bins.sorted_ids.numel())
    for name, counts in hist.items():
        r = warp_stats.summary(counts)
        assert r["contributions"] == expected, name
        assert r["warp_steps"] == 8 * entries, name


def test_the_script_prints_and_writes_both_layouts(tmp_path):
    out = tmp_path / "w.json"
    cmd = [sys.executable, str(SCRIPT), "--n", "500", "--res", "48x32", "--json", str(out)]
    done = subprocess.run(cmd, capture_output=True, text=True, timeout=120, cwd=tmp_path)
    assert done.returncode == 0, done.stderr[-2000:]
    rows = json.loads(out.read_text())["results"]
    assert [r["layout"] for r in rows] == ["rows 16x2", "blocks 8x4"]
    assert rows[0]["contributions"] == rows[1]["contributions"] > 0
    assert "blocks 8x4" in done.stdout


def test_barriers_wait_for_the_slowest_warp_of_each_batch():
    # Two Gaussians of sigma 0.5 px in one tile: the first in warp 0's pixels (top left),
    # the second in warp 7's (bottom right); each is one warp's only step.
    proj = SimpleNamespace(
        means2d=torch.tensor([[2.0, 1.0], [13.0, 14.0]]),
        conics=torch.tensor([[4.0, 0.0, 4.0], [4.0, 0.0, 4.0]]),
        opacities=torch.tensor([0.9, 0.9]),
    )  # fmt: skip
    bins = SimpleNamespace(sorted_ids=torch.tensor([0, 1], dtype=torch.int32),
                           tile_starts=torch.tensor([0, 2]))  # fmt: skip
    n_contrib = torch.full((16, 16), 2, dtype=torch.int32)
    one_batch = warp_stats.batch_barriers(proj, bins, n_contrib, 16, 16, batch=256)
    assert one_batch["mean_warp_steps"] == 2 / 8
    assert one_batch["tile_slowest_warp_steps"] == 1  # without barriers: in parallel
    assert one_batch["batch_slowest_warp_steps"] == 1
    # A barrier after each entry: the block waits for warp 0, then for warp 7.
    assert warp_stats.batch_barriers(proj, bins, n_contrib, 16, 16, batch=1)[
        "batch_slowest_warp_steps"] == 2  # fmt: skip
