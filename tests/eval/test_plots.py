"""Plots of an evaluation without ground truth or semantics, and the message without
matplotlib."""

from __future__ import annotations

import importlib
import sys

import numpy as np
import pytest

from gs3lam.eval.run_eval import Evaluation, FrameSample

pytest.importorskip("matplotlib", reason="matplotlib (the plots extra) is not installed")


def test_plots_of_a_run_without_ground_truth_or_labels(tmp_path):
    from gs3lam.eval.plots import write_plots

    n = 6
    est = np.stack([np.eye(4)] * n)
    est[:, 0, 3] = np.linspace(0, 0.5, n)
    est[:, 1, 3] = np.sin(np.linspace(0, 1, n))
    rgb = np.random.default_rng(0).uniform(0, 1, (12, 16, 3))
    depth = np.full((12, 16), 2.0)
    ev = Evaluation(
        metrics={},
        est_c2w=est,
        gt_c2w=None,
        per_frame={
            "psnr_db": {0: 30.0, 3: 28.0},
            "gaussians": {i: 100.0 + i for i in range(n)},
            "tracking_loss": {i: 1.0 / (i + 1) for i in range(1, n)},
        },  # fmt: skip
        samples=[FrameSample(0, rgb, depth, None, rgb, depth, None)],
    )
    written = {p.name for p in write_plots(ev, tmp_path / "plots")}
    # No confusion matrix without labels; everything else is drawn.
    assert written == {"trajectory_top.png", "trajectory_3d.png", "per_frame_metrics.png",
                       "losses.png", "gaussians.png", "renders.png"}  # fmt: skip
    assert all((tmp_path / "plots" / name).stat().st_size > 1000 for name in written)


def test_missing_matplotlib_says_what_to_install(monkeypatch):
    monkeypatch.setitem(sys.modules, "matplotlib.figure", None)  # import fails
    monkeypatch.delitem(sys.modules, "gs3lam.eval.plots", raising=False)
    with pytest.raises(ImportError, match=r"pip install 'gs3lam\[plots\]'"):
        importlib.import_module("gs3lam.eval.plots")
