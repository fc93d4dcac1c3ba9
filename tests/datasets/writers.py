"""Writes small RGB-D sequences in each supported format, from the demo scene, for the tests.

Every writer returns the DemoScene it rendered so that tests can compare what a loader reads
with the truth: colour (to JPEG/PNG precision), depth (to the format's depth unit), poses and
labels.
"""

from __future__ import annotations

import json
from pathlib import Path

import cv2
import numpy as np
import yaml

from gs3lam.datasets.demo import DemoScene
from gs3lam.io.tum import rotmat_to_quat_xyzw

W, H = 32, 24  # tiny frames keep every test fast


def scene(n: int = 4, width: int = W, height: int = H) -> DemoScene:
    return DemoScene(num_frames=n, width=width, height=height, supersample=1, step_deg=3.0)


def write_rgb(path: Path, rgb: np.ndarray) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    cv2.imwrite(str(path), (np.clip(rgb, 0, 1) * 255 + 0.5).astype(np.uint8)[:, :, ::-1])


def write_depth(path: Path, depth: np.ndarray, scale: float) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    cv2.imwrite(str(path), np.round(depth * scale).astype(np.uint16))


def write_labels(path: Path, labels: np.ndarray) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    cv2.imwrite(str(path), labels.astype(np.uint8))


def tum_line(t: float, T: np.ndarray) -> str:
    q = rotmat_to_quat_xyzw(T[:3, :3])
    return f"{t:.6f} " + " ".join(f"{v:.9f}" for v in (*T[:3, 3], *q))


def camera_yaml(seq, depth_scale: float | None = 1000.0, **extra) -> dict:
    K = seq.K
    cam = {"fx": float(K[0, 0]), "fy": float(K[1, 1]), "cx": float(K[0, 2]),
           "cy": float(K[1, 2]), "width": seq.width, "height": seq.height}  # fmt: skip
    if depth_scale is not None:
        cam["depth_scale"] = depth_scale
    cam.update(extra)
    return cam


def write_folder(
    root: Path,
    n: int = 4,
    poses: str | None = "tum",  # "tum", "4x4" (16 per line), "rows" (4 lines of 4), None
    labels: bool = True,
    stems: str = "name",  # "name": 000000.png; "timestamp": seconds, depth 5 ms later
    label_map: bool = True,
) -> DemoScene:
    seq = scene(n)
    root.mkdir(parents=True, exist_ok=True)
    (root / "camera.yaml").write_text(yaml.safe_dump(camera_yaml(seq)))
    pose_lines = []
    for i in range(n):
        f = seq[i]
        t = 100.0 + i / 30
        rgb_stem = f"{i:06d}" if stems == "name" else f"{t:.6f}"
        depth_stem = f"{i:06d}" if stems == "name" else f"{t + 0.005:.6f}"
        write_rgb(root / "rgb" / f"{rgb_stem}.png", f.rgb)
        write_depth(root / "depth" / f"{depth_stem}.png", f.depth, 1000.0)
        if labels:
            write_labels(root / "labels" / f"{rgb_stem}.png", f.labels)
        T = f.pose_c2w
        if poses == "tum":
            pose_lines.append(tum_line(t, T))
        elif poses == "4x4":
            pose_lines.append(" ".join(f"{v:.12g}" for v in T.ravel()))
        elif poses == "rows":
            pose_lines += [" ".join(f"{v:.12g}" for v in row) for row in T]
    if poses is not None:
        (root / "poses.txt").write_text("\n".join(pose_lines) + "\n")
    if labels and label_map:
        classes = [{"name": name, "color": seq.class_colors[k].tolist()}
                   for k, name in enumerate(seq.class_names)]  # fmt: skip
        (root / "labels.yaml").write_text(yaml.safe_dump({"ignore_index": 0, "classes": classes}))
    return seq


def write_tum(root: Path, n: int = 4, gt: bool = True, gt_rate: float = 100.0) -> DemoScene:
    """Colour at 30 Hz, depth 4 ms after each, mocap poses at gt_rate sampled from the demo
    trajectory (the demo's timestamp of frame i is i / 30, so frame times are exact samples
    only where they coincide)."""
    seq = scene(n)
    root.mkdir(parents=True, exist_ok=True)
    rgb_lines, depth_lines = ["# colour images"], ["# depth images"]
    for i in range(n):
        f = seq[i]
        t = 1000.0 + i / 30
        write_rgb(root / "rgb" / f"{t:.6f}.png", f.rgb)
        write_depth(root / "depth" / f"{t + 0.004:.6f}.png", f.depth, 5000.0)
        rgb_lines.append(f"{t:.6f} rgb/{t:.6f}.png")
        depth_lines.append(f"{t + 0.004:.6f} depth/{t + 0.004:.6f}.png")
    (root / "rgb.txt").write_text("\n".join(rgb_lines) + "\n")
    (root / "depth.txt").write_text("\n".join(depth_lines) + "\n")
    if gt:
        lines = ["# timestamp tx ty tz qx qy qz qw"]
        for i in range(n):  # the frame times themselves, so interpolation is exact there
            lines.append(tum_line(1000.0 + i / 30, seq[i].pose_c2w))
        (root / "groundtruth.txt").write_text("\n".join(lines) + "\n")
    cam = camera_yaml(seq, 5000.0)
    (root / "camera.yaml").write_text(yaml.safe_dump(cam))
    return seq


def write_scannet(root: Path, n: int = 4, color_scale: int = 2, tsv: bool = True) -> DemoScene:
    """Depth at W x H, colour and labels at color_scale times that (as ScanNet's 1296x968 vs
    640x480), rendered at the colour size and downsampled for depth."""
    big = scene(n, W * color_scale, H * color_scale)
    small = scene(n)
    root.mkdir(parents=True, exist_ok=True)
    for i in range(n):
        fb, fs = big[i], small[i]
        write_rgb(root / "color" / f"{i}.jpg", fb.rgb)
        write_depth(root / "depth" / f"{i}.png", fs.depth, 1000.0)
        (root / "pose").mkdir(exist_ok=True)
        np.savetxt(root / "pose" / f"{i}.txt", fs.pose_c2w)
        lab = root / "label-filt" / f"{i}.png"
        lab.parent.mkdir(exist_ok=True)
        cv2.imwrite(str(lab), (fb.labels + 100).astype(np.uint16))  # raw ids 100..
    (root / "intrinsic").mkdir(exist_ok=True)
    for name, seq in (("intrinsic_color.txt", big), ("intrinsic_depth.txt", small)):
        K4 = np.eye(4)
        K4[:3, :3] = seq.K
        np.savetxt(root / "intrinsic" / name, K4)
    if tsv:
        rows = ["id\traw_category\tcategory\tcount\tnyu40id\teigen13id\tnyu40class"]
        for k, name in enumerate(small.class_names):
            if k > 0:
                rows.append(f"{100 + k}\t{name}\t{name}\t1\t{k}\t0\t{name}")
        (root / "scannetv2-labels.combined.tsv").write_text("\n".join(rows) + "\n")
    return small


def write_replica(root: Path, n: int = 3, labels: bool = True) -> DemoScene:
    seq = scene(n)
    (root / "results").mkdir(parents=True, exist_ok=True)
    for i in range(n):
        f = seq[i]
        write_rgb(root / "results" / f"frame{i:06d}.jpg", f.rgb)
        write_depth(root / "results" / f"depth{i:06d}.png", f.depth, 6553.5)
        if labels:
            write_labels(root / "semantic_class" / f"semantic_class_{i}.png", f.labels)
    np.savetxt(root / "traj.txt", np.stack([seq[i].pose_c2w.ravel() for i in range(n)]))
    cam = {"w": W, "h": H, "fx": seq.K[0, 0], "fy": seq.K[1, 1], "cx": seq.K[0, 2],
           "cy": seq.K[1, 2], "scale": 6553.5}  # fmt: skip
    (root / "cam_params.json").write_text(json.dumps({"camera": cam}))
    return seq


def write_7scenes(root: Path, n: int = 3) -> DemoScene:
    seq = scene(n)
    root.mkdir(parents=True, exist_ok=True)
    for i in range(n):
        f = seq[i]
        write_rgb(root / f"frame-{i:06d}.color.png", f.rgb)
        write_depth(root / f"frame-{i:06d}.depth.png", f.depth, 1000.0)
        np.savetxt(root / f"frame-{i:06d}.pose.txt", f.pose_c2w)
    np.savetxt(root / "camera-intrinsics.txt", seq.K)
    return seq
