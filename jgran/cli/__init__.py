"""The `jgran` command line: one subcommand per module of this package."""

from __future__ import annotations

import argparse
import importlib
import sys

SUBCOMMANDS = ("run", "sweep", "stability", "fit", "reproduce")


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="jgran", description="Model B (traffic equations) of a vibrated granular bed, in JAX.")
    sub = parser.add_subparsers(dest="command", required=True)
    for name in SUBCOMMANDS:
        try:
            module = importlib.import_module(f".{name}", __name__)
        except ModuleNotFoundError as e:
            if e.name != f"{__name__}.{name}":
                raise
            continue  # a subcommand not built in this checkout
        p = module.add_parser(sub)
        if p is not None:
            p.set_defaults(_parser=p, _main=module.main)
    return parser


def main(argv=None) -> int:
    from .common import parse_with_config

    parser = build_parser()
    args = parse_with_config(parser, argv)
    try:
        return int(args._main(args) or 0)
    except (ValueError, RuntimeError, OSError) as e:
        print(f"jgran {args.command}: error: {e}", file=sys.stderr)
        return 2 if isinstance(e, ValueError) else 1


if __name__ == "__main__":
    sys.exit(main())
