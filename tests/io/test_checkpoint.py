"""Checkpoints: atomic (temp file, fsync of file and folder, rename), the one before kept as
previous.pt, and a missing or damaged latest.pt falls back to it with a warning."""

from __future__ import annotations

import logging
import os
import stat

import pytest
import torch

import gs3lam.io.atomic as atomic
from gs3lam.io.checkpoint import (
    CHECKPOINT_NAME,
    PREVIOUS_NAME,
    has_checkpoint,
    load_checkpoint,
    save_checkpoint,
)


def state(i: int) -> dict:
    return {"version": 1, "i": i, "t": torch.full((10,), float(i))}


def test_latest_and_previous(tmp_path):
    assert not has_checkpoint(tmp_path)
    save_checkpoint(tmp_path, state(1))
    assert not (tmp_path / PREVIOUS_NAME).exists()
    save_checkpoint(tmp_path, state(2))
    save_checkpoint(tmp_path, state(3))
    assert load_checkpoint(tmp_path)["i"] == 3
    assert torch.load(tmp_path / PREVIOUS_NAME, weights_only=False)["i"] == 2
    assert sorted(p.name for p in tmp_path.iterdir()) == [CHECKPOINT_NAME, PREVIOUS_NAME]


def test_file_and_folder_are_fsynced(tmp_path, monkeypatch):
    kinds = []
    fsync = os.fsync

    def recording(fd):
        kinds.append("dir" if stat.S_ISDIR(os.fstat(fd).st_mode) else "file")
        fsync(fd)

    monkeypatch.setattr(atomic.os, "fsync", recording)
    save_checkpoint(tmp_path, state(1))
    assert kinds == ["file", "dir"]


def test_a_damaged_latest_falls_back_to_previous(tmp_path, caplog):
    save_checkpoint(tmp_path, state(1))
    save_checkpoint(tmp_path, state(2))
    latest = tmp_path / CHECKPOINT_NAME
    latest.write_bytes(latest.read_bytes()[:100])  # torn by a failing disk
    with caplog.at_level(logging.WARNING):
        assert load_checkpoint(tmp_path)["i"] == 1
    assert "latest.pt is not a readable gs3lam checkpoint" in caplog.text
    assert "previous.pt" in caplog.text


def test_killed_between_the_two_renames(tmp_path, monkeypatch):
    """The old latest.pt is already previous.pt, the new one not yet in place."""
    save_checkpoint(tmp_path, state(1))
    replace = os.replace
    calls = []

    def dying(src, dst):
        calls.append(dst)
        if len(calls) == 2:
            raise KeyboardInterrupt  # stands in for the kill
        replace(src, dst)

    monkeypatch.setattr(atomic.os, "replace", dying)
    with pytest.raises(KeyboardInterrupt):
        save_checkpoint(tmp_path, state(2))
    monkeypatch.undo()
    assert not (tmp_path / CHECKPOINT_NAME).exists()
    assert has_checkpoint(tmp_path)
    assert load_checkpoint(tmp_path)["i"] == 1
    assert not list(tmp_path.glob("*.tmp"))  # the temporary file is cleaned up


def test_a_failed_write_leaves_the_old_checkpoint(tmp_path, monkeypatch):
    save_checkpoint(tmp_path, state(1))

    def full(fd):
        raise OSError(28, "No space left on device")

    monkeypatch.setattr(atomic.os, "fsync", full)
    with pytest.raises(OSError, match="No space left"):
        save_checkpoint(tmp_path, state(2))
    monkeypatch.undo()
    assert load_checkpoint(tmp_path)["i"] == 1
    assert not (tmp_path / PREVIOUS_NAME).exists()
    assert sorted(p.name for p in tmp_path.iterdir()) == [CHECKPOINT_NAME]


def test_no_checkpoint(tmp_path):
    with pytest.raises(FileNotFoundError, match="no checkpoint at .*latest.pt"):
        load_checkpoint(tmp_path)


@pytest.mark.parametrize("content", [b"not a checkpoint", "torch-dict"])
def test_a_foreign_file_is_named(tmp_path, content):
    path = tmp_path / CHECKPOINT_NAME
    if content == "torch-dict":
        torch.save({"weights": torch.zeros(2)}, path)  # a readable file, but not ours
    else:
        path.write_bytes(content)
    with pytest.raises(ValueError, match=f"{path}.* not a .*gs3lam checkpoint"):
        load_checkpoint(tmp_path)
