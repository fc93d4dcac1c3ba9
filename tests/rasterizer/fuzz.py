"""Hostile inputs for gs3lam.rasterize, run one by one in a child process by test_fuzz.py.

Each case builds the arguments of one call from a seeded random scene and breaks one
thing. The child prints one JSON line per case *before* it runs it ("start") and one
after ("done", with what happened), so a segfault or hang is pinned to its case:
the parent sees a "start" without its "done".

    python tests/rasterizer/fuzz.py [case ...]      # all cases when none is named
"""

from __future__ import annotations

import json
import math
import sys
from collections.abc import Callable

import torch

NAN, INF = float("nan"), float("inf")
WIDTH, HEIGHT = 40, 30
GAUSSIAN_INPUTS = ("means", "quats", "scales", "opacities", "colors", "features", "background")
CAMERA_INPUTS = ("viewmat", "K")
# Which inputs get gradients in the fuzz call (K is not differentiated).
DIFF = GAUSSIAN_INPUTS + ("viewmat",)


def base_scene(seed: int, n: int = 60, isotropic: bool = False) -> dict:
    """n random Gaussians 1.5-4 m in front of an identity camera, 4 feature channels."""
    g = torch.Generator().manual_seed(seed)
    z = 1.5 + 2.5 * torch.rand(n, generator=g)
    f = 40.0
    u = WIDTH * torch.rand(n, generator=g)
    v = HEIGHT * torch.rand(n, generator=g)
    means = torch.stack([(u - WIDTH / 2) * z / f, (v - HEIGHT / 2) * z / f, z], dim=-1)
    return {
        "means": means,
        "quats": torch.randn(n, 4, generator=g),
        "scales": 0.02 + 0.1 * torch.rand(n, 1 if isotropic else 3, generator=g),
        "opacities": 0.1 + 0.8 * torch.rand(n, generator=g),
        "colors": torch.rand(n, 3, generator=g),
        "features": torch.randn(n, 4, generator=g),
        "background": torch.rand(3, generator=g),
        "viewmat": torch.eye(4),
        "K": torch.tensor([[f, 0.0, (WIDTH - 1) / 2], [0.0, f, (HEIGHT - 1) / 2], [0, 0, 1.0]]),
        "width": WIDTH,
        "height": HEIGHT,
    }


def poke(name: str, value: float, rows: int = 3) -> Callable[[int], dict]:
    """A scene with `value` in a few random entries of input `name` (rows for [N, ...])."""

    def make(seed: int) -> dict:
        s = base_scene(seed)
        t = s[name].clone()
        g = torch.Generator().manual_seed(seed + 1)
        flat = t.view(-1) if name in CAMERA_INPUTS + ("background",) else t.view(t.shape[0], -1)
        if flat.dim() == 1:
            flat[torch.randint(0, flat.numel(), (1,), generator=g)] = value
        else:
            for r in torch.randperm(flat.shape[0], generator=g)[:rows]:
                flat[r, torch.randint(0, flat.shape[1], (1,), generator=g)] = value
        s[name] = t
        return s

    return make


def with_rows(**edits: Callable[[torch.Tensor], torch.Tensor]) -> Callable[[int], dict]:
    """A scene whose inputs are replaced by edit(input) (each edit gets a clone)."""

    def make(seed: int) -> dict:
        s = base_scene(seed)
        for name, edit in edits.items():
            s[name] = edit(s[name].clone())
        return s

    return make


def _set_rows(rows: slice, value) -> Callable[[torch.Tensor], torch.Tensor]:
    def edit(t: torch.Tensor) -> torch.Tensor:
        t[rows] = value
        return t

    return edit


def _isotropic(scale: float) -> Callable[[int], dict]:
    def make(seed: int) -> dict:
        s = base_scene(seed, isotropic=True)
        s["scales"][:5] = scale
        return s

    return make


def _camera_centre(offset: float) -> Callable[[int], dict]:
    """Some Gaussians exactly at (offset 0) or just in front of the camera centre."""

    def make(seed: int) -> dict:
        s = base_scene(seed)
        s["means"][:5] = torch.tensor([0.0, 0.0, offset])
        s["means"][5:8] = torch.tensor([1e-4, -1e-4, offset])
        return s

    return make


def _empty(seed: int) -> dict:
    s = base_scene(seed, n=0)
    s["features"] = torch.zeros(0, 4)
    return s


def _no_features(seed: int) -> dict:
    s = base_scene(seed)
    s["features"] = torch.zeros(s["means"].shape[0], 0)
    return s


def _tiny_image(width: int, height: int) -> Callable[[int], dict]:
    def make(seed: int) -> dict:
        s = base_scene(seed)
        s["width"], s["height"] = width, height
        s["K"] = torch.tensor([[40.0, 0, (width - 1) / 2], [0, 40.0, (height - 1) / 2], [0, 0, 1]])
        return s

    return make


def _size(width, height) -> Callable[[int], dict]:
    def make(seed: int) -> dict:
        s = base_scene(seed)
        s["width"], s["height"] = width, height
        return s

    return make


def _many(n: int) -> Callable[[int], dict]:
    """n small isotropic Gaussians spread over the image: a large but affordable call."""

    def make(seed: int) -> dict:
        return base_scene(seed, n=n, isotropic=True)

    return make


def _all_covering(seed: int) -> dict:
    """Every Gaussian covers the whole image: the most tile intersections per Gaussian."""
    s = base_scene(seed, n=2000, isotropic=True)
    s["scales"][:] = 50.0
    return s


def _beyond_memory(seed: int) -> dict:
    """3 million Gaussians that fit, under an address-space limit that their render buffers
    do not: must be a ValueError before anything is allocated. Run it last (or alone):
    the limit stays for the rest of the process."""
    import resource

    s = base_scene(seed, n=3_000_000, isotropic=True)
    with open("/proc/self/statm", encoding="ascii") as f:
        used = int(f.read().split()[0]) * resource.getpagesize()
    resource.setrlimit(resource.RLIMIT_AS, (used + 300 * 2**20, resource.RLIM_INFINITY))
    return s


def _clip(near, far) -> Callable[[int], dict]:
    def make(seed: int) -> dict:
        s = base_scene(seed)
        s["near"], s["far"] = near, far
        return s

    return make


def _build_cases() -> dict[str, Callable[[int], dict]]:
    cases: dict[str, Callable[[int], dict]] = {}
    for name in GAUSSIAN_INPUTS + CAMERA_INPUTS:
        for label, value in (("nan", NAN), ("inf", INF), ("-inf", -INF)):
            cases[f"{label} in {name}"] = poke(name, value)
    cases["all means nan"] = with_rows(means=_set_rows(slice(None), NAN))
    cases["zero scales"] = with_rows(scales=_set_rows(slice(0, 5), 0.0))
    cases["negative scales"] = with_rows(scales=_set_rows(slice(0, 5), -0.05))
    cases["zero isotropic scales"] = _isotropic(0.0)
    cases["negative isotropic scales"] = _isotropic(-0.05)
    cases["tiny scales 1e-30"] = with_rows(scales=_set_rows(slice(0, 5), 1e-30))
    cases["huge scales 1e30"] = with_rows(scales=_set_rows(slice(0, 5), 1e30))
    cases["zero quaternions"] = with_rows(quats=_set_rows(slice(0, 5), 0.0))
    cases["tiny quaternions 1e-30"] = with_rows(quats=_set_rows(slice(0, 5), 1e-30))
    cases["huge quaternions 1e30"] = with_rows(quats=_set_rows(slice(0, 5), 1e30))
    cases["huge coordinates 1e30"] = with_rows(means=_set_rows(slice(0, 5), 1e30))
    cases["huge coordinates 3e38"] = with_rows(means=_set_rows(slice(0, 5), 3e38))
    cases["huge depth, on axis"] = with_rows(
        means=_set_rows(slice(0, 5), torch.tensor([0.0, 0.0, 1e30]))
    )
    cases["far off axis 1e20"] = with_rows(
        means=_set_rows(slice(0, 5), torch.tensor([1e20, -1e20, 2.0]))
    )
    cases["at the camera centre"] = _camera_centre(0.0)
    cases["just in front of the camera 1e-6"] = _camera_centre(1e-6)
    cases["at the near plane"] = _camera_centre(0.01)
    cases["opacity 0 and 1"] = with_rows(opacities=lambda o: torch.where(o > 0.5, 1.0, 0.0))
    cases["opacity out of range"] = with_rows(opacities=_set_rows(slice(0, 5), 7.0))
    cases["negative opacity"] = with_rows(opacities=_set_rows(slice(0, 5), -1.0))
    cases["huge colours 1e30"] = with_rows(colors=_set_rows(slice(0, 5), 1e30))
    cases["no gaussians"] = _empty
    cases["no feature channels"] = _no_features
    cases["1x1 image"] = _tiny_image(1, 1)
    cases["1x2000 image"] = _tiny_image(1, 2000)
    cases["zero width"] = _size(0, HEIGHT)
    cases["negative height"] = _size(WIDTH, -3)
    cases["float width"] = _size(40.5, HEIGHT)
    cases["width beyond 32768"] = _size(40000, HEIGHT)
    cases["near 0"] = _clip(0.0, 1e10)
    cases["near nan"] = _clip(NAN, 1e10)
    cases["far below near"] = _clip(1.0, 0.5)
    cases["far inf"] = _clip(0.01, INF)
    cases["viewmat not rigid (scaled)"] = with_rows(viewmat=lambda m: m * 3.0)
    cases["viewmat bad last row"] = with_rows(viewmat=_set_rows(3, torch.tensor([0, 0, 1.0, 1])))
    cases["viewmat with a scaled rotation"] = with_rows(
        viewmat=_set_rows((slice(0, 3), slice(0, 3)), torch.eye(3) * 2.5)
    )
    cases["viewmat with a zero rotation"] = with_rows(
        viewmat=_set_rows((slice(0, 3), slice(0, 3)), torch.zeros(3, 3))
    )
    cases["K zero focal"] = with_rows(K=_set_rows((0, 0), 0.0))
    cases["200k gaussians"] = _many(200_000)
    cases["2000 gaussians covering the image"] = _all_covering
    return cases


CASES = _build_cases()
# Cases that change the process (a memory limit): each runs in a child of its own.
ALONE = {"3M gaussians beyond an address-space limit": _beyond_memory}


def run_case(name: str, seed: int = 0) -> dict:
    """Renders the case and back-propagates a random loss; says what happened."""
    import gs3lam

    args = {**CASES, **ALONE}[name](seed)
    sizes = {k: args.pop(k) for k in ("width", "height")}
    clip = {k: args.pop(k) for k in ("near", "far") if k in args}
    leaves = {
        k: v.detach().clone().requires_grad_(k in DIFF and v.numel() > 0) for k, v in args.items()
    }
    try:
        out = gs3lam.rasterize(
            leaves["means"], leaves["quats"], leaves["scales"], leaves["opacities"],
            leaves["colors"], leaves["viewmat"], leaves["K"], sizes["width"], sizes["height"],
            features=leaves["features"], background=leaves["background"], **clip,
        )  # fmt: skip
    except ValueError as exc:
        return {"outcome": "ValueError", "message": str(exc)}
    outputs = {k: getattr(out, k) for k in ("color", "features", "depth", "alpha")}
    g = torch.Generator().manual_seed(seed + 2)
    loss = sum((t * torch.randn(t.shape, generator=g)).sum() for t in outputs.values())
    out_alpha = out.alpha.detach()
    result = {
        "outcome": "rendered",
        "outputs_finite": {k: bool(torch.isfinite(t).all()) for k, t in outputs.items()},
        "alpha_range": [float(out_alpha.min()), float(out_alpha.max())],
        "culled": int((out.radii == 0).sum()),
        "n": int(out.radii.numel()),
    }
    if loss.requires_grad:
        loss.backward()
    result["grads_finite"] = {
        k: bool(torch.isfinite(v.grad).all()) for k, v in leaves.items() if v.grad is not None
    }
    result["grads_missing"] = [k for k, v in leaves.items() if v.requires_grad and v.grad is None]
    return result


def main(names: list[str]) -> int:
    torch.set_num_threads(1)
    for name in names or list(CASES):
        print(json.dumps({"case": name, "event": "start"}), flush=True)
        try:
            result = run_case(name)
        except Exception as exc:  # noqa: BLE001 - reported to the parent, which judges it
            result = {"outcome": type(exc).__name__, "message": str(exc)}
        result = {k: (None if isinstance(v, float) and not math.isfinite(v) else v)
                  for k, v in result.items()}  # fmt: skip
        print(json.dumps({"case": name, "event": "done", **result}), flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
