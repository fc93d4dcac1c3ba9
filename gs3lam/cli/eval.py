"""gs3lam-eval: evaluate a run folder written by gs3lam-run.

gs3lam-eval outputs/demo                 # metrics.json, per_frame.csv, plots/
gs3lam-eval outputs/demo --every 1 --no-plots

Reloads config.yaml, the dataset it names and checkpoint/, re-renders the map at the
estimated poses and rewrites metrics.json (every number with a description of how it was
computed), per_frame.csv and plots/. It is what gs3lam-run runs at its end.
"""

from __future__ import annotations

import argparse
import logging
import sys
from pathlib import Path

import numpy as np

from gs3lam.config import ConfigError
from gs3lam.eval.reload import reload_run
from gs3lam.eval.report import write_evaluation
from gs3lam.io.run_outputs import write_trajectories
from gs3lam.io.tum import read_tum

logger = logging.getLogger("gs3lam")


def parse_args(argv: list[str] | None) -> argparse.Namespace:
    p = argparse.ArgumentParser(prog="gs3lam-eval", description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)  # fmt: skip
    p.add_argument("run_dir", metavar="RUN_DIR", help="output folder of gs3lam-run")
    p.add_argument("--every", type=int, help="rendering metrics on every N-th frame "
                   "(default: the run's eval.every)")  # fmt: skip
    p.add_argument("--device", choices=["auto", "cpu", "cuda"], help="default: the run's")
    p.add_argument("--no-plots", action="store_true", help="do not write plots/")
    p.add_argument("--no-lpips", action="store_true", help="skip LPIPS even when available")
    return p.parse_args(argv)


def write_missing_trajectories(slam, run_dir: Path) -> None:
    """A killed run has a checkpoint but no (or older) TUM files: write them from it, so that
    the evo commands in metrics.json work on what was evaluated."""
    path = run_dir / "traj_est.tum"
    if path.is_file():
        poses = read_tum(path)[1]
        if len(poses) == len(slam.state.poses) and np.allclose(
            poses[:, :3, 3], np.stack([p[:3, 3].numpy() for p in slam.state.poses]), atol=1e-6
        ):
            return
    logger.info("writing the trajectories of the checkpoint's %d frames", len(slam.state.poses))
    write_trajectories(slam, run_dir)


def main(argv: list[str] | None = None) -> int:
    args = parse_args(argv)
    logging.basicConfig(level=logging.INFO, format="%(message)s")
    if args.every is not None and args.every < 1:
        print(f"gs3lam-eval: error: --every must be >= 1, got {args.every}", file=sys.stderr)
        return 2
    try:
        slam = reload_run(args.run_dir, args.device)
        write_missing_trajectories(slam, Path(args.run_dir))
        every = args.every or slam.cfg.eval.every
        write_evaluation(slam, args.run_dir, every, plots=not args.no_plots,
                         lpips=not args.no_lpips)  # fmt: skip
    except (ConfigError, ValueError, FileNotFoundError) as exc:
        print(f"gs3lam-eval: error: {exc}", file=sys.stderr)
        return 2
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
