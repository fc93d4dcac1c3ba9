"""rasterize(max_intersections=...): the call sized for a given intersection capacity,
which on CUDA does not wait for the GPU. Within the capacity it renders exactly what a
call without one does; past it, or with a non-finite input, it renders NaN and reports
in ``status`` instead of raising."""

from __future__ import annotations

import time

import numpy as np
import pytest
import torch

import gs3lam
from gs3lam.rasterizer import stages
from gs3lam.rasterizer._native import backends

from .scenes import DIFF_INPUTS, call, random_scene, random_upstream, single_tile_crowd

HAS_CUDA = torch.cuda.is_available() and "cuda" in backends()
NO_CUDA = "needs an NVIDIA GPU and a gs3lam CUDA build"
DEVICES = [
    "cpu",
    pytest.param(
        "cuda",
        marks=[
            pytest.mark.cuda,
            pytest.mark.skipif(not HAS_CUDA, reason=NO_CUDA),
        ],
    ),
]
FLOAT_OUTPUTS = ("color", "features", "depth", "alpha")


def rasterize_on(device: str, **fixed):
    """gs3lam.rasterize on `device` with keyword arguments `fixed`, CPU tensors in and out."""

    def fn(*args, **kw):
        moved = [a.to(device) if isinstance(a, torch.Tensor) else a for a in args]
        kw = {k: (v.to(device) if isinstance(v, torch.Tensor) else v) for k, v in kw.items()}
        out = gs3lam.rasterize(*moved, **kw, **fixed)
        fn.last = out
        return out

    return fn


def outputs_and_grads(scene, fn, seed: int = 3):
    leaves = scene.leaves(torch.float32, requires_grad=True)
    out = call(fn, scene, leaves)
    up = random_upstream(scene, seed)
    sum((getattr(out, k) * up[k].to(out.color.device, torch.float32)).sum()
        for k in FLOAT_OUTPUTS).backward()  # fmt: skip
    outputs = {k: getattr(out, k).detach().cpu() for k in FLOAT_OUTPUTS}
    return out, outputs, {k: leaves[k].grad for k in DIFF_INPUTS}


def count_of(scene, device: str) -> int:
    with torch.no_grad():
        return int(call(rasterize_on(device), scene, scene.leaves(torch.float32)).intersections)


@pytest.mark.parametrize("device", DEVICES)
@pytest.mark.parametrize("make", [random_scene, lambda: single_tile_crowd(6000)],
                         ids=["random", "crowded_tile"])  # fmt: skip
def test_a_call_within_its_capacity_renders_what_one_without_does(device, make):
    scene = make()
    exact = count_of(scene, device)
    assert exact > 0
    plain, plain_out, plain_grads = outputs_and_grads(scene, rasterize_on(device))
    for capacity in (exact, exact + 1, 3 * exact + 17):  # exact, and with unused slots
        out, outs, grads = outputs_and_grads(
            scene, rasterize_on(device, max_intersections=capacity)
        )
        assert int(out.status) == 0
        assert int(out.intersections) == exact
        for k in FLOAT_OUTPUTS:  # the same lists in the same order: the same pixels
            assert torch.equal(outs[k], plain_out[k]), (capacity, k)
        for k in DIFF_INPUTS:
            a, b = grads[k], plain_grads[k]
            tol = 0 if device == "cpu" else 1e-5  # CUDA sums with atomics
            assert torch.allclose(a, b, rtol=tol, atol=tol * float(b.abs().max())), (capacity, k)
        out.raise_for_status()  # nothing to raise
    assert int(plain.status) == 0


@pytest.mark.parametrize("device", DEVICES)
@pytest.mark.parametrize("missing", ["one", "half", "all"])  # entries without room
@pytest.mark.parametrize("make", [random_scene, lambda: single_tile_crowd(6000)],
                         ids=["random", "crowded_tile"])  # fmt: skip
def test_a_call_over_its_capacity_renders_nan_and_says_why(device, missing, make):
    scene = make()
    exact = count_of(scene, device)
    capacity = {"one": exact - 1, "half": exact // 2, "all": 0}[missing]
    out, outs, grads = outputs_and_grads(scene, rasterize_on(device, max_intersections=capacity))
    assert int(out.status) & stages.OVERFLOW
    assert int(out.intersections) == exact  # the count it needed, to size the next call
    for k in FLOAT_OUTPUTS:
        assert outs[k].isnan().all(), k
    # No contributor anywhere: the Gaussians get no gradient (the background's is NaN,
    # through the NaN transmittance).
    for k in ("means", "quats", "scales", "opacities", "colors", "features", "viewmat"):
        assert torch.count_nonzero(grads[k]) == 0, k
    with pytest.raises(RuntimeError, match=f"{exact} tile intersections.*max_intersections"):
        out.raise_for_status()


@pytest.mark.parametrize("device", DEVICES)
@pytest.mark.parametrize("capacity", [0, 5])
def test_no_gaussians_with_or_without_room(device, capacity):
    scene = random_scene(n=0)
    out = rasterize_on(device, max_intersections=capacity)(
        scene.means, scene.quats, scene.scales, scene.opacities, scene.colors, scene.viewmat,
        scene.K, scene.width, scene.height,
    )  # fmt: skip
    assert int(out.status) == 0 and int(out.intersections) == 0
    assert torch.equal(out.alpha.cpu(), torch.zeros_like(out.alpha.cpu()))


@pytest.mark.parametrize("value", [-1, 2.5, True, "10", [3], torch.tensor(9, device="meta")])
def test_bad_max_intersections_is_a_value_error_naming_it(value):
    scene = random_scene(n=10)
    with pytest.raises(ValueError, match="max_intersections"):
        call(rasterize_on("cpu", max_intersections=value), scene, scene.leaves(torch.float32))


def test_max_intersections_takes_integers_of_any_kind():
    scene = random_scene(n=50)
    exact = count_of(scene, "cpu")
    for value in (torch.tensor(exact), exact, np.int64(exact)):
        out = call(rasterize_on("cpu", max_intersections=value), scene, scene.leaves(torch.float32))
        assert int(out.status) == 0


# ---------------------------------------------------------------------------- input errors


@pytest.mark.cuda
@pytest.mark.skipif(not HAS_CUDA, reason=NO_CUDA)
@pytest.mark.parametrize("name", ["opacities", "colors", "features"])
def test_cuda_input_errors_of_a_call_with_capacity_come_in_its_status(name):
    scene = random_scene()
    leaves = scene.leaves(torch.float32)
    leaves[name] = leaves[name].clone()
    leaves[name].view(-1)[7] = float("nan")
    fn = rasterize_on("cuda", max_intersections=10 * count_of(scene, "cuda"))
    out = call(fn, scene, leaves)  # no ValueError here: it would need a host sync
    assert int(out.status) & ~stages.OVERFLOW
    assert out.color.isnan().all()
    with pytest.raises(ValueError, match=name):
        out.raise_for_status()


def test_cpu_input_errors_still_raise_with_a_capacity():
    scene = random_scene()
    leaves = scene.leaves(torch.float32)
    leaves["colors"] = leaves["colors"].clone()
    leaves["colors"][3, 1] = float("inf")
    with pytest.raises(ValueError, match="colors"):
        call(rasterize_on("cpu", max_intersections=10**6), scene, leaves)


@pytest.mark.cuda
@pytest.mark.skipif(not HAS_CUDA, reason=NO_CUDA)
def test_cuda_call_with_capacity_does_not_wait_for_the_gpu():
    """Behind ~0.1 s of queued GPU work, a call without a capacity waits for it (its
    intersection count); one with a capacity returns at once, its count still on the GPU."""
    scene = random_scene(n=2000)
    leaves = {k: v.cuda() for k, v in scene.leaves(torch.float32).items()}
    K = scene.K.cuda()
    exact = count_of(scene, "cuda")

    def host_seconds(**kw) -> float:
        torch.cuda.synchronize()
        torch.cuda._sleep(200_000_000)  # about 0.1 s at 2 GHz
        start = time.perf_counter()
        out = gs3lam.rasterize(
            leaves["means"], leaves["quats"], leaves["scales"], leaves["opacities"],
            leaves["colors"], leaves["viewmat"], K, scene.width, scene.height,
            features=leaves["features"], **kw,
        )  # fmt: skip
        seconds = time.perf_counter() - start
        assert isinstance(out.intersections, torch.Tensor) == ("max_intersections" in kw)
        torch.cuda.synchronize()
        return seconds

    host_seconds()  # warm-up
    waited = host_seconds()
    free = host_seconds(max_intersections=2 * exact)
    assert waited > 0.03, f"the premise: a call without a capacity waits ({waited:.4f} s)"
    assert free < 0.5 * waited, f"with a capacity {free:.4f} s, without {waited:.4f} s"
