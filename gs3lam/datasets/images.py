"""Reading colour, depth and label images, with errors that name the file.

Per-frame problems raise :class:`FrameError` (a ValueError) so that ``data.skip_bad_frames``
can skip the frame; problems with the sequence as a whole raise a plain ValueError.
"""

from __future__ import annotations

import warnings
from collections.abc import Iterable
from pathlib import Path

import numpy as np

from gs3lam.datasets.base import FrameError


def _cv2():
    import cv2  # imported on first use: opencv is heavy

    return cv2


def _decode(path: Path, flags: int) -> np.ndarray:
    """Reads and decodes an image; every failure is a FrameError naming the file."""
    try:
        data = np.fromfile(path, dtype=np.uint8)
    except FileNotFoundError:
        raise FrameError(f"{path}: missing (no such file)") from None
    except OSError as exc:
        raise FrameError(f"{path}: cannot be read ({exc.strerror or exc})") from None
    if data.size == 0:
        raise FrameError(f"{path}: empty file")
    # libjpeg decodes a truncated JPEG without an error (grey below the cut): a complete
    # one ends with the end-of-image marker FF D9.
    if path.suffix.lower() in (".jpg", ".jpeg") and b"\xff\xd9" not in data[-32:].tobytes():
        raise FrameError(f"{path}: truncated JPEG (no end-of-image marker)")
    img = _cv2().imdecode(data, flags)
    if img is None:
        raise FrameError(f"{path}: not a readable image (corrupt, truncated or not an image)")
    return img


def read_rgb(path: Path) -> np.ndarray:
    """-> [H, W, 3] float32 in [0, 1]."""
    img = _decode(Path(path), _cv2().IMREAD_COLOR)
    return (img[:, :, ::-1].astype(np.float32) / 255.0).copy()


def read_depth(path: Path, scale: float, invalid_values: tuple[int, ...] = (0,)) -> np.ndarray:
    """Depth image -> [H, W] float32 metres, 0 where invalid.

    16-bit images hold raw units (metres = value / scale, ``invalid_values`` mark holes);
    32-bit float images (TIFF, EXR) hold metres already, non-finite or <= 0 = invalid.
    """
    raw = _decode(Path(path), _cv2().IMREAD_UNCHANGED)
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
    raw = _decode(Path(path), _cv2().IMREAD_UNCHANGED)
    if raw.ndim != 2 or raw.dtype not in (np.uint8, np.uint16):
        raise FrameError(f"{path}: labels must be a single-channel 8- or 16-bit image of class "
                         f"ids, got {raw.dtype} with shape {raw.shape}")  # fmt: skip
    return raw.astype(np.int64)


def _table(path: Path) -> np.ndarray:
    """A text file of numbers -> [rows, columns]; a ValueError says what is wrong (no path)."""
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", UserWarning)  # "input contained no data"
            rows = np.loadtxt(path, ndmin=2, dtype=np.float64)
    except FileNotFoundError:
        raise ValueError("missing (no such file)") from None
    except (ValueError, OSError) as exc:  # text that is not numbers, ragged rows
        first = str(exc).splitlines()[0] if str(exc) else type(exc).__name__
        raise ValueError(f"not a table of numbers ({first})") from None
    if rows.size == 0:
        raise ValueError("empty file")
    return rows


def read_numbers(
    path: Path, columns: int | None = None, error: type[ValueError] = ValueError
) -> np.ndarray:
    """A text file of numbers -> [rows, columns] float64, with errors that name the file."""
    try:
        rows = _table(path)
    except ValueError as exc:
        raise error(f"{path}: {exc}") from None
    if columns is not None and rows.shape[1] != columns:
        raise error(f"{path}: each line must hold {columns} numbers, got {rows.shape[1]}")
    return rows


def read_matrix(
    path: Path, shape: tuple[int, int], error: type[ValueError] = ValueError
) -> np.ndarray:
    """A text file holding one matrix of `shape` (in any line layout) -> float64.

    ``error=FrameError`` for a file that belongs to one frame (a pose)."""
    what = f"not a {shape[0]}x{shape[1]} matrix of numbers"
    try:
        values = _table(path).reshape(-1)
    except ValueError as exc:
        raise error(f"{path}: {what} ({exc})") from None
    if values.size != shape[0] * shape[1]:
        raise error(f"{path}: {what} (expected {shape[0]}x{shape[1]} = {shape[0] * shape[1]} "
                    f"numbers, got {values.size})")  # fmt: skip
    return values.reshape(shape)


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


def read_rgbd(
    color_path: Path,
    depth_path: Path,
    scale: float,
    width: int,
    height: int,
    invalid_values: tuple[int, ...] = (0,),
) -> tuple[np.ndarray, np.ndarray]:
    """One frame's colour and depth (see read_rgb, read_depth), both checked to be width x
    height; a FrameError names the file otherwise."""
    rgb = read_rgb(color_path)
    depth = read_depth(depth_path, scale, invalid_values)
    check_size(color_path, rgb, width, height)
    check_size(depth_path, depth, width, height)
    return rgb, depth
