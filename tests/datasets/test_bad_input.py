"""Bad input gives one clear ValueError naming the file (or key) at fault, when the sequence
opens or, for a frame's own content, when that frame is read: never later.

Each case writes a small valid sequence, breaks one thing and says what the message must
contain. ``BAD_INPUT_CASES`` is the count reported in the change log."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import yaml

from gs3lam.config import ConfigError, DataConfig
from gs3lam.datasets.base import FrameError
from gs3lam.datasets.factory import open_sequence

from . import writers


def _write(path: Path, text: str | bytes) -> str:
    path.parent.mkdir(parents=True, exist_ok=True)
    if isinstance(text, bytes):
        path.write_bytes(text)
    else:
        path.write_text(text)
    return str(path)


def _camera(root: Path, **change) -> str:
    cam = yaml.safe_load((root / "camera.yaml").read_text())
    for k, v in change.items():
        if v is None:
            cam.pop(k)
        else:
            cam[k] = v
    return _write(root / "camera.yaml", yaml.safe_dump(cam))


def _unlink(path: Path) -> str:
    path.unlink()
    return str(path)


def _depth8(path: Path) -> str:
    import cv2

    cv2.imwrite(str(path), np.zeros((writers.H, writers.W), np.uint8))
    return str(path)


def _resized(path: Path, w: int, h: int) -> str:
    import cv2

    img = cv2.imread(str(path), cv2.IMREAD_UNCHANGED)
    cv2.imwrite(str(path), cv2.resize(img, (w, h), interpolation=cv2.INTER_NEAREST))
    return str(path)


def _pose_line(root: Path, k: int, line: str) -> str:
    path = root / "poses.txt"
    lines = path.read_text().splitlines()
    lines[k] = line
    return _write(path, "\n".join(lines) + "\n")


def _rgb_labels(path: Path) -> str:
    import cv2

    cv2.imwrite(str(path), np.zeros((writers.H, writers.W, 3), np.uint8))
    return str(path)


def _scaled_pose(path: Path) -> str:
    T = np.loadtxt(path)
    T[:3, :3] *= 1.1
    np.savetxt(path, T)
    return str(path)


FOLDER, TUM, SCANNET, REPLICA, SEVENSCENES = "folder", "tum", "scannet", "replica", "7scenes"
WRITERS = {
    FOLDER: writers.write_folder,
    TUM: writers.write_tum,
    SCANNET: writers.write_scannet,
    REPLICA: writers.write_replica,
    SEVENSCENES: writers.write_7scenes,
}
CORRUPT = b"\x89PNG\r\n\x1a\nthis is not an image"

# (id, format, break(root) -> text the message must name, when it fails, message words)
# fmt: off
CASES = [
    ("folder-no-camera", FOLDER, lambda r: _unlink(r / "camera.yaml"), "open", "not found"),
    ("camera-missing-key", FOLDER, lambda r: _camera(r, fx=None), "open", "missing fx"),
    ("camera-typo", FOLDER, lambda r: _camera(r, fxx=1.0), "open", "did you mean 'fx'"),
    ("camera-bad-focal", FOLDER, lambda r: _camera(r, fy=-3.0), "open", "fy must be > 0"),
    ("camera-bad-size", FOLDER, lambda r: _camera(r, width=3.5), "open", "positive integer"),
    ("camera-bad-distortion", FOLDER, lambda r: _camera(r, distortion=[0.1, 0.2]), "open",
     "4, 5 or 8 numbers"),
    ("camera-no-depth-scale", FOLDER, lambda r: _camera(r, depth_scale=None), "open",
     "depth_scale"),
    ("camera-not-yaml", FOLDER, lambda r: _write(r / "camera.yaml", "fx: [1, "), "open",
     "not a readable YAML"),
    ("folder-no-rgb", FOLDER, lambda r: _unlink_dir(r / "rgb"), "open", "missing folder"),
    ("folder-empty-depth", FOLDER, lambda r: _empty_dir(r / "depth"), "open", "no images"),
    ("folder-unpaired", FOLDER, lambda r: _unpair(r / "depth" / "000002.png", r / "rgb"),
     "open", "do not pair up by name"),
    ("folder-corrupt-rgb", FOLDER, lambda r: _write(r / "rgb" / "000001.png", CORRUPT),
     "read", "not a readable image"),
    ("folder-depth-8bit", FOLDER, lambda r: _depth8(r / "depth" / "000001.png"), "read",
     "single-channel 16-bit"),
    ("folder-depth-size", FOLDER, lambda r: _resized(r / "depth" / "000001.png", 16, 12),
     "read", "size 16x12, expected 32x24"),
    ("folder-rgb-size", FOLDER, lambda r: _resized(r / "rgb" / "000002.png", 30, 24), "read",
     "size 30x24"),
    ("folder-non-rigid-pose", FOLDER,
     lambda r: _pose_line(r, 1, "100.033 0 0 0 0 0 0 0"), "open", "pose 2"),
    ("folder-pose-count", FOLDER, lambda r: _pose_count(r), "open", "3 poses for 4 frames"),
    ("folder-pose-text", FOLDER, lambda r: _pose_line(r, 0, "t x y z"), "open",
     "not a line of numbers"),
    ("folder-pose-columns", FOLDER, lambda r: _pose_line(r, 0, "1 2 3 4 5 6 7"), "open",
     "8 numbers"),
    ("folder-missing-label", FOLDER, lambda r: _unlink(r / "labels" / "000003.png"), "open",
     "missing label image"),
    ("folder-label-out-of-range", FOLDER, lambda r: _few_classes(r), "read",
     "outside the 3 classes"),
    ("folder-label-rgb", FOLDER, lambda r: _rgb_labels(r / "labels" / "000000.png"), "read",
     "single-channel"),
    ("folder-bad-label-map", FOLDER, lambda r: _write(r / "labels.yaml", "names: [a]\n"),
     "open", "needs 'classes'"),
    ("folder-label-map-colours", FOLDER,
     lambda r: _write(r / "labels.yaml", "classes: [{name: a, color: [1, 2]}]\n"), "open",
     "colours"),
    ("tum-no-rgb-list", TUM, lambda r: _unlink(r / "rgb.txt"), "open", "missing"),
    ("tum-bad-line", TUM, lambda r: _write(r / "depth.txt", "1.0\n"), "open",
     "expected 'timestamp filename'"),
    ("tum-listed-file-missing", TUM, lambda r: _unlink(sorted((r / "depth").iterdir())[2]),
     "open", "listed in rgb.txt/depth.txt"),
    ("tum-gt-format", TUM,
     lambda r: _write(r / "groundtruth.txt", " ".join(["1"] * 16) + "\n"), "open",
     "expected TUM lines"),
    ("tum-corrupt-depth", TUM, lambda r: _write(sorted((r / "depth").iterdir())[1], CORRUPT),
     "read", "not a readable image"),
    ("scannet-no-color", SCANNET, lambda r: _unlink_dir(r / "color"), "open", "missing folder"),
    ("scannet-count", SCANNET, lambda r: _unpair(r / "depth" / "3.png", r / "color"), "open",
     "do not pair up"),
    ("scannet-no-intrinsics", SCANNET, lambda r: _unlink_dir(r / "intrinsic"), "open",
     "intrinsic_color.txt"),
    ("scannet-non-rigid", SCANNET, lambda r: _scaled_pose(r / "pose" / "1.txt"), "open",
     "not rigid"),
    ("scannet-pose-garbage", SCANNET, lambda r: _write(r / "pose" / "2.txt", "a b c\n"),
     "open", "not a 4x4 matrix"),
    ("scannet-missing-label", SCANNET, lambda r: _unlink(r / "label-filt" / "0.png"), "open",
     "missing label image"),
    ("replica-count", REPLICA, lambda r: _unpair(r / "results" / "depth000002.png", r /
     "results" / "frame000002.jpg"), "open", "has no depth image"),
    ("replica-short-traj", REPLICA, lambda r: _traj_rows(r, 2), "open", "2 poses for 3 frames"),
    ("replica-non-rigid", REPLICA, lambda r: _traj_scale(r), "open", "line 2"),
    ("replica-missing-label", REPLICA,
     lambda r: _unlink(r / "semantic_class" / "semantic_class_1.png"), "open",
     "missing label image"),
    ("7scenes-missing-depth", SEVENSCENES, lambda r: _unlink(r / "frame-000001.depth.png"),
     "open", "missing depth image"),
    ("7scenes-corrupt-depth", SEVENSCENES,
     lambda r: _write(r / "frame-000002.depth.png", CORRUPT), "read", "not a readable image"),
    ("7scenes-pose-garbage", SEVENSCENES,
     lambda r: _write(r / "frame-000001.pose.txt", "x\n"), "read", "not a 4x4 matrix"),
]
# fmt: on


def _unpair(path: Path, partner: Path) -> str:
    """Deletes path; the message must then name its partner (the file left without one)."""
    path.unlink()
    if partner.is_dir():
        partner = next(p for p in partner.iterdir() if p.stem == path.stem)
    return str(partner)


def _unlink_dir(path: Path) -> str:
    for p in path.iterdir():
        p.unlink()
    path.rmdir()
    return str(path)


def _empty_dir(path: Path) -> str:
    for p in path.iterdir():
        p.unlink()
    return str(path)


def _pose_count(root: Path) -> str:
    """A 4x4-per-line file with one pose too few."""
    lines = [" ".join(["1", "0", "0", "0", "0", "1", "0", "0", "0", "0", "1", "0"] + ["0"] * 3
                      + ["1"]) for _ in range(3)]  # fmt: skip
    return _write(root / "poses.txt", "\n".join(lines) + "\n")


def _few_classes(root: Path) -> str:
    _write(root / "labels.yaml", yaml.safe_dump({"classes": ["a", "b", "c"]}))
    return "frame 000000 labels"


def _traj_rows(root: Path, n: int) -> str:
    rows = (root / "traj.txt").read_text().splitlines()[:n]
    return _write(root / "traj.txt", "\n".join(rows) + "\n")


def _traj_scale(root: Path) -> str:
    rows = np.loadtxt(root / "traj.txt")
    rows[1, 0] *= 2.0
    np.savetxt(root / "traj.txt", rows)
    return str(root / "traj.txt")


BAD_INPUT_CASES = len(CASES)


@pytest.mark.parametrize("case", CASES, ids=[c[0] for c in CASES])
def test_bad_input_names_the_file(tmp_path, case):
    _, fmt, breaks, when, words = case
    root = tmp_path / "seq"
    WRITERS[fmt](root)
    named = breaks(root)
    data = DataConfig(dataset=fmt, root=str(root))
    if when == "open":
        with pytest.raises(ValueError) as err:
            open_sequence(data)
    else:
        seq = open_sequence(data)  # opening succeeds: the problem is in one frame's content
        with pytest.raises(FrameError) as err:
            for i in range(len(seq)):
                seq[i]
    message = str(err.value)
    assert named in message, message
    assert words in message, message
    assert "\n" not in message


def test_frame_problems_can_be_skipped_where_open_time_ones_stop(tmp_path):
    """The open-time cases that are about one frame tell the user about skip_bad_frames."""
    root = tmp_path / "seq"
    writers.write_folder(root)
    (root / "labels" / "000001.png").unlink()
    with pytest.raises(ValueError, match="data.skip_bad_frames=true skips such frames"):
        open_sequence(DataConfig(dataset="folder", root=str(root)))


@pytest.mark.parametrize(
    "key, value, words",
    [
        ("crop", -1, "data.crop must be >= 0"),
        ("time_tolerance", 0.0, "data.time_tolerance must be > 0"),
        ("label_remap", ((1, 2), (1, 3)), "each raw id once"),
        ("pose_lookup", "closest", "'interpolate', 'nearest'"),
        ("pairing", "stem", "'auto', 'name', 'timestamp'"),
    ],
)
def test_bad_data_keys(key, value, words):
    with pytest.raises(ConfigError, match=words.replace("(", r"\(")):
        DataConfig(**{key: value})


def test_missing_root_and_oversized_crop(tmp_path):
    with pytest.raises(ValueError, match="data.root is not set"):
        open_sequence(DataConfig(dataset="folder"))
    with pytest.raises(ValueError, match=f"data.root={tmp_path / 'nowhere'}: no such folder"):
        open_sequence(DataConfig(dataset="tum", root=str(tmp_path / "nowhere")))
    writers.write_folder(tmp_path / "seq")
    with pytest.raises(ValueError, match="data.crop=12 leaves nothing"):
        open_sequence(DataConfig(dataset="folder", root=str(tmp_path / "seq"), crop=12))


def test_remap_target_outside_the_classes(tmp_path):
    writers.write_folder(tmp_path / "seq")  # its labels.yaml has the demo's 12 classes
    with pytest.raises(ValueError, match=r"label remap targets \[12\] are not among the 12"):
        open_sequence(DataConfig(dataset="folder", root=str(tmp_path / "seq"),
                                 label_map=str(_remap_file(tmp_path))))  # fmt: skip


def _remap_file(tmp_path: Path) -> Path:
    path = tmp_path / "map.yaml"
    path.write_text(yaml.safe_dump({"classes": [f"c{k}" for k in range(12)], "remap": {3: 12}}))
    return path


def test_camera_key_only_where_it_is_read(tmp_path):
    writers.write_replica(tmp_path / "seq")
    with pytest.raises(ValueError, match="data.camera is read by the tum and folder formats"):
        open_sequence(DataConfig(dataset="replica", root=str(tmp_path / "seq"),
                                 camera=str(tmp_path / "camera.yaml")))  # fmt: skip


def test_pseudo_label_problems(tmp_path):
    writers.write_folder(tmp_path / "seq")
    with pytest.raises(ValueError, match="data.label_dir=.*no such folder"):
        open_sequence(DataConfig(dataset="folder", root=str(tmp_path / "seq"),
                                 label_dir=str(tmp_path / "none")))  # fmt: skip
    (tmp_path / "pseudo").mkdir()
    with pytest.raises(ValueError, match="000000.png: missing pseudo-label image"):
        open_sequence(DataConfig(dataset="folder", root=str(tmp_path / "seq"),
                                 label_dir=str(tmp_path / "pseudo")))  # fmt: skip
    with pytest.raises(ValueError, match="data.label_map=.*file not found"):
        open_sequence(DataConfig(dataset="folder", root=str(tmp_path / "seq"),
                                 label_map=str(tmp_path / "none.yaml")))  # fmt: skip


def test_timestamp_pairing_needs_numeric_names(tmp_path):
    writers.write_folder(tmp_path / "seq")
    (tmp_path / "seq" / "rgb" / "000000.png").rename(tmp_path / "seq" / "rgb" / "first.png")
    with pytest.raises(ValueError, match="numeric file stems"):
        open_sequence(DataConfig(dataset="folder", root=str(tmp_path / "seq"),
                                 pairing="timestamp"))  # fmt: skip
