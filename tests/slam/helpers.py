"""Small shared tools of the SLAM tests: demo scenes, configs, frames, poses, projection."""

from __future__ import annotations

import functools
import math

import torch

from gs3lam.config import Config, load_config
from gs3lam.datasets.demo import DemoScene
from gs3lam.slam.field import SGField, gaussians_from_pixels
from gs3lam.slam.frame import FrameTensors
from gs3lam.slam.mapping import map_frame
from gs3lam.slam.pose import quat_to_rotmat
from gs3lam.slam.render import SemanticDecoder
from gs3lam.slam.settings import mapping_settings
from gs3lam.slam.system import Slam

CPU = torch.device("cpu")


@functools.cache
def demo_scene(num_frames: int = 1, width: int = 64, height: int = 48) -> DemoScene:
    """A small embedded demo sequence (cached: its frames are ray-cast once per process)."""
    return DemoScene(num_frames=num_frames, width=width, height=height)


def demo_config(*overrides: str) -> Config:
    """The packaged demo config on the CPU, with extra key=value overrides."""
    return load_config("demo", ["run.device=cpu", *overrides])


def finished_demo_run(num_frames: int, *overrides: str) -> Slam:
    """A whole CPU run of demo frames at 64x48 with the demo config and overrides. The
    scene is a fresh object: nothing cached in another run's sequence may leak over."""
    scene = DemoScene(num_frames=num_frames, width=64, height=48)
    slam = Slam(demo_config(*overrides), scene, CPU)
    slam.run()
    return slam


def assert_same_poses_and_map(a: Slam, b: Slam) -> None:
    """Two runs agree to the bit on every pose and every map parameter."""
    sa, sb = a.state, b.state
    assert len(sa.poses) == len(sb.poses)
    for i, (pa, pb) in enumerate(zip(sa.poses, sb.poses)):
        assert torch.equal(pa, pb), f"pose {i} differs by {float((pa - pb).abs().max()):.3g}"
    assert sa.field.num_gaussians == sb.field.num_gaussians
    for name, value in sa.field.params.items():
        assert torch.equal(value.detach(), sb.field.params[name].detach()), name


def left_half_field(frame: FrameTensors) -> SGField:
    """A map of the left half of the frame's valid pixels (one isotropic Gaussian per pixel,
    16 features drawn with seed 1): the right half renders with alpha ~ 0."""
    columns = torch.arange(frame.width)[None].expand(frame.height, frame.width)
    left = (frame.depth > 0) & (columns < frame.width // 2)
    gen = torch.Generator().manual_seed(1)
    return SGField(gaussians_from_pixels(frame.rgb, frame.depth, left, frame.K,
                                         frame.gt_c2w.float(), 16, True, gen))  # fmt: skip


def frame_tensors(scene: DemoScene, i: int = 0) -> FrameTensors:
    return FrameTensors.from_frame(scene[i], scene.K, CPU)


def demo_field(
    scene: DemoScene, frame: FrameTensors, gen: torch.Generator | None = None
) -> tuple[SGField, SemanticDecoder]:
    """A map of `frame` (one isotropic Gaussian per valid pixel, 16 features, drawn from
    `gen`, by default a fresh one seeded 0) and a seeded decoder for the scene's classes."""
    gen = torch.Generator().manual_seed(0) if gen is None else gen
    field = SGField(gaussians_from_pixels(frame.rgb, frame.depth, frame.depth > 0, frame.K,
                                          frame.gt_c2w.float(), 16, True, gen))  # fmt: skip
    torch.manual_seed(0)
    return field, SemanticDecoder(16, scene.num_classes)


def mapped_demo_frame(iterations: int):
    """Demo frame 0 (64x48) as a map (demo_field), then `iterations` mapping iterations
    with the demo config. Returns (field, decoder, frame, cfg, ignore_index,
    scene_radius)."""
    scene = demo_scene(1, 64, 48)
    frame = frame_tensors(scene, 0)
    cfg = demo_config()
    gen = torch.Generator().manual_seed(0)
    field, decoder = demo_field(scene, frame, gen)  # gen then draws the mapping's choices
    radius = float(frame.depth.max()) / cfg.mapping.scene_radius_depth_ratio
    map_frame(field, decoder, frame, frame.gt_c2w, [], mapping_settings(cfg), iterations, radius,
              gen, scene.ignore_index)  # fmt: skip
    return field, decoder, frame, cfg, scene.ignore_index, radius


def rotation_about(axis, degrees: float) -> torch.Tensor:
    """[3, 3] float64 rotation by `degrees` about `axis`."""
    axis = torch.as_tensor(axis, dtype=torch.float64)
    axis = axis / axis.norm()
    half = math.radians(degrees) / 2
    q = torch.cat([torch.tensor([math.cos(half)], dtype=torch.float64), math.sin(half) * axis])
    return quat_to_rotmat(q)


def perturb_pose(c2w: torch.Tensor, metres: float, degrees: float, seed: int) -> torch.Tensor:
    """c2w moved by `metres` and turned by `degrees` (random directions, in the camera frame)."""
    gen = torch.Generator().manual_seed(seed)
    axis = torch.randn(3, generator=gen, dtype=torch.float64)
    shift = torch.randn(3, generator=gen, dtype=torch.float64)
    delta = torch.eye(4, dtype=torch.float64)
    delta[:3, :3] = rotation_about(axis, degrees)
    delta[:3, 3] = shift / shift.norm() * metres
    return c2w.to(torch.float64) @ delta


def pose_error(a: torch.Tensor, b: torch.Tensor) -> tuple[float, float]:
    """(camera-centre distance in metres, relative rotation angle in degrees) of two c2w."""
    a, b = a.to(torch.float64), b.to(torch.float64)
    rel = a[:3, :3].T @ b[:3, :3]
    cos = (float(torch.trace(rel)) - 1.0) / 2.0
    angle = math.degrees(math.acos(max(-1.0, min(1.0, cos))))
    return float((a[:3, 3] - b[:3, 3]).norm()), angle


def project(points: torch.Tensor, K: torch.Tensor, c2w: torch.Tensor):
    """World points [N, 3] -> pixel coordinates u, v and camera z (float64, [N] each)."""
    c2w = c2w.to(torch.float64)
    K = K.to(torch.float64)
    cam = (points.to(torch.float64) - c2w[:3, 3]) @ c2w[:3, :3]
    z = cam[:, 2]
    return K[0, 0] * cam[:, 0] / z + K[0, 2], K[1, 1] * cam[:, 1] / z + K[1, 2], z
