"""benchmarks/profile_slam.py runs on the demo scene and ranks real ops."""

import json
import subprocess
import sys
from pathlib import Path

SCRIPT = Path(__file__).resolve().parents[2] / "benchmarks" / "profile_slam.py"


def test_profile_slam_on_the_demo_writes_its_ranking(tmp_path):
    out = tmp_path / "p.json"
    cmd = [sys.executable, str(SCRIPT), "demo", "mapping.first_frame_iterations=10",
           "tracking.iterations=4", "mapping.iterations=3", "run.device=cpu",
           "--frames", "1", "--rows", "5", "--json", str(out)]  # fmt: skip
    done = subprocess.run(cmd, capture_output=True, text=True, timeout=300)
    assert done.returncode == 0, done.stderr[-2000:]
    result = json.loads(out.read_text())
    assert result["frame"] == 1 and result["device"] == "cpu"
    assert len(result["ops"]) == 5
    ms = [op["ms"] for op in result["ops"]]
    assert ms == sorted(ms, reverse=True) and ms[0] > 0
    # 4 tracking + 3 mapping iterations: one rasterizer forward each (plus evaluation renders)
    forward = [op for op in result["ops"] if op["op"] == "RasterizeGaussians"]
    assert forward and forward[0]["calls"] >= 7
    assert 0 < result["gs3lam_percent"] <= 100
    assert "rasterizer" in done.stdout
