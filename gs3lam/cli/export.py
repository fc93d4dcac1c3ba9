"""gs3lam-export: write a run's map and trajectories in another world frame.

gs3lam-export outputs/demo --frame gt       # -> outputs/demo/export_gt/
gs3lam-export outputs/demo --frame first --output /tmp/map_first

A run's own world frame is its first camera (frame 0 is the identity pose). --frame gt maps
everything into the ground truth's world frame with the rigid transform (rotation and
translation, no scale) of --align: 'umeyama' (default) is the least-squares fit of the
estimated to the true camera centres over all frames, the alignment of the ATE and of
`evo_ape -a`; 'first-pose' puts the estimate's first pose on the ground truth's. When the
camera centres are (nearly) collinear the fit leaves a rotation free, and first-pose is used
instead (said in the log and in transform.json). --frame first expresses the map and the
estimate relative to the estimated first camera and the ground truth relative to its own
first pose.

Written: map.ply, map_semcolor.ply (when the run has semantics), traj_est.tum, traj_gt.tum
(when the run has ground truth) and transform.json (the 4x4 applied to the map and the
estimate, and how it was chosen). map_semantic.npz needs no change (per-Gaussian features).
"""

from __future__ import annotations

import argparse
import json
import logging
import sys
from pathlib import Path

import numpy as np

from gs3lam.eval.trajectory import first_pose_alignment, spans_a_plane, umeyama_alignment
from gs3lam.io.atomic import atomic_write_text
from gs3lam.io.map_transform import transform_ply_vertices
from gs3lam.io.ply import read_ply, write_ply
from gs3lam.io.tum import read_tum, write_tum

logger = logging.getLogger("gs3lam")


def parse_args(argv: list[str] | None) -> argparse.Namespace:
    p = argparse.ArgumentParser(prog="gs3lam-export", description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)  # fmt: skip
    p.add_argument("run_dir", metavar="RUN_DIR", help="output folder of gs3lam-run")
    p.add_argument("--frame", choices=["gt", "first"], required=True,
                   help="ground-truth world frame or the first camera's frame")  # fmt: skip
    p.add_argument("--align", choices=["umeyama", "first-pose"], default="umeyama",
                   help="how --frame gt aligns the estimate (default: umeyama)")  # fmt: skip
    p.add_argument("--output", metavar="DIR", help="default: RUN_DIR/export_<frame>")
    return p.parse_args(argv)


def choose_transform(est: np.ndarray, gt: np.ndarray | None, frame: str, align: str):
    """-> (T [4, 4] applied to the map and the estimate, method, T_gt applied to the ground
    truth or None)."""
    if frame == "first":
        T_gt = None if gt is None else np.linalg.inv(gt[0])
        return np.linalg.inv(est[0]), "first estimated camera", T_gt
    if gt is None:
        raise ValueError("--frame gt needs traj_gt.tum: this run has no ground-truth poses")
    if align == "umeyama" and not spans_a_plane(gt[:, :3, 3]):
        logger.warning("camera centres are collinear: a rigid fit is ambiguous, using first-pose")
        align = "first-pose"
    if align == "umeyama":
        return umeyama_alignment(est, gt), "umeyama fit of camera centres (evo_ape -a)", None
    return first_pose_alignment(est, gt), "first estimated pose onto the first true pose", None


def export(run_dir: Path, frame: str, align: str, out: Path) -> Path:
    for name in ("map.ply", "traj_est.tum"):
        if not (run_dir / name).is_file():
            raise FileNotFoundError(
                f"{run_dir / name} not found: is {run_dir} a gs3lam-run folder?"
            )
    times, est = read_tum(run_dir / "traj_est.tum")
    gt = None
    if (run_dir / "traj_gt.tum").is_file():
        gt_times, gt = read_tum(run_dir / "traj_gt.tum")
        if len(gt_times) != len(times) or not np.allclose(gt_times, times):
            raise ValueError(f"{run_dir}: traj_gt.tum and traj_est.tum list different frames")
    T, method, T_gt = choose_transform(est, gt, frame, align)
    out.mkdir(parents=True, exist_ok=True)
    for name in ("map.ply", "map_semcolor.ply"):
        if (run_dir / name).is_file():
            write_ply(out / name, transform_ply_vertices(read_ply(run_dir / name), T))
    write_tum(out / "traj_est.tum", times, T @ est)
    if gt is not None:
        write_tum(out / "traj_gt.tum", times, gt if T_gt is None else T_gt @ gt)
    info = {
        "frame": frame,
        "method": method,
        "map_and_estimate_transform": T.tolist(),
        "ground_truth_transform": None if T_gt is None else T_gt.tolist(),
        "description": "4x4 rigid transforms applied to world points (p' = R p + t).",
    }
    atomic_write_text(out / "transform.json", json.dumps(info, indent=2) + "\n")
    logger.info("exported %s in the %s frame (%s) -> %s", run_dir, frame, method, out)
    return out


def main(argv: list[str] | None = None) -> int:
    args = parse_args(argv)
    logging.basicConfig(level=logging.INFO, format="%(message)s")
    run_dir = Path(args.run_dir)
    out = Path(args.output) if args.output else run_dir / f"export_{args.frame}"
    try:
        export(run_dir, args.frame, args.align, out)
    except (ValueError, FileNotFoundError) as exc:
        print(f"gs3lam-export: error: {exc}", file=sys.stderr)
        return 2
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
