"""LPIPS (AlexNet) when the `lpips` package and its weights are already on this machine.

Nothing is ever downloaded: the AlexNet backbone must be in torch hub's cache (where
torchvision keeps it after any earlier download) and the linear layers come with the
`lpips` package. Otherwise the metric is skipped with the reason.
"""

from __future__ import annotations

import importlib.util
from collections.abc import Callable
from pathlib import Path

import torch

# The torchvision AlexNet ImageNet weights that lpips' "alex" network loads.
ALEXNET_FILE = "alexnet-owt-7be5be79.pth"


def alexnet_weights_path() -> Path:
    return Path(torch.hub.get_dir()) / "checkpoints" / ALEXNET_FILE


def installed(package: str) -> bool:
    return importlib.util.find_spec(package) is not None


def load_lpips(device: torch.device) -> tuple[Callable | None, str]:
    """-> (metric(rendered, target) -> float on [H, W, 3] images in [0, 1], "") or
    (None, "skipped: why")."""
    for package in ("lpips", "torchvision"):
        if not installed(package):
            return None, f"skipped: the {package} package is not installed (pip install lpips)"
    weights = alexnet_weights_path()
    if not weights.is_file():
        return None, (
            f"skipped: the AlexNet weights are not in torch hub's cache ({weights}); gs3lam "
            "never downloads them"
        )
    import lpips

    try:
        net = lpips.LPIPS(net="alex", verbose=False).to(device).eval()
    except Exception as exc:  # a broken install: report it instead of failing the run
        return None, f"skipped: lpips could not load its AlexNet ({exc})"

    def metric(rendered: torch.Tensor, target: torch.Tensor) -> float:
        def to_net(img: torch.Tensor) -> torch.Tensor:  # [H, W, 3] in [0, 1] -> [1, 3, H, W]
            return img.clamp(0, 1).permute(2, 0, 1)[None].to(device, torch.float32) * 2 - 1

        with torch.no_grad():
            return float(net(to_net(rendered), to_net(target)))

    return metric, ""
