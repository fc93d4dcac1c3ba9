"""gs3lam-view: look at a run folder in a web browser (needs the viewer extra: viser).

gs3lam-view outputs/demo                   # then open http://localhost:8080
gs3lam-view outputs/demo --host 0.0.0.0 --port 8081

Shows the Gaussian map (colour or semantic classes), the estimated trajectory with camera
frustums and, when the run has one, the ground truth aligned onto it. Ctrl-C stops it.
"""

from __future__ import annotations

import argparse
import importlib.util
import sys
import time


def parse_args(argv: list[str] | None) -> argparse.Namespace:
    p = argparse.ArgumentParser(prog="gs3lam-view", description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)  # fmt: skip
    p.add_argument("run_dir", metavar="RUN_DIR", help="output folder of gs3lam-run")
    p.add_argument("--host", default="127.0.0.1", help="address to listen on (default local)")
    p.add_argument("--port", type=int, default=8080)
    return p.parse_args(argv)


def main(argv: list[str] | None = None) -> int:
    args = parse_args(argv)
    if importlib.util.find_spec("viser") is None:
        print("gs3lam-view: error: the viewer needs viser: pip install 'gs3lam[viewer]'",
              file=sys.stderr)  # fmt: skip
        return 2
    from gs3lam.eval.viewer import serve

    try:
        server = serve(args.run_dir, args.host, args.port)
    except (ValueError, FileNotFoundError, OSError) as exc:
        print(f"gs3lam-view: error: {exc}", file=sys.stderr)
        return 2
    # viser moves to the next free port when the asked one is taken: print the real one.
    url = f"http://{server.get_host()}:{server.get_port()}"
    print(f"gs3lam-view: serving {args.run_dir} at {url} (Ctrl-C stops)")
    try:
        while True:
            time.sleep(1.0)
    except KeyboardInterrupt:
        server.stop()
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
