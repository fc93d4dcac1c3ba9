"""Reading colour, depth and label images, with errors that name the file."""

from __future__ import annotations

from pathlib import Path

import numpy as np


def _cv2():
    import cv2  # imported on first use: opencv is heavy

    return cv2


def read_rgb(path: Path) -> np.ndarray:
    """-> [H, W, 3] float32 in [0, 1]."""
    img = _cv2().imread(str(path), _cv2().IMREAD_COLOR)
    if img is None:
        raise ValueError(f"{path}: missing or not a readable image")
    return (img[:, :, ::-1].astype(np.float32) / 255.0).copy()


def read_depth(path: Path, scale: float, invalid_values: tuple[int, ...] = (0,)) -> np.ndarray:
    """16-bit depth PNG -> [H, W] float32 metres (value / scale), 0 where invalid."""
    raw = _cv2().imread(str(path), _cv2().IMREAD_UNCHANGED)
    if raw is None:
        raise ValueError(f"{path}: missing or not a readable image")
    if raw.ndim != 2 or raw.dtype != np.uint16:
        raise ValueError(f"{path}: depth must be a single-channel 16-bit image, got "
                         f"{raw.dtype} with shape {raw.shape}")  # fmt: skip
    depth = raw.astype(np.float32) / scale
    for bad in invalid_values:
        depth[raw == bad] = 0.0
    return depth


def read_labels(path: Path) -> np.ndarray:
    """8- or 16-bit single-channel label PNG -> [H, W] int64."""
    raw = _cv2().imread(str(path), _cv2().IMREAD_UNCHANGED)
    if raw is None:
        raise ValueError(f"{path}: missing or not a readable image")
    if raw.ndim != 2:
        raise ValueError(f"{path}: labels must be a single-channel image, got shape {raw.shape}")
    return raw.astype(np.int64)


def check_size(path: Path, image: np.ndarray, width: int, height: int) -> None:
    if image.shape[:2] != (height, width):
        raise ValueError(f"{path}: size {image.shape[1]}x{image.shape[0]}, expected "
                         f"{width}x{height}")  # fmt: skip


def check_rigid(path: Path, T: np.ndarray, tol: float = 1e-3) -> None:
    if T.shape != (4, 4) or not np.isfinite(T).all():
        raise ValueError(f"{path}: pose is not a finite 4x4 matrix")
    R = T[:3, :3]
    if (np.abs(R.T @ R - np.eye(3)).max() > tol or abs(np.linalg.det(R) - 1) > tol
            or np.abs(T[3] - [0, 0, 0, 1]).max() > tol):  # fmt: skip
        raise ValueError(f"{path}: pose is not rigid (rotation not orthonormal or bad last row)")
