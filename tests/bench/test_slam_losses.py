"""benchmarks/slam_losses.py times both forms of each SLAM loss piece and writes them."""

import json
import subprocess
import sys
from pathlib import Path

SCRIPT = Path(__file__).resolve().parents[2] / "benchmarks" / "slam_losses.py"


def run(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, str(SCRIPT), *args], capture_output=True, text=True,
                          timeout=300)  # fmt: skip


def test_every_piece_is_timed_in_both_forms(tmp_path):
    out = tmp_path / "losses.json"
    done = run("--res", "24x16", "40x8", "--iters", "2", "--warmup", "1", "--json", str(out))
    assert done.returncode == 0, done.stderr[-2000:]
    result = json.loads(out.read_text())
    assert result["device"] == "cpu" and result["classes"] == 12
    rows = result["results"]
    ce = "decoder + cross-entropy"
    assert {(r["piece"], r["form"]) for r in rows} == {
        ("ssim", "ssim_to"), ("ssim", "torch ops"), (ce, "class-major"), (ce, "[H, W, K]"),
        ("median", "selection"), ("median", "sort")}  # fmt: skip
    assert len(rows) == 12 and {(r["width"], r["height"]) for r in rows} == {(24, 16), (40, 8)}
    assert all(r["ms"] > 0 for r in rows)
    assert "decoder + cross-entropy" in done.stdout


def test_a_bad_size_is_named():
    done = run("--res", "640by480", "--json", "/dev/null")
    assert done.returncode == 2 and "640by480" in done.stderr
