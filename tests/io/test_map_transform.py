"""A rigid change of world frame of a 3DGS map: exact inverse, and the same images from the
correspondingly moved camera."""

from __future__ import annotations

import numpy as np
import pytest
import torch

import gs3lam
from gs3lam.io.map_transform import quat_multiply_wxyz, transform_ply_vertices
from gs3lam.io.ply import SH_C0, gaussian_ply_array


def rigid_from_axis_angle(axis, angle: float, t) -> np.ndarray:
    axis = np.asarray(axis, dtype=np.float64) / np.linalg.norm(axis)
    k = np.array([[0, -axis[2], axis[1]], [axis[2], 0, -axis[0]], [-axis[1], axis[0], 0]])
    T = np.eye(4)
    T[:3, :3] = np.eye(3) + np.sin(angle) * k + (1 - np.cos(angle)) * k @ k
    T[:3, 3] = t
    return T


T_WORLD = rigid_from_axis_angle((1, 2, -0.5), 0.8, (0.3, -1.2, 2.0))


def scene_vertices(n: int = 40) -> np.ndarray:
    """Anisotropic Gaussians in a box 2-3 m in front of the identity camera."""
    rng = np.random.default_rng(1)
    means = np.c_[rng.uniform(-0.6, 0.6, (n, 2)), rng.uniform(2.0, 3.0, n)]
    return gaussian_ply_array(
        means, np.log(rng.uniform(0.03, 0.15, (n, 3))), rng.normal(size=(n, 4)),
        rng.normal(1.0, 0.5, n), rng.uniform(0, 1, (n, 3)),
    )  # fmt: skip


def render(v: np.ndarray, c2w: np.ndarray) -> torch.Tensor:
    def col(*names):
        return torch.tensor(np.stack([v[n] for n in names], 1), dtype=torch.float32)

    K = torch.tensor([[60.0, 0, 31.5], [0, 60.0, 23.5], [0, 0, 1]])
    viewmat = torch.tensor(np.linalg.inv(c2w), dtype=torch.float32)
    out = gs3lam.rasterize(
        col("x", "y", "z"), col("rot_0", "rot_1", "rot_2", "rot_3"),
        torch.exp(col("scale_0", "scale_1", "scale_2")),
        torch.sigmoid(torch.tensor(v["opacity"])), col("f_dc_0", "f_dc_1", "f_dc_2") * SH_C0 + 0.5,
        viewmat, K, 64, 48,
    )  # fmt: skip
    return torch.cat([out.color, out.depth, out.alpha], -1)


def test_quaternion_product_composes_rotations():
    a = np.array([np.cos(0.3), 0, 0, np.sin(0.3)])  # 0.6 rad about z
    b = np.array([[np.cos(0.2), 0, 0, np.sin(0.2)]])  # 0.4 rad about z
    assert np.allclose(quat_multiply_wxyz(a, b), [[np.cos(0.5), 0, 0, np.sin(0.5)]])


def test_transform_then_inverse_gives_the_map_back():
    v = scene_vertices()
    back = transform_ply_vertices(transform_ply_vertices(v, T_WORLD), np.linalg.inv(T_WORLD))
    for name in v.dtype.names:
        a, b = v[name], back[name]
        if name.startswith("rot_"):  # q and -q are the same rotation
            continue
        assert np.allclose(a, b, atol=1e-5), name
    q0 = np.stack([v[f"rot_{i}"] for i in range(4)], 1)
    q1 = np.stack([back[f"rot_{i}"] for i in range(4)], 1)
    assert np.allclose(np.abs(np.sum(q0 * q1, 1)), 1.0, atol=1e-5)


def test_moved_map_seen_from_the_moved_camera_looks_the_same():
    v = scene_vertices()
    before = render(v, np.eye(4))
    after = render(transform_ply_vertices(v, T_WORLD), T_WORLD)
    assert float(before[..., 4].max()) > 0.5  # the Gaussians are in view
    assert torch.allclose(before, after, atol=2e-4)
    # ...and differs from the unmoved camera: the test can fail.
    assert not torch.allclose(before, render(transform_ply_vertices(v, T_WORLD), np.eye(4)))


def test_refuses_non_rigid_transforms_and_view_dependent_colour():
    v = scene_vertices(3)
    with pytest.raises(ValueError, match="rigid"):
        transform_ply_vertices(v, np.diag([2.0, 1, 1, 1]))
    v["f_rest_3"] = 0.1
    with pytest.raises(ValueError, match="f_rest"):
        transform_ply_vertices(v, T_WORLD)
