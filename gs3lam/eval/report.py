"""The evaluation step of a run folder: metrics.json, per_frame.csv and plots/.

One function for both gs3lam-run (at its end) and gs3lam-eval (on a reloaded run).
"""

from __future__ import annotations

import io
import logging
import math
from pathlib import Path

from gs3lam.eval.run_eval import Evaluation, evaluate
from gs3lam.io.atomic import atomic_write_text
from gs3lam.io.run_outputs import write_metrics

logger = logging.getLogger("gs3lam")

PER_FRAME_CSV = "per_frame.csv"
PLOTS_DIR = "plots"
SUMMARY_KEYS = ("ate_rmse_cm", "rpe_translation_rmse_cm", "psnr_db", "ssim", "lpips_alex",
                "depth_l1_cm", "miou_percent", "render_fps", "seconds_per_frame")  # fmt: skip


def evo_commands(run_dir: Path) -> dict[str, str]:
    """The evo commands that recompute the trajectory metrics from the written files."""
    gt, est = run_dir / "traj_gt.tum", run_dir / "traj_est.tum"
    return {
        "evo_ape_command": f"evo_ape tum {gt} {est} -a",
        "evo_rpe_command": f"evo_rpe tum {gt} {est} --delta 1 --delta_unit f",
    }


def write_per_frame(run_dir: Path, columns: dict[str, dict[int, float]], frames: int) -> Path:
    """per_frame.csv: one row per frame, one column per quantity; empty where not measured."""
    names = list(columns)
    out = io.StringIO()
    out.write(",".join(["frame", *names]) + "\n")
    for i in range(frames):
        cells = [str(i)]
        for name in names:
            v = columns[name].get(i)
            cells.append("" if v is None or not math.isfinite(v) else f"{v:.6g}")
        out.write(",".join(cells) + "\n")
    path = run_dir / PER_FRAME_CSV
    atomic_write_text(path, out.getvalue())
    return path


def write_evaluation(
    slam, run_dir: Path, every: int = 1, plots: bool = True, lpips: bool = True
) -> Evaluation:
    """Evaluates the run in `slam` and writes its results into run_dir."""
    run_dir = Path(run_dir)
    ev = evaluate(slam, every=every, lpips=lpips)
    m = ev.metrics
    if ev.gt_c2w is not None:
        m.update(evo_commands(run_dir))
        m["descriptions"]["evo_ape_command"] = "evo command that recomputes ate_rmse_cm."
        m["descriptions"]["evo_rpe_command"] = "evo command that recomputes the RPE translation."
    write_metrics(run_dir, m)
    write_per_frame(run_dir, ev.per_frame, len(ev.est_c2w))
    if plots:
        try:
            from gs3lam.eval.plots import write_plots
        except ImportError as exc:
            logger.warning("no plots: %s", exc)
        else:
            written = write_plots(ev, run_dir / PLOTS_DIR)
            logger.info("plots: %d files in %s", len(written), run_dir / PLOTS_DIR)
    summary = {
        k: round(v, 4) if isinstance(v, float) else v for k, v in m.items() if k in SUMMARY_KEYS
    }
    logger.info("metrics (%s): %s", run_dir / "metrics.json", summary)
    if "evo_ape_command" in m:
        logger.info("the same ATE with evo: %s", m["evo_ape_command"])
    return ev
