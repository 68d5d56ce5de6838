"""`python -m benchmarks SECTION [options]`: run one section (see `--list`)."""
from __future__ import annotations

import importlib
import sys

from benchmarks import SECTIONS

USAGE = "usage: python -m benchmarks SECTION [--quick] [options]   |   python -m benchmarks --list"


def main(argv=None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    if not argv or argv[0] in ("-h", "--help"):
        print(USAGE)
        print(__doc__ if not argv else "")
        _list()
        return 0 if argv else 2
    if argv[0] == "--list":
        _list()
        return 0
    name, rest = argv[0], argv[1:]
    if name not in SECTIONS:
        print(f"unknown section {name!r}; the sections: {', '.join(SECTIONS)}", file=sys.stderr)
        return 2
    module = importlib.import_module(f"benchmarks.{SECTIONS[name][0]}")
    return module.main(rest) or 0


def _list():
    width = max(map(len, SECTIONS))
    for name, (_, question) in SECTIONS.items():
        print(f"{name:<{width}}  {question}")


if __name__ == "__main__":
    sys.exit(main())
