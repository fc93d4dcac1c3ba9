"""Checks a repaired gs3lam wheel: manylinux tag, external libraries, backends, size.

python tools/wheel_report.py WHEEL [--expect-cuda]

Fails (exit 1) when the tag is not manylinux, when a shared object in the wheel needs a
library outside the manylinux base set other than one auditwheel grafted into
``gs3lam.libs/`` (only OpenMP is expected there: the CUDA runtime is linked statically and
torch is never linked), or when ``--expect-cuda`` is given and the build has no CUDA backend.
Needs only the standard library and pyelftools (a dependency of auditwheel); torch is not
imported.
"""

from __future__ import annotations

import argparse
import importlib.machinery
import importlib.util
import io
import sys
import tempfile
import zipfile
from pathlib import Path

from elftools.elf.dynamic import DynamicSection
from elftools.elf.elffile import ELFFile

# glibc, the C++ runtime and the loader: present on every manylinux system.
SYSTEM_LIBS = {
    "libc.so.6",
    "libm.so.6",
    "libdl.so.2",
    "libpthread.so.0",
    "librt.so.1",
    "libstdc++.so.6",
    "libgcc_s.so.1",
    "ld-linux-x86-64.so.2",
}
# What auditwheel may graft: the OpenMP runtime of the compiler, nothing else.
GRAFTABLE_PREFIXES = ("libgomp",)


def needed_libraries(data: bytes) -> list[str]:
    elf = ELFFile(io.BytesIO(data))
    needed: list[str] = []
    for section in elf.iter_sections():
        if isinstance(section, DynamicSection):
            needed += [t.needed for t in section.iter_tags() if t.entry.d_tag == "DT_NEEDED"]
    return needed


def native_backends(wheel: zipfile.ZipFile, module: str) -> list[str]:
    """Loads gs3lam/_C from an unpacked copy of the wheel, without torch."""
    with tempfile.TemporaryDirectory() as tmp:
        wheel.extractall(tmp)
        path = str(Path(tmp) / module)
        loader = importlib.machinery.ExtensionFileLoader("gs3lam._C", path)
        spec = importlib.util.spec_from_file_location("gs3lam._C", path, loader=loader)
        mod = importlib.util.module_from_spec(spec)
        loader.exec_module(mod)
        return list(mod.backends())


def check(wheel_path: Path, expect_cuda: bool) -> list[str]:
    problems: list[str] = []
    tag = wheel_path.name.rsplit("-", 1)[-1].removesuffix(".whl")
    if not tag.startswith("manylinux"):
        problems.append(f"platform tag {tag!r} is not manylinux (run auditwheel repair)")
    with zipfile.ZipFile(wheel_path) as wheel:
        names = wheel.namelist()
        grafted = {Path(n).name for n in names if n.startswith("gs3lam.libs/") and n[-1] != "/"}
        bad_graft = sorted(g for g in grafted if not g.startswith(GRAFTABLE_PREFIXES))
        if bad_graft:
            problems.append(f"unexpected libraries grafted into gs3lam.libs/: {bad_graft}")
        modules = [n for n in names if n.startswith("gs3lam/_C") and n.endswith(".so")]
        if len(modules) != 1:
            problems.append(f"expected one gs3lam/_C*.so in the wheel, found {modules}")
            return problems
        for name in [n for n in names if n.endswith(".so") or ".so." in n]:
            for lib in needed_libraries(wheel.read(name)):
                if lib not in SYSTEM_LIBS and lib not in grafted:
                    problems.append(f"{name} needs external library {lib}")
        backends = native_backends(wheel, modules[0])
    size_mb = wheel_path.stat().st_size / 1e6
    print(f"{wheel_path.name}: {size_mb:.2f} MB, tag {tag}, backends {backends}, "
          f"grafted {sorted(grafted) or 'nothing'}")  # fmt: skip
    if expect_cuda and "cuda" not in backends:
        problems.append(f"expected the CUDA backend (nvcc was found), got {backends}")
    return problems


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("wheel", type=Path)
    p.add_argument("--expect-cuda", action="store_true", help="fail without a CUDA backend")
    args = p.parse_args(argv)
    if not args.wheel.is_file():
        print(f"wheel_report: {args.wheel} is not a file", file=sys.stderr)
        return 2
    problems = check(args.wheel, args.expect_cuda)
    for problem in problems:
        print(f"wheel_report: {args.wheel.name}: {problem}", file=sys.stderr)
    return 1 if problems else 0


if __name__ == "__main__":
    sys.exit(main())
