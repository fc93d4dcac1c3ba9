"""gs3lam: one command in front of the tools.

gs3lam --version
gs3lam run --config demo          # the same as gs3lam-run --config demo
gs3lam <tool> --help
"""

from __future__ import annotations

import importlib
import sys

from gs3lam._version import __version__

# Subcommand -> module whose ``main(argv)`` runs it (imported only when used).
TOOLS = {
    "run": "gs3lam.cli.run",
    "eval": "gs3lam.cli.eval",
    "export": "gs3lam.cli.export",
    "view": "gs3lam.cli.view",
    "bench": "gs3lam.cli.bench",
    "doctor": "gs3lam.cli.doctor",
}


def usage() -> str:
    tools = ", ".join(sorted(TOOLS))
    return f"usage: gs3lam [--version] <tool> [args...]\ntools: {tools}"


def main(argv: list[str] | None = None) -> int:
    args = sys.argv[1:] if argv is None else list(argv)
    if not args or args[0] in ("-h", "--help"):
        print(__doc__.strip() + "\n\n" + usage())
        return 0
    if args[0] in ("-V", "--version"):
        print(f"gs3lam {__version__}")
        return 0
    tool = args[0]
    if tool not in TOOLS:
        print(f"gs3lam: unknown tool {tool!r}\n{usage()}", file=sys.stderr)
        return 2
    return importlib.import_module(TOOLS[tool]).main(args[1:])


if __name__ == "__main__":
    sys.exit(main())
