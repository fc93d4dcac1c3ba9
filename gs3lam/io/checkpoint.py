"""Run checkpoints: torch.save written atomically, the one before kept as a fallback.

checkpoint/latest.pt is replaced only by a complete, fsynced file; the file it replaces
becomes checkpoint/previous.pt. A kill at any moment leaves at least one whole checkpoint,
and a damaged latest.pt (a failing disk, a foreign file) falls back to previous.pt.
"""

from __future__ import annotations

import io
import logging
from pathlib import Path

import torch

from gs3lam.io.atomic import atomic_write_bytes

logger = logging.getLogger(__name__)

CHECKPOINT_NAME = "latest.pt"
PREVIOUS_NAME = "previous.pt"


def save_checkpoint(folder: str | Path, state: dict) -> Path:
    """Writes folder/latest.pt; the one it replaces becomes folder/previous.pt."""
    buffer = io.BytesIO()
    torch.save(state, buffer)
    folder = Path(folder)
    path = folder / CHECKPOINT_NAME
    atomic_write_bytes(path, buffer.getvalue(), backup=folder / PREVIOUS_NAME)
    return path


def _read(path: Path) -> dict:
    try:
        state = torch.load(path, map_location="cpu", weights_only=False)
    except Exception as exc:  # a foreign or damaged file: say which
        raise ValueError(f"{path} is not a readable gs3lam checkpoint: {exc}") from exc
    if not isinstance(state, dict) or "version" not in state:
        raise ValueError(f"{path} is not a gs3lam checkpoint (no version entry)")
    return state


def load_checkpoint(folder: str | Path) -> dict:
    """The newest readable checkpoint of folder: latest.pt, else previous.pt."""
    folder = Path(folder)
    latest, previous = folder / CHECKPOINT_NAME, folder / PREVIOUS_NAME
    if not latest.is_file() and not previous.is_file():
        raise FileNotFoundError(f"no checkpoint at {latest}")
    if latest.is_file():
        try:
            return _read(latest)
        except ValueError as exc:
            if not previous.is_file():
                raise
            logger.warning("%s; using the one before it, %s", exc, previous)
    else:
        logger.warning("%s is missing (killed while it was replaced); using %s", latest, previous)
    return _read(previous)


def has_checkpoint(folder: str | Path) -> bool:
    folder = Path(folder)
    return (folder / CHECKPOINT_NAME).is_file() or (folder / PREVIOUS_NAME).is_file()
