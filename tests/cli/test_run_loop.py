"""gs3lam-run's frame loop: a checkpoint every run.checkpoint_every frames (and one at the
end), a progress bar with the per-frame loss, Gaussian count and speed, and --seed."""

from __future__ import annotations

import re

import pytest
import yaml

import gs3lam.cli.run as cli

# 5 frames of the demo (160x120) with few iterations; no evaluation.
FAST = ["data.last_frame=4", "mapping.first_frame_iterations=5", "tracking.iterations=2",
        "mapping.iterations=2", "eval.enabled=false"]  # fmt: skip


@pytest.fixture
def saved_at(monkeypatch) -> list[int]:
    """The frame count (next_frame) of every checkpoint the run writes."""
    frames: list[int] = []
    save = cli.save_checkpoint

    def recording(directory, state):
        frames.append(state["next_frame"])
        save(directory, state)

    monkeypatch.setattr(cli, "save_checkpoint", recording)
    return frames


@pytest.mark.parametrize(("every", "expected"), [(2, [2, 4, 5]), (3, [3, 5]), (0, [5])])
def test_a_checkpoint_every_k_frames_and_at_the_end(tmp_path, saved_at, every, expected):
    argv = ["--config", "demo", "--output", str(tmp_path / "run"), "--device", "cpu",
            "--no-progress", *FAST, f"run.checkpoint_every={every}"]  # fmt: skip
    assert cli.main(argv) == 0
    assert saved_at == expected


def test_the_progress_bar_shows_loss_gaussians_and_speed(tmp_path, capsys):
    out = tmp_path / "run"
    argv = ["--config", "demo", "--output", str(out), "--device", "cpu", "--seed", "7", *FAST]
    assert cli.main(argv) == 0
    err = capsys.readouterr().err
    last = re.split(r"[\r\n]", err.strip())[-1]  # tqdm redraws its line with \r
    assert "5/5" in last, last
    for key in ("track=", "map=", "gaussians=", "s_per_frame="):
        assert key in last, last
    count = int(re.search(r"gaussians=(\d+)", last).group(1))
    assert count > 160 * 120 // 2  # frame 0 alone makes one Gaussian per valid pixel
    # --seed is the run's seed, in the resolved config it writes.
    assert yaml.safe_load((out / "config.yaml").read_text())["run"]["seed"] == 7


def test_no_progress_bar_when_asked(tmp_path, capsys):
    argv = ["--config", "demo", "--output", str(tmp_path / "run"), "--device", "cpu",
            *FAST, "run.progress=false"]  # fmt: skip
    assert cli.main(argv) == 0
    assert "gaussians=" not in capsys.readouterr().err
