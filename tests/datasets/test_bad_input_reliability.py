"""Broken input data for the existing loaders (Replica, 7-Scenes, the image readers, the frame
selection, the demo scene): each case is one clear line that names the file (or key) and
what is wrong, never a stack trace from numpy, OpenCV or json.

Sequences are written small into tmp_path, then one thing is broken per case.
"""

from __future__ import annotations

import json
from collections.abc import Callable
from pathlib import Path

import cv2
import numpy as np
import pytest

from gs3lam.config import DataConfig
from gs3lam.datasets.factory import Subsequence, open_sequence
from gs3lam.datasets.replica import ReplicaSequence
from gs3lam.datasets.sevenscenes import SevenScenesSequence

W, H, N = 32, 24, 3


def _colour(i: int) -> np.ndarray:
    g = np.random.default_rng(i)
    return g.integers(0, 256, (H, W, 3), dtype=np.uint8)


def _depth_mm(i: int) -> np.ndarray:
    return np.full((H, W), 1500 + 100 * i, dtype=np.uint16)


def _pose(i: int) -> np.ndarray:
    T = np.eye(4)
    T[:3, 3] = [0.01 * i, 0.0, 0.0]
    return T


def make_replica(root: Path) -> Path:
    res = root / "results"
    res.mkdir(parents=True)
    sem = root / "semantic_class"
    sem.mkdir()
    for i in range(N):
        cv2.imwrite(str(res / f"frame{i:06d}.jpg"), _colour(i))
        cv2.imwrite(str(res / f"depth{i:06d}.png"), _depth_mm(i))
        cv2.imwrite(str(sem / f"semantic_class_{i}.png"), np.full((H, W), i + 1, np.uint8))
    (root / "traj.txt").write_text("\n".join(" ".join(map(str, _pose(i).ravel()))
                                             for i in range(N)) + "\n")  # fmt: skip
    camera = {"w": W, "h": H, "fx": 30.0, "fy": 30.0, "cx": 15.5, "cy": 11.5, "scale": 1000.0}
    (root / "cam_params.json").write_text(json.dumps({"camera": camera}))
    return root


def make_7scenes(root: Path) -> Path:
    root.mkdir(parents=True)
    for i in range(N):
        cv2.imwrite(str(root / f"frame-{i:06d}.color.png"), _colour(i))
        cv2.imwrite(str(root / f"frame-{i:06d}.depth.png"), _depth_mm(i))
        np.savetxt(root / f"frame-{i:06d}.pose.txt", _pose(i))
    return root


def read_all(seq) -> None:
    for i in range(len(seq)):
        seq[i]


def truncate(path: Path, keep: float = 0.5) -> None:
    data = path.read_bytes()
    path.write_bytes(data[: int(len(data) * keep)])


def write_pose(path: Path, T: np.ndarray) -> None:
    np.savetxt(path, T)


def replace_traj_line(root: Path, line: int, text: str) -> None:
    lines = (root / "traj.txt").read_text().splitlines()
    lines[line] = text
    (root / "traj.txt").write_text("\n".join(lines) + "\n")


def scaled(T: np.ndarray, s: float) -> np.ndarray:
    T = T.copy()
    T[:3, :3] *= s
    return T


R = "results"
# name -> (break the folder, the message must contain these (path parts relative to root))
REPLICA_CASES: dict[str, tuple[Callable[[Path], object], tuple[str, ...]]] = {
    "truncated colour JPEG": (lambda r: truncate(r / R / "frame000001.jpg"),
                              ("frame000001.jpg", "truncated JPEG")),
    "corrupt colour (random bytes)": (
        lambda r: (r / R / "frame000002.jpg").write_bytes(bytes(range(256)) * 4 + b"\xff\xd9"),
        ("frame000002.jpg", "not a readable image")),
    "empty colour file": (lambda r: (r / R / "frame000001.jpg").write_bytes(b""),
                          ("frame000001.jpg", "empty file")),
    "truncated depth PNG": (lambda r: truncate(r / R / "depth000001.png"),
                            ("depth000001.png", "not a readable image")),
    "missing depth (fewer depth images)": (lambda r: (r / R / "depth000002.png").unlink(),
                                           ("results", "3 colour images but 2 depth images")),
    "depth of another frame (misnumbered)": (
        lambda r: (r / R / "depth000001.png").rename(r / R / "depth000007.png"),
        ("frame000001.jpg", "no matching depth image", "found depth000002.png")),
    "depth 8-bit": (lambda r: cv2.imwrite(str(r / R / "depth000001.png"),
                                          np.full((H, W), 7, np.uint8)),
                    ("depth000001.png", "single-channel 16-bit", "uint8")),
    "depth 3-channel": (lambda r: cv2.imwrite(str(r / R / "depth000000.png"), _colour(0)),
                        ("depth000000.png", "single-channel 16-bit")),
    "colour of another size": (
        lambda r: cv2.imwrite(str(r / R / "frame000001.jpg"), np.zeros((H + 2, W, 3), np.uint8)),
        ("frame000001.jpg", f"size {W}x{H + 2}, expected {W}x{H}")),
    "depth of another size": (
        lambda r: cv2.imwrite(str(r / R / "depth000002.png"), np.ones((H, W - 4), np.uint16)),
        ("depth000002.png", f"size {W - 4}x{H}, expected {W}x{H}")),
    "labels of another size": (
        lambda r: cv2.imwrite(str(r / "semantic_class" / "semantic_class_1.png"),
                              np.ones((H // 2, W // 2), np.uint8)),
        ("semantic_class_1.png", "expected")),
    "labels in colour": (
        lambda r: cv2.imwrite(str(r / "semantic_class" / "semantic_class_2.png"), _colour(2)),
        ("semantic_class_2.png", "single-channel")),
    "missing label image": (lambda r: (r / "semantic_class" / "semantic_class_1.png").unlink(),
                            ("semantic_class_1.png", "missing")),
    "empty label folder": (
        lambda r: [p.unlink() for p in (r / "semantic_class").iterdir()],
        ("semantic_class", "no semantic_class_*.png")),
    "non-rigid pose (scaled rotation)": (
        lambda r: replace_traj_line(r, 1, " ".join(map(str, scaled(_pose(1), 1.2).ravel()))),
        ("traj.txt line 2", "not rigid")),
    "non-rigid pose (reflection)": (
        lambda r: replace_traj_line(r, 2, " ".join(map(str, scaled(_pose(2), -1.0).ravel()))),
        ("traj.txt line 3", "not rigid")),
    "pose with NaN": (lambda r: replace_traj_line(r, 0, " ".join(["nan"] * 16)),
                      ("traj.txt line 1", "not a finite 4x4")),
    "pose bad last row": (
        lambda r: replace_traj_line(r, 0, " ".join(map(str, [1, 0, 0, 0, 0, 1, 0, 0, 0, 0, 1, 0,
                                                             0, 0, 1, 1]))),
        ("traj.txt line 1", "not rigid")),
    "trajectory with 12 numbers a line": (
        lambda r: replace_traj_line(r, 0, " ".join(["1"] * 12)), ("traj.txt", "numbers")),
    "trajectory all lines 12 numbers": (
        lambda r: (r / "traj.txt").write_text("\n".join([" ".join(["0"] * 12)] * N) + "\n"),
        ("traj.txt", "each line must hold 16 numbers, got 12")),
    "trajectory with text": (lambda r: replace_traj_line(r, 1, "hello " * 16),
                             ("traj.txt", "not a table of numbers")),
    "trajectory too short": (lambda r: (r / "traj.txt").write_text(
        " ".join(map(str, _pose(0).ravel())) + "\n"), ("traj.txt", "1 poses for 3 frames")),
    "empty trajectory": (lambda r: (r / "traj.txt").write_text(""), ("traj.txt", "empty file")),
    "camera file not JSON": (lambda r: (r / "cam_params.json").write_text("{w: 3"),
                             ("cam_params.json", "not valid JSON")),
    "camera file without camera": (lambda r: (r / "cam_params.json").write_text('{"cam": {}}'),
                                   ("cam_params.json", '"camera"')),
    "camera focal length zero": (
        lambda r: (r / "cam_params.json").write_text(json.dumps({"camera": {"fx": 0}})),
        ("cam_params.json", "camera.fx must be > 0")),
    "camera width text": (
        lambda r: (r / "cam_params.json").write_text(json.dumps({"camera": {"w": "640"}})),
        ("cam_params.json", "camera.w must be a number")),
    "empty results folder": (lambda r: [p.unlink() for p in (r / R).iterdir()],
                             ("results", "no frame*.jpg colour images")),
    "no results folder": (lambda r: [p.unlink() for p in (r / R).iterdir()]
                          and (r / R).rmdir(), ("results", "no frame*.jpg")),
}  # fmt: skip


def one_line(exc: pytest.ExceptionInfo) -> str:
    msg = str(exc.value)
    assert "\n" not in msg, msg
    return msg


@pytest.mark.parametrize("case", list(REPLICA_CASES))
def test_replica_bad_input(tmp_path, case):
    root = make_replica(tmp_path / "scene")
    read_all(ReplicaSequence(root))  # the intact folder reads
    breaker, expected = REPLICA_CASES[case]
    breaker(root)
    with pytest.raises(ValueError) as exc:
        read_all(ReplicaSequence(root))
    msg = one_line(exc)
    for part in expected:
        assert part in msg, (case, msg)


SEVEN_CASES: dict[str, tuple[Callable[[Path], object], tuple[str, ...]]] = {
    "missing depth": (lambda r: (r / "frame-000001.depth.png").unlink(),
                      ("frame-000001.depth.png", "missing")),
    "truncated colour PNG": (lambda r: truncate(r / "frame-000002.color.png"),
                             ("frame-000002.color.png", "not a readable image")),
    "first colour corrupt": (lambda r: (r / "frame-000000.color.png").write_bytes(b"GIF89a..."),
                             ("frame-000000.color.png", "not a readable image")),
    "depth float-valued PNG of 8 bits": (
        lambda r: cv2.imwrite(str(r / "frame-000001.depth.png"), np.ones((H, W), np.uint8)),
        ("frame-000001.depth.png", "16-bit")),
    "colour of another size": (
        lambda r: cv2.imwrite(str(r / "frame-000002.color.png"), np.zeros((H, W * 2, 3), np.uint8)),
        ("frame-000002.color.png", "expected")),
    "pose 3x4": (lambda r: np.savetxt(r / "frame-000001.pose.txt", np.eye(4)[:3]),
                 ("frame-000001.pose.txt", "expected 4x4 = 16 numbers, got 12")),
    "pose with text": (lambda r: (r / "frame-000001.pose.txt").write_text("a b c d\n" * 4),
                       ("frame-000001.pose.txt", "not a table of numbers")),
    "pose non-rigid": (lambda r: write_pose(r / "frame-000002.pose.txt", scaled(_pose(2), 0.5)),
                       ("frame-000002.pose.txt", "not rigid")),
    "pose with inf": (lambda r: (r / "frame-000000.pose.txt").write_text("inf 0 0 0\n" * 4),
                      ("frame-000000.pose.txt", "not a finite 4x4")),
    "intrinsics 2x3": (lambda r: np.savetxt(r / "camera-intrinsics.txt", np.eye(3)[:2]),
                       ("camera-intrinsics.txt", "3x3")),
    "intrinsics negative focal": (
        lambda r: np.savetxt(r / "camera-intrinsics.txt", np.diag([-500.0, 500.0, 1.0])),
        ("camera-intrinsics.txt", "positive focal lengths")),
    "empty folder": (lambda r: [p.unlink() for p in r.iterdir()], ("no frame-*.color.*",)),
}  # fmt: skip


@pytest.mark.parametrize("case", list(SEVEN_CASES))
def test_7scenes_bad_input(tmp_path, case):
    root = make_7scenes(tmp_path / "seq-01")
    read_all(SevenScenesSequence(root))
    breaker, expected = SEVEN_CASES[case]
    breaker(root)
    with pytest.raises(ValueError) as exc:
        read_all(SevenScenesSequence(root))
    msg = one_line(exc)
    for part in expected:
        assert part in msg, (case, msg)


@pytest.mark.parametrize("loader", [ReplicaSequence, SevenScenesSequence])
def test_missing_root_folder(tmp_path, loader):
    with pytest.raises(ValueError) as exc:
        loader(tmp_path / "nowhere")
    assert "nowhere" in one_line(exc) and "no such folder" in str(exc.value)


@pytest.mark.parametrize(
    "data, expected",
    [
        ({"dataset": "replica", "first_frame": 5}, "data.first_frame=5 is outside"),
        ({"dataset": "replica", "first_frame": 2, "last_frame": 1}, "data.last_frame"),
        ({"dataset": "scannet"}, "color: missing folder"),  # a Replica folder read as ScanNet
        ({"dataset": "nope"}, "data.dataset must be one of"),
    ],
)
def test_frame_selection_and_dataset(tmp_path, data, expected):
    root = make_replica(tmp_path / "scene")
    with pytest.raises(ValueError) as exc:
        open_sequence(DataConfig(**data, root=str(root)))
    assert expected in one_line(exc)


def test_no_valid_depth_in_the_first_frame(tmp_path):
    """All-zero depth on frame 0: the map cannot start, and the run says so."""
    from gs3lam.config import load_config
    from gs3lam.slam.system import Slam

    root = make_replica(tmp_path / "scene")
    cv2.imwrite(str(root / R / "depth000000.png"), np.zeros((H, W), np.uint16))
    cfg = load_config("replica", [f"data.root={root}", "mapping.first_frame_iterations=1"])
    import torch

    slam = Slam(cfg, open_sequence(cfg.data), torch.device("cpu"))
    with pytest.raises(ValueError) as exc:
        slam.step()
    assert "frame 0 has no valid depth" in one_line(exc)


def test_an_empty_sequence_is_refused():
    import torch

    from gs3lam.config import Config
    from gs3lam.slam.system import Slam

    class Empty(Subsequence):
        def __len__(self):
            return 0

    from gs3lam.datasets.demo import DemoScene

    with pytest.raises(ValueError, match="the sequence has no frames"):
        Slam(Config(), Empty(DemoScene(num_frames=1, width=16, height=12)), torch.device("cpu"))


def test_a_bad_frame_mid_run_is_one_line_from_gs3lam_run(tmp_path, capsys):
    """Through the CLI: frame 2's JPEG is truncated; the run stops with one line naming it
    (exit 2) and frames 0-1 are checkpointed."""
    import gs3lam.cli.run as cli
    from gs3lam.io.checkpoint import load_checkpoint

    root = make_replica(tmp_path / "scene")
    truncate(root / R / "frame000002.jpg")
    out = tmp_path / "out"
    argv = ["--config", "replica", f"data.root={root}", "--output", str(out), "--device", "cpu",
            "--no-progress", "mapping.first_frame_iterations=2", "tracking.iterations=1",
            "mapping.iterations=1", "run.checkpoint_every=1"]  # fmt: skip
    assert cli.main(argv) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1, err
    assert "frame000002.jpg" in err and "truncated JPEG" in err
    assert load_checkpoint(out / "checkpoint")["next_frame"] == 2


def count_cases() -> int:
    return len(REPLICA_CASES) + len(SEVEN_CASES)
