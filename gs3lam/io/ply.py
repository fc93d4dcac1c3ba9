"""The SG-Field as a PLY file in the standard 3DGS layout, readable by common viewers.

Properties, in the order of the original 3DGS code's files: x y z nx ny nz f_dc_0..2
f_rest_0..44 opacity scale_0..2 rot_0..3, with log scales, logit opacities,
f_dc = (rgb - 0.5) / C0 (degree-0 spherical harmonics) and quaternions (w, x, y, z).
Isotropic scales are written on all three axes. The map has view-independent colour, so
the 45 higher-order coefficients (f_rest, degree 3) are zeros: they are written because
some viewers read a fixed degree-3 record; normals are zeros as in 3DGS files.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from gs3lam.io.atomic import atomic_open

SH_C0 = 0.28209479177387814
SH_REST = 45  # degree-3 coefficients beyond the DC term: 3 channels x 15
PROPERTIES = (
    "x", "y", "z", "nx", "ny", "nz", "f_dc_0", "f_dc_1", "f_dc_2",
    *(f"f_rest_{i}" for i in range(SH_REST)),
    "opacity", "scale_0", "scale_1", "scale_2", "rot_0", "rot_1", "rot_2", "rot_3",
)  # fmt: skip


def gaussian_ply_array(
    means: np.ndarray,
    log_scales: np.ndarray,
    quats: np.ndarray,
    opacity_logits: np.ndarray,
    colors: np.ndarray,
) -> np.ndarray:
    """Structured float32 array with the 3DGS vertex properties."""
    n = means.shape[0]
    out = np.zeros(n, dtype=[(p, "<f4") for p in PROPERTIES])
    for i, axis in enumerate("xyz"):
        out[axis] = means[:, i]
    for i in range(3):
        out[f"f_dc_{i}"] = (colors[:, i] - 0.5) / SH_C0
        out[f"scale_{i}"] = log_scales[:, min(i, log_scales.shape[1] - 1)]
    out["opacity"] = opacity_logits.reshape(n)
    q = quats / np.linalg.norm(quats, axis=1, keepdims=True).clip(min=1e-12)
    for i in range(4):
        out[f"rot_{i}"] = q[:, i]
    return out


def write_ply(path: str | Path, vertices: np.ndarray) -> None:
    """Binary little-endian PLY of a structured array (float32 properties), atomically."""
    header = ["ply", "format binary_little_endian 1.0", f"element vertex {len(vertices)}"]
    header += [f"property float {name}" for name in vertices.dtype.names]
    header.append("end_header")
    with atomic_open(path) as f:
        f.write(("\n".join(header) + "\n").encode("ascii"))
        f.write(np.ascontiguousarray(vertices).tobytes())


def read_ply(path: str | Path) -> np.ndarray:
    """Reads a binary little-endian PLY with float vertex properties (what write_ply writes)."""
    data = Path(path).read_bytes()
    end = data.find(b"end_header\n")
    if not data.startswith(b"ply\n") or end < 0:
        raise ValueError(f"{path}: not a PLY file")
    lines = data[:end].decode("ascii").splitlines()
    if "format binary_little_endian 1.0" not in lines:
        raise ValueError(f"{path}: only binary little-endian PLY is supported")
    count = next(int(line.split()[2]) for line in lines if line.startswith("element vertex"))
    names = [line.split()[2] for line in lines if line.startswith("property float")]
    dtype = np.dtype([(n, "<f4") for n in names])
    body = data[end + len(b"end_header\n") :]
    return np.frombuffer(body, dtype=dtype, count=count)
