"""gs3lam doctor: what this installation can do, and what would fail.

gs3lam doctor          # versions, native backends, GPU and architecture match, threads

Ends with the problems found (each with what to do) and exits 1 if there are any, 0 if
none. A machine without a GPU is not a problem: everything runs on the CPU.
"""

from __future__ import annotations

import argparse
import importlib
import os
import platform
import sys
from collections.abc import Callable

OK, PROBLEM = "ok", "PROBLEM"


def _version(module: str, attr: str = "__version__") -> str:
    try:
        return str(getattr(importlib.import_module(module), attr))
    except Exception as exc:  # noqa: BLE001 - whatever breaks an import is worth reporting
        return f"not importable ({type(exc).__name__}: {exc})"


def _smoke_render(device: str) -> str | None:
    """Renders and differentiates one Gaussian on `device`; None if all is well."""
    import torch

    import gs3lam

    kw = {"device": device}
    means = torch.tensor([[0.0, 0.0, 2.0]], **kw, requires_grad=True)
    out = gs3lam.rasterize(
        means, torch.tensor([[1.0, 0, 0, 0]], **kw), torch.full((1, 1), 0.3, **kw),
        torch.tensor([0.8], **kw), torch.tensor([[1.0, 0.5, 0.2]], **kw), torch.eye(4, **kw),
        torch.tensor([[20.0, 0, 7.5], [0, 20.0, 7.5], [0, 0, 1]], **kw), 16, 16,
    )  # fmt: skip
    out.color.sum().backward()
    alpha = float(out.alpha.detach().max())
    if not (0.5 < alpha <= 1.0 and bool(torch.isfinite(means.grad).all())):
        return f"a test render on {device} came out wrong (alpha {alpha:.3f})"
    return None


def collect() -> tuple[list[tuple[str, str]], list[str]]:
    """(name, value) lines of the report and the problems found."""
    lines: list[tuple[str, str]] = []
    problems: list[str] = []
    lines.append(("python", f"{platform.python_version()} ({sys.executable})"))
    for name, module in (("torch", "torch"), ("numpy", "numpy"), ("opencv", "cv2"),
                         ("pyyaml", "yaml"), ("tqdm", "tqdm"), ("gs3lam", "gs3lam")):  # fmt: skip
        value = _version(module)
        lines.append((name, value))
        if value.startswith("not importable"):
            problems.append(f"{name} is {value}: reinstall gs3lam (pip install .)")
    try:
        import torch
    except Exception:  # noqa: BLE001 - reported above
        return lines, problems
    lines.append(("torch cuda", f"{torch.version.cuda or 'none (CPU-only torch)'}"))

    from gs3lam.rasterizer import _native

    try:
        native = _native.native()
    except ImportError as exc:
        lines.append(("native module", "missing"))
        problems.append(str(exc))
        return lines, problems
    backends = list(native.backends())
    lines.append(("native module", native.__file__))
    lines.append(("backends", ", ".join(backends)))
    if "cuda" in backends:
        lines.append(("cuda architectures", native.cuda_architectures()))
    lines.append(("openmp", f"built with OpenMP: {native.built_with_openmp()}, "
                  f"max threads {native.max_threads()}, torch threads {torch.get_num_threads()}, "
                  f"OMP_NUM_THREADS={os.environ.get('OMP_NUM_THREADS', 'unset')}"))  # fmt: skip
    if not native.built_with_openmp():
        problems.append("the native module was built without OpenMP: the CPU renders on one "
                        "thread; rebuild with an OpenMP-capable compiler")  # fmt: skip
    _check(problems, "cpu render", lambda: _smoke_render("cpu"), lines)
    _gpu_lines(lines, problems, backends)
    return lines, problems


def _check(problems: list[str], name: str, fn: Callable[[], str | None], lines) -> None:
    try:
        problem = fn()
    except Exception as exc:  # noqa: BLE001 - the point is to report it
        problem = f"a test render failed: {type(exc).__name__}: {exc}"
    lines.append((name, OK if problem is None else PROBLEM))
    if problem is not None:
        problems.append(problem)


def _gpu_lines(lines, problems, backends) -> None:
    import torch

    from gs3lam.device import cuda_problem

    if not torch.cuda.is_available():
        note = " (this build could use one)" if "cuda" in backends else ""
        lines.append(("gpu", f"none seen by torch: runs use the CPU{note}"))
        return
    for index in range(torch.cuda.device_count()):
        major, minor = torch.cuda.get_device_capability(index)
        problem = cuda_problem(index)
        verdict = "supported by this build" if problem is None else "NOT usable by this build"
        lines.append((f"gpu {index}", f"{torch.cuda.get_device_name(index)}, sm_{major}{minor}: "
                      f"{verdict}"))  # fmt: skip
        if problem is not None:
            problems.append(f"GPU {index}: {problem} (--device cuda fails; --device auto falls "
                            "back to the CPU)")  # fmt: skip
        else:
            _check(problems, f"cuda:{index} render", lambda i=index: _smoke_render(f"cuda:{i}"),
                   lines)  # fmt: skip


def main(argv: list[str] | None = None) -> int:
    argparse.ArgumentParser(prog="gs3lam doctor", description=__doc__,
                            formatter_class=argparse.RawDescriptionHelpFormatter).parse_args(
        argv)  # fmt: skip
    lines, problems = collect()
    width = max(len(name) for name, _ in lines)
    for name, value in lines:
        print(f"{name:<{width}}  {value}")
    if problems:
        print(f"\n{len(problems)} problem(s):")
        for p in problems:
            print(f"- {p}")
        return 1
    print("\nno problems found")
    return 0


if __name__ == "__main__":
    sys.exit(main())
