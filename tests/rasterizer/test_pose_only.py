"""The pose-only backward (every Gaussian input detached, as in tracking) skips the
appearance gradients; the camera-pose gradient must be the same as in the full backward."""

from __future__ import annotations

import pytest
import torch

from .scenes import call, loss_of, native, random_scene, random_upstream


def pose_gradient(scene, upstream, detach_gaussians: bool, fn=native) -> torch.Tensor:
    leaves = scene.leaves(torch.float32, requires_grad=not detach_gaussians)
    leaves["viewmat"].requires_grad_(True)
    out = call(fn, scene, leaves)
    loss_of(out, upstream).backward()
    if detach_gaussians:
        assert all(v.grad is None for k, v in leaves.items() if k != "viewmat")
    return leaves["viewmat"].grad


@pytest.mark.parametrize("isotropic", [True, False])
def test_pose_only_backward_gives_the_full_pose_gradient(isotropic):
    scene = random_scene(400, seed=21, isotropic=isotropic)
    up = random_upstream(scene, 5)
    full = pose_gradient(scene, up, detach_gaussians=False)
    pose_only = pose_gradient(scene, up, detach_gaussians=True)
    assert full.abs().max() > 1.0  # a real gradient, not zeros on both sides
    assert torch.allclose(pose_only, full, rtol=1e-5, atol=1e-5 * full.abs().max())
