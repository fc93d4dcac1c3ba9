"""What every RGB-D sequence provides to the SLAM system.

A sequence is indexable (``len(seq)``, ``seq[i]``) and describes its camera and
label map; frames are plain numpy arrays so loaders need no torch.
"""

from __future__ import annotations

from abc import ABC, abstractmethod
from dataclasses import dataclass

import numpy as np


class FrameError(ValueError):
    """One frame cannot be used (unreadable file, wrong size or dtype, non-rigid pose).

    The message names the file. ``data.skip_bad_frames`` skips such frames; every other
    ValueError of a loader (a missing folder, mismatched counts) always stops the run.
    """


@dataclass(frozen=True)
class RGBDFrame:
    index: int  # position in the sequence (0-based, after range/stride selection)
    rgb: np.ndarray  # [H, W, 3] float32 in [0, 1]
    depth: np.ndarray  # [H, W] float32 metres along the optical axis (z-depth); 0 = invalid
    pose_c2w: np.ndarray | None  # [4, 4] float64 camera-to-world (OpenCV axes), if known
    labels: np.ndarray | None = None  # [H, W] int64 class ids, if known
    timestamp: float | None = None  # seconds, where the format has them


class RGBDSequence(ABC):
    """An RGB-D sequence with a fixed pinhole camera (OpenCV pixel-centre convention)."""

    @property
    @abstractmethod
    def K(self) -> np.ndarray:  # noqa: N802 - the usual name of the intrinsics matrix
        """[3, 3] float64 intrinsics of the (possibly resized) frames."""

    @property
    @abstractmethod
    def width(self) -> int: ...

    @property
    @abstractmethod
    def height(self) -> int: ...

    @abstractmethod
    def __len__(self) -> int: ...

    @abstractmethod
    def __getitem__(self, i: int) -> RGBDFrame: ...

    def frame_name(self, i: int) -> str:
        """Name of frame i's files without suffix (pseudo-labels are <label_dir>/<name>.png)."""
        return f"{i:06d}"

    def known_bad_frames(self) -> dict[int, str]:
        """Frames found unusable when the sequence opened: index -> message naming the file.

        Reading one of them raises FrameError; the factory stops at open time unless
        ``data.skip_bad_frames`` is set.
        """
        return {}

    @property
    def class_names(self) -> list[str] | None:
        """Names of the semantic classes by id, or None when the sequence has no labels."""
        return None

    @property
    def class_colors(self) -> np.ndarray | None:
        """[K, 3] uint8 display colours by class id, or None."""
        return None

    @property
    def ignore_index(self) -> int | None:
        """Label id that marks unlabelled pixels (excluded from losses and mIoU), if any."""
        return None

    @property
    def num_classes(self) -> int:
        names = self.class_names
        return 0 if names is None else len(names)


class WrappedSequence(RGBDSequence):
    """A sequence built on `base` (a frame selection, relabelling, ...): everything it
    does not override comes from the base."""

    def __init__(self, base: RGBDSequence):
        self.base = base

    @property
    def K(self) -> np.ndarray:  # noqa: N802
        return self.base.K

    @property
    def width(self) -> int:
        return self.base.width

    @property
    def height(self) -> int:
        return self.base.height

    def __len__(self) -> int:
        return len(self.base)

    def __getitem__(self, i: int) -> RGBDFrame:
        return self.base[i]

    def frame_name(self, i: int) -> str:
        return self.base.frame_name(i)

    def known_bad_frames(self) -> dict[int, str]:
        return self.base.known_bad_frames()

    @property
    def class_names(self) -> list[str] | None:
        return self.base.class_names

    @property
    def class_colors(self) -> np.ndarray | None:
        return self.base.class_colors

    @property
    def ignore_index(self) -> int | None:
        return self.base.ignore_index


class FixedCameraSequence(RGBDSequence):
    """A file-based sequence whose loader sets the intrinsics (`_K`, `_width`, `_height`)
    and the frames found unusable at open time (`_bad`) once, when it opens."""

    _K: np.ndarray
    _width: int
    _height: int
    _bad: dict[int, str]

    @property
    def K(self) -> np.ndarray:  # noqa: N802
        return self._K

    @property
    def width(self) -> int:
        return self._width

    @property
    def height(self) -> int:
        return self._height

    def known_bad_frames(self) -> dict[int, str]:
        return self._bad


class ColorDepthFiles(FixedCameraSequence):
    """A FixedCameraSequence whose frame i is the colour image `colors[i]` and the depth
    image `depths[i]` (raw units / `scale`), named after the colour file."""

    colors: list
    depths: list
    scale: float

    def __len__(self) -> int:
        return len(self.colors)

    def frame_name(self, i: int) -> str:
        return self.colors[i].stem

    def read_color_depth(self, i: int) -> tuple[np.ndarray, np.ndarray]:
        """Frame i's checked colour and depth; a FrameError for a frame known to be bad."""
        from gs3lam.datasets.images import read_rgbd  # images imports this module

        if i in self._bad:
            raise FrameError(self._bad[i])
        return read_rgbd(self.colors[i], self.depths[i], self.scale, self._width, self._height)
