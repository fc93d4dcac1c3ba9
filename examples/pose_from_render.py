"""Recover a camera pose from a rendered image, using only the rasterizer's pose gradient.

A box-room scene of Gaussians (gs3lam.bench.boxroom) is rendered from a known camera: that
image is the "observation". The camera is then moved by a random rotation and translation
and Adam optimises only the pose (a quaternion and a translation composed into viewmat)
to make the render match the observation again. The Gaussians are frozen, so gs3lam's
backward computes the camera gradient alone (the pose-only path SLAM tracking uses).

    python examples/pose_from_render.py                   # 20000 Gaussians, 160x120
    python examples/pose_from_render.py --gaussians 3000 --width 64 --height 48

Prints the rotation (degrees) and translation (scene units) error before and after and
exits with status 1 unless both end below --max-final-fraction of their start.
"""

from __future__ import annotations

import argparse
import math
import sys
import time

import torch

import gs3lam
from gs3lam.bench.boxroom import make_boxroom
from gs3lam.slam.pose import pose_matrix, rotmat_to_quat


def axis_angle_quat(axis: torch.Tensor, degrees: float) -> torch.Tensor:
    half = math.radians(degrees) / 2
    return torch.cat([torch.tensor([math.cos(half)]), math.sin(half) * axis / axis.norm()])


def pose_error(est: torch.Tensor, true: torch.Tensor) -> tuple[float, float]:
    """Rotation angle (degrees) and camera-centre distance between two world-to-camera poses."""
    est, true = est.double(), true.double()  # acos near 1 needs the precision
    R = est[:3, :3] @ true[:3, :3].T
    angle = math.degrees(math.acos(max(-1.0, min(1.0, (R.trace().item() - 1) / 2))))
    centre = lambda T: -T[:3, :3].T @ T[:3, 3]  # noqa: E731
    return angle, (centre(est) - centre(true)).norm().item()


def recover(args: argparse.Namespace) -> tuple[tuple[float, float], tuple[float, float]]:
    torch.manual_seed(args.seed)
    scene = make_boxroom(args.gaussians, args.width, args.height, n_features=0, seed=args.seed)
    kwargs = scene.as_kwargs()
    true_viewmat = kwargs.pop("viewmat")
    with torch.no_grad():
        observed = gs3lam.rasterize(viewmat=true_viewmat, **kwargs)

    # Perturb: rotate about a random axis and shift the camera by a random offset.
    q_delta = axis_angle_quat(torch.randn(3), args.rotation_deg)
    offset = torch.nn.functional.normalize(torch.randn(3), dim=0) * args.translation
    start = pose_matrix(q_delta, torch.zeros(3)) @ true_viewmat
    start[:3, 3] -= start[:3, :3] @ offset  # x_cam = R (x - c) + t: moves the centre by +offset
    # viewmat = pose_matrix(q, t): a quaternion (w, x, y, z) and a translation, both optimised.
    q = rotmat_to_quat(start[:3, :3]).float().requires_grad_(True)
    t = start[:3, 3].clone().requires_grad_(True)
    opt = torch.optim.Adam([{"params": [q], "lr": args.lr_rotation},
                            {"params": [t], "lr": args.lr_translation}])  # fmt: skip
    before = pose_error(start, true_viewmat)
    clock = time.perf_counter()
    for step in range(args.iterations):
        out = gs3lam.rasterize(viewmat=pose_matrix(q, t), **kwargs)
        loss = (out.color - observed.color).abs().mean()
        if args.use_depth:
            loss = loss + (out.depth - observed.depth).abs().mean()
        opt.zero_grad(set_to_none=True)
        loss.backward()  # only q and t require gradients: the pose-only backward
        opt.step()
        if args.log_every and (step % args.log_every == 0 or step == args.iterations - 1):
            rot, trans = pose_error(pose_matrix(q, t).detach(), true_viewmat)
            print(f"step {step:4d}  loss {loss.item():.5f}  rotation {rot:.3f} deg  "
                  f"translation {trans:.4f}")  # fmt: skip
    seconds = time.perf_counter() - clock
    after = pose_error(pose_matrix(q, t).detach(), true_viewmat)
    print(f"{args.gaussians} Gaussians, {args.width}x{args.height}, {args.iterations} steps in "
          f"{seconds:.1f} s: rotation {before[0]:.3f} -> {after[0]:.3f} deg, translation "
          f"{before[1]:.4f} -> {after[1]:.4f}")  # fmt: skip
    return before, after


def parse_args(argv: list[str] | None) -> argparse.Namespace:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--gaussians", type=int, default=20000)
    p.add_argument("--width", type=int, default=160)
    p.add_argument("--height", type=int, default=120)
    p.add_argument("--iterations", type=int, default=150)
    p.add_argument("--rotation-deg", type=float, default=3.0, help="initial rotation error")
    p.add_argument("--translation", type=float, default=0.1, help="initial camera offset")
    p.add_argument("--lr-rotation", type=float, default=2e-3)
    p.add_argument("--lr-translation", type=float, default=5e-3)
    p.add_argument("--use-depth", action="store_true", help="add the depth L1 to the loss")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--log-every", type=int, default=25, help="0: no per-step log")
    p.add_argument("--max-final-fraction", type=float, default=0.2)
    args = p.parse_args(argv)
    for name in ("gaussians", "iterations", "width", "height"):
        if getattr(args, name) < 1:
            p.error(f"--{name} must be >= 1, got {getattr(args, name)}")
    return args


def main(argv: list[str] | None = None) -> int:
    args = parse_args(argv)
    (rot0, trans0), (rot1, trans1) = recover(args)
    limit = args.max_final_fraction
    if rot1 > limit * rot0 or trans1 > limit * trans0:
        print(f"pose_from_render: the error did not fall below {limit:.0%} of its start",
              file=sys.stderr)  # fmt: skip
        return 1
    return 0


if __name__ == "__main__":
    sys.exit(main())
