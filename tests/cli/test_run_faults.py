"""gs3lam-run when things go wrong during a run: a full disk mid-run is one clear line and
keeps the last checkpoint (then --resume completes), a run killed before its first
checkpoint resumes from frame 0, and an unwritable folder is refused before any work."""

from __future__ import annotations

import errno
import os

import pytest

import gs3lam.cli.run as cli
from gs3lam.io.checkpoint import load_checkpoint

TINY = ["--device", "cpu", "--no-progress", "data.last_frame=3", "data.resize=[32,24]",
        "mapping.first_frame_iterations=5", "tracking.iterations=2", "mapping.iterations=2",
        "run.checkpoint_every=1", "eval.enabled=false"]  # fmt: skip


def run_tiny(out) -> int:
    return cli.main(["--config", "demo", "--output", str(out), *TINY])


def test_disk_full_during_the_run(tmp_path, monkeypatch, capsys):
    out = tmp_path / "run"
    save = cli.save_checkpoint
    calls = {"n": 0}

    def filling_up(folder, state):
        calls["n"] += 1
        if calls["n"] == 3:
            raise OSError(errno.ENOSPC, "No space left on device", str(folder / "latest.pt"))
        return save(folder, state)

    monkeypatch.setattr(cli, "save_checkpoint", filling_up)
    assert run_tiny(out) == 1
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1, err
    assert "No space left on device" in err and "latest.pt" in err and "--resume" in err
    assert load_checkpoint(out / "checkpoint")["next_frame"] == 2  # the last good one
    monkeypatch.undo()
    assert cli.main(["--resume", str(out), "--no-progress"]) == 0
    assert load_checkpoint(out / "checkpoint")["next_frame"] == 4


def test_resume_before_the_first_checkpoint_starts_over(tmp_path, monkeypatch, caplog):
    out = tmp_path / "run"
    step = cli.Slam.step

    def killed(self):
        raise KeyboardInterrupt  # dies in frame 0: config.yaml written, no checkpoint yet

    monkeypatch.setattr(cli.Slam, "step", killed)
    with pytest.raises(KeyboardInterrupt):
        run_tiny(out)
    monkeypatch.setattr(cli.Slam, "step", step)
    assert (out / "config.yaml").is_file() and not (out / "checkpoint").exists()
    assert cli.main(["--resume", str(out), "--no-progress"]) == 0
    assert "starting" in caplog.text and "from its first frame" in caplog.text
    assert load_checkpoint(out / "checkpoint")["next_frame"] == 4


@pytest.mark.skipif(hasattr(os, "geteuid") and os.geteuid() == 0, reason="root writes anyway")
def test_read_only_output_folder_is_refused_before_any_work(tmp_path, monkeypatch, capsys):
    out = tmp_path / "ro"
    out.mkdir()
    out.chmod(0o500)
    monkeypatch.setattr(cli, "open_sequence", lambda *a: pytest.fail("work started"))
    try:
        assert run_tiny(out) == 2
    finally:
        out.chmod(0o700)
    err = capsys.readouterr().err
    assert str(out) in err and "not writable" in err
