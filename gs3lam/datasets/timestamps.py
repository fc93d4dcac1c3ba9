"""Timestamped file lists (TUM's rgb.txt, depth.txt) and nearest-timestamp association."""

from __future__ import annotations

from pathlib import Path

import numpy as np


def read_file_list(path: Path) -> tuple[np.ndarray, list[str]]:
    """TUM list file: '# comment' lines, then 'timestamp filename' per line.

    -> (timestamps [N] sorted ascending, file names relative to the list's folder).
    """
    if not path.is_file():
        raise ValueError(f"{path}: missing (expected lines 'timestamp filename')")
    times, names = [], []
    for lineno, line in enumerate(path.read_text().splitlines(), 1):
        if not line.strip() or line.lstrip().startswith("#"):
            continue
        parts = line.split()
        try:
            t = float(parts[0])
        except ValueError:
            t = float("nan")
        if len(parts) < 2 or not np.isfinite(t):
            raise ValueError(f"{path}:{lineno}: expected 'timestamp filename', got {line!r}")
        times.append(t)
        names.append(parts[1])
    if not times:
        raise ValueError(f"{path}: no entries")
    order = np.argsort(times, kind="stable")
    return np.asarray(times)[order], [names[i] for i in order]


def associate(a: np.ndarray, b: np.ndarray, tolerance: float) -> list[tuple[int, int]]:
    """One-to-one pairs (i, j) of sorted timestamps a[i], b[j] with |a[i] - b[j]| <= tolerance.

    Each a[i] takes its nearest b[j]; when several a share one b, the closest keeps it. Pairs
    come out in the order of a.
    """
    if len(b) == 0:
        return []
    k = np.clip(np.searchsorted(b, a), 1, len(b) - 1) if len(b) > 1 else np.zeros(len(a), int)
    if len(b) > 1:
        left_closer = np.abs(a - b[k - 1]) <= np.abs(a - b[k])
        k = np.where(left_closer, k - 1, k)
    diff = np.abs(a - b[k])
    best: dict[int, int] = {}
    for i in np.flatnonzero(diff <= tolerance):
        j = int(k[i])
        if j not in best or diff[i] < diff[best[j]]:
            best[j] = int(i)
    return sorted(((i, j) for j, i in best.items()), key=lambda p: p[0])


def numeric_stems(paths: list[Path]) -> np.ndarray | None:
    """Timestamps read from file stems like 1305031102.175304.png, or None if any is not one."""
    try:
        values = np.asarray([float(p.stem) for p in paths])
    except ValueError:
        return None
    return values if np.isfinite(values).all() else None
