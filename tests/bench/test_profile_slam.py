"""benchmarks/profile_slam.py runs on the demo scene and ranks real ops."""

import importlib.util
import json
import subprocess
import sys
from pathlib import Path
from types import SimpleNamespace

from torch.autograd import DeviceType

SCRIPT = Path(__file__).resolve().parents[2] / "benchmarks" / "profile_slam.py"
spec = importlib.util.spec_from_file_location("profile_slam", SCRIPT)
profile_slam = importlib.util.module_from_spec(spec)
spec.loader.exec_module(profile_slam)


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


def test_profile_slam_starts_from_a_runs_checkpoint(tmp_path):
    small = ["mapping.first_frame_iterations=5", "tracking.iterations=2", "mapping.iterations=2",
             "run.device=cpu"]  # fmt: skip
    run_dir = tmp_path / "run"
    run = [sys.executable, "-m", "gs3lam.cli.run", "--config", "demo", *small,
           "data.last_frame=2", "eval.enabled=false", "--output", str(run_dir),
           "--no-progress"]  # fmt: skip
    # Not from the repository root, whose source tree (no native module) -m would import.
    done = subprocess.run(run, capture_output=True, text=True, timeout=300, cwd=tmp_path)
    assert done.returncode == 0, done.stderr[-2000:]
    out = tmp_path / "p.json"
    # An override after the options too, as gs3lam-run takes them.
    cmd = [sys.executable, str(SCRIPT), "demo", *small[:-1], "--checkpoint", str(run_dir),
           "--frames", "0", "--rows", "3", "--json", str(out), small[-1]]  # fmt: skip
    done = subprocess.run(cmd, capture_output=True, text=True, timeout=300)
    assert done.returncode == 0, done.stderr[-2000:]
    assert json.loads(out.read_text())["frame"] == 3  # the run's frames 0-2 were not redone


def test_on_cuda_an_operator_and_the_kernels_it_launched_are_counted_once():
    def event(key, device_type, device_us, cpu_us):
        return SimpleNamespace(
            key=key, device_type=device_type, self_device_time_total=device_us,
            self_cpu_time_total=cpu_us)  # fmt: skip

    averages = [
        event("RasterizeGaussians", DeviceType.CPU, 150.0, 40.0),  # its kernels' time, again
        event("gs3lam::cuda::blend_forward_kernel", DeviceType.CUDA, 100.0, 0.0),
        event("gs3lam::cuda::project_forward_kernel", DeviceType.CUDA, 50.0, 0.0),
        event("Memset (Device)", DeviceType.CUDA, 5.0, 0.0),
        event("aten::empty", DeviceType.CPU, 0.0, 3.0),
    ]
    kernels = profile_slam.ranked_events(averages, cuda=True)
    assert [e.key for e in kernels] == [
        "gs3lam::cuda::blend_forward_kernel", "gs3lam::cuda::project_forward_kernel",
        "Memset (Device)"]  # fmt: skip
    assert sum(e.self_device_time_total for e in kernels) == 155.0
    ops = profile_slam.ranked_events(averages, cuda=False)
    assert [e.key for e in ops] == ["RasterizeGaussians", "aten::empty"]
