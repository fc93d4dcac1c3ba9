"""A finished (or interrupted) run rebuilt from its output folder: config.yaml, the dataset
it names and checkpoint/ (map, decoder, poses and the per-frame records)."""

from __future__ import annotations

from pathlib import Path

from gs3lam.config import load_config
from gs3lam.datasets.factory import open_sequence
from gs3lam.io.checkpoint import load_checkpoint
from gs3lam.slam.system import Slam, resolve_device


def reload_run(run_dir: str | Path, device: str | None = None) -> Slam:
    """The run's Slam with its saved state; device None = the run's own run.device."""
    run_dir = Path(run_dir)
    if not run_dir.is_dir():
        raise FileNotFoundError(f"no run folder at {run_dir}")
    config = run_dir / "config.yaml"
    if not config.is_file():
        raise FileNotFoundError(f"{config} not found: is {run_dir} a gs3lam-run output folder?")
    cfg = load_config(config)
    slam = Slam(cfg, open_sequence(cfg.data), resolve_device(device or cfg.run.device))
    slam.load_state_dict(load_checkpoint(run_dir / "checkpoint"))
    if not slam.state.poses:
        raise ValueError(f"the checkpoint in {run_dir} has no processed frame")
    return slam
