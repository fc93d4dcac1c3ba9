"""tools/wheel_report.py accepts a clean manylinux wheel and names every problem of a bad one."""

from __future__ import annotations

import importlib.util
import zipfile
from pathlib import Path

import pytest

pytest.importorskip("elftools", reason="pyelftools (the test extra) reads the ELF headers")

from gs3lam.rasterizer._native import native  # noqa: E402

TOOLS = Path(__file__).resolve().parents[2] / "tools"


def load_report():
    spec = importlib.util.spec_from_file_location("wheel_report", TOOLS / "wheel_report.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def make_wheel(folder: Path, tag: str, grafts: list[str]) -> Path:
    """A wheel holding this build's real gs3lam/_C module and the named gs3lam.libs/ files
    (copies of that module: any ELF does, only their names and DT_NEEDED entries matter)."""
    so = Path(native().__file__)
    path = folder / f"gs3lam-0.1.0-cp311-cp311-{tag}.whl"
    with zipfile.ZipFile(path, "w") as z:
        z.write(so, f"gs3lam/{so.name}")
        for name in grafts:
            z.write(so, f"gs3lam.libs/{name}")
    return path


def test_needed_libraries_of_this_build_are_system_or_openmp():
    report = load_report()
    needed = report.needed_libraries(Path(native().__file__).read_bytes())
    assert "libc.so.6" in needed
    assert not [n for n in needed if "torch" in n or "cudart" in n], needed


def test_unrepaired_wheel_fails_on_tag_and_external_openmp(tmp_path):
    report = load_report()
    needed = report.needed_libraries(Path(native().__file__).read_bytes())
    problems = report.check(make_wheel(tmp_path, "linux_x86_64", []), expect_cuda=False)
    assert any("not manylinux" in p for p in problems)
    gomp = [n for n in needed if n.startswith("libgomp")]
    for lib in gomp:  # an OpenMP build needs libgomp, which only a repair grafts
        assert any(f"external library {lib}" in p for p in problems), problems


def test_grafted_openmp_passes_and_other_grafts_fail(tmp_path):
    report = load_report()
    needed = report.needed_libraries(Path(native().__file__).read_bytes())
    grafts = [n for n in needed if n.startswith("libgomp")]
    good = make_wheel(tmp_path, "manylinux_2_34_x86_64", grafts)
    assert report.check(good, expect_cuda=False) == []
    assert report.main([str(good)]) == 0
    (tmp_path / "bad").mkdir()
    bad = make_wheel(tmp_path / "bad", "manylinux_2_34_x86_64", [*grafts, "libcudart.so.13"])
    problems = report.check(bad, expect_cuda=True)
    assert any("unexpected libraries grafted" in p and "libcudart" in p for p in problems)
    if "cuda" not in native().backends():
        assert any("expected the CUDA backend" in p for p in problems)
    assert report.main([str(bad)]) == 1
    assert report.main([str(tmp_path / "missing.whl")]) == 2
