"""A rigid change of world frame applied to a 3DGS PLY map (structured vertex array).

Means and normals are rotated and translated, each Gaussian's orientation quaternion is
pre-multiplied by the rotation's, scales and opacities are unchanged. Colours stay valid
only for degree-0 spherical harmonics (gs3lam's maps): higher-order coefficients would have
to be rotated too, so a map with nonzero f_rest is refused.
"""

from __future__ import annotations

import numpy as np

from gs3lam.io.tum import rotmat_to_quat_xyzw


def quat_multiply_wxyz(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Hamilton product a * b of quaternions (w, x, y, z); a [4] or [N, 4], b [N, 4]."""
    aw, ax, ay, az = np.moveaxis(np.broadcast_to(a, b.shape), -1, 0)
    bw, bx, by, bz = np.moveaxis(b, -1, 0)
    return np.stack([
        aw * bw - ax * bx - ay * by - az * bz,
        aw * bx + ax * bw + ay * bz - az * by,
        aw * by - ax * bz + ay * bw + az * bx,
        aw * bz + ax * by - ay * bx + az * bw,
    ], axis=-1)  # fmt: skip


def transform_ply_vertices(vertices: np.ndarray, T: np.ndarray) -> np.ndarray:
    """A copy of the 3DGS vertices with world points p mapped to R p + t, T = [[R, t], [0, 1]]."""
    T = np.asarray(T, dtype=np.float64)
    R, t = T[:3, :3], T[:3, 3]
    if T.shape != (4, 4) or not np.allclose(R.T @ R, np.eye(3), atol=1e-6):
        raise ValueError("the map transform must be a 4x4 rigid transform")
    names = vertices.dtype.names
    rest = [n for n in names if n.startswith("f_rest_")]
    if rest and any(np.any(vertices[n] != 0) for n in rest):
        raise ValueError("the map has view-dependent colour (nonzero f_rest): not supported")
    out = vertices.copy()
    xyz = np.stack([vertices[a] for a in ("x", "y", "z")], 1).astype(np.float64) @ R.T + t
    for i, a in enumerate("xyz"):
        out[a] = xyz[:, i]
    if {"nx", "ny", "nz"} <= set(names):
        n = np.stack([vertices[a] for a in ("nx", "ny", "nz")], 1).astype(np.float64) @ R.T
        for i, a in enumerate(("nx", "ny", "nz")):
            out[a] = n[:, i]
    q = np.stack([vertices[f"rot_{i}"] for i in range(4)], 1).astype(np.float64)
    x, y, z, w = rotmat_to_quat_xyzw(R)
    q = quat_multiply_wxyz(np.array([w, x, y, z]), q)
    for i in range(4):
        out[f"rot_{i}"] = q[:, i]
    return out
