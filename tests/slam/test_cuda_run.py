"""A short SLAM run on the GPU: every stage of the system on CUDA tensors (marked cuda)."""

from __future__ import annotations

import json

import pytest
import torch

from gs3lam.cli import run as cli
from gs3lam.rasterizer._native import backends

pytestmark = [
    pytest.mark.cuda,
    pytest.mark.skipif(
        not torch.cuda.is_available() or "cuda" not in backends(),
        reason="needs an NVIDIA GPU and a gs3lam build with the CUDA backend",
    ),
]


def test_demo_frames_run_on_cuda(tmp_path):
    out = tmp_path / "run"
    argv = ["--config", "demo", "--device", "cuda", "--output", str(out), "--no-progress",
            "data.last_frame=5", "tracking.iterations=10", "mapping.iterations=10",
            "mapping.first_frame_iterations=50", "eval.plots=false"]  # fmt: skip
    assert cli.main(argv) == 0
    metrics = json.loads((out / "metrics.json").read_text())
    assert metrics["device"].startswith("cuda")
    assert metrics["ate_rmse_cm"] < 5.0 and metrics["psnr_db"] > 15.0
