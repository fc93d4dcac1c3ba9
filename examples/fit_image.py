"""Fit a few thousand 2D-looking Gaussians to an image with gs3lam.rasterize.

The classic first demo of a differentiable rasterizer: Gaussians start as random grey
blobs on a plane in front of the camera; Adam moves, stretches, rotates and recolours them
until their render reproduces a procedural target image. Writes a PNG with the target, the
first render and the last render side by side, and prints the PSNR before and after.

    python examples/fit_image.py                       # 3000 Gaussians, 160x120, 300 steps
    python examples/fit_image.py --gaussians 500 --iterations 30 --width 48 --height 32

Exits with status 1 if the fit did not improve the PSNR by at least --min-gain dB.
"""

from __future__ import annotations

import argparse
import math
import sys
import time
from pathlib import Path

import numpy as np
import torch

import gs3lam


def target_image(width: int, height: int) -> torch.Tensor:
    """[H, W, 3] in [0, 1]: colour gradients, rings and a checker patch, no files needed."""
    v, u = torch.meshgrid(torch.linspace(0, 1, height), torch.linspace(0, 1, width), indexing="ij")
    r = torch.sqrt((u - 0.35) ** 2 + (v - 0.5) ** 2)
    rings = 0.5 + 0.5 * torch.cos(2 * math.pi * 6 * r)
    checker = ((u * 8).floor() + (v * 6).floor()) % 2
    patch = ((u > 0.6) & (u < 0.95) & (v > 0.15) & (v < 0.85)).float()
    red = u * (1 - patch) + patch * checker
    green = rings * (1 - patch) + patch * (1 - checker) * 0.8
    blue = (1 - v) * (1 - patch) + patch * 0.3
    return torch.stack([red, green, blue], dim=-1).clamp(0, 1)


class Gaussians(torch.nn.Module):
    """Unconstrained parameters; rasterize() takes activated scales and opacities."""

    def __init__(self, n: int, width: int, height: int, focal: float, depth: float) -> None:
        super().__init__()
        # Spread over the image plane at `depth` (back-projected through the pinhole).
        xy = torch.rand(n, 2) * torch.tensor([width - 1.0, height - 1.0])
        centre = torch.tensor([(width - 1) / 2, (height - 1) / 2])
        xyz = torch.cat([(xy - centre) * depth / focal, torch.full((n, 1), depth)], dim=1)
        pixel = depth / focal  # one pixel at this depth, in world units
        side = math.sqrt(width * height / n)  # average spacing in pixels
        self.means = torch.nn.Parameter(xyz)
        self.log_scales = torch.nn.Parameter(torch.full((n, 3), math.log(0.6 * side * pixel)))
        self.quats = torch.nn.Parameter(torch.nn.functional.normalize(torch.randn(n, 4), dim=1))
        self.opacity_logits = torch.nn.Parameter(torch.full((n,), 1.0))
        self.color_logits = torch.nn.Parameter(torch.zeros(n, 3))  # grey 0.5

    def render(self, viewmat: torch.Tensor, K: torch.Tensor, width: int, height: int):
        return gs3lam.rasterize(
            self.means,
            self.quats,
            torch.exp(self.log_scales),
            torch.sigmoid(self.opacity_logits),
            torch.sigmoid(self.color_logits),
            viewmat,
            K,
            width,
            height,
        )


def psnr(a: torch.Tensor, b: torch.Tensor) -> float:
    mse = torch.mean((a - b) ** 2).item()
    return 10 * math.log10(1.0 / max(mse, 1e-12))


def to_png(images: list[torch.Tensor], path: Path) -> None:
    import cv2

    row = torch.cat([im.detach().clamp(0, 1) for im in images], dim=1).cpu().numpy()
    bgr = np.ascontiguousarray((row[..., ::-1] * 255).round().astype(np.uint8))
    path.parent.mkdir(parents=True, exist_ok=True)
    if not cv2.imwrite(str(path), bgr):
        raise OSError(f"could not write {path}")


def fit(args: argparse.Namespace) -> tuple[float, float]:
    torch.manual_seed(args.seed)
    w, h = args.width, args.height
    focal = 1.2 * w
    K = torch.tensor([[focal, 0, (w - 1) / 2], [0, focal, (h - 1) / 2], [0, 0, 1]])
    viewmat = torch.eye(4)  # camera at the origin looking down +z
    target = target_image(w, h)
    model = Gaussians(args.gaussians, w, h, focal, depth=2.0)
    opt = torch.optim.Adam(
        [
            {"params": [model.means], "lr": 2e-3},
            {"params": [model.log_scales], "lr": 1e-2},
            {"params": [model.quats], "lr": 1e-2},
            {"params": [model.opacity_logits], "lr": 5e-2},
            {"params": [model.color_logits], "lr": 5e-2},
        ]
    )
    with torch.no_grad():
        first = model.render(viewmat, K, w, h).color
    start = time.perf_counter()
    for step in range(args.iterations):
        out = model.render(viewmat, K, w, h)
        loss = torch.nn.functional.l1_loss(out.color, target)
        opt.zero_grad(set_to_none=True)
        loss.backward()
        opt.step()
        if args.log_every and (step % args.log_every == 0 or step == args.iterations - 1):
            print(f"step {step:4d}  L1 {loss.item():.4f}  PSNR {psnr(out.color, target):.2f} dB")
    seconds = time.perf_counter() - start
    with torch.no_grad():
        last = model.render(viewmat, K, w, h).color
    before, after = psnr(first, target), psnr(last, target)
    to_png([target, first, last], args.out)
    print(f"{args.gaussians} Gaussians, {w}x{h}, {args.iterations} steps in {seconds:.1f} s: "
          f"PSNR {before:.2f} -> {after:.2f} dB")  # fmt: skip
    print(f"wrote {args.out} (target | before | after)")
    return before, after


def parse_args(argv: list[str] | None) -> argparse.Namespace:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--gaussians", type=int, default=3000)
    p.add_argument("--iterations", type=int, default=300)
    p.add_argument("--width", type=int, default=160)
    p.add_argument("--height", type=int, default=120)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--out", type=Path, default=Path("outputs/fit_image.png"))
    p.add_argument("--log-every", type=int, default=50, help="0: no per-step log")
    p.add_argument("--min-gain", type=float, default=3.0, help="dB the fit must gain")
    args = p.parse_args(argv)
    for name in ("gaussians", "iterations", "width", "height"):
        if getattr(args, name) < 1:
            p.error(f"--{name} must be >= 1, got {getattr(args, name)}")
    return args


def main(argv: list[str] | None = None) -> int:
    args = parse_args(argv)
    before, after = fit(args)
    if after < before + args.min_gain:
        print(f"fit_image: PSNR gained {after - before:.2f} dB < {args.min_gain}", file=sys.stderr)
        return 1
    return 0


if __name__ == "__main__":
    sys.exit(main())
