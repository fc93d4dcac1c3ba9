"""gs3lam-eval on a tiny demo run: metrics.json (every number described), per_frame.csv and
plots/, the same evaluation as the one gs3lam-run ran at its end."""

from __future__ import annotations

import csv
import json
import logging
import math
import shutil

import numpy as np
import pytest

from gs3lam.cli.eval import main
from gs3lam.eval.report import PER_FRAME_CSV, PLOTS_DIR
from gs3lam.io.checkpoint import load_checkpoint

PLOTS = {"trajectory_top.png", "trajectory_3d.png", "per_frame_metrics.png", "losses.png",
         "gaussians.png", "renders.png", "confusion.png"}  # fmt: skip
POSITIVE = ("render_fps", "tracking_ms_per_iteration", "mapping_ms_per_iteration",
            "seconds_per_frame", "first_frame_seconds", "total_seconds",
            "peak_rss_mib")  # fmt: skip


@pytest.fixture
def run_copy(demo_run, tmp_path):
    out = tmp_path / "run"
    shutil.copytree(demo_run, out)
    return out


def read_metrics(run_dir) -> dict:
    return json.loads((run_dir / "metrics.json").read_text())


def test_eval_rewrites_what_the_run_wrote(run_copy, caplog):
    at_run_end = read_metrics(run_copy)
    for name in ("metrics.json", PER_FRAME_CSV):
        (run_copy / name).unlink()
    shutil.rmtree(run_copy / PLOTS_DIR)
    caplog.set_level(logging.INFO, logger="gs3lam")
    assert main([str(run_copy), "--device", "cpu"]) == 0
    m = read_metrics(run_copy)

    # Re-rendering the reloaded map on the CPU is deterministic: the same numbers.
    assert set(m) == set(at_run_end)
    for key in ("ate_rmse_cm", "ate_rmse_unaligned_cm", "rpe_translation_rmse_cm", "psnr_db",
                "ssim", "depth_l1_cm", "miou_percent", "miou_away_from_boundaries_percent",
                "semantic_errors_near_boundaries_percent", "total_seconds",
                "gaussians"):  # fmt: skip
        assert m[key] == pytest.approx(at_run_end[key], rel=1e-6), key
    # The keys .ci/run prints stay top-level numbers.
    for key in ("ate_rmse_cm", "psnr_db", "miou_percent", "total_seconds"):
        assert isinstance(m[key], float) and math.isfinite(m[key]), key
    # Every entry says how it was computed.
    described = m["descriptions"]
    assert set(described) == set(m) - {"descriptions"}
    assert all(isinstance(v, str) and len(v) > 15 for v in described.values())
    for key in POSITIVE:
        assert isinstance(m[key], float) and m[key] > 0, key
    assert m["render_resolution"] == [160, 120] and m["frames"] == 4
    assert m["evaluated_frames"] == [0, 1, 2, 3] and m["rpe_delta_frames"] == 1
    assert 0 < m["ssim"] <= 1 and 0 <= m["miou_percent"] <= 100
    assert m["rpe_rotation_rmse_deg"] >= 0 and m["ate_max_cm"] >= m["ate_rmse_cm"]
    assert all(0 <= v <= 100 for v in m["iou_per_class_percent"].values())
    # The demo's 4 frames have boundaries, wrong labels and pixels away from boundaries.
    for key in ("miou_away_from_boundaries_percent", "semantic_errors_near_boundaries_percent",
                "labelled_pixels_near_boundaries_percent"):  # fmt: skip
        assert isinstance(m[key], float) and 0 < m[key] <= 100, key
    if isinstance(m["lpips_alex"], str):  # no lpips or no local weights here
        assert m["lpips_alex"].startswith("skipped: ")
    else:
        assert 0 <= m["lpips_alex"] <= 1
    evo = f"evo_ape tum {run_copy / 'traj_gt.tum'} {run_copy / 'traj_est.tum'} -a"
    assert m["evo_ape_command"] == evo
    assert evo in caplog.text

    # per_frame.csv: one row per frame; its ATE column is the metric's per-frame errors.
    rows = list(csv.DictReader((run_copy / PER_FRAME_CSV).open()))
    assert [int(r["frame"]) for r in rows] == [0, 1, 2, 3]
    ate = np.array([float(r["ate_cm"]) for r in rows])
    assert np.sqrt(np.mean(ate**2)) == pytest.approx(m["ate_rmse_cm"], rel=1e-4)
    logs = load_checkpoint(run_copy / "checkpoint")["logs"]
    assert [int(r["gaussians"]) for r in rows] == [log["gaussians"] for log in logs]
    assert rows[0]["tracking_loss"] == "" and float(rows[1]["tracking_loss"]) > 0
    assert np.mean([float(r["psnr_db"]) for r in rows]) == pytest.approx(m["psnr_db"], rel=1e-4)

    # plots/: every figure, as PNG.
    written = {p.name for p in (run_copy / PLOTS_DIR).iterdir()}
    assert written == PLOTS
    for name in written:
        assert (run_copy / PLOTS_DIR / name).read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_eval_options(run_copy):
    shutil.rmtree(run_copy / PLOTS_DIR)
    written = (run_copy / "traj_est.tum").read_text()
    (run_copy / "traj_est.tum").unlink()  # as after a killed run: the checkpoint has them
    assert main([str(run_copy), "--no-plots", "--no-lpips", "--every", "2"]) == 0
    assert (run_copy / "traj_est.tum").read_text() == written
    m = read_metrics(run_copy)
    assert not (run_copy / PLOTS_DIR).exists()
    assert m["evaluated_frames"] == [0, 2]
    assert m["lpips_alex"] == "skipped: --no-lpips"


def fails(capsys, argv) -> str:
    assert main(argv) == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith("gs3lam-eval: error: ") and len(err.splitlines()) == 1, err
    return err


def test_eval_errors_name_the_problem(capsys, tmp_path, run_copy):
    assert str(tmp_path / "nowhere") in fails(capsys, [str(tmp_path / "nowhere")])
    (tmp_path / "empty").mkdir()
    assert "config.yaml" in fails(capsys, [str(tmp_path / "empty")])
    assert "--every" in fails(capsys, [str(run_copy), "--every", "0"])
    shutil.rmtree(run_copy / "checkpoint")
    assert "checkpoint" in fails(capsys, [str(run_copy)])


def test_per_frame_csv_of_the_loop_records(tmp_path):
    """What gs3lam-run writes with eval.enabled=false: the loop's records, blanks for nan."""
    from gs3lam.eval.report import write_per_frame
    from gs3lam.eval.run_eval import LOG_COLUMNS, log_columns
    from gs3lam.slam.system import FrameLog

    logs = [FrameLog(i, float("nan") if i == 0 else 2.0 / i, 0.1, 100 + i, 5, 1, 3.0, 4.0, 0.5)
            for i in range(3)]  # fmt: skip
    write_per_frame(tmp_path, log_columns(logs), 3)
    rows = list(csv.DictReader((tmp_path / PER_FRAME_CSV).open()))
    assert list(rows[0]) == ["frame", *LOG_COLUMNS]
    assert [r["gaussians"] for r in rows] == ["100", "101", "102"]
    assert rows[0]["tracking_loss"] == "" and float(rows[2]["tracking_loss"]) == 1.0
    assert rows[1]["peak_rss_mib"] == ""  # not measured: nan by default
