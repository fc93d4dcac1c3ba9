"""Reading colour, depth and label images, with errors that name the file."""

from __future__ import annotations

import warnings
from pathlib import Path

import numpy as np


def _cv2():
    import cv2  # imported on first use: opencv is heavy

    return cv2


def _decode(path: Path, flags: int) -> np.ndarray:
    """Reads and decodes an image; every failure is a ValueError naming the file."""
    try:
        data = np.fromfile(path, dtype=np.uint8)
    except FileNotFoundError:
        raise ValueError(f"{path}: missing (no such file)") from None
    except OSError as exc:
        raise ValueError(f"{path}: cannot be read ({exc.strerror or exc})") from None
    if data.size == 0:
        raise ValueError(f"{path}: empty file")
    # libjpeg decodes a truncated JPEG without an error (grey below the cut): a complete
    # one ends with the end-of-image marker FF D9.
    if path.suffix.lower() in (".jpg", ".jpeg") and b"\xff\xd9" not in data[-32:].tobytes():
        raise ValueError(f"{path}: truncated JPEG (no end-of-image marker)")
    img = _cv2().imdecode(data, flags)
    if img is None:
        raise ValueError(f"{path}: not a readable image (corrupt, truncated or not an image)")
    return img


def read_rgb(path: Path) -> np.ndarray:
    """-> [H, W, 3] float32 in [0, 1]."""
    img = _decode(Path(path), _cv2().IMREAD_COLOR)
    return (img[:, :, ::-1].astype(np.float32) / 255.0).copy()


def read_depth(path: Path, scale: float, invalid_values: tuple[int, ...] = (0,)) -> np.ndarray:
    """16-bit depth PNG -> [H, W] float32 metres (value / scale), 0 where invalid."""
    raw = _decode(Path(path), _cv2().IMREAD_UNCHANGED)
    if raw.ndim != 2 or raw.dtype != np.uint16:
        raise ValueError(f"{path}: depth must be a single-channel 16-bit image, got "
                         f"{raw.dtype} with shape {raw.shape}")  # fmt: skip
    depth = raw.astype(np.float32) / scale
    for bad in invalid_values:
        depth[raw == bad] = 0.0
    return depth


def read_labels(path: Path) -> np.ndarray:
    """8- or 16-bit single-channel label PNG -> [H, W] int64."""
    raw = _decode(Path(path), _cv2().IMREAD_UNCHANGED)
    if raw.ndim != 2 or raw.dtype not in (np.uint8, np.uint16):
        raise ValueError(f"{path}: labels must be a single-channel image, got shape {raw.shape}")
    return raw.astype(np.int64)


def read_numbers(path: Path, columns: int | None = None) -> np.ndarray:
    """A text file of numbers -> [rows, columns] float64, with errors that name the file."""
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", UserWarning)  # "input contained no data"
            rows = np.loadtxt(path, ndmin=2, dtype=np.float64)
    except FileNotFoundError:
        raise ValueError(f"{path}: missing (no such file)") from None
    except (ValueError, OSError) as exc:  # text that is not numbers, ragged rows
        first = str(exc).splitlines()[0] if str(exc) else type(exc).__name__
        raise ValueError(f"{path}: not a table of numbers ({first})") from None
    if rows.size == 0:
        raise ValueError(f"{path}: empty file")
    if columns is not None and rows.shape[1] != columns:
        raise ValueError(f"{path}: each line must hold {columns} numbers, got {rows.shape[1]}")
    return rows


def read_matrix(path: Path, shape: tuple[int, int]) -> np.ndarray:
    """A text file holding one matrix of `shape` (in any line layout) -> float64."""
    values = read_numbers(path).reshape(-1)
    if values.size != shape[0] * shape[1]:
        raise ValueError(f"{path}: expected {shape[0]}x{shape[1]} = {shape[0] * shape[1]} "
                         f"numbers, got {values.size}")  # fmt: skip
    return values.reshape(shape)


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
