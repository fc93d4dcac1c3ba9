import contextlib
from types import SimpleNamespace

import pytest
import torch

import gs3lam.bench.timing as timing
from gs3lam.bench.boxroom import make_boxroom
from gs3lam.bench.timing import median_ms, time_rasterize

DIFFERENTIABLE_INPUTS = ("means", "quats", "scales", "opacities", "colors", "features", "viewmat")


def test_median_ms_reports_quantiles_of_per_call_times(monkeypatch):
    # A fake clock under which the timed calls take these many ms, in this order.
    durations_ms = [7, 3, 10, 1, 5, 9, 2, 8, 4, 6]
    clock = {"reads": 0, "now_s": 0.0}

    def fake_perf_counter():
        clock["reads"] += 1
        if clock["reads"] % 2 == 0:  # the read after a call
            clock["now_s"] += durations_ms[clock["reads"] // 2 - 1] / 1000
        return clock["now_s"]

    calls = []
    monkeypatch.setattr(timing.time, "perf_counter", fake_perf_counter)
    stats = median_ms(lambda: calls.append(1), warmup=2, iters=10, device="cpu")
    assert len(calls) == 12
    assert clock["reads"] == 20  # warm-up calls are not timed
    assert stats.iters == 10
    assert stats.median_ms == pytest.approx(5.5)
    assert stats.p10_ms == pytest.approx(1.9)
    assert stats.p90_ms == pytest.approx(9.1)


@pytest.mark.parametrize("warmup, iters", [(-1, 5), (0, 0), (1, 2.5)])
def test_median_ms_rejects_bad_counts(warmup, iters):
    with pytest.raises(ValueError, match="warmup" if warmup < 0 else "iters"):
        median_ms(lambda: None, warmup=warmup, iters=iters, device="cpu")


class ToyRasterizer:
    """Differentiable in every float input; records what each call received."""

    def __init__(self):
        self.calls = []

    def __call__(
        self, means, quats, scales, opacities, colors, viewmat, K, width, height, features
    ):
        self.calls.append(
            dict(
                means=means,
                quats=quats,
                scales=scales,
                opacities=opacities,
                colors=colors,
                features=features,
                viewmat=viewmat,
                grad_enabled=torch.is_grad_enabled(),
            )
        )
        total = (
            means.sum()
            + quats.sum()
            + scales.sum()
            + opacities.sum()
            + colors.sum()
            + features.sum()
            + viewmat.sum()
        )
        plane = means.new_ones(height, width, 1) * total
        return SimpleNamespace(
            color=plane.expand(height, width, 3),
            features=plane.expand(height, width, features.shape[1]),
            depth=plane,
            alpha=plane,
            radii=None,
        )


@pytest.mark.parametrize("n_features", [3, 0])
def test_time_rasterize_runs_forward_without_grad_and_backward_into_every_input(n_features):
    scene = make_boxroom(50, 8, 6, n_features)
    toy = ToyRasterizer()
    result = time_rasterize(scene, "cpu", warmup=1, iters=2, rasterize_fn=toy)

    assert len(toy.calls) == 2 * (1 + 2)
    forward_calls, backward_calls = toy.calls[:3], toy.calls[3:]
    assert not any(call["grad_enabled"] for call in forward_calls)
    for call in backward_calls:
        for name in DIFFERENTIABLE_INPUTS:
            assert call[name].requires_grad, name
    last = backward_calls[-1]
    for name in DIFFERENTIABLE_INPUTS:
        assert last[name].grad is not None, name
        assert last[name].grad.shape == last[name].shape, name
    # The caller's scene is left alone.
    assert not scene.means.requires_grad and scene.means.grad is None

    assert result.forward.iters == 2 and result.forward_backward.iters == 2
    assert result.forward.median_ms >= 0 and result.forward_backward.median_ms >= 0
    # CPU: sampled RSS growth (gs3lam.bench.memory), a byte count where /proc is readable.
    for peak in (result.peak_memory_forward_bytes, result.peak_memory_forward_backward_bytes):
        assert peak is None or (isinstance(peak, int) and peak >= 0)
    assert set(result.as_dict()) == {
        "forward",
        "forward_backward",
        "peak_memory_forward_bytes",
        "peak_memory_forward_backward_bytes",
    }


def test_memory_is_sampled_around_the_first_warm_up_call_only(monkeypatch):
    # The CPU sampler is a thread waking every millisecond: running it during the timed
    # calls slowed them on a 2-core machine. Each phase's first call is measured, then
    # the remaining warm-up calls and the timed calls run without it.
    sampling = {"on": False, "blocks": 0}

    @contextlib.contextmanager
    def fake_measure(device):
        sampling["on"] = True
        sampling["blocks"] += 1
        yield SimpleNamespace(bytes=123)
        sampling["on"] = False

    monkeypatch.setattr(timing, "measure_peak_memory", fake_measure)
    seen = []
    toy = ToyRasterizer()

    def recording(**kwargs):
        seen.append(sampling["on"])
        return toy(**kwargs)

    result = time_rasterize(
        make_boxroom(50, 8, 6, 3), "cpu", warmup=2, iters=3, rasterize_fn=recording
    )
    assert seen == [True, False, False, False, False] * 2
    assert sampling["blocks"] == 2
    assert result.peak_memory_forward_bytes == result.peak_memory_forward_backward_bytes == 123

    # Without warm-up there is no call to measure: no sampler, no figure.
    sampling["blocks"] = 0
    seen.clear()
    result = time_rasterize(
        make_boxroom(50, 8, 6, 3), "cpu", warmup=0, iters=2, rasterize_fn=recording
    )
    assert seen == [False] * 4 and sampling["blocks"] == 0
    assert result.peak_memory_forward_bytes is None
