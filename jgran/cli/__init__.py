"""The `jgran` command line: one subcommand per module of this package."""

from __future__ import annotations

import argparse
import importlib
import os
import sys

SUBCOMMANDS = ("run", "sweep", "stability", "fit", "reproduce", "movie", "continue_")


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


def _cpu_devices():
    """One JAX CPU device per core, so that batched commands split their members over the cores
    (`jgran.use_cpu_cores`; ~1.5x on 2 cores). JGRAN_CPU_DEVICES=N sets the count, 1 turns it off;
    an XLA_FLAGS device count is left alone, and so is a JAX that already runs (main called from Python)."""
    want = os.environ.get("JGRAN_CPU_DEVICES", "cores").strip().lower()
    if want in ("", "0", "1", "off") or "xla_force_host_platform_device_count" in os.environ.get("XLA_FLAGS", ""):
        return
    import jgran

    try:
        jgran.use_cpu_cores(None if want == "cores" else int(want))
    except RuntimeError:
        pass


def main(argv=None) -> int:
    from .common import parse_with_config

    parser = build_parser()
    args = parse_with_config(parser, argv)
    try:
        _cpu_devices()
        return int(args._main(args) or 0)
    except (ValueError, RuntimeError, OSError) as e:
        print(f"jgran {args.command}: error: {e}", file=sys.stderr)
        return 2 if isinstance(e, ValueError) else 1


if __name__ == "__main__":
    sys.exit(main())
