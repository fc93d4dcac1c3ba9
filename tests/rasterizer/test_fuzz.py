"""Hostile inputs to gs3lam.rasterize (tests/rasterizer/fuzz.py), run in child processes.

A segfault or a hang in the native code would kill or stall pytest, so the cases run in a
child that reports each case as it starts and ends. Every case must end in a ValueError
naming the argument, or in a render whose outputs and gradients are all finite; which of
the two is the documented behaviour (gs3lam/rasterizer/validation.py):

- non-finite camera, clip planes or image size, and non-finite appearance (opacities,
  colors, features, background): ValueError naming the argument;
- non-finite or degenerate geometry (means, quats, scales), Gaussians at or behind the
  camera centre: the Gaussian is culled (radius 0), the rest renders;
- out-of-range but finite values (negative scales or opacities, huge colours): a finite
  render (scales are squared, alpha is clamped to [0, 0.99]).
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

import gs3lam

from . import fuzz

FUZZ = Path(fuzz.__file__)
REPO = FUZZ.parents[2]
# The child imports gs3lam from where this process found it (installed in CI, the checkout
# in development).
PKG_PARENT = Path(gs3lam.__file__).resolve().parents[1]
TIMEOUT_S = 180

# Case -> the argument its ValueError must name.
VALUE_ERRORS = {
    **{f"{v} in {name}": name for name in ("viewmat", "K", "opacities", "colors", "features",
                                           "background") for v in ("nan", "inf", "-inf")},
    "zero width": "width",
    "negative height": "height",
    "float width": "width",
    "width beyond 32768": "width",
    "near 0": "near",
    "near nan": "near",
    "far below near": "far",
    "viewmat not rigid (scaled)": "viewmat",
    "viewmat bad last row": "viewmat",
    "K zero focal": "K",
    "3M gaussians beyond an address-space limit": "means",
}  # fmt: skip
# Case -> how many Gaussians must be culled (the broken ones).
CULLED = {
    **{f"{v} in {g}": 3 for g in ("means", "quats", "scales") for v in ("nan", "inf", "-inf")},
    "all means nan": 60,
    "zero quaternions": 5,
    "tiny quaternions 1e-30": 5,
    "huge coordinates 1e30": 5,
    "huge coordinates 3e38": 5,
    "huge depth, on axis": 5,
    "far off axis 1e20": 5,
    "huge scales 1e30": 5,
    "at the camera centre": 8,
    "just in front of the camera 1e-6": 8,
}  # fmt: skip


def run_children(names: list[str]) -> dict[str, dict]:
    """Runs fuzz.py on `names` in one child; a crash or hang fails with the case that caused it."""
    path = os.pathsep.join(filter(None, [str(PKG_PARENT), os.environ.get("PYTHONPATH")]))
    env = {**os.environ, "PYTHONPATH": path, "OMP_NUM_THREADS": "1"}
    try:
        proc = subprocess.run([sys.executable, str(FUZZ), *names], capture_output=True, text=True,
                              timeout=TIMEOUT_S, env=env, cwd=FUZZ.parent)  # fmt: skip
        stdout, rc = proc.stdout, proc.returncode
    except subprocess.TimeoutExpired as exc:
        stdout, rc = exc.stdout or "", "timeout"
        stdout = stdout.decode() if isinstance(stdout, bytes) else stdout
    events = [json.loads(line) for line in stdout.splitlines() if line.startswith("{")]
    done = {e["case"]: e for e in events if e["event"] == "done"}
    started = [e["case"] for e in events if e["event"] == "start"]
    unfinished = [c for c in started if c not in done]
    assert rc == 0 and not unfinished, (
        f"the fuzz child ended with {rc} during case {unfinished}: "
        f"reproduce with `python {FUZZ.relative_to(REPO)} '{unfinished[0] if unfinished else ''}'`"
        f"\n{proc.stderr if rc != 'timeout' else ''}"
    )
    return done


@pytest.fixture(scope="module")
def results() -> dict[str, dict]:
    return run_children(list(fuzz.CASES))


def check_result(name: str, r: dict) -> None:
    if name in VALUE_ERRORS:
        assert r["outcome"] == "ValueError", r
        assert VALUE_ERRORS[name] in r["message"], r
        assert "\n" not in r["message"]
        return
    assert r["outcome"] == "rendered", r
    assert all(r["outputs_finite"].values()), r
    assert all(r["grads_finite"].values()), r
    assert r["grads_missing"] == [], r
    low, high = r["alpha_range"]
    assert 0.0 <= low <= high <= 1.0, r
    assert r["culled"] >= CULLED.get(name, 0), r


@pytest.mark.parametrize("name", list(fuzz.CASES))
def test_fuzz_case(results, name):
    check_result(name, results[name])


@pytest.mark.parametrize("name", list(fuzz.ALONE))
def test_fuzz_case_alone(name):
    check_result(name, run_children([name])[name])


@pytest.mark.parametrize("seed", [1, 2, 3])
def test_random_corruption_of_every_input(seed):
    """Seeded random mixtures: NaN, inf, 0, huge and negative values sprinkled over all inputs
    at once. Whatever the mix, the call ends in a ValueError or a finite render."""
    import torch

    g = torch.Generator().manual_seed(seed)
    values = [float("nan"), float("inf"), -float("inf"), 0.0, -1.0, 1e30, -1e30, 1e-30]
    scene = fuzz.base_scene(seed)
    for name in fuzz.GAUSSIAN_INPUTS + fuzz.CAMERA_INPUTS:
        t = scene[name].view(-1)
        hits = torch.randint(0, t.numel(), (max(1, t.numel() // 20),), generator=g)
        for h in hits.tolist():
            if torch.rand(1, generator=g) < 0.3:
                t[h] = values[int(torch.randint(0, len(values), (1,), generator=g))]
    leaves = {k: v.clone().requires_grad_(k in fuzz.DIFF) for k, v in scene.items()
              if isinstance(v, torch.Tensor)}  # fmt: skip
    try:
        out = fuzz_call(leaves)
    except ValueError as exc:
        assert any(name in str(exc) for name in fuzz.GAUSSIAN_INPUTS + fuzz.CAMERA_INPUTS)
        return
    loss = sum((getattr(out, k) ** 2).sum() for k in ("color", "features", "depth", "alpha"))
    loss.backward()
    assert all(bool(torch.isfinite(v.grad).all()) for v in leaves.values() if v.grad is not None)


def fuzz_call(leaves):
    import gs3lam

    return gs3lam.rasterize(
        leaves["means"], leaves["quats"], leaves["scales"], leaves["opacities"], leaves["colors"],
        leaves["viewmat"], leaves["K"], fuzz.WIDTH, fuzz.HEIGHT, features=leaves["features"],
        background=leaves["background"],
    )  # fmt: skip


def test_memory_check_in_process(monkeypatch):
    """The CPU memory estimate refuses a call that cannot fit, naming means, width and height."""
    import torch

    from gs3lam.rasterizer import validation

    monkeypatch.setattr(validation, "available_cpu_memory", lambda: 100 * 2**20)
    with pytest.raises(ValueError, match=r"means has 3000000 Gaussians.*40x30"):
        validation.check_memory(3_000_000, 4, 40, 30, torch.device("cpu"))
    validation.check_memory(1000, 4, 40, 30, torch.device("cpu"))  # small: not even looked up
    monkeypatch.setattr(validation, "available_cpu_memory", lambda: None)  # unknown: no refusal
    validation.check_memory(3_000_000, 4, 40, 30, torch.device("cpu"))


def test_available_cpu_memory_is_plausible():
    from gs3lam.rasterizer.validation import available_cpu_memory

    avail = available_cpu_memory()
    assert avail is None or 0 < avail < 2**50
