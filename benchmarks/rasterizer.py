"""Time gs3lam.rasterize (and the peers, when installed) on the box-room scene.

A thin caller of `gs3lam-bench raster` (gs3lam/cli/bench.py; the logic is in gs3lam/bench/),
kept so that the old command line still works:

    python benchmarks/rasterizer.py --device cuda --n 100000 300000 1000000 --res 640x480
    python benchmarks/rasterizer.py --n 500 --res 64x48 --peers reference

Needs gs3lam installed (pip install .). `--help` lists every option.
"""

from __future__ import annotations

import sys

from gs3lam.cli.bench import main

if __name__ == "__main__":
    sys.exit(main(["raster", *sys.argv[1:]]))
