"""Label maps (class names, colours, ignore index, remapping of raw ids) and the wrapper that
applies them, or a folder of pseudo-labels, to any sequence.

A label map file (YAML or JSON)::

    ignore_index: 0            # optional: id excluded from losses and mIoU
    classes:                   # list position = class id (or give "id" in every entry)
      - {name: unlabelled, color: [0, 0, 0]}
      - {name: floor, color: [128, 64, 128]}
      - chair                  # a bare name: no colour
    remap: {7: 1, 12: 1}       # optional: raw id in the label images -> class id

ScanNet's ``scannetv2-labels.combined.tsv`` is read as a label map too: raw ScanNet ids map
to NYU40 ids (0 = unlabelled, the ignore index).
"""

from __future__ import annotations

import csv
import json
import logging
from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np
import yaml

from gs3lam.datasets.base import FrameError, RGBDFrame, RGBDSequence, WrappedSequence
from gs3lam.datasets.images import read_labels

logger = logging.getLogger(__name__)


@dataclass(frozen=True)
class LabelMap:
    names: tuple[str, ...] | None  # by class id; None = not given (ids up to the largest)
    colors: np.ndarray | None = None  # [K, 3] uint8
    ignore_index: int | None = None
    remap: dict[int, int] | None = None  # raw id -> class id; unlisted raw ids -> ignore

    @property
    def ignore(self) -> int | None:
        """The ignore index in effect: unlisted raw ids of a remap go to -1 if none is given."""
        return -1 if self.ignore_index is None and self.remap else self.ignore_index

    @property
    def class_names(self) -> tuple[str, ...] | None:
        if self.names is None and self.remap:
            return tuple(f"class_{k}" for k in range(max(self.remap.values()) + 1))
        return self.names

    def apply(self, raw: np.ndarray, fill: int | None = None) -> np.ndarray:
        """Raw ids -> class ids; unlisted ids -> ``fill`` (default: the ignore in effect)."""
        if not self.remap:
            return raw
        fill = self.ignore if fill is None else fill
        top = max(int(raw.max(initial=0)), max(self.remap)) + 1
        table = np.full(top, fill, dtype=np.int64)
        for src, dst in self.remap.items():
            table[src] = dst
        return table[raw]


def read_label_map(path: str | Path) -> LabelMap:
    path = Path(path)
    if not path.is_file():
        raise ValueError(f"data.label_map={path}: file not found")
    if path.suffix == ".tsv":
        return read_scannet_tsv(path)
    try:
        text = path.read_text(encoding="utf-8")
        data = json.loads(text) if path.suffix == ".json" else yaml.safe_load(text)
    except (OSError, ValueError, yaml.YAMLError) as e:
        raise ValueError(f"{path}: not a readable label map: {e}") from None
    if not isinstance(data, dict) or not ({"classes", "remap"} & set(data)):
        raise ValueError(f"{path}: a label map needs 'classes' (and optionally ignore_index, "
                         "remap)")  # fmt: skip
    names, colors = None, None
    if data.get("classes") is not None:
        names, colors = _classes(path, data["classes"])
    ignore = data.get("ignore_index")
    if ignore is not None and (not isinstance(ignore, int) or isinstance(ignore, bool)):
        raise ValueError(f"{path}: ignore_index must be an integer, got {ignore!r}")
    remap = None
    if data.get("remap") is not None:
        try:
            remap = {int(k): int(v) for k, v in dict(data["remap"]).items()}
        except (TypeError, ValueError):
            raise ValueError(f"{path}: remap must map raw ids to class ids") from None
    return LabelMap(names, colors, ignore, remap)


def _classes(path: Path, classes) -> tuple[tuple[str, ...], np.ndarray | None]:
    if not isinstance(classes, list) or not classes:
        raise ValueError(f"{path}: classes must be a non-empty list")
    entries = [c if isinstance(c, dict) else {"name": c} for c in classes]
    if all("id" in c for c in entries):
        entries = sorted(entries, key=lambda c: c["id"])
        if [c["id"] for c in entries] != list(range(len(entries))):
            raise ValueError(f"{path}: class ids must be 0..{len(entries) - 1}, each once")
    names = []
    for c in entries:
        if not isinstance(c.get("name"), str):
            raise ValueError(f"{path}: every class needs a name, got {c!r}")
        names.append(c["name"])
    raw_colors = [c.get("color", c.get("colour")) for c in entries]
    if all(c is None for c in raw_colors):
        return tuple(names), None
    try:
        colors = np.asarray([c if c is not None else (0, 0, 0) for c in raw_colors], np.int64)
        ok = colors.shape == (len(names), 3) and (0 <= colors).all() and (colors <= 255).all()
    except (TypeError, ValueError):
        ok = False
    if not ok:
        raise ValueError(f"{path}: class colours must be [r, g, b] with values 0-255")
    return tuple(names), colors.astype(np.uint8)


def read_scannet_tsv(path: Path) -> LabelMap:
    """ScanNet id (column 'id') -> NYU40 id (column 'nyu40id'); names from 'nyu40class'."""
    with open(path, newline="", encoding="utf-8") as f:
        rows = list(csv.DictReader(f, delimiter="\t"))
    if not rows or not {"id", "nyu40id", "nyu40class"} <= set(rows[0]):
        raise ValueError(f"{path}: expected ScanNet's label table with columns id, nyu40id, "
                         "nyu40class")  # fmt: skip
    remap, names = {}, ["unlabelled"] + [f"nyu40_{k}" for k in range(1, 41)]
    for r in rows:
        try:
            raw, nyu = int(r["id"]), int(r["nyu40id"])
        except ValueError:
            continue
        if 0 < nyu <= 40:
            remap[raw] = nyu
            names[nyu] = r["nyu40class"]
    return LabelMap(tuple(names), None, 0, remap)


class Relabelled(WrappedSequence):
    """A sequence with its labels remapped, replaced by pseudo-labels or checked for range.

    Ids must lie in [0, K) or equal the ignore index; anything else is a FrameError naming the
    frame (the decoder and the mIoU would fail on it much later otherwise).
    """

    def __init__(
        self,
        base: RGBDSequence,
        label_map: LabelMap | None = None,
        label_dir: str | Path | None = None,
    ):
        super().__init__(base)
        self.map = label_map
        self.label_dir = None if label_dir is None else Path(label_dir)
        self._bad = dict(base.known_bad_frames())
        if self.label_dir is not None:
            if not self.label_dir.is_dir():
                raise ValueError(f"data.label_dir={label_dir}: no such folder")
            for i in range(len(base)):
                path = self._pseudo_path(i)
                if not path.is_file():
                    self._bad.setdefault(i, f"{path}: missing pseudo-label image")
        names = None if label_map is None else label_map.class_names
        self._ignore = base.ignore_index
        if label_map is not None and label_map.ignore_index is not None:
            self._ignore = label_map.ignore_index
        elif label_map is not None and label_map.remap and self._ignore is None:
            self._ignore = -1  # where unlisted raw ids go
        if names is None and self.label_dir is not None and base.class_names is None:
            top = max((int(read_labels(self._pseudo_path(i)).max()) for i in range(len(base))
                       if i not in self._bad), default=0)  # fmt: skip
            names = tuple(f"class_{k}" for k in range(top + 1))
        self._names = names
        self._colors = None if label_map is None else label_map.colors
        if names is not None and label_map is not None and label_map.remap:
            stray = sorted(v for v in set(label_map.remap.values())
                           if v >= len(names) and v != self._ignore)  # fmt: skip
            if stray:
                raise ValueError(f"label remap targets {stray[:5]} are not among the "
                                 f"{len(names)} classes of the label map")  # fmt: skip

    def _pseudo_path(self, i: int) -> Path:
        return self.label_dir / f"{self.base.frame_name(i)}.png"

    def known_bad_frames(self) -> dict[int, str]:
        return self._bad

    def __getitem__(self, i: int) -> RGBDFrame:
        if i in self._bad:
            raise FrameError(self._bad[i])
        f = self.base[i]
        labels, source = f.labels, f"frame {self.frame_name(i)} labels"
        if self.label_dir is not None:
            path = self._pseudo_path(i)
            labels, source = read_labels(path), str(path)
            if labels.shape != f.depth.shape:
                raise FrameError(f"{path}: size {labels.shape[1]}x{labels.shape[0]}, expected "
                                 f"{f.depth.shape[1]}x{f.depth.shape[0]}")  # fmt: skip
        if labels is not None and self.map is not None:
            labels = self.map.apply(labels, self._ignore)
        if labels is not None and self.num_classes > 0:
            bad = (labels < 0) | (labels >= self.num_classes)
            if self._ignore is not None:
                bad &= labels != self._ignore
            if bad.any():
                ids = np.unique(labels[bad])[:5].tolist()
                raise FrameError(
                    f"{source}: ids {ids} are outside the {self.num_classes} classes "
                    "of the label map (set data.label_map or data.label_remap)"
                )
        return replace(f, labels=labels)

    @property
    def class_names(self):
        return list(self._names) if self._names is not None else self.base.class_names

    @property
    def class_colors(self):
        if self._names is not None:
            return self._colors
        return self.base.class_colors

    @property
    def ignore_index(self):
        return self._ignore
