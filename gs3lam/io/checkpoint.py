"""Run checkpoints: torch.save written atomically, so a kill never leaves a torn file."""

from __future__ import annotations

import io
from pathlib import Path

import torch

from gs3lam.io.atomic import atomic_write_bytes

CHECKPOINT_NAME = "latest.pt"


def save_checkpoint(folder: str | Path, state: dict) -> Path:
    """Writes folder/latest.pt; the previous one stays intact until the new one is complete."""
    buffer = io.BytesIO()
    torch.save(state, buffer)
    path = Path(folder) / CHECKPOINT_NAME
    atomic_write_bytes(path, buffer.getvalue())
    return path


def load_checkpoint(folder: str | Path) -> dict:
    path = Path(folder) / CHECKPOINT_NAME
    if not path.is_file():
        raise FileNotFoundError(f"no checkpoint at {path}")
    try:
        return torch.load(path, map_location="cpu", weights_only=False)
    except Exception as exc:  # a foreign or damaged file: say which
        raise ValueError(f"{path} is not a readable gs3lam checkpoint: {exc}") from exc
