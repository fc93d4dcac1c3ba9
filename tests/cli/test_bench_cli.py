"""gs3lam-bench on tiny settings: every subcommand runs and writes valid JSON (and a chart)."""

import importlib.util
import json
import shutil
import sys

import pytest

from gs3lam.cli import bench
from gs3lam.cli.main import main as gs3lam_main
from gs3lam.cli.run import main as run_main

TINY_SLAM = [
    "tracking.iterations=2",
    "mapping.iterations=2",
    "mapping.first_frame_iterations=3",
    "data.resize=[40,30]",
]
ENVIRONMENT_KEYS = {
    "device_name",
    "driver_version",
    "torch_version",
    "torch_cuda_version",
    "gs3lam_version",
    "gs3lam_build",
    "memory_method",
}


def assert_chart(path):
    """A PNG where matplotlib is installed (the bench extra), none otherwise (CI's venv)."""
    if importlib.util.find_spec("matplotlib") is None:
        assert not path.exists()
    else:
        assert path.stat().st_size > 0


def read_report(path, benchmark):
    report = json.loads(path.read_text())  # strict JSON: no NaN
    assert report["benchmark"] == benchmark
    assert ENVIRONMENT_KEYS <= set(report["environment"])
    assert "cpu" in report["environment"]["gs3lam_build"]["backends"]
    assert report["command"][0] == "gs3lam-bench"
    return report


def test_raster_writes_rows_for_every_size_and_backend(tmp_path, monkeypatch, capsys):
    monkeypatch.setitem(sys.modules, "gsplat", None)  # not installed
    out = tmp_path / "raster.json"
    argv = "raster --device cpu --n 400 900 --res 32x24 --iters 2 --warmup 0".split()
    argv += ["--peers", "reference", "gsplat", "--json", str(out)]
    assert bench.main(argv) == 0
    report = read_report(out, "raster")
    rows = report["results"]
    assert [(r["backend"], r["n"]) for r in rows] == [
        ("gs3lam", 400),
        ("reference", 400),
        ("gsplat", 400),
        ("gs3lam", 900),
        ("reference", 900),
        ("gsplat", 900),
    ]
    for row in rows:
        assert (row["width"], row["height"]) == (32, 24)
        if row["backend"] == "gsplat":
            assert row["status"] == "not installed"
            continue
        assert row["status"] == "ok"
        for phase in ("forward", "forward_backward"):
            assert row[phase]["iters"] == 2
            assert row[phase]["p10_ms"] <= row[phase]["median_ms"] <= row[phase]["p90_ms"]
        assert row["forward_fps"] == pytest.approx(1e3 / row["forward"]["median_ms"])
    assert rows[1]["image_check"]["passed"] and "gs3lam_speedup" in rows[1]
    assert report["settings"]["iters"] == 2 and report["settings"]["resolutions"] == ["32x24"]
    assert_chart(tmp_path / "raster.png")
    text = capsys.readouterr().out
    assert "not installed" in text and "gs3lam x" in text and "device:" in text


def test_slam_times_every_iteration_of_every_stage(tmp_path):
    out = tmp_path / "slam.json"
    argv = ["slam", "demo", "--frames", "3", "--device", "cpu", "--json", str(out), *TINY_SLAM]
    assert bench.main(argv) == 0
    result = read_report(out, "slam")["results"]
    summary = result["summary"]
    assert summary["first_frame_mapping_ms_per_iteration"]["iters"] == 3
    assert summary["tracking_ms_per_iteration"]["iters"] == 2 * 2  # frames 1 and 2
    assert summary["mapping_ms_per_iteration"]["iters"] == 2 * 2
    assert summary["frame_ms"]["iters"] == 2
    frames = result["frames"]
    assert [f["index"] for f in frames] == [0, 1, 2]
    assert frames[1]["tracking_iterations"] == 2 and frames[1]["mapping_iterations"] == 2
    assert "tracking_iterations" not in frames[0]
    assert result["sequence"]["width"] == 40 and result["final_gaussians"] > 0
    # An iteration lies inside its frame.
    assert summary["tracking_ms_per_iteration"]["median_ms"] < summary["frame_ms"]["median_ms"]
    assert_chart(tmp_path / "slam.png")


@pytest.fixture(scope="module")
def finished_run(tmp_path_factory):
    run_dir = tmp_path_factory.mktemp("run") / "demo"
    argv = ["--config", "demo", "--output", str(run_dir), "--no-progress", "--device", "cpu"]
    argv += ["data.last_frame=2", "eval.enabled=false", *TINY_SLAM]
    assert run_main(argv) == 0
    return run_dir


@pytest.mark.parametrize("source", ["checkpoint", "ply"])
def test_fps_renders_every_frame_of_a_finished_run(finished_run, tmp_path, source):
    run_dir = finished_run
    if source == "ply":  # no checkpoint: the map from map.ply + map_semantic.npz
        run_dir = tmp_path / "copy"
        shutil.copytree(finished_run, run_dir, ignore=shutil.ignore_patterns("checkpoint"))
    out = tmp_path / "fps.json"
    argv = ["fps", str(run_dir), "--device", "cpu", "--passes", "2", "--json", str(out)]
    assert bench.main(argv) == 0
    result = read_report(out, "fps")["results"]
    assert result["frames"] == 3 and len(result["per_frame_ms"]) == 3
    assert (result["width"], result["height"]) == (40, 30)
    assert result["n_features"] == 16
    assert result["fps_median"] == pytest.approx(1e3 / result["frame_ms"]["median_ms"])
    assert ("latest.pt" in result["map_source"]) == (source == "checkpoint")
    assert_chart(tmp_path / "fps.png")


def test_missing_matplotlib_is_said_and_json_still_written(tmp_path, monkeypatch, capsys):
    monkeypatch.setattr(bench.report, "_pyplot", lambda: None)
    out = tmp_path / "r.json"
    argv = "raster --device cpu --n 100 --res 16x12 --iters 1 --warmup 0 --peers".split()
    argv += ["--json", str(out)]
    assert bench.main(argv) == 0
    assert out.is_file() and not (tmp_path / "r.png").exists()
    assert "matplotlib is not installed" in capsys.readouterr().out


def test_bad_arguments_are_named(tmp_path, capsys):
    with pytest.raises(SystemExit) as exit_info:
        bench.main(["raster", "--res", "640"])
    assert exit_info.value.code == 2
    assert "640x480" in capsys.readouterr().err
    assert bench.main(["fps", str(tmp_path), "--device", "cpu"]) == 2
    assert "no config.yaml" in capsys.readouterr().err
    with pytest.raises(SystemExit):
        bench.main(["raster", "tracking.iterations=3"])  # overrides belong to slam/fps


def test_gs3lam_command_dispatches_to_bench(capsys):
    with pytest.raises(SystemExit) as exit_info:
        gs3lam_main(["bench", "--help"])
    assert exit_info.value.code == 0
    assert "raster" in capsys.readouterr().out
