"""The native module is torch-free: no libtorch link, importable and usable without torch."""

from __future__ import annotations

import json
import shutil
import subprocess
import sys
import textwrap

import pytest

import gs3lam
from gs3lam.rasterizer._native import backends, native

TORCH_LIBS = ("libtorch", "libc10", "libtorch_python", "libtorch_cpu", "libtorch_cuda", "libshm")


def module_path() -> str:
    return native().__file__


@pytest.mark.skipif(shutil.which("readelf") is None, reason="readelf (binutils) is not on PATH")
def test_no_torch_libraries_needed():
    res = subprocess.run(
        ["readelf", "-d", module_path()], capture_output=True, text=True, check=True
    )
    needed = [
        line.split("[", 1)[1].rstrip("]") for line in res.stdout.splitlines() if "(NEEDED)" in line
    ]
    assert needed, res.stdout  # a shared object needs at least libc
    bad = [lib for lib in needed if lib.startswith(TORCH_LIBS)]
    assert not bad, f"the extension links torch: {bad} (all NEEDED: {needed})"
    # Nor is torch found through an rpath/runpath.
    assert "torch" not in "".join(line for line in res.stdout.splitlines() if "PATH)" in line), (
        res.stdout
    )


def test_backends_contain_cpu():
    names = backends()
    assert "cpu" in names
    assert set(names) <= {"cpu", "cuda"}
    assert native().tile_size == 16


def test_imports_and_runs_without_torch():
    """Load the .so by path in a fresh interpreter (gs3lam/__init__ imports torch, so
    the package is bypassed), check torch is neither imported nor mapped into the
    process, and project one Gaussian through buffers from the stdlib array module."""
    script = textwrap.dedent(
        """
        import array, importlib.machinery, importlib.util, json, sys
        path = sys.argv[1]
        loader = importlib.machinery.ExtensionFileLoader("gs3lam._C", path)
        spec = importlib.util.spec_from_file_location("gs3lam._C", path, loader=loader)
        mod = importlib.util.module_from_spec(spec)
        loader.exec_module(mod)

        def buf(values, code="f"):
            a = array.array(code, values)
            return a, a.buffer_info()[0]

        keep = []
        def ptr(values, code="f"):
            a, p = buf(values, code)
            keep.append(a)
            return p

        # One isotropic Gaussian at (0.2, -0.1, 2) seen by an identity camera.
        outs = {k: buf([0] * n, c) for k, n, c in
                (("means2d", 2, "f"), ("conics", 3, "f"), ("depths", 1, "f"),
                 ("radii", 1, "i"), ("tiles", 1, "q"))}  # 8 bytes: fits int32 or int64
        vm = [1, 0, 0, 0, 0, 1, 0, 0, 0, 0, 1, 0, 0, 0, 0, 1]
        K = [50.0, 0, 31.5, 0, 50.0, 23.5, 0, 0, 1]
        mod.project_forward_cpu(
            1, ptr([0.2, -0.1, 2.0]), ptr([1.0, 0, 0, 0]), ptr([0.05]), True, ptr([0.8]),
            ptr(vm), ptr(K), 64, 48, 0.01, 1e10,
            outs["means2d"][1], outs["conics"][1], outs["depths"][1], outs["radii"][1],
            outs["tiles"][1], 0, 1)  # no tile-set buffer; one thread
        maps = open("/proc/self/maps").read() if sys.platform.startswith("linux") else ""
        print(json.dumps({
            "torch_imported": any(m == "torch" or m.startswith("torch.") for m in sys.modules),
            "gs3lam_imported": "gs3lam" in sys.modules,
            "torch_mapped": any(s in maps for s in ("libtorch", "libc10")),
            "backends": list(mod.backends()),
            "means2d": list(outs["means2d"][0]),
            "depth": outs["depths"][0][0],
            "radius": outs["radii"][0][0],
        }))
        """
    )
    res = subprocess.run(
        [sys.executable, "-c", script, module_path()], capture_output=True, text=True, timeout=120
    )
    assert res.returncode == 0, res.stderr
    info = json.loads(res.stdout.strip().splitlines()[-1])
    assert info["torch_imported"] is False
    assert info["gs3lam_imported"] is False
    assert info["torch_mapped"] is False
    assert "cpu" in info["backends"]
    # u = fx x / z + cx, v = fy y / z + cy; radius = ceil(3 sqrt((f s / z)^2 + 0.3)).
    assert info["means2d"] == pytest.approx([50 * 0.2 / 2 + 31.5, 50 * -0.1 / 2 + 23.5], abs=1e-4)
    assert info["depth"] == pytest.approx(2.0, abs=1e-6)
    assert info["radius"] == 5  # ceil(3 * sqrt(1.5625 + 0.3)) = ceil(4.09)


def test_package_exposes_the_api():
    assert callable(gs3lam.rasterize)
    assert isinstance(gs3lam.__version__, str) and gs3lam.__version__
