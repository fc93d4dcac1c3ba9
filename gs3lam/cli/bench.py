"""gs3lam-bench: rendering and SLAM speed, side by side with the peers when installed.

gs3lam-bench raster                         # rasterizer vs SplaTAM's and gsplat, box room
gs3lam-bench raster --n 100000 --res 640x480 --device cpu
gs3lam-bench slam configs/replica_office0.yaml --frames 5    # per-iteration SLAM times
gs3lam-bench fps outputs/demo               # rendering FPS of a finished run's map

Each prints a table (with the device, driver, torch and build), writes JSON (--json) and a
bar chart PNG next to it (matplotlib; --no-chart to skip). The README's "Benchmarks" section
says what is timed and how.
"""

from __future__ import annotations

import argparse
import logging
import sys
from collections.abc import Sequence
from pathlib import Path

import torch

from gs3lam.bench import report
from gs3lam.bench.environment import describe, environment_info
from gs3lam.bench.image_check import DEFAULT_MEAN_TOLERANCE, DEFAULT_OUTLIER_FRACTION
from gs3lam.bench.peers import PEER_NAMES, peer_backend

DEFAULT_PEERS = ("gs3lam-nosync", "splatam", "gsplat")
# The dense reference holds several [N, H, W] tensors, a few GB in all at 25M elements.
DEFAULT_REFERENCE_MAX_ELEMENTS = 25_000_000
# Per device: Gaussian counts, resolutions, warm-up calls, timed calls.
RASTER_DEFAULTS = {
    "cuda": ([300_000, 1_000_000, 3_000_000], [(1200, 680)], 5, 20),
    "cpu": ([30_000, 100_000], [(320, 240)], 2, 5),
}


def parse_resolution(text: str) -> tuple[int, int]:
    """'640x480' -> (640, 480)."""
    try:
        width_text, height_text = text.lower().split("x")
        width, height = int(width_text), int(height_text)
    except ValueError:
        raise argparse.ArgumentTypeError(
            f"resolution must look like 640x480, got {text!r}"
        ) from None
    if width < 1 or height < 1:
        raise argparse.ArgumentTypeError(f"resolution must be positive, got {text!r}")
    return width, height


def _int_at_least(minimum: int):
    def parse(text: str) -> int:
        try:
            value = int(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"expected an integer, got {text!r}") from None
        if value < minimum:
            raise argparse.ArgumentTypeError(f"must be >= {minimum}, got {value}")
        return value

    return parse


def _positive_float(text: str) -> float:
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a number, got {text!r}") from None
    if not value > 0:
        raise argparse.ArgumentTypeError(f"must be > 0, got {text}")
    return value


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="gs3lam-bench",
        description=__doc__,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    sub = p.add_subparsers(dest="command", required=True, metavar="{raster,slam,fps}")

    def common(q: argparse.ArgumentParser, name: str) -> None:
        q.add_argument(
            "--device",
            choices=("auto", "cpu", "cuda"),
            default="auto",
            help="auto: CUDA when torch and gs3lam both have it (default)",
        )
        q.add_argument(
            "--json",
            type=Path,
            default=Path(f"bench_results/{name}.json"),
            help="JSON report (default: %(default)s)",
        )
        q.add_argument("--png", type=Path, help="bar chart (default: the JSON path with .png)")
        q.add_argument("--no-chart", action="store_true", help="do not draw the bar chart")
        q.add_argument("-v", "--verbose", action="store_true", help="debug logging")

    r = sub.add_parser(
        "raster",
        help="forward and forward+backward on the box-room scene",
        description=_raster_description(),
    )
    r.add_argument(
        "--n",
        type=_int_at_least(0),
        nargs="+",
        metavar="N",
        help="Gaussian counts (default: 300000 1000000 3000000 on CUDA, 30000 100000 on the CPU)",
    )
    r.add_argument(
        "--res",
        type=parse_resolution,
        nargs="+",
        metavar="WxH",
        help="resolutions (default: 1200x680 on CUDA, 320x240 on the CPU)",
    )
    r.add_argument(
        "--features",
        type=_int_at_least(0),
        default=16,
        help="feature channels per Gaussian (default: %(default)s)",
    )
    r.add_argument(
        "--scales",
        choices=("iso", "aniso"),
        default="iso",
        help="isotropic [N,1] scales as in GS3LAM's and SplaTAM's maps, or "
        "anisotropic [N,3] (default: %(default)s)",
    )
    r.add_argument(
        "--warmup",
        type=_int_at_least(0),
        help="untimed calls, the first of which measures peak memory (default: 5 CUDA, 2 CPU)",
    )
    r.add_argument("--iters", type=_int_at_least(1), help="timed calls (default: 20 CUDA, 5 CPU)")
    r.add_argument("--seed", type=int, default=0, help="scene seed (default: %(default)s)")
    r.add_argument(
        "--peers",
        nargs="*",
        choices=PEER_NAMES,
        default=list(DEFAULT_PEERS),
        help="peers to compare with when installed; 'reference' is gs3lam's dense "
        "pure-PyTorch renderer, 'gs3lam-nosync' gs3lam given the scene's intersection "
        "count (max_intersections: no host sync) (default: gs3lam-nosync splatam gsplat; "
        "--peers alone: none)",
    )
    r.add_argument(
        "--reference-max-elements",
        type=_int_at_least(1),
        default=DEFAULT_REFERENCE_MAX_ELEMENTS,
        help="largest N*W*H the reference runs at (default: %(default)s)",
    )
    r.add_argument(
        "--check-tolerance",
        type=_positive_float,
        default=DEFAULT_MEAN_TOLERANCE,
        help="largest mean |peer colour - ours| for a peer to be timed (default: %(default)s)",
    )
    r.add_argument(
        "--check-outliers",
        type=_positive_float,
        default=DEFAULT_OUTLIER_FRACTION,
        help="largest share of pixels off by > 0.1 (default: %(default)s)",
    )
    common(r, "raster")

    s = sub.add_parser("slam", help="per-iteration tracking/mapping and per-frame times")
    s.add_argument("config", metavar="RUN_CONFIG", help="YAML path or packaged config name")
    s.add_argument("overrides", nargs="*", help="config overrides key.sub=value")
    s.add_argument(
        "--frames",
        type=_int_at_least(1),
        default=5,
        help="frames to run from the start of the sequence (default: %(default)s)",
    )
    common(s, "slam")

    f = sub.add_parser("fps", help="rendering FPS of a finished run's map over its poses")
    f.add_argument("run_dir", metavar="RUN_DIR", type=Path, help="a gs3lam-run output folder")
    f.add_argument(
        "overrides",
        nargs="*",
        help="overrides of the run's config, e.g. data.root=... where it moved",
    )
    f.add_argument(
        "--passes",
        type=_int_at_least(1),
        default=3,
        help="renders of every pose; a frame's time is the median (default: 3)",
    )
    f.add_argument(
        "--warmup", type=_int_at_least(0), default=3, help="untimed renders (default: 3)"
    )
    f.add_argument("--max-frames", type=_int_at_least(1), help="only the first poses")
    common(f, "fps")
    return p


def _raster_description() -> str:
    return (
        "Times gs3lam.rasterize forward (no_grad, all outputs) and forward+backward (sum of "
        "mean |output| over every output, gradients to every Gaussian parameter and the pose) "
        "on the procedural box-room scene, for every --n and --res, and the same for each "
        "installed peer on the same Gaussians after checking that it draws the same image."
    )


def resolve_device(name: str) -> torch.device:
    from gs3lam.rasterizer._native import backends

    if name == "auto":
        use_cuda = torch.cuda.is_available() and "cuda" in backends()
        return torch.device("cuda" if use_cuda else "cpu")
    if name == "cuda" and not torch.cuda.is_available():
        raise ValueError("--device cuda: torch sees no CUDA device")
    return torch.device(name)


def main(argv: Sequence[str] | None = None) -> int:
    parser = build_parser()
    # Overrides may follow options (slam demo --frames 3 tracking.iterations=5), which
    # argparse's subcommand positionals do not take: collect them from what is left over.
    args, extra = parser.parse_known_args(argv)
    stray = [a for a in extra if a.startswith("-") or "=" not in a or args.command == "raster"]
    if stray:
        parser.error(f"unrecognized arguments: {' '.join(stray)}")
    if extra:
        args.overrides = [*args.overrides, *extra]
    logging.basicConfig(
        level=logging.DEBUG if args.verbose else logging.INFO,
        format="%(levelname)s %(name)s: %(message)s",
    )
    command = ["gs3lam-bench", *(sys.argv[1:] if argv is None else argv)]
    try:
        device = resolve_device(args.device)
        env = environment_info(device)
        for line in describe(env):
            print(line)
        result, settings, lines, chart = RUNNERS[args.command](args, device)
    except (ValueError, FileNotFoundError) as exc:
        print(f"gs3lam-bench: error: {exc}", file=sys.stderr)
        return 2
    for line in lines:
        print(line)
    report.write_json(args.json, report.make_report(args.command, command, env, settings, result))
    print(f"wrote {args.json}")
    if not args.no_chart:
        png = args.png or args.json.with_suffix(".png")
        problem = chart(png, result)
        print(problem if problem else f"wrote {png}")
    return 0


def run_raster(args: argparse.Namespace, device: torch.device):
    from gs3lam.bench.raster import RasterSettings, run_raster_benchmark

    sizes, resolutions, warmup, iters = RASTER_DEFAULTS[device.type]
    settings = RasterSettings(
        sizes=args.n or sizes,
        resolutions=args.res or resolutions,
        device=device,
        n_features=args.features,
        isotropic=args.scales == "iso",
        warmup=warmup if args.warmup is None else args.warmup,
        iters=iters if args.iters is None else args.iters,
        seed=args.seed,
        mean_tolerance=args.check_tolerance,
        outlier_tolerance=args.check_outliers,
        check_image_dir=args.json.parent,
    )
    peers = [peer_backend(name, args.reference_max_elements) for name in args.peers]
    print(report.RASTER_HEADER)
    print("-" * len(report.RASTER_HEADER))
    rows = run_raster_benchmark(
        settings, peers, on_row=lambda row: print(report.raster_row_text(row), flush=True)
    )
    described = {
        **settings.as_dict(),
        "peers": {b.name: b.description for b in peers},
        "timing": "per call, device synchronised around each; CUDA events on CUDA",
        "loss": "sum over every output of output.abs().mean(), then backward",
    }
    return rows, described, [report.RASTER_FOOTER], report.raster_chart


def run_slam(args: argparse.Namespace, device: torch.device):
    from gs3lam.bench.slam_timing import run_slam_benchmark
    from gs3lam.config import load_config

    overrides = list(args.overrides)
    if args.device != "auto":
        overrides.append(f"run.device={args.device}")
    cfg = load_config(args.config, overrides)
    if args.device == "auto":
        from gs3lam.slam.system import resolve_device as resolve_run_device

        device = resolve_run_device(cfg.run.device) if cfg.run.device != "auto" else device
    print(f"slam: {args.config}, first {args.frames} frames on {device}")
    result = run_slam_benchmark(cfg, device, args.frames, on_frame=_print_frame)
    settings = {
        "config": args.config,
        "overrides": overrides,
        "frames": args.frames,
        "device": str(device),
    }
    return result, settings, report.slam_lines(result), report.slam_chart


def _print_frame(record: dict) -> None:
    parts = [
        f"frame {record['index']}: {record['seconds']:.2f} s, {record['gaussians']:,} Gaussians"
    ]
    for stage in ("first_frame_mapping", "tracking", "mapping"):
        if f"{stage}_ms_median" in record:
            parts.append(f"{stage} {record[f'{stage}_ms_median']:.1f} ms/it")
    print(", ".join(parts), flush=True)


def run_fps(args: argparse.Namespace, device: torch.device):
    from gs3lam.bench.map_fps import load_run_map, time_map_fps

    run_map = load_run_map(args.run_dir, list(args.overrides), device)
    result = time_map_fps(run_map, device, args.passes, args.warmup, args.max_frames)
    settings = {
        "run_dir": str(args.run_dir),
        "overrides": list(args.overrides),
        "passes": args.passes,
        "warmup": args.warmup,
        "max_frames": args.max_frames,
        "device": str(device),
    }
    return result, settings, report.fps_lines(result), report.fps_chart


RUNNERS = {"raster": run_raster, "slam": run_slam, "fps": run_fps}


if __name__ == "__main__":
    sys.exit(main())
