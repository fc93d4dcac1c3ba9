"""Time gs3lam.rasterize (and optionally the pure-PyTorch reference) on the box-room scene.

Example:
    python benchmarks/rasterizer.py --device cuda --n 100000 300000 1000000 --res 640x480
    python benchmarks/rasterizer.py --n 500 --res 64x48 --reference

Needs gs3lam installed (pip install .); it is imported only after the arguments are parsed,
so --help works without the native module.
"""

import argparse
import datetime
import gc
import json
import logging
import os
import sys
from collections.abc import Sequence
from typing import Any, Optional

# The dense reference holds several [N, H, W] tensors (and autograd keeps more for the
# backward pass); at 25M elements each is 100 MB in float32, a few GB in all.
DEFAULT_REFERENCE_MAX_ELEMENTS = 25_000_000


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


def positive_int(text: str) -> int:
    value = int(text)
    if value < 1:
        raise argparse.ArgumentTypeError(f"must be >= 1, got {value}")
    return value


def non_negative_int(text: str) -> int:
    value = int(text)
    if value < 0:
        raise argparse.ArgumentTypeError(f"must be >= 0, got {value}")
    return value


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        description=(
            "Time gs3lam.rasterize forward and forward+backward on the procedural box-room "
            "scene, for every combination of --n and --res. Forward runs under no_grad; "
            "forward+backward uses loss = sum of mean |output| over colour, features, depth "
            "and alpha, with gradients to means, quats, scales, opacities, colors, features "
            "and viewmat. Times are per call (device synchronised around each), in ms."
        ),
    )
    parser.add_argument(
        "--n",
        type=non_negative_int,
        nargs="+",
        default=[100_000, 300_000],
        help="Gaussian counts (default: 100000 300000)",
    )
    parser.add_argument(
        "--res",
        type=parse_resolution,
        nargs="+",
        default=[(320, 240)],
        metavar="WxH",
        help="image resolutions as WIDTHxHEIGHT, e.g. 320x240 640x480 (default: 320x240)",
    )
    parser.add_argument(
        "--features",
        type=non_negative_int,
        default=16,
        help="feature channels C (default: %(default)s)",
    )
    parser.add_argument(
        "--isotropic", action="store_true", help="isotropic scales [N,1] instead of [N,3]"
    )
    parser.add_argument(
        "--dtype",
        choices=("float32", "float64"),
        default="float32",
        help="scene precision (default: %(default)s)",
    )
    parser.add_argument(
        "--device",
        choices=("cpu", "cuda"),
        default="cpu",
        help="where to build the scene and render (default: %(default)s)",
    )
    parser.add_argument(
        "--warmup",
        type=non_negative_int,
        default=3,
        help="untimed calls before timing (default: %(default)s)",
    )
    parser.add_argument(
        "--iters", type=positive_int, default=10, help="timed calls (default: %(default)s)"
    )
    parser.add_argument("--seed", type=int, default=0, help="scene seed (default: %(default)s)")
    parser.add_argument(
        "--reference",
        action="store_true",
        help="also time the dense pure-PyTorch reference (gs3lam.rasterizer.reference); "
        "skipped where N*W*H exceeds --reference-max-elements",
    )
    parser.add_argument(
        "--reference-max-elements",
        type=positive_int,
        default=DEFAULT_REFERENCE_MAX_ELEMENTS,
        help="largest N*W*H the reference is run at; it holds several [N,H,W] tensors "
        "(default: %(default)s)",
    )
    parser.add_argument(
        "--json",
        default="bench_results/rasterizer.json",
        help="where to write the results (default: %(default)s)",
    )
    parser.add_argument("-v", "--verbose", action="store_true", help="debug logging")
    return parser


def main(argv: Optional[Sequence[str]] = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    logging.basicConfig(
        level=logging.DEBUG if args.verbose else logging.INFO,
        format="%(levelname)s %(name)s: %(message)s",
    )

    import torch

    if args.device == "cuda" and not torch.cuda.is_available():
        parser.error("--device cuda: torch sees no CUDA device")
    try:
        import gs3lam
        from gs3lam.bench.boxroom import make_boxroom
        from gs3lam.bench.timing import environment_info, time_rasterize
    except ImportError as exc:
        print(
            f"error: cannot import gs3lam ({exc}); install it first: pip install .", file=sys.stderr
        )
        return 2

    backends: list[tuple[str, Any]] = [("gs3lam", gs3lam.rasterize)]
    if args.reference:
        from gs3lam.rasterizer.reference import rasterize_reference

        backends.append(("reference", rasterize_reference))

    device = torch.device(args.device)
    dtype = getattr(torch, args.dtype)
    environment = environment_info(device)
    environment["gs3lam_version"] = getattr(gs3lam, "__version__", None)
    print(
        f"torch {environment['torch_version']}, {environment['device_name']}, "
        f"{environment['torch_num_threads']} torch threads, {environment['cpu_count']} CPUs"
    )
    print(TABLE_HEADER)
    print("-" * len(TABLE_HEADER))

    results: list[dict[str, Any]] = []
    for width, height in args.res:
        for n in args.n:
            scene = make_boxroom(
                n,
                width,
                height,
                args.features,
                seed=args.seed,
                device=device,
                dtype=dtype,
                isotropic=args.isotropic,
            )
            for backend, rasterize_fn in backends:
                row: dict[str, Any] = {
                    "backend": backend,
                    "n": n,
                    "width": width,
                    "height": height,
                    "device": str(device),
                    "dtype": args.dtype,
                    "n_features": args.features,
                    "isotropic": args.isotropic,
                }
                elements = n * width * height
                if backend == "reference" and elements > args.reference_max_elements:
                    row["skipped"] = (
                        f"N*W*H = {elements:,} exceeds --reference-max-elements = "
                        f"{args.reference_max_elements:,} (the dense reference would not fit "
                        "in memory)"
                    )
                else:
                    try:
                        row.update(
                            time_rasterize(
                                scene, device, args.warmup, args.iters, rasterize_fn
                            ).as_dict()
                        )
                    except (torch.cuda.OutOfMemoryError, MemoryError) as exc:
                        row["error"] = f"out of memory: {exc}".splitlines()[0]
                print(format_row(row), flush=True)
                results.append(row)
                _release_memory(device)
            del scene
            _release_memory(device)

    report = {
        "benchmark": "rasterizer",
        "created_utc": datetime.datetime.now(datetime.timezone.utc).isoformat(timespec="seconds"),
        "command": sys.argv if argv is None else ["benchmarks/rasterizer.py", *argv],
        "environment": environment,
        "settings": {
            "warmup": args.warmup,
            "iters": args.iters,
            "seed": args.seed,
            "reference_max_elements": args.reference_max_elements,
            "loss": "sum over color, features, depth, alpha of output.abs().mean()",
            "timing": "per call, device synchronised before and after; CUDA events on CUDA",
        },
        "results": results,
    }
    json_dir = os.path.dirname(args.json)
    if json_dir:
        os.makedirs(json_dir, exist_ok=True)
    with open(args.json, "w", encoding="utf-8") as out:
        json.dump(report, out, indent=2)
        out.write("\n")
    print(f"wrote {args.json}")
    return 0


TABLE_HEADER = (
    f"{'backend':<10} {'N':>9} {'res':>10} {'device':>6} "
    f"{'fwd ms':>9} {'fwd p10-p90':>17} {'fwd+bwd ms':>10} {'fwd+bwd p10-p90':>17} {'peak MiB':>9}"
)


def format_row(row: dict[str, Any]) -> str:
    resolution = f"{row['width']}x{row['height']}"
    head = f"{row['backend']:<10} {row['n']:>9,} {resolution:>10} {row['device']:>6} "
    if "skipped" in row:
        return head + "skipped: " + row["skipped"]
    if "error" in row:
        return head + row["error"]
    forward, both = row["forward"], row["forward_backward"]
    peak = row["peak_memory_forward_backward_bytes"]
    peak_text = "-" if peak is None else f"{peak / 2**20:.0f}"
    return head + (
        f"{forward['median_ms']:>9.2f} {_spread(forward):>17} "
        f"{both['median_ms']:>10.2f} {_spread(both):>17} {peak_text:>9}"
    )


def _spread(stats: dict[str, float]) -> str:
    return f"{stats['p10_ms']:.2f}-{stats['p90_ms']:.2f}"


def _release_memory(device: Any) -> None:
    gc.collect()
    if device.type == "cuda":
        import torch

        torch.cuda.empty_cache()


if __name__ == "__main__":
    sys.exit(main())
