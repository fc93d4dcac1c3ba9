"""benchmarks/profile_stages.py times every rasterizer stage and, with --host, says where a
forward call's host time goes."""

import json
import subprocess
import sys
from pathlib import Path

SCRIPT = Path(__file__).resolve().parents[2] / "benchmarks" / "profile_stages.py"


def test_stages_and_host_tables(tmp_path):
    out = tmp_path / "stages.json"
    done = subprocess.run(
        [sys.executable, str(SCRIPT), "--device", "cpu", "--n", "500", "--res", "48x32",
         "--iters", "2", "--host", "--timeline", "--json", str(out)],
        capture_output=True, text=True, timeout=300,
    )  # fmt: skip
    assert done.returncode == 0, done.stderr[-2000:]
    result = json.loads(out.read_text())
    assert result["blend"] > 0 and result["host ms per forward call (incl. sync)"] > 0
    # Timings only exist and are positive: at 500 Gaussians on a busy 2-core machine a
    # forward+backward call can time below the blend stage alone.
    assert result["rasterize() forward+backward"] > 0
    assert result["ms per forward+backward call, no sync"] > 0
    assert result["intersections"] > 0
    assert "Self CPU" in done.stdout  # the torch.profiler table
    assert "(per forward call)" in done.stdout and "blend_forward_cpu" in done.stdout
    timeline = done.stdout.split("event (one forward call, under the profiler)")[1]
    assert "RasterizeGaussians" in timeline and "host" in timeline
