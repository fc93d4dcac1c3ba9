"""One test for "no NaN or infinity anywhere", and the optimiser step that uses it."""

from __future__ import annotations

from collections.abc import Iterable

import torch


def finite_flag(
    tensors: Iterable[torch.Tensor], device: torch.device | None = None
) -> torch.Tensor:
    """A 0-dim bool tensor, True when every (floating) tensor has only finite entries.

    Stays on the tensors' device (no host sync), so the SLAM loops can decide a step on it.
    Empty tensors pass; no tensors at all give True on ``device`` (default CPU). The L1 norms
    of all the tensors come from one multi-tensor kernel; a NaN or an infinity makes its
    norm non-finite (finite entries overflow it only if their sum of magnitudes exceeds
    3e38, far beyond any loss or gradient here).
    """
    # Gradients and detached losses need no detach: one op fewer each, every iteration.
    parts = [t.detach() if t.requires_grad else t for t in tensors if t.numel() > 0]
    if not parts:
        return torch.ones((), dtype=torch.bool, device=device)
    norms = torch._foreach_norm(parts, 1)
    return torch.isfinite(torch.stack(norms)).all()


def all_finite(tensors: Iterable[torch.Tensor]) -> bool:
    """finite_flag read on the host (one sync): for the once-per-frame checks."""
    return bool(finite_flag(tensors))


def fused_step_if_finite(optimizer: torch.optim.Adam, loss: torch.Tensor) -> torch.Tensor:
    """optimizer.step(), not taken unless the loss and every gradient are finite; returns
    the 0-dim bool tensor "not taken".

    Decided on the device, so the loop never waits for it: a fused Adam reads `found_inf`
    (the flag torch's GradScaler hands it) and then leaves the parameters, the moments and
    the step count as they were.
    """
    if not all(group.get("fused") for group in optimizer.param_groups):
        raise ValueError("fused_step_if_finite needs an Adam made with fused=True")
    grads = [p.grad for g in optimizer.param_groups for p in g["params"] if p.grad is not None]
    bad = finite_flag([loss, *grads], loss.device).logical_not()
    optimizer.found_inf = bad.to(torch.float32)
    optimizer.step()
    return bad
