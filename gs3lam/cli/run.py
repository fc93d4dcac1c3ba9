"""gs3lam-run: run GS3LAM on a sequence described by a YAML config.

gs3lam-run --config demo                       # the embedded demo scene
gs3lam-run --config configs/replica.yaml data.root=/data/Replica/office0
gs3lam-run --resume outputs/demo               # continue a killed run
"""

from __future__ import annotations

import argparse
import logging
import shutil
import sys
from pathlib import Path

import torch

from gs3lam.config import ConfigError, dump_config, load_config
from gs3lam.datasets.factory import open_sequence
from gs3lam.eval.report import write_evaluation, write_per_frame
from gs3lam.eval.run_eval import log_columns
from gs3lam.io.checkpoint import has_checkpoint, load_checkpoint, save_checkpoint
from gs3lam.io.run_outputs import write_map, write_trajectories
from gs3lam.slam.system import Slam, resolve_device, seed_everything

logger = logging.getLogger("gs3lam")

MIN_FREE_BYTES = 200 * 1024 * 1024


def parse_args(argv: list[str] | None) -> argparse.Namespace:
    p = argparse.ArgumentParser(prog="gs3lam-run", description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)  # fmt: skip
    src = p.add_mutually_exclusive_group(required=True)
    src.add_argument("--config", help="YAML path or packaged config name (e.g. demo, replica)")
    src.add_argument("--resume", metavar="RUN_DIR", help="continue the run in RUN_DIR")
    p.add_argument("overrides", nargs="*", help="config overrides key.sub=value")
    p.add_argument("--device", choices=["auto", "cpu", "cuda"], help="run.device")
    p.add_argument("--output", metavar="DIR", help="run.output_dir")
    p.add_argument("--seed", type=int, help="run.seed")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    p.add_argument(
        "--skip-bad-frames",
        action="store_true",
        help="data.skip_bad_frames=true: skip unreadable frames with a warning",
    )
    return p.parse_intermixed_args(argv)  # overrides may come before or after the options


def check_output_dir(run_dir: Path) -> None:
    """Fails before any work when the folder cannot be written or the disk is nearly full."""
    try:
        run_dir.mkdir(parents=True, exist_ok=True)
        probe = run_dir / ".write_test"
        probe.write_bytes(b"ok")
        probe.unlink()
    except OSError as exc:
        raise ValueError(f"output folder {run_dir} is not writable: {exc}") from None
    free = shutil.disk_usage(run_dir).free
    if free < MIN_FREE_BYTES:
        raise ValueError(f"only {free / 2**20:.0f} MiB free in {run_dir}; need at least 200 MiB")


def main(argv: list[str] | None = None) -> int:
    args = parse_args(argv)
    logging.basicConfig(level=logging.INFO, format="%(message)s")
    try:
        return run(args)
    except (ConfigError, ValueError, FileNotFoundError) as exc:
        print(f"gs3lam-run: error: {exc}", file=sys.stderr)
        return 2
    except OSError as exc:  # e.g. the disk filled up during the run
        where = f"{exc.filename}: " if exc.filename else ""
        print(f"gs3lam-run: error: {where}{exc.strerror or exc}; the last checkpoint is intact: "
              "once this is fixed, continue with gs3lam-run --resume <output folder>",
              file=sys.stderr)  # fmt: skip
        return 1


def run(args: argparse.Namespace) -> int:
    overrides = list(args.overrides)
    for key, value in (("run.device", args.device), ("run.output_dir", args.output),
                       ("run.seed", args.seed)):  # fmt: skip
        if value is not None:
            overrides.append(f"{key}={value}")
    if args.skip_bad_frames:
        overrides.append("data.skip_bad_frames=true")
    if args.resume:
        run_dir = Path(args.resume)
        cfg = load_config(run_dir / "config.yaml", overrides)
    else:
        cfg = load_config(args.config, overrides)
        run_dir = Path(cfg.run.output_dir)
    device = resolve_device(cfg.run.device)  # an unusable GPU is refused before any writing
    check_output_dir(run_dir)
    dump_config(cfg, run_dir / "config.yaml")
    logging.getLogger("gs3lam").setLevel(cfg.run.log_level.upper())
    seed_everything(cfg.run.seed)
    if cfg.run.deterministic:
        torch.use_deterministic_algorithms(True, warn_only=True)
    sequence = open_sequence(cfg.data)
    slam = Slam(cfg, sequence, device)
    ckpt_dir = run_dir / "checkpoint"
    if args.resume and not has_checkpoint(ckpt_dir):  # killed before its first checkpoint
        logger.info("no checkpoint in %s yet: starting %s from its first frame", ckpt_dir, run_dir)
    elif args.resume:
        slam.load_state_dict(load_checkpoint(ckpt_dir))
        logger.info("resuming %s at frame %d of %d", run_dir, slam.state.next_frame, len(sequence))
    logger.info("gs3lam: %d frames %dx%d on %s -> %s", len(sequence), sequence.width,
                sequence.height, device, run_dir)  # fmt: skip

    bar = None
    if cfg.run.progress and not args.no_progress:
        from tqdm import tqdm

        bar = tqdm(total=len(sequence), initial=slam.state.next_frame, unit="frame",
                   dynamic_ncols=True)  # fmt: skip
    every = cfg.run.checkpoint_every
    while not slam.done():
        log = slam.step()
        if every > 0 and slam.state.next_frame % every == 0:
            save_checkpoint(ckpt_dir, slam.state_dict())
        if bar is not None:
            bar.total = len(sequence)  # skipped bad frames shorten the sequence
            bar.update(1)
            bar.set_postfix(track=f"{log.tracking_loss:.3g}", map=f"{log.mapping_loss:.3g}",
                            gaussians=log.gaussians, s_per_frame=f"{log.seconds:.2f}")  # fmt: skip
    if bar is not None:
        bar.close()
    save_checkpoint(ckpt_dir, slam.state_dict())
    write_trajectories(slam, run_dir)
    write_map(slam, run_dir)
    if cfg.eval.enabled:
        ev = write_evaluation(slam, run_dir, cfg.eval.every, plots=cfg.eval.plots)
        if "ate_rmse_cm" not in ev.metrics:
            logger.info("ATE not computed: %s", ev.metrics["descriptions"]["ate_rmse_cm"])
    else:
        write_per_frame(run_dir, log_columns(slam.state.logs), len(slam.state.poses))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
