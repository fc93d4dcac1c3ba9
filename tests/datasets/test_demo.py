"""The embedded demo scene: frame format, determinism, geometry and multi-view consistency.

The consistency tests back-project one frame's depth with K and its pose, project it into
another frame and compare there. Depth is compared as inverse depth interpolated bilinearly
at the projected sub-pixel position, which is exact on planar surfaces (1/z is affine in the
image), so on most pixels the agreement is at float32 precision.
"""

from __future__ import annotations

import functools
import math

import numpy as np
import pytest

from gs3lam.datasets import RGBDFrame, RGBDSequence
from gs3lam.datasets.demo import CLASS_NAMES, ROOM_SIZE, DemoScene, DemoSceneOptions


@functools.cache
def scene(**kwargs) -> DemoScene:
    return DemoScene(**kwargs)


def bilinear(img: np.ndarray, u: np.ndarray, v: np.ndarray) -> np.ndarray:
    u0, v0 = np.floor(u).astype(int), np.floor(v).astype(int)
    a, b = u - u0, v - v0
    if img.ndim == 3:
        a, b = a[:, None], b[:, None]
    return (
        (1 - a) * (1 - b) * img[v0, u0]
        + a * (1 - b) * img[v0, u0 + 1]
        + (1 - a) * b * img[v0 + 1, u0]
        + a * b * img[v0 + 1, u0 + 1]
    )


def reproject(K: np.ndarray, src: RGBDFrame, dst: RGBDFrame):
    """Pixels of src moved into dst: (z in dst camera, u, v, inside-the-image mask), flat."""
    h, w = src.depth.shape
    v, u = np.mgrid[0:h, 0:w].astype(np.float64)
    z = src.depth.astype(np.float64)
    x = (u - K[0, 2]) / K[0, 0] * z
    y = (v - K[1, 2]) / K[1, 1] * z
    pts = np.stack([x, y, z, np.ones_like(z)], axis=-1).reshape(-1, 4)
    src_to_dst = np.linalg.inv(dst.pose_c2w) @ src.pose_c2w
    q = pts @ src_to_dst.T
    uj = K[0, 0] * q[:, 0] / q[:, 2] + K[0, 2]
    vj = K[1, 1] * q[:, 1] / q[:, 2] + K[1, 2]
    inside = (z.reshape(-1) > 0) & (q[:, 2] > 0)
    inside &= (uj >= 0) & (uj < w - 1) & (vj >= 0) & (vj < h - 1)
    return q[:, 2], uj, vj, inside


def rotation_angle_deg(a: np.ndarray, b: np.ndarray) -> float:
    cos = (np.trace(a[:3, :3].T @ b[:3, :3]) - 1) / 2
    return math.degrees(math.acos(min(1.0, max(-1.0, cos))))


def test_frame_format():
    ds = scene()
    assert isinstance(ds, RGBDSequence)
    assert len(ds) == 60 and (ds.width, ds.height) == (160, 120)
    f = ds[0]
    assert f.index == 0 and f.timestamp == 0.0
    assert f.rgb.shape == (120, 160, 3) and f.rgb.dtype == np.float32
    assert f.depth.shape == (120, 160) and f.depth.dtype == np.float32
    assert f.labels.shape == (120, 160) and f.labels.dtype == np.int64
    assert f.pose_c2w.shape == (4, 4) and f.pose_c2w.dtype == np.float64
    assert 0.0 <= f.rgb.min() and f.rgb.max() <= 1.0
    assert f.rgb.std() > 0.05  # textured, not flat
    K = ds.K
    assert K.shape == (3, 3) and K.dtype == np.float64
    assert K[0, 0] == K[1, 1] == pytest.approx(0.9 * 160)
    assert (K[0, 2], K[1, 2]) == (79.5, 59.5)
    assert ds.class_names == list(CLASS_NAMES) and ds.num_classes == len(CLASS_NAMES)
    assert ds.class_names[0] == "unlabelled" and ds.ignore_index == 0
    assert ds.class_colors.shape == (ds.num_classes, 3) and ds.class_colors.dtype == np.uint8
    assert len({tuple(c) for c in ds.class_colors}) == ds.num_classes
    assert ds[-1].index == 59 and ds[59].timestamp == pytest.approx(59 / 30)
    with pytest.raises(IndexError):
        ds[60]


def test_other_sizes():
    ds = DemoScene(num_frames=3, width=64, height=48)
    frames = list(ds)  # iteration stops at IndexError
    assert len(frames) == 3
    assert frames[2].rgb.shape == (48, 64, 3) and frames[2].labels.shape == (48, 64)
    assert ds.K[0, 2] == 31.5 and ds.K[1, 2] == 23.5


def test_deterministic_for_a_seed():
    a, b = DemoScene(num_frames=3), DemoScene(num_frames=3)
    for i in (0, 2):
        fa, fb = a[i], b[i]
        np.testing.assert_array_equal(fa.rgb, fb.rgb)
        np.testing.assert_array_equal(fa.depth, fb.depth)
        np.testing.assert_array_equal(fa.labels, fb.labels)
        np.testing.assert_array_equal(fa.pose_c2w, fb.pose_c2w)
    other = DemoScene(num_frames=3, seed=1)[0]
    assert np.abs(other.rgb - a[0].rgb).mean() > 0.01
    np.testing.assert_array_equal(other.pose_c2w, a[0].pose_c2w)  # the path is the seed's


def test_depth_valid_and_positive():
    ds = scene()
    diagonal = math.hypot(*ROOM_SIZE)
    for i in (0, 30, 59):
        d = ds[i].depth
        assert np.isfinite(d).all()
        valid = d > 0
        assert valid.mean() > 0.99
        assert d[valid].min() > 0.2 and d.max() < diagonal


def test_labels_cover_several_classes():
    ds = scene()
    seen = set()
    for i in (0, 30, 59):
        labels = ds[i].labels
        assert labels.min() >= 0 and labels.max() < ds.num_classes
        assert (labels == ds.ignore_index).mean() < 0.01
        present = set(np.unique(labels).tolist())
        assert len(present) >= 5
        seen |= present
    names = {ds.class_names[k] for k in seen}
    assert {"floor", "wall"} <= names
    assert len(names - {"floor", "wall", "ceiling"}) >= 4  # several objects


def test_poses_rigid_and_motion_small_and_smooth():
    ds = scene()
    poses = ds.poses_c2w
    assert poses.shape == (60, 4, 4)
    for i, pose in enumerate(poses):
        rot = pose[:3, :3]
        np.testing.assert_allclose(rot.T @ rot, np.eye(3), atol=1e-12)
        assert np.linalg.det(rot) == pytest.approx(1.0, abs=1e-12)
        np.testing.assert_array_equal(pose[3], [0, 0, 0, 1])
        lo = np.array([-ROOM_SIZE[0] / 2, -ROOM_SIZE[1] / 2, 0.0])
        assert ((pose[:3, 3] > lo + 0.3) & (pose[:3, 3] < -lo + [0, 0, ROOM_SIZE[2]] - 0.3)).all()
        if i in (0, 59):
            np.testing.assert_array_equal(ds[i].pose_c2w, pose)
    centres = poses[:, :3, 3]
    step = np.linalg.norm(np.diff(centres, axis=0), axis=1)
    assert 0.01 <= step.min() and step.max() <= 0.02  # 1-2 cm per frame
    angles = [rotation_angle_deg(poses[i], poses[i + 1]) for i in range(59)]
    assert 0.5 <= min(angles) and max(angles) <= 1.0  # 0.5-1 degree per frame
    accel = np.linalg.norm(np.diff(centres, n=2, axis=0), axis=1)
    assert accel.max() < 0.001  # smooth: the step changes by under 1 mm per frame
    assert np.abs(np.diff(angles)).max() < 0.05
    # looks roughly horizontal and slightly down, camera y (down) has a -z world component
    assert (poses[:, 2, 1] < 0).all() and (poses[:, 2, 2] < 0).all()


@pytest.mark.parametrize("pair", [(10, 11), (40, 41), (0, 20)])
def test_multi_view_consistency(pair):
    ds = scene()
    src, dst = ds[pair[0]], ds[pair[1]]
    z, u, v, inside = reproject(ds.K, src, dst)
    assert inside.mean() > 0.8
    z, u, v = z[inside], u[inside], v[inside]
    z_dst = 1.0 / bilinear(1.0 / dst.depth.astype(np.float64), u, v)
    err = np.abs(z_dst - z)
    assert np.median(err) < 1e-3
    visible = err < 1e-3  # z-buffer test: the point is the surface seen in dst
    assert visible.mean() > 0.85
    # colour is a function of the surface point: bilinear resampling is the only difference
    c_src = src.rgb.reshape(-1, 3)[inside][visible]
    c_dst = bilinear(dst.rgb.astype(np.float64), u[visible], v[visible])
    diff = np.abs(c_src - c_dst).mean(axis=1)
    assert np.median(diff) < 0.009
    assert np.mean(diff < 0.05) > 0.9
    # labels: nearest pixel, on the visible points
    l_src = src.labels.reshape(-1)[inside][visible]
    l_dst = dst.labels[np.round(v[visible]).astype(int), np.round(u[visible]).astype(int)]
    assert np.mean(l_src == l_dst) > 0.98


def test_depth_is_z_depth_not_ray_length():
    ds = scene()
    wall = ds.class_names.index("wall")
    floor = ds.class_names.index("floor")
    x_wall = ROOM_SIZE[0] / 2
    # Looking along world +x from 1.5 m in front of the wall: camera x = -y world, y = -z.
    look_x = np.eye(4)
    look_x[:3, :3] = np.array([[0, 0, 1], [-1, 0, 0], [0, -1, 0]], dtype=np.float64)
    look_x[:3, 3] = [x_wall - 1.5, 0.3, 1.9]
    rgb, depth, labels = ds.render(look_x)
    assert (labels == wall).all()
    np.testing.assert_allclose(depth, 1.5, rtol=0, atol=1e-5)
    assert rgb.std() > 0.05
    # Looking straight down at the floor from 1.25 m.
    look_down = np.eye(4)
    look_down[:3, :3] = np.diag([1.0, -1.0, -1.0])
    look_down[:3, 3] = [-0.5, 1.2, 1.25]
    _, depth, labels = ds.render(look_down)
    on_floor = labels == floor
    assert on_floor.mean() > 0.9
    np.testing.assert_allclose(depth[on_floor], 1.25, rtol=0, atol=1e-5)


def test_supersampling_changes_only_colour():
    plain = DemoScene(num_frames=1, supersample=1)[0]
    for s in (2, 3):
        f = DemoScene(num_frames=1, supersample=s)[0]
        np.testing.assert_array_equal(f.depth, plain.depth)  # from the pixel-centre ray
        np.testing.assert_array_equal(f.labels, plain.labels)
        diff = np.abs(f.rgb - plain.rgb)
        assert 0 < diff.mean() < 0.03


def test_depth_noise():
    clean = DemoScene(num_frames=2)
    noisy = DemoScene(num_frames=2, depth_noise=0.01)
    for i in (0, 1):
        d = noisy[i].depth - clean[i].depth
        assert 0.008 < d.std() < 0.012 and abs(d.mean()) < 0.001
        np.testing.assert_array_equal(noisy[i].rgb, clean[i].rgb)
    np.testing.assert_array_equal(
        noisy[1].depth, DemoScene(num_frames=2, depth_noise=0.01)[1].depth
    )
    assert not np.array_equal(noisy[0].depth - clean[0].depth, noisy[1].depth - clean[1].depth)


def test_cache_returns_independent_copies():
    ds = DemoScene(num_frames=2, cache_size=1)
    first = ds[0]
    first.rgb[:] = 0
    first.depth[:] = 0
    first.labels[:] = 0
    again = ds[0]
    assert again.rgb.max() > 0 and (again.depth > 0).all() and again.labels.max() > 0
    uncached = DemoScene(num_frames=2, cache_size=0)
    for i in (1, 0, 1):
        np.testing.assert_array_equal(ds[i].rgb, uncached[i].rgb)


def test_screen_space_culling_is_exact(monkeypatch):
    ds = DemoScene(num_frames=1)
    pose = ds.poses_c2w[0]
    culled = ds.render(pose)
    monkeypatch.setattr(DemoScene, "_window", lambda self, *args: (slice(None), slice(None)))
    full = ds.render(pose)
    for a, b in zip(culled, full):
        np.testing.assert_array_equal(a, b)


def test_options_object_and_overrides():
    opts = DemoSceneOptions(num_frames=5, width=32, height=24)
    ds = DemoScene(opts, seed=3)
    assert ds.options == DemoSceneOptions(num_frames=5, width=32, height=24, seed=3)
    assert len(ds) == 5 and ds.width == 32
    with pytest.raises(TypeError):
        DemoScene(colour="red")


@pytest.mark.parametrize(
    ("name", "value"),
    [
        ("num_frames", 0),
        ("num_frames", 2.0),
        ("width", 4),
        ("width", True),
        ("height", 10.5),
        ("seed", -1),
        ("focal_scale", 0.0),
        ("focal_scale", float("nan")),
        ("supersample", 0),
        ("supersample", 9),
        ("depth_noise", -0.01),
        ("step_deg", float("inf")),
        ("step_deg", "1"),
        ("orbit_radius", 2.0),
        ("camera_height", 3.0),
        ("cache_size", -1),
    ],
)
def test_bad_arguments(name, value):
    with pytest.raises(ValueError, match=name):
        DemoScene(**{name: value})


def test_bad_render_poses():
    ds = DemoScene(num_frames=1)
    with pytest.raises(ValueError, match="pose_c2w"):
        ds.render(np.eye(3))
    skewed = ds.poses_c2w[0]
    skewed[:3, 0] *= 1.1
    with pytest.raises(ValueError, match="pose_c2w"):
        ds.render(skewed)
    outside = ds.poses_c2w[0]
    outside[:3, 3] = [10.0, 0.0, 1.0]
    with pytest.raises(ValueError, match="outside the room"):
        ds.render(outside)
    with pytest.raises(TypeError):
        ds["0"]
