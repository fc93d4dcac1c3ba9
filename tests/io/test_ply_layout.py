"""map.ply in the standard 3DGS layout, read back with plyfile (what viewers parse)."""

from __future__ import annotations

import numpy as np
import pytest

from gs3lam.io.ply import PROPERTIES, SH_C0, gaussian_ply_array, read_ply, write_ply

plyfile = pytest.importorskip("plyfile", reason="the plyfile package is not installed")

# The record of the original 3DGS code's files, spelt out independently of gs3lam.io.ply.
LAYOUT = (
    ["x", "y", "z", "nx", "ny", "nz", "f_dc_0", "f_dc_1", "f_dc_2"]
    + [f"f_rest_{i}" for i in range(45)]
    + ["opacity", "scale_0", "scale_1", "scale_2", "rot_0", "rot_1", "rot_2", "rot_3"]
)


def small_map(isotropic: bool):
    rng = np.random.default_rng(0)
    n = 5
    return {
        "means": rng.normal(size=(n, 3)).astype(np.float32),
        "log_scales": np.log(rng.uniform(0.01, 0.1, (n, 1 if isotropic else 3))).astype(np.float32),
        "quats": (rng.normal(size=(n, 4)) * 3).astype(np.float32),  # not unit: normalised
        "opacity_logits": rng.normal(size=n).astype(np.float32),
        "colors": rng.uniform(0, 1, (n, 3)).astype(np.float32),
    }


@pytest.mark.parametrize("isotropic", [True, False])
def test_header_and_values_read_back_with_plyfile(tmp_path, isotropic):
    p = small_map(isotropic)
    path = tmp_path / "map.ply"
    write_ply(path, gaussian_ply_array(**p))
    header = path.read_bytes().split(b"end_header\n")[0].decode("ascii").splitlines()
    assert header[:3] == ["ply", "format binary_little_endian 1.0", "element vertex 5"]
    assert header[3:] == [f"property float {name}" for name in LAYOUT]

    ply = plyfile.PlyData.read(str(path))
    assert [e.name for e in ply.elements] == ["vertex"] and not ply.text
    v = ply["vertex"]
    assert [prop.name for prop in v.properties] == LAYOUT == list(PROPERTIES)
    assert all(prop.val_dtype in ("f4", "float32") for prop in v.properties)
    assert v.count == 5
    xyz = np.stack([v["x"], v["y"], v["z"]], 1)
    assert np.array_equal(xyz, p["means"])
    assert np.array_equal(v["opacity"], p["opacity_logits"])  # logits, as 3DGS stores them
    scales = np.stack([v[f"scale_{i}"] for i in range(3)], 1)
    assert np.array_equal(scales, np.broadcast_to(p["log_scales"], (5, 3)))  # log scales
    rgb = np.stack([v[f"f_dc_{i}"] for i in range(3)], 1) * SH_C0 + 0.5
    assert np.allclose(rgb, p["colors"], atol=1e-6)
    q = np.stack([v[f"rot_{i}"] for i in range(4)], 1)
    unit = p["quats"] / np.linalg.norm(p["quats"], axis=1, keepdims=True)
    assert np.allclose(q, unit, atol=1e-6)  # (w, x, y, z), unit
    for name in LAYOUT:
        if name.startswith(("f_rest_", "n")):
            assert not np.any(v[name]), name

    # Our own reader gives the same record.
    ours = read_ply(path)
    assert ours.dtype.names == tuple(LAYOUT) and np.array_equal(ours["rot_2"], v["rot_2"])


def test_read_ply_names_a_bad_file(tmp_path):
    path = tmp_path / "broken.ply"
    path.write_bytes(b"not a ply")
    with pytest.raises(ValueError, match="broken.ply"):
        read_ply(path)
