"""data.skip_bad_frames: bad frames are left out with a warning and the rest renumbered, with
stable numbering however the frames are visited."""

from __future__ import annotations

import logging

import numpy as np
import pytest

from gs3lam.config import DataConfig
from gs3lam.datasets.factory import open_sequence

from . import writers

CORRUPT = b"\x89PNG\r\n\x1a\nnot an image"


def open_skipping(root, **kw):
    return open_sequence(DataConfig(dataset="folder", root=str(root), skip_bad_frames=True, **kw))


@pytest.fixture
def folder(tmp_path):
    root = tmp_path / "seq"
    return root, writers.write_folder(root, n=6)


def assert_frames(seq, truth, kept):
    """Visits the frames as the SLAM loop does (len() before each), then checks them."""
    frames = []
    while len(frames) < len(seq):
        frames.append(seq[len(frames)])
    assert len(frames) == len(seq) == len(kept)
    for i, (f, j) in enumerate(zip(frames, kept)):
        assert f.index == i
        np.testing.assert_allclose(f.pose_c2w, truth[j].pose_c2w, atol=1e-8)


def test_a_corrupt_frame_in_the_middle_is_skipped(folder, caplog):
    root, truth = folder
    (root / "depth" / "000002.png").write_bytes(CORRUPT)
    with caplog.at_level(logging.WARNING):
        seq = open_skipping(root)
        assert_frames(seq, truth, [0, 1, 3, 4, 5])
    assert caplog.text.count("skipping frame 2") == 1 and "000002.png" in caplog.text


def test_frames_bad_at_open_are_skipped(folder, caplog):
    root, truth = folder
    (root / "labels" / "000000.png").unlink()  # frame 0 lacks its label image
    with caplog.at_level(logging.WARNING):
        seq = open_skipping(root, stride=2)  # frames 0, 2, 4 selected; 0 is bad
    assert "000000.png: missing label image" in caplog.text
    assert_frames(seq, truth, [2, 4])


def test_bad_last_frames_end_the_sequence(folder):
    root, truth = folder
    for k in (4, 5):
        (root / "rgb" / f"{k:06d}.png").write_bytes(CORRUPT)
    seq = open_skipping(root)
    n_seen = 0
    while n_seen < len(seq):  # the SLAM loop's pattern: len() is asked before every frame
        seq[n_seen]
        n_seen += 1
    assert n_seen == 4
    with pytest.raises(IndexError):
        seq[4]


def test_numbering_is_the_same_in_any_visiting_order(folder):
    root, truth = folder
    (root / "rgb" / "000001.png").write_bytes(CORRUPT)
    seq = open_skipping(root)
    frame = seq[3]  # a resumed run asks for a later frame first
    np.testing.assert_allclose(frame.pose_c2w, truth[4].pose_c2w, atol=1e-8)
    assert_frames(seq, truth, [0, 2, 3, 4, 5])


def test_without_the_option_the_bad_frame_stops_with_its_name(folder):
    root, _ = folder
    (root / "rgb" / "000001.png").write_bytes(CORRUPT)
    seq = open_sequence(DataConfig(dataset="folder", root=str(root)))
    seq[0]
    with pytest.raises(ValueError, match="000001.png: not a readable image"):
        seq[1]
