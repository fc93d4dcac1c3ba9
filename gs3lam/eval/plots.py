"""PNG plots of an evaluated run (matplotlib, the `plots` extra).

Figures are built with matplotlib's object API (no pyplot), so nothing depends on a display
or changes global state.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

try:
    from matplotlib.figure import Figure
    from matplotlib.ticker import MaxNLocator
except ImportError as exc:  # the optional extra
    raise ImportError(
        "plots need matplotlib: pip install 'gs3lam[plots]' (or turn them off with --no-plots)"
    ) from exc

from gs3lam.eval.run_eval import Evaluation
from gs3lam.eval.trajectory import umeyama_alignment

DPI = 110


def _save(fig: Figure, path: Path) -> Path:
    fig.savefig(path, dpi=DPI, bbox_inches="tight")
    return path


def _palette(ev: Evaluation, k: int) -> np.ndarray:
    """[K, 3] uint8 class colours: the dataset's, else the fixed random one of map_semcolor."""
    if ev.class_colors is not None and len(ev.class_colors) >= k:
        return np.asarray(ev.class_colors, dtype=np.uint8)
    return np.random.default_rng(0).integers(0, 256, (max(k, 256), 3), dtype=np.uint8)


def _centres(ev: Evaluation) -> tuple[np.ndarray, np.ndarray | None]:
    """Estimated camera centres (aligned to the ground truth like the ATE) and true ones."""
    est = ev.est_c2w
    if ev.gt_c2w is None:
        return est[:, :3, 3], None
    T = umeyama_alignment(est[ev.gt_frames], ev.gt_c2w)
    return (T @ est)[:, :3, 3], ev.gt_c2w[:, :3, 3]


def _trajectory_lines(gt, est):
    """(points, colour, line style, label) of each trajectory drawn."""
    return ((gt, "k", "-", "ground truth"), (est, "C1", "--", "estimate (aligned)"))


def plot_trajectory(ev: Evaluation, out: Path) -> list[Path]:
    """Top view (the plane of most motion) and 3D view, estimate vs ground truth."""
    est, gt = _centres(ev)
    ref = est if gt is None else gt
    # Top view: the two principal axes of the camera centres, for any dataset's up axis.
    centred = ref - ref.mean(0)
    axes = np.linalg.svd(centred, full_matrices=False)[2] if len(ref) > 1 else np.eye(3)
    fig = Figure(figsize=(6, 5))
    ax = fig.add_subplot()
    for pts, color, style, label in _trajectory_lines(gt, est):
        if pts is not None:
            p = (pts - ref.mean(0)) @ axes[:2].T
            ax.plot(p[:, 0], p[:, 1], style, color=color, label=label)
            ax.plot(p[0, 0], p[0, 1], "o", color=color)
    ax.set_aspect("equal", adjustable="datalim")
    ax.set_xlabel("principal axis 1 (m)")
    ax.set_ylabel("principal axis 2 (m)")
    ax.set_title("Trajectory, top view (plane of most motion); o = first frame")
    ax.legend()
    paths = [_save(fig, out / "trajectory_top.png")]
    fig = Figure(figsize=(6, 5))
    ax = fig.add_subplot(projection="3d")
    for pts, color, style, label in _trajectory_lines(gt, est):
        if pts is not None:
            ax.plot(pts[:, 0], pts[:, 1], pts[:, 2], style, color=color, label=label)
    # Equal scales on the three axes (a cube around the centres), so shapes are not distorted.
    both = ref if gt is None else np.concatenate([est, gt])
    mid = 0.5 * (both.min(0) + both.max(0))
    half = 0.5 * max(float(np.ptp(both, axis=0).max()), 1e-3)
    ax.set_xlim(mid[0] - half, mid[0] + half)
    ax.set_ylim(mid[1] - half, mid[1] + half)
    ax.set_zlim(mid[2] - half, mid[2] + half)
    ax.set_xlabel("x (m)")
    ax.set_ylabel("y (m)")
    ax.set_zlabel("z (m)")
    ax.set_title("Trajectory, world frame of the ground truth")
    ax.legend()
    paths.append(_save(fig, out / "trajectory_3d.png"))
    return paths


def _series(ev: Evaluation, name: str) -> tuple[np.ndarray, np.ndarray]:
    col = ev.per_frame.get(name, {})
    frames = np.array(sorted(col), dtype=int)
    values = np.array([col[i] for i in frames], dtype=float)
    keep = np.isfinite(values)
    return frames[keep], values[keep]


def plot_per_frame(ev: Evaluation, out: Path) -> list[Path]:
    """ATE and PSNR per frame; tracking and mapping losses; Gaussian count."""
    fig = Figure(figsize=(8, 6))
    ax_ate, ax_psnr = fig.subplots(2, 1, sharex=True)
    x, y = _series(ev, "ate_cm")
    ax_ate.plot(x, y, "C0.-")
    ax_ate.set_ylabel("ATE after alignment (cm)")
    ax_ate.set_title("Per-frame errors")
    x, y = _series(ev, "psnr_db")
    ax_psnr.plot(x, y, "C2.-")
    ax_psnr.set_ylabel("PSNR (dB)")
    ax_psnr.set_xlabel("frame")
    ax_psnr.xaxis.set_major_locator(MaxNLocator(integer=True))
    paths = [_save(fig, out / "per_frame_metrics.png")]

    fig = Figure(figsize=(8, 4))
    ax = fig.add_subplot()
    for name, style in (("tracking_loss", "C0.-"), ("mapping_loss", "C3.-")):
        x, y = _series(ev, name)
        if len(y):
            ax.plot(x, y, style, label=name.replace("_", " "))
    ax.set_yscale("log")
    ax.set_xlabel("frame")
    ax.set_ylabel("loss (best tracking iterate, last mapping iterate)")
    ax.legend()
    paths.append(_save(fig, out / "losses.png"))

    fig = Figure(figsize=(8, 4))
    ax = fig.add_subplot()
    x, y = _series(ev, "gaussians")
    ax.plot(x, y, "C4.-")
    ax.set_xlabel("frame")
    ax.set_ylabel("Gaussians in the map")
    paths.append(_save(fig, out / "gaussians.png"))
    return paths


def plot_renders(ev: Evaluation, out: Path) -> list[Path]:
    """Input vs rendering of colour, depth and semantics for the sampled frames."""
    if not ev.samples:
        return []
    semantic = any(s.labels is not None and s.rendered_labels is not None for s in ev.samples)
    cols = 6 if semantic else 4
    rows = len(ev.samples)
    fig = Figure(figsize=(2.4 * cols, 2.0 * rows + 0.4))
    grid = fig.subplots(rows, cols, squeeze=False)
    palette = _palette(ev, len(ev.class_names))
    titles = ["input colour", "rendered colour", "input depth", "rendered depth"]
    titles += ["input labels", "decoded labels"] if semantic else []
    for r, s in enumerate(ev.samples):
        valid = s.depth[s.depth > 0]
        vmax = float(valid.max()) if valid.size else 1.0
        images = [s.rgb, s.rendered_rgb, s.depth, s.rendered_depth]
        if semantic:
            images += [palette[np.clip(s.labels, 0, len(palette) - 1)],
                       palette[np.clip(s.rendered_labels, 0, len(palette) - 1)]]  # fmt: skip
        for c, img in enumerate(images):
            ax = grid[r][c]
            if img.ndim == 2:
                ax.imshow(img, cmap="viridis", vmin=0.0, vmax=vmax)
            else:
                ax.imshow(np.clip(img, 0, 1) if img.dtype != np.uint8 else img)
            ax.set_xticks([])
            ax.set_yticks([])
            if r == 0:
                ax.set_title(titles[c], fontsize=9)
            if c == 0:
                ax.set_ylabel(f"frame {s.index}", fontsize=9)
    return [_save(fig, out / "renders.png")]


def plot_confusion(ev: Evaluation, out: Path) -> list[Path]:
    """Row-normalised confusion matrix over the classes seen in ground truth or prediction."""
    if ev.confusion is None:
        return []
    conf = ev.confusion.astype(np.float64)
    seen = np.nonzero((conf.sum(0) + conf.sum(1)) > 0)[0]
    if seen.size == 0:
        return []
    sub = conf[np.ix_(seen, seen)]
    norm = sub / np.maximum(sub.sum(1, keepdims=True), 1.0)
    names = [ev.class_names[i] if i < len(ev.class_names) else str(i) for i in seen]
    size = 3 + 0.35 * len(seen)
    fig = Figure(figsize=(size + 1, size))
    ax = fig.add_subplot()
    im = ax.imshow(norm, cmap="Blues", vmin=0.0, vmax=1.0)
    ax.set_xticks(range(len(seen)), names, rotation=90, fontsize=7)
    ax.set_yticks(range(len(seen)), names, fontsize=7)
    ax.set_xlabel("predicted (decoded argmax)")
    ax.set_ylabel("ground truth")
    ax.set_title("Confusion matrix (rows sum to 1)")
    fig.colorbar(im, ax=ax, fraction=0.046)
    return [_save(fig, out / "confusion.png")]


def write_plots(ev: Evaluation, out: str | Path) -> list[Path]:
    """Every plot of the run into folder `out`; returns the written files."""
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    paths: list[Path] = []
    for plot in (plot_trajectory, plot_per_frame, plot_renders, plot_confusion):
        paths += plot(ev, out)
    return paths
