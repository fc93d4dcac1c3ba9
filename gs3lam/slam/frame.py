"""A frame's data as tensors on the SLAM device."""

from __future__ import annotations

import functools
from dataclasses import dataclass

import numpy as np
import torch

from gs3lam.datasets.base import RGBDFrame


@dataclass(frozen=True)
class FrameTensors:
    index: int
    rgb: torch.Tensor  # [H, W, 3] float32
    depth: torch.Tensor  # [H, W] float32 metres, 0 = invalid
    labels: torch.Tensor | None  # [H, W] int64
    K: torch.Tensor  # [3, 3] float32
    gt_c2w: torch.Tensor | None  # [4, 4] float64

    @functools.cached_property
    def valid_depth(self) -> torch.Tensor:
        """[H, W] bool: pixels with a depth measurement (computed once per frame)."""
        return self.depth > 0

    @functools.cached_property
    def valid_count(self) -> torch.Tensor:
        """0-dim float32 on the device: the number of valid pixels, at least 1."""
        return self.valid_depth.sum().clamp(min=1).to(torch.float32)

    @property
    def height(self) -> int:
        return self.rgb.shape[0]

    @property
    def width(self) -> int:
        return self.rgb.shape[1]

    @staticmethod
    def from_frame(frame: RGBDFrame, K: np.ndarray, device: torch.device) -> FrameTensors:
        return FrameTensors(
            index=frame.index,
            rgb=torch.as_tensor(np.ascontiguousarray(frame.rgb), dtype=torch.float32).to(device),
            depth=torch.as_tensor(np.ascontiguousarray(frame.depth), dtype=torch.float32).to(
                device
            ),
            labels=None
            if frame.labels is None
            else torch.as_tensor(frame.labels, dtype=torch.int64).to(device),
            K=torch.as_tensor(K, dtype=torch.float32).to(device),
            gt_c2w=None
            if frame.pose_c2w is None
            else torch.as_tensor(frame.pose_c2w, dtype=torch.float64),
        )
