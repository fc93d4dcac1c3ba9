"""Benchmark output: terminal tables, the JSON report and the bar chart (matplotlib optional)."""

from __future__ import annotations

import datetime
import json
import math
from collections.abc import Sequence
from pathlib import Path
from typing import Any

MATPLOTLIB_MISSING = (
    "matplotlib is not installed, so no bar chart was drawn "
    "(pip install 'gs3lam[bench]' or pip install matplotlib)"
)


def make_report(
    benchmark: str, command: Sequence[str], environment: dict, settings: dict, results: Any
) -> dict[str, Any]:
    return {
        "benchmark": benchmark,
        "created_utc": datetime.datetime.now(datetime.timezone.utc).isoformat(timespec="seconds"),
        "command": list(command),
        "environment": environment,
        "settings": settings,
        "results": results,
    }


def write_json(path: Path, report: dict[str, Any]) -> None:
    """Strict JSON: NaN and infinities become null."""
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps(_finite(report), indent=2, allow_nan=False) + "\n", "utf-8")


def _finite(value: Any) -> Any:
    if isinstance(value, float) and not math.isfinite(value):
        return None
    if isinstance(value, dict):
        return {str(k): _finite(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_finite(v) for v in value]
    return value


# ----------------------------------------------------------------------------------------
# raster

RASTER_HEADER = (
    f"{'backend':<13} {'N':>10} {'res':>10} {'fwd ms':>9} {'p10-p90':>15} {'FPS':>8} "
    f"{'fwd+bwd ms':>10} {'p10-p90':>15} {'peak MiB':>9} {'img diff':>9} {'gs3lam x':>13}"
)


def raster_row_text(row: dict[str, Any]) -> str:
    res = f"{row['width']}x{row['height']}"
    head = f"{row['backend']:<13} {row['n']:>10,} {res:>10} "
    if row.get("status") != "ok":
        return head + str(row.get("status"))
    fwd, both = row["forward"], row["forward_backward"]
    peak = row.get("peak_memory_forward_backward_bytes")
    check = row.get("image_check")
    speedup = row.get("gs3lam_speedup")
    speed_text = "-"
    if speedup and None not in speedup.values():
        speed_text = f"{speedup['forward']:.2f}/{speedup['forward_backward']:.2f}"
    peak_text = "-" if peak is None else f"{peak / 2**20:.0f}"
    check_text = "-" if check is None else f"{check['mean_abs']:.1e}"
    return head + (
        f"{fwd['median_ms']:>9.2f} {_spread(fwd):>15} {row['forward_fps']:>8.1f} "
        f"{both['median_ms']:>10.2f} {_spread(both):>15} {peak_text:>9} "
        f"{check_text:>9} {speed_text:>13}"
    )


RASTER_FOOTER = (
    "gs3lam x = peer median / gs3lam median (forward / forward+backward): above 1, gs3lam is "
    "faster. img diff = mean |peer colour - gs3lam colour| checked before timing."
)


def _spread(stats: dict[str, float]) -> str:
    return f"{stats['p10_ms']:.2f}-{stats['p90_ms']:.2f}"


def raster_chart(path: Path, rows: Sequence[dict[str, Any]]) -> str | None:
    """Grouped bars per (N, resolution), one bar per backend; returns a message if not drawn."""
    plt = _pyplot()
    if plt is None:
        return MATPLOTLIB_MISSING
    timed = [r for r in rows if r.get("status") == "ok"]
    groups = sorted({(r["width"], r["height"], r["n"]) for r in timed})
    backends = list(dict.fromkeys(r["backend"] for r in timed))
    if not timed:
        return "no timed rows: no bar chart"
    fig, axes = plt.subplots(1, 2, figsize=(max(6, 2.2 * len(groups)) * 2, 4.5))
    width = 0.8 / max(1, len(backends))
    for ax, phase in zip(axes, ("forward", "forward_backward")):
        for b, backend in enumerate(backends):
            xs, ys = [], []
            for g, (w, h, n) in enumerate(groups):
                match = [
                    r
                    for r in timed
                    if r["backend"] == backend and (r["width"], r["height"], r["n"]) == (w, h, n)
                ]
                if match:
                    xs.append(g + b * width)
                    ys.append(match[0][phase]["median_ms"])
            ax.bar(xs, ys, width, label=backend)
        ax.set_xticks([g + width * (len(backends) - 1) / 2 for g in range(len(groups))])
        ax.set_xticklabels([f"{n:,}\n{w}x{h}" for w, h, n in groups])
        ax.set_ylabel("median ms per call (log scale)")
        ax.set_yscale("log")
        ax.set_title("forward (all outputs)" if phase == "forward" else "forward + backward")
        ax.legend()
    return _save(fig, plt, path)


# ----------------------------------------------------------------------------------------
# slam and fps


def slam_lines(result: dict[str, Any]) -> list[str]:
    lines = [f"{'stage':<32} {'iterations':>10} {'median ms':>10} {'p10-p90 ms':>17}"]
    for stage in ("first_frame_mapping", "tracking", "mapping"):
        stats = result["summary"].get(f"{stage}_ms_per_iteration")
        if stats:
            lines.append(
                f"{stage + ' / iteration':<32} {stats['iters']:>10} "
                f"{stats['median_ms']:>10.2f} {_spread(stats):>17}"
            )
    frame = result["summary"].get("frame_ms")
    if frame:
        lines.append(
            f"{'frame (after first)':<32} {frame['iters']:>10} "
            f"{frame['median_ms']:>10.1f} {_spread(frame):>17}"
        )
    lines.append(
        f"first frame: {result['summary']['first_frame_ms']:.1f} ms; "
        f"{result['final_gaussians']:,} Gaussians at the end"
    )
    return lines


def slam_chart(path: Path, result: dict[str, Any]) -> str | None:
    plt = _pyplot()
    if plt is None:
        return MATPLOTLIB_MISSING
    frames = result["frames"]
    fig, axes = plt.subplots(1, 2, figsize=(11, 4))
    names, values = [], []
    for stage in ("tracking", "mapping", "first_frame_mapping"):
        stats = result["summary"].get(f"{stage}_ms_per_iteration")
        if stats:
            names.append(stage.replace("_", " "))
            values.append(stats["median_ms"])
    axes[0].bar(range(len(names)), values, tick_label=names)
    axes[0].set_ylabel("median ms per iteration")
    axes[1].bar([f["index"] for f in frames], [f["seconds"] for f in frames])
    axes[1].set_xlabel("frame")
    axes[1].set_ylabel("seconds")
    axes[1].set_title("per-frame time")
    return _save(fig, plt, path)


def fps_lines(result: dict[str, Any]) -> list[str]:
    frame = result["frame_ms"]
    return [
        f"{result['frames']} frames at {result['width']}x{result['height']}, "
        f"{result['gaussians']:,} Gaussians, {result['n_features']} features "
        f"({result['map_source']})",
        f"forward, all outputs: median {frame['median_ms']:.2f} ms per frame "
        f"(p10-p90 {_spread(frame)}) = {result['fps_median']:.1f} FPS; "
        f"mean over a pass {result['fps_mean']:.1f} FPS",
    ]


def fps_chart(path: Path, result: dict[str, Any]) -> str | None:
    plt = _pyplot()
    if plt is None:
        return MATPLOTLIB_MISSING
    fig, ax = plt.subplots(figsize=(max(6, 0.25 * result["frames"]), 4))
    ax.bar(range(result["frames"]), [1e3 / ms for ms in result["per_frame_ms"]])
    ax.axhline(result["fps_median"], color="k", linestyle="--", label="median")
    ax.set_xlabel("frame")
    ax.set_ylabel("FPS (forward, all outputs)")
    ax.legend()
    return _save(fig, plt, path)


def _pyplot():
    try:
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt
    except ImportError:
        return None
    return plt


def _save(fig, plt, path: Path) -> str | None:
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)
    return None
