"""Reading colour, depth and label images, with errors that name the file.

Per-frame problems raise :class:`FrameError` (a ValueError) so that ``data.skip_bad_frames``
can skip the frame; problems with the sequence as a whole raise a plain ValueError.
"""

from __future__ import annotations

from collections.abc import Iterable
from pathlib import Path

import numpy as np

from gs3lam.datasets.base import FrameError


def _cv2():
    import cv2  # imported on first use: opencv is heavy

    return cv2


def _imread(path: Path, flags: int) -> np.ndarray:
    img = _cv2().imread(str(path), flags)
    if img is None:
        what = "missing" if not Path(path).is_file() else "not a readable image (corrupt?)"
        raise FrameError(f"{path}: {what}")
    return img


def read_rgb(path: Path) -> np.ndarray:
    """-> [H, W, 3] float32 in [0, 1]."""
    img = _imread(path, _cv2().IMREAD_COLOR)
    return (img[:, :, ::-1].astype(np.float32) / 255.0).copy()


def read_depth(path: Path, scale: float, invalid_values: tuple[int, ...] = (0,)) -> np.ndarray:
    """Depth image -> [H, W] float32 metres, 0 where invalid.

    16-bit images hold raw units (metres = value / scale, ``invalid_values`` mark holes);
    32-bit float images (TIFF, EXR) hold metres already, non-finite or <= 0 = invalid.
    """
    raw = _imread(path, _cv2().IMREAD_UNCHANGED)
    if raw.ndim != 2 or raw.dtype not in (np.uint16, np.float32):
        raise FrameError(f"{path}: depth must be a single-channel 16-bit (or 32-bit float) "
                         f"image, got {raw.dtype} with shape {raw.shape}")  # fmt: skip
    if raw.dtype == np.float32:
        return np.where(np.isfinite(raw) & (raw > 0), raw, 0.0).astype(np.float32)
    depth = raw.astype(np.float32) / scale
    for bad in invalid_values:
        depth[raw == bad] = 0.0
    return depth


def read_labels(path: Path) -> np.ndarray:
    """8- or 16-bit single-channel label PNG -> [H, W] int64."""
    raw = _imread(path, _cv2().IMREAD_UNCHANGED)
    if raw.ndim != 2 or raw.dtype not in (np.uint8, np.uint16):
        raise FrameError(f"{path}: labels must be a single-channel 8- or 16-bit image of class "
                         f"ids, got {raw.dtype} with shape {raw.shape}")  # fmt: skip
    return raw.astype(np.int64)


def check_size(path: Path, image: np.ndarray, width: int, height: int) -> None:
    if image.shape[:2] != (height, width):
        raise FrameError(f"{path}: size {image.shape[1]}x{image.shape[0]}, expected "
                         f"{width}x{height}")  # fmt: skip


def check_rigid(path: Path, T: np.ndarray, tol: float = 1e-3) -> None:
    if T.shape != (4, 4) or not np.isfinite(T).all():
        raise FrameError(f"{path}: pose is not a finite 4x4 matrix")
    R = T[:3, :3]
    if (np.abs(R.T @ R - np.eye(3)).max() > tol or abs(np.linalg.det(R) - 1) > tol
            or np.abs(T[3] - [0, 0, 0, 1]).max() > tol):  # fmt: skip
        raise FrameError(f"{path}: pose is not rigid (rotation not orthonormal or bad last row)")


def require_files(paths: Iterable[Path], what: str) -> None:
    """Fails at open time, naming the first missing file and how many are missing."""
    missing = [p for p in paths if not Path(p).is_file()]
    if missing:
        more = f" (and {len(missing) - 1} more)" if len(missing) > 1 else ""
        raise ValueError(f"{missing[0]}: missing {what}{more}")
