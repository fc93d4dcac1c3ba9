"""``data.skip_bad_frames``: a sequence view that leaves out frames that fail to load.

Frames known to be bad when the sequence opens are left out at once; a frame that fails when
read (a FrameError: unreadable file, wrong size or dtype, non-rigid pose) is left out with a
warning and the later frames move up by one. Frames are renumbered 0..n-1 over the good ones,
so the SLAM loop sees an ordinary sequence. Numbering must not change under frames already
handed out: before frame i is returned every frame before it has been read once, and
``len()`` reads one frame ahead of the furthest one asked for, so that a run ends cleanly when
the last frames are bad.
"""

from __future__ import annotations

import logging
from collections import OrderedDict
from dataclasses import replace

from gs3lam.datasets.base import FrameError, RGBDFrame, RGBDSequence, WrappedSequence

logger = logging.getLogger(__name__)


class SkipBadFrames(WrappedSequence):
    def __init__(self, base: RGBDSequence):
        super().__init__(base)
        bad = base.known_bad_frames()
        for i in sorted(bad):
            logger.warning("skipping frame %d: %s", i, bad[i])
        self.indices = [i for i in range(len(base)) if i not in bad]
        self.skipped: dict[int, str] = dict(bad)  # base index -> why
        self._checked = 0  # self.indices[:_checked] have been read successfully
        self._furthest = -1  # furthest position asked for
        self._cache: OrderedDict[int, RGBDFrame] = OrderedDict()

    def _check_until(self, position: int) -> None:
        while self._checked <= position and self._checked < len(self.indices):
            j = self.indices[self._checked]
            try:
                frame = self.base[j]
            except FrameError as e:
                logger.warning("skipping frame %d: %s", j, e)
                self.skipped[j] = str(e)
                del self.indices[self._checked]
                continue
            self._cache[self._checked] = frame
            while len(self._cache) > 2:
                self._cache.popitem(last=False)
            self._checked += 1

    def __len__(self) -> int:
        self._check_until(self._furthest + 1)
        return len(self.indices)

    def __getitem__(self, i: int) -> RGBDFrame:
        if i < 0:
            raise IndexError(f"frame {i}: negative index")
        self._furthest = max(self._furthest, i)
        self._check_until(i)
        if i >= len(self.indices):
            raise IndexError(f"frame {i}: only {len(self.indices)} frames could be read")
        frame = self._cache[i] if i in self._cache else self.base[self.indices[i]]
        return replace(frame, index=i)

    def known_bad_frames(self) -> dict[int, str]:
        return {}  # skipped, not reported

    def frame_name(self, i: int) -> str:
        return self.base.frame_name(self.indices[i])
