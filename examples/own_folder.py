"""From a folder of RGB and depth images to a semantic Gaussian map, with gs3lam-run.

The generic folder format (configs/folder.yaml, data.dataset=folder)::

    FOLDER/camera.yaml     fx, fy, cx, cy, width, height, depth_scale (raw units per metre)
    FOLDER/rgb/*.png       colour images (.jpg works too)
    FOLDER/depth/*.png     16-bit depth, named like the colour images; 0 = no depth
    FOLDER/poses.txt       optional ground truth, camera-to-world: 4x4 (16 numbers a line)
                           or TUM lines 't tx ty tz qx qy qz qw'
    FOLDER/labels/*.png    optional class ids per pixel, named like the colour images,
    FOLDER/labels.yaml     with their class names, colours and ignore_index

Run on your own folder (any extra arguments are config overrides)::

    python examples/own_folder.py /data/my_scan --output runs/my_scan

No camera folder at hand? Write one from gs3lam's embedded demo scene first, then map it
(tiny and quick: a few frames at 64x48 with short optimisations)::

    python examples/own_folder.py runs/demo_folder --make-example 8 --width 64 --height 48 \\
        --output runs/demo_folder_map tracking.iterations=10 mapping.iterations=10 \\
        mapping.first_frame_iterations=50

It is the same as ``gs3lam-run --config folder data.root=FOLDER --output DIR [overrides]``.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np
import yaml


def write_example_folder(root: Path, frames: int, width: int, height: int) -> None:
    """Writes the demo scene in the folder format: what a depth camera's recording looks like."""
    import cv2

    from gs3lam.datasets.demo import DemoScene

    scene = DemoScene(num_frames=frames, width=width, height=height)
    depth_scale = 1000.0  # millimetres, like most depth cameras
    K = scene.K
    camera = {"fx": float(K[0, 0]), "fy": float(K[1, 1]), "cx": float(K[0, 2]),
              "cy": float(K[1, 2]), "width": width, "height": height,
              "depth_scale": depth_scale}  # fmt: skip
    for sub in ("rgb", "depth", "labels"):
        (root / sub).mkdir(parents=True, exist_ok=True)
    (root / "camera.yaml").write_text(yaml.safe_dump(camera, sort_keys=False))
    poses = []
    for i in range(len(scene)):
        f = scene[i]
        name = f"{i:06d}.png"
        bgr = (np.clip(f.rgb, 0, 1) * 255 + 0.5).astype(np.uint8)[:, :, ::-1]
        ok = cv2.imwrite(str(root / "rgb" / name), bgr)
        ok &= cv2.imwrite(str(root / "depth" / name), np.round(f.depth * depth_scale).astype(
            np.uint16))  # fmt: skip
        ok &= cv2.imwrite(str(root / "labels" / name), f.labels.astype(np.uint8))
        if not ok:
            raise OSError(f"could not write the images of frame {i} under {root}")
        poses.append(" ".join(f"{v:.9f}" for v in f.pose_c2w.reshape(-1)))
    (root / "poses.txt").write_text("\n".join(poses) + "\n")
    classes = [{"name": n, "color": [int(c) for c in rgb]}
               for n, rgb in zip(scene.class_names, scene.class_colors)]  # fmt: skip
    labels = {"ignore_index": scene.ignore_index, "classes": classes}
    (root / "labels.yaml").write_text(
        yaml.safe_dump(labels, sort_keys=False, default_flow_style=None)
    )
    print(f"wrote {len(scene)} frames of {width}x{height} to {root}")


def describe_folder(root: Path) -> None:
    """A first look at the folder, with clear messages for the usual mistakes."""
    camera = root / "camera.yaml"
    if not camera.is_file():
        raise SystemExit(f"own_folder: {camera} is missing (fx fy cx cy width height "
                         "depth_scale)")  # fmt: skip
    for sub in ("rgb", "depth"):
        if not (root / sub).is_dir():
            raise SystemExit(f"own_folder: {root / sub}/ is missing")
    n_rgb = len([p for p in (root / "rgb").iterdir() if p.suffix.lower() in (".png", ".jpg")])
    n_depth = len(list((root / "depth").glob("*.png")))
    extras = [name for name in ("poses.txt", "labels") if (root / name).exists()]
    print(f"{root}: {n_rgb} colour and {n_depth} depth images; "
          f"{', '.join(extras) or 'no poses.txt or labels/'}")  # fmt: skip


def parse_args(argv: list[str] | None) -> argparse.Namespace:
    p = argparse.ArgumentParser(description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)  # fmt: skip
    p.add_argument("folder", type=Path, help="the RGB-D folder (camera.yaml, rgb/, depth/)")
    p.add_argument("overrides", nargs="*", help="config overrides key.sub=value")
    p.add_argument("--output", type=Path, help="run folder (default: outputs/<folder name>)")
    p.add_argument("--make-example", type=int, metavar="FRAMES", default=0,
                   help="first write FRAMES demo-scene frames into the folder")  # fmt: skip
    p.add_argument("--width", type=int, default=160, help="with --make-example")
    p.add_argument("--height", type=int, default=120, help="with --make-example")
    p.add_argument("--device", default="auto", choices=["auto", "cpu", "cuda"])
    return p.parse_intermixed_args(argv)  # overrides may follow the options


def main(argv: list[str] | None = None) -> int:
    args = parse_args(argv)
    if args.make_example:
        write_example_folder(args.folder, args.make_example, args.width, args.height)
    describe_folder(args.folder)
    from gs3lam.cli.run import main as gs3lam_run

    output = args.output or Path("outputs") / args.folder.resolve().name
    # gs3lam-run takes the overrides as one run of positional arguments: keep them last.
    code = gs3lam_run(["--config", "folder", "--output", str(output), "--device", args.device,
                       "--no-progress", f"data.root={args.folder}", *args.overrides])  # fmt: skip
    if code != 0:
        return code
    print(f"results in {output}:")
    for path in sorted(output.iterdir()):
        print(f"  {path.name}")
    metrics_path = output / "metrics.json"
    if metrics_path.is_file():
        m = json.loads(metrics_path.read_text())
        keys = ("ate_rmse_cm", "psnr_db", "depth_l1_cm", "miou_percent", "seconds_per_frame")
        print({k: m[k] for k in keys if k in m and isinstance(m[k], (int, float))})
    return 0


if __name__ == "__main__":
    sys.exit(main())
