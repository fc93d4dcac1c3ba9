"""Keyframes and the choice of the frame each mapping iteration optimises (paper §3.3).

RSKM (Eq. 13): iteration i uses the current frame when i mod t_opt = 0 and a
keyframe drawn uniformly from the whole history otherwise. LCKM (SplaTAM's
local co-visibility window) is the baseline the paper compares against.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch

from gs3lam.slam.frame import FrameTensors
from gs3lam.slam.pose import invert_rigid


@dataclass(frozen=True)
class Keyframe:
    frame: FrameTensors
    c2w: torch.Tensor  # [4, 4] float64, estimated pose when it was keyframed


def rskm_choice(iteration: int, t_opt: int, num_keyframes: int, generator: torch.Generator) -> int:
    """-1 for the current frame, else the index of a keyframe drawn uniformly."""
    if num_keyframes == 0 or iteration % t_opt == 0:
        return -1
    return int(torch.randint(num_keyframes, (1,), generator=generator))


def covisible_keyframes(
    current: FrameTensors,
    current_c2w: torch.Tensor,
    keyframes: list[Keyframe],
    window: int,
    generator: torch.Generator,
    samples: int = 1600,
) -> list[int]:
    """LCKM: the `window` keyframes seeing most of the current frame's back-projected pixels.

    Overlap = fraction of sampled valid current pixels that project inside a
    keyframe's image in front of its camera.
    """
    if not keyframes or window <= 0:
        return []
    v, u = torch.nonzero(current.depth > 0, as_tuple=True)
    if v.numel() == 0:
        return []
    pick = torch.randint(v.numel(), (min(samples, v.numel()),), generator=generator)
    pick = pick.to(v.device)
    v, u = v[pick], u[pick]
    d = current.depth[v, u].double()
    K = current.K.double()
    cam = torch.stack([(u - K[0, 2]) * d / K[0, 0], (v - K[1, 2]) * d / K[1, 1], d], dim=-1)
    c2w = current_c2w.to(cam)
    world = cam @ c2w[:3, :3].T + c2w[:3, 3]
    # All keyframes at once: [F, S, 3] camera points, one host read for the F overlaps.
    w2c = invert_rigid(torch.stack([kf.c2w for kf in keyframes]).to(world))
    p = world @ w2c[:, :3, :3].transpose(1, 2) + w2c[:, None, :3, 3]
    z = p[..., 2]
    px = K[0, 0] * p[..., 0] / z + K[0, 2]
    py = K[1, 1] * p[..., 1] / z + K[1, 2]
    inside = (z > 0) & (px >= 0) & (px <= current.width - 1) & (py >= 0)
    inside &= py <= current.height - 1
    overlaps = inside.double().mean(dim=1).tolist()
    order = sorted(range(len(keyframes)), key=lambda i: -overlaps[i])
    return [i for i in order[:window] if overlaps[i] > 0]


def lckm_choice(window_indices: list[int], generator: torch.Generator) -> int:
    """-1 for the current frame, else one of the window's keyframes, uniformly."""
    choices = [-1, *window_indices]
    return choices[int(torch.randint(len(choices), (1,), generator=generator))]
