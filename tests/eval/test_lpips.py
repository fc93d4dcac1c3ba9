"""LPIPS is used only with the package and its weights already present, else skipped."""

from __future__ import annotations

import sys
import types

import pytest
import torch

from gs3lam.eval import lpips_metric

CPU = torch.device("cpu")


def test_skipped_without_the_package(monkeypatch):
    monkeypatch.setattr(lpips_metric, "installed", lambda name: name != "lpips")
    metric, reason = lpips_metric.load_lpips(CPU)
    assert metric is None
    assert reason.startswith("skipped: ") and "lpips package is not installed" in reason


def test_skipped_without_local_weights_and_nothing_downloaded(monkeypatch, tmp_path):
    monkeypatch.setattr(lpips_metric, "installed", lambda name: True)
    monkeypatch.setattr(torch.hub, "get_dir", lambda: str(tmp_path))
    metric, reason = lpips_metric.load_lpips(CPU)
    assert metric is None and reason.startswith("skipped: ")
    assert str(tmp_path / "checkpoints" / lpips_metric.ALEXNET_FILE) in reason
    assert list(tmp_path.iterdir()) == []  # nothing fetched into the cache


def test_with_weights_present_the_network_sees_images_in_minus_one_one(monkeypatch, tmp_path):
    """A stand-in for the lpips package: the metric is its output on [-1, 1] inputs."""
    (tmp_path / "checkpoints").mkdir()
    (tmp_path / "checkpoints" / lpips_metric.ALEXNET_FILE).write_bytes(b"")
    monkeypatch.setattr(lpips_metric, "installed", lambda name: True)
    monkeypatch.setattr(torch.hub, "get_dir", lambda: str(tmp_path))

    class FakeLPIPS(torch.nn.Module):
        def __init__(self, net, verbose):
            super().__init__()
            assert net == "alex"

        def forward(self, a, b):
            assert a.shape == (1, 3, 4, 5) and a.min() >= -1 and a.max() <= 1
            return (a - b).abs().mean()

    monkeypatch.setitem(sys.modules, "lpips", types.SimpleNamespace(LPIPS=FakeLPIPS))
    metric, reason = lpips_metric.load_lpips(CPU)
    assert reason == ""
    a, b = torch.full((4, 5, 3), 0.25), torch.full((4, 5, 3), 0.75)
    assert metric(a, b) == pytest.approx(1.0)  # |(2 * 0.25 - 1) - (2 * 0.75 - 1)|
