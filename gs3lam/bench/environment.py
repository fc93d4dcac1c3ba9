"""What a benchmark result depends on besides the code: versions, device, driver, build."""

from __future__ import annotations

import os
import platform
import subprocess
import sys
from typing import Any

import torch

from gs3lam._version import __version__
from gs3lam.bench.memory import memory_method

NVIDIA_VERSION_FILE = "/proc/driver/nvidia/version"


def environment_info(device: torch.device | str) -> dict[str, Any]:
    device = torch.device(device)
    cuda = device.type == "cuda"
    return {
        "python": sys.version.split()[0],
        "platform": platform.platform(),
        "torch_version": torch.__version__,
        "torch_cuda_version": torch.version.cuda,
        "device": str(device),
        "device_name": torch.cuda.get_device_name(device) if cuda else cpu_model_name(),
        "driver_version": nvidia_driver_version() if cuda else None,
        "torch_num_threads": torch.get_num_threads(),
        "cpu_count": os.cpu_count(),
        # The native CPU path uses OpenMP, whose thread count torch's setting may not govern.
        "omp_num_threads_env": os.environ.get("OMP_NUM_THREADS"),
        "gs3lam_version": __version__,
        "gs3lam_build": native_build_info(),
        "memory_method": memory_method(device),
    }


def native_build_info() -> dict[str, Any]:
    """Backends and build flags of the compiled module, or why it could not be loaded."""
    try:
        from gs3lam import _C
    except ImportError as exc:
        return {"error": f"gs3lam._C not loadable: {exc}"}
    info: dict[str, Any] = {"backends": list(_C.backends()), "tile_size": int(_C.tile_size)}
    for flag in ("built_with_openmp", "max_threads", "cuda_architectures"):
        if hasattr(_C, flag):
            info[flag] = getattr(_C, flag)()
    return info


def nvidia_driver_version() -> str | None:
    """The NVIDIA kernel driver version (torch does not report it)."""
    try:
        with open(NVIDIA_VERSION_FILE, encoding="utf-8") as version_file:
            for word in version_file.readline().split():
                if word[:1].isdigit() and "." in word:
                    return word
    except OSError:
        pass
    try:
        answer = subprocess.run(
            ["nvidia-smi", "--query-gpu=driver_version", "--format=csv,noheader"],
            capture_output=True,
            text=True,
            timeout=20,
            check=True,
        )
        return answer.stdout.strip().splitlines()[0] or None
    except (OSError, subprocess.SubprocessError, IndexError):
        return None


def cpu_model_name() -> str:
    try:
        with open("/proc/cpuinfo", encoding="utf-8") as cpuinfo:
            for line in cpuinfo:
                if line.startswith("model name"):
                    return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or platform.machine()


def describe(env: dict[str, Any]) -> list[str]:
    """Lines printed above a result table."""
    build = env.get("gs3lam_build", {})
    flags = ", ".join(f"{k}={v}" for k, v in build.items())
    driver = env.get("driver_version")
    return [
        f"device: {env['device_name']} ({env['device']})"
        + (f", driver {driver}" if driver else ""),
        f"torch {env['torch_version']} (CUDA {env['torch_cuda_version']}), "
        f"python {env['python']}, {env['torch_num_threads']} torch threads, "
        f"{env['cpu_count']} CPUs, OMP_NUM_THREADS={env['omp_num_threads_env']}",
        f"gs3lam {env['gs3lam_version']}: {flags}",
        f"peak memory: {env['memory_method']}",
    ]
