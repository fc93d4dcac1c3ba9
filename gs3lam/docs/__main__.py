"""python -m gs3lam.docs [--check] [--root DIR]: regenerate (or compare) the reference pages."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from gs3lam.docs import render_api_reference, render_config_reference


def pages(root: Path) -> dict[Path, str]:
    return {
        root / "docs" / "api.md": render_api_reference(root),
        root / "docs" / "config.md": render_config_reference(),
    }


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m gs3lam.docs", description=__doc__)
    p.add_argument("--root", type=Path, default=Path.cwd(), help="the gs3lam checkout")
    p.add_argument("--check", action="store_true", help="only report stale pages (exit 1)")
    args = p.parse_args(argv)
    stale = []
    for path, text in pages(args.root).items():
        if path.is_file() and path.read_text() == text:
            continue
        stale.append(path)
        if not args.check:
            path.parent.mkdir(parents=True, exist_ok=True)
            path.write_text(text)
            print(f"wrote {path}")
    if args.check and stale:
        names = ", ".join(str(s) for s in stale)
        print(f"out of date: {names}; run `python -m gs3lam.docs`", file=sys.stderr)
        return 1
    return 0


if __name__ == "__main__":
    sys.exit(main())
