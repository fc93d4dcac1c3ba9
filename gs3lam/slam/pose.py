"""Camera poses: quaternion/translation parameters, matrices and motion prediction.

Poses are camera-to-world (c2w) 4x4 matrices in OpenCV axes unless a name says
otherwise; the rasterizer takes the world-to-camera inverse (``viewmat``).
"""

from __future__ import annotations

import functools

import torch

from gs3lam.rasterizer.reference import quat_to_rotmat as unit_quat_to_rotmat


def quat_to_rotmat(q: torch.Tensor) -> torch.Tensor:
    """[..., 4] (w, x, y, z), any norm -> [..., 3, 3]; differentiable."""
    return unit_quat_to_rotmat(q / q.norm(dim=-1, keepdim=True))


def rotmat_to_quat(R: torch.Tensor) -> torch.Tensor:
    """[3, 3] rotation -> [4] unit (w, x, y, z) with w >= 0 (Shepperd's method)."""
    R = R.to(torch.float64)
    trace = R[0, 0] + R[1, 1] + R[2, 2]
    candidates = torch.stack([trace, R[0, 0], R[1, 1], R[2, 2]])
    k = int(torch.argmax(candidates))
    if k == 0:
        s = torch.sqrt(1.0 + trace) * 2
        q = [0.25 * s, (R[2, 1] - R[1, 2]) / s, (R[0, 2] - R[2, 0]) / s, (R[1, 0] - R[0, 1]) / s]
    elif k == 1:
        s = torch.sqrt(1.0 + R[0, 0] - R[1, 1] - R[2, 2]) * 2
        q = [(R[2, 1] - R[1, 2]) / s, 0.25 * s, (R[0, 1] + R[1, 0]) / s, (R[0, 2] + R[2, 0]) / s]
    elif k == 2:
        s = torch.sqrt(1.0 + R[1, 1] - R[0, 0] - R[2, 2]) * 2
        q = [(R[0, 2] - R[2, 0]) / s, (R[0, 1] + R[1, 0]) / s, 0.25 * s, (R[1, 2] + R[2, 1]) / s]
    else:
        s = torch.sqrt(1.0 + R[2, 2] - R[0, 0] - R[1, 1]) * 2
        q = [(R[1, 0] - R[0, 1]) / s, (R[0, 2] + R[2, 0]) / s, (R[1, 2] + R[2, 1]) / s, 0.25 * s]
    quat = torch.stack(q)
    quat = quat / quat.norm()
    return -quat if quat[0] < 0 else quat


@functools.lru_cache(maxsize=8)
def _pose_maps(
    device: str, dtype: torch.dtype
) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor, torch.Tensor]:
    """Constants of pose_matrix: ROTATION [9, 16] maps the entries of q q^T to |q|^2 R;
    PLACE [16, 12] puts (R, t) into a 4x4 matrix; CORNER is its constant 1; GRADIENT [16, 9]
    maps a gradient g of R to B + B^T, B = ROTATION^T g as a 4x4 (the backward's)."""
    rotation = torch.zeros(9, 4, 4, dtype=torch.float64)
    w, x, y, z = range(4)
    for row, col, terms in (
        (0, 0, ((w, w, 1), (x, x, 1), (y, y, -1), (z, z, -1))),
        (0, 1, ((x, y, 2), (w, z, -2))),
        (0, 2, ((x, z, 2), (w, y, 2))),
        (1, 0, ((x, y, 2), (w, z, 2))),
        (1, 1, ((w, w, 1), (x, x, -1), (y, y, 1), (z, z, -1))),
        (1, 2, ((y, z, 2), (w, x, -2))),
        (2, 0, ((x, z, 2), (w, y, -2))),
        (2, 1, ((y, z, 2), (w, x, 2))),
        (2, 2, ((w, w, 1), (x, x, -1), (y, y, -1), (z, z, 1))),
    ):
        for a, b, c in terms:
            rotation[3 * row + col, a, b] = c
    gradient = (rotation + rotation.transpose(1, 2)).reshape(9, 16).T
    place = torch.zeros(16, 12, dtype=torch.float64)
    for i in range(3):
        for j in range(3):
            place[4 * i + j, 3 * i + j] = 1.0
        place[4 * i + 3, 9 + i] = 1.0
    corner = torch.zeros(16, dtype=torch.float64)
    corner[15] = 1.0
    maps = (rotation.reshape(9, 16), place, corner, gradient)
    return tuple(t.to(device=device, dtype=dtype).contiguous() for t in maps)


class _PoseMatrix(torch.autograd.Function):
    """pose_matrix with its backward written out: autograd's own took ~25 small ops per
    tracking iteration for these 7 numbers, this takes 9.

    With n = q.q and r = ROTATION vec(q q^T) / n (R, flattened), for a gradient g of r:
    dL/dq = ((B + B^T) q - 2 (g.r) q) / n, with B = ROTATION^T g as a 4x4 matrix.
    """

    @staticmethod
    def forward(ctx, quat: torch.Tensor, trans: torch.Tensor) -> torch.Tensor:
        rotation, place, corner, _ = _pose_maps(str(quat.device), quat.dtype)
        norm2 = torch.dot(quat, quat)
        r = torch.mv(rotation, torch.outer(quat, quat).reshape(16)) / norm2
        ctx.save_for_backward(quat, r, norm2)
        return torch.addmv(corner, place, torch.cat([r, trans])).reshape(4, 4)

    @staticmethod
    @torch.autograd.function.once_differentiable
    def backward(ctx, grad: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        quat, r, norm2 = ctx.saved_tensors
        gradient = _pose_maps(str(quat.device), quat.dtype)[3]
        g = grad[:3, :3].reshape(9)
        sym = torch.mv(gradient, g).reshape(4, 4)  # B + B^T
        grad_q = torch.addcmul(torch.mv(sym, quat), torch.dot(g, r), quat, value=-2) / norm2
        return grad_q, grad[:3, 3]


def pose_matrix(quat: torch.Tensor, trans: torch.Tensor) -> torch.Tensor:
    """[4] quaternion (w, x, y, z), any norm, + [3] translation -> [4, 4] rigid transform;
    differentiable.

    R is quadratic in q: |q|^2 R(q / |q|) is a fixed linear map of q q^T. Written as two
    matrix products, a camera-tracking iteration costs a handful of kernels here instead of
    the ~100 (forward and backward) of building R entry by entry.
    """
    return _PoseMatrix.apply(quat, trans)


def invert_rigid(T: torch.Tensor) -> torch.Tensor:
    """Inverse of rigid transforms [..., 4, 4]: (R^T, -R^T t)."""
    R_t, t = T[..., :3, :3].transpose(-1, -2), T[..., :3, 3:]
    top = torch.cat([R_t, -R_t @ t], dim=-1)
    return torch.cat([top, T[..., 3:, :]], dim=-2)


def predict_constant_velocity(
    c2w_prev: torch.Tensor, c2w_prev2: torch.Tensor | None
) -> torch.Tensor:
    """Next pose assuming the last relative motion repeats: T_prev (T_prev2^-1 T_prev)."""
    if c2w_prev2 is None:
        return c2w_prev.clone()
    motion = invert_rigid(c2w_prev2) @ c2w_prev
    return c2w_prev @ motion


def is_rigid(T: torch.Tensor, tol: float = 1e-4) -> bool:
    """True when T is a finite 4x4 rigid transform within `tol`."""
    if T.shape != (4, 4) or not bool(torch.isfinite(T).all()):
        return False
    T = T.to(torch.float64)
    R = T[:3, :3]
    eye = torch.eye(3, dtype=torch.float64, device=T.device)
    last = torch.tensor([0.0, 0.0, 0.0, 1.0], dtype=torch.float64, device=T.device)
    return bool(
        (R.T @ R - eye).abs().max() < tol
        and abs(float(torch.det(R)) - 1.0) < tol
        and (T[3] - last).abs().max() < tol
    )
