"""pose_matrix: the rigid transform of a quaternion and a translation, and its gradient."""

import pytest
import torch

from gs3lam.slam.pose import invert_rigid, is_rigid, pose_matrix, rotmat_to_quat


def entrywise_rotation(q: torch.Tensor) -> torch.Tensor:
    """The textbook matrix of the unit quaternion q / |q| (w, x, y, z)."""
    w, x, y, z = (q / q.norm()).tolist()
    return torch.tensor([
        [1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
        [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
        [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)],
    ], dtype=torch.float64)  # fmt: skip


@pytest.mark.parametrize("seed", range(5))
def test_pose_matrix_is_the_rigid_transform_of_any_norm_quaternion(seed):
    g = torch.Generator().manual_seed(seed)
    q = torch.randn(4, generator=g, dtype=torch.float64) * (0.1 + 3 * seed)
    t = torch.randn(3, generator=g, dtype=torch.float64)
    T = pose_matrix(q, t)
    assert torch.allclose(T[:3, :3], entrywise_rotation(q), atol=1e-12)
    assert torch.equal(T[:3, 3], t)
    assert torch.equal(T[3], torch.tensor([0.0, 0.0, 0.0, 1.0], dtype=torch.float64))
    assert is_rigid(T, tol=1e-10)
    # The round trip through rotmat_to_quat gives the same rotation.
    assert torch.allclose(pose_matrix(rotmat_to_quat(T[:3, :3]), t), T, atol=1e-12)


def test_pose_matrix_gradient_passes_gradcheck():
    g = torch.Generator().manual_seed(3)
    q = torch.randn(4, generator=g, dtype=torch.float64, requires_grad=True)
    t = torch.randn(3, generator=g, dtype=torch.float64, requires_grad=True)
    assert torch.autograd.gradcheck(pose_matrix, (q, t))


def test_pose_matrix_in_float32_matches_float64():
    q = torch.tensor([0.9, -0.2, 0.3, 0.1])
    t = torch.tensor([0.5, -1.0, 2.0])
    T32 = pose_matrix(q, t)
    assert T32.dtype == torch.float32
    assert torch.allclose(T32.double(), pose_matrix(q.double(), t.double()), atol=1e-6)
    assert torch.allclose(invert_rigid(T32) @ T32, torch.eye(4), atol=1e-6)


def test_invert_rigid_inverts_a_batch_as_each_matrix_alone():
    g = torch.Generator().manual_seed(3)
    T = torch.stack([
        pose_matrix(torch.randn(4, generator=g, dtype=torch.float64),
                    torch.randn(3, generator=g, dtype=torch.float64))
        for _ in range(5)
    ]).reshape(5, 1, 4, 4)  # fmt: skip
    inv = invert_rigid(T)
    assert inv.shape == (5, 1, 4, 4)
    for i in range(5):
        assert torch.allclose(inv[i, 0], invert_rigid(T[i, 0]), rtol=0, atol=1e-14)
        assert torch.allclose(inv[i, 0] @ T[i, 0], torch.eye(4, dtype=torch.float64), atol=1e-12)
