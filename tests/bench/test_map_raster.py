"""benchmarks/map_raster.py times a finished run's own map from its own poses."""

import json
import subprocess
import sys
from pathlib import Path

import pytest

SCRIPT = Path(__file__).resolve().parents[2] / "benchmarks" / "map_raster.py"


@pytest.fixture(scope="module")
def demo_run(tmp_path_factory):
    """A finished 4-frame demo run, made in its own process. Made inside the test process
    (tests/eval's fixture), it was followed by failures of tests/bench/test_memory.py's RSS
    sampling in two CI runs out of two; the cause was not found."""
    out = tmp_path_factory.mktemp("map_raster") / "run"
    cmd = [sys.executable, "-m", "gs3lam.cli.run", "--config", "demo", "--output", str(out),
           "--device", "cpu", "--no-progress", "data.last_frame=3", "eval.enabled=false",
           "mapping.first_frame_iterations=10", "tracking.iterations=3",
           "mapping.iterations=3"]  # fmt: skip
    # Not from the checkout's root, where -m would import the source folder (no gs3lam._C).
    done = subprocess.run(cmd, capture_output=True, text=True, timeout=300, cwd=out.parent)
    assert done.returncode == 0, done.stderr[-2000:]
    return out


def time_demo_map(run_dir, tmp_path, *args):
    """map_raster.py on the CPU with these arguments: (its JSON, its stdout)."""
    out = tmp_path / "m.json"
    cmd = [sys.executable, str(SCRIPT), str(run_dir), "--device", "cpu", "--json", str(out),
           *args]  # fmt: skip
    done = subprocess.run(cmd, capture_output=True, text=True, timeout=300)
    assert done.returncode == 0, done.stderr[-2000:]
    return json.loads(out.read_text()), done.stdout


def test_map_raster_times_the_three_modes_over_the_chosen_poses(demo_run, tmp_path):
    # With an override after the options (the run's own value), as gs3lam-run takes them.
    result, stdout = time_demo_map(demo_run, tmp_path, "--frames", "3", "--reps", "2",
                                   "data.last_frame=3")  # fmt: skip
    # 4 poses in the run: 3 of them spread over it, first and last included.
    assert result["pose_indices"] == [0, 2, 3] and result["reps"] == 2
    assert (result["width"], result["height"]) == (160, 120) and result["gaussians"] > 1000
    for mode in ("forward", "forward_backward", "pose_backward"):
        assert result[mode]["iters"] == 6 and result[mode]["median_ms"] > 0, mode
        assert mode in stdout


def test_map_raster_refuses_a_folder_that_is_no_run(tmp_path):
    done = subprocess.run([sys.executable, str(SCRIPT), str(tmp_path), "--device", "cpu"],
                          capture_output=True, text=True, timeout=120)  # fmt: skip
    assert done.returncode != 0 and "no config.yaml" in done.stderr


def test_map_raster_times_only_the_modes_asked_for(demo_run, tmp_path):
    # Named twice, pose_backward is timed once: 2 poses x 1 pass.
    result, stdout = time_demo_map(demo_run, tmp_path, "--frames", "2", "--reps", "1",
                                   "--modes", "pose_backward", "pose_backward")  # fmt: skip
    assert result["pose_backward"]["iters"] == 2 and stdout.count("pose_backward") == 1
    assert "forward" not in result and "forward_backward" not in result
