"""The `jgran` command line: one subcommand per module of this package."""

from __future__ import annotations

import argparse
import importlib
import os
import sys

SUBCOMMANDS = ("run", "sweep", "stability", "fit", "reproduce", "movie", "continue_", "dem")


def build_parser(only: str | None = None) -> argparse.ArgumentParser:  # a JgranParser
    """The parser of every subcommand, or of `only` (one of SUBCOMMANDS): `main` builds only the one
    asked for, as building another may import what it alone needs (stability: scipy.optimize, ~0.3 s)."""
    from .._version import __version__

    from .common import JgranParser

    parser = JgranParser(
        prog="jgran", description="Model B (traffic equations) of a vibrated granular bed, in JAX.",
        epilog="Compiled code is cached in ~/.cache/jgran/jax (or $XDG_CACHE_HOME/jgran/jax), so a second run of the "
               "same case starts faster: JGRAN_CACHE_DIR=PATH moves the cache, JGRAN_CACHE_DIR=off switches it off. "
               "JGRAN_TIMINGS=1 prints where a command's time went (import, compile, solve, write, draw) on stderr.")
    parser.add_argument("--version", action="version", version=f"jgran {__version__}")
    sub = parser.add_subparsers(dest="command", required=True)
    for name in SUBCOMMANDS if only not in SUBCOMMANDS else (only,):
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


CACHE_OFF = ("off", "0", "no", "none", "false")


def compilation_cache() -> str | None:
    """Switch on JAX's persistent compilation cache for this process; return its folder (None: off).

    Where: $JGRAN_CACHE_DIR, else $XDG_CACHE_HOME/jgran/jax, else ~/.cache/jgran/jax;
    JGRAN_CACHE_DIR=off leaves it off. It never stops a run: an unwritable folder is one line
    on stderr and the run compiles as usual. JAX keys each entry by the program, the JAX/XLA
    versions, the flags and the devices, so an entry from another version or machine is
    never used (a stale cache costs only disk); one that cannot be read is compiled again.
    A JAX that already runs (main called from Python) is left as it is.
    """
    want = os.environ.get("JGRAN_CACHE_DIR", "").strip()
    if want.lower() in CACHE_OFF:
        return None
    import jax

    if jax.config.jax_compilation_cache_dir:  # set by the caller: theirs
        return jax.config.jax_compilation_cache_dir
    base = os.environ.get("XDG_CACHE_HOME") or os.path.join(os.path.expanduser("~"), ".cache")
    path = os.path.abspath(want or os.path.join(base, "jgran", "jax"))
    try:
        os.makedirs(path, exist_ok=True)
        if not os.access(path, os.W_OK | os.X_OK):
            raise PermissionError(f"{path} is not writable")
    except OSError as e:
        print(f"jgran: note: no compilation cache ({e}); compiling as usual (JGRAN_CACHE_DIR=PATH moves it)",
              file=sys.stderr)
        return None
    jax.config.update("jax_compilation_cache_dir", path)
    jax.config.update("jax_persistent_cache_min_compile_time_secs", 0.0)  # many small compiles add up (~0.2 s each)
    jax.config.update("jax_persistent_cache_min_entry_size_bytes", 0)
    return path


class _PipeSafeStdout:
    """stdout that a reader who stops early (`jgran ... | head -1`) cannot break: after a broken pipe
    the rest of the output is dropped and the command goes on to write its files, instead of ending
    with "[Errno 32] Broken pipe" as an error."""

    def __init__(self, stream):
        self._stream = stream

    def _drop(self):
        devnull = open(os.devnull, "w")  # noqa: SIM115 - lives as long as the process's stdout
        try:  # also the file descriptor, so that the interpreter's last flush at exit finds no pipe
            os.dup2(devnull.fileno(), self._stream.fileno())
        except (OSError, ValueError, AttributeError):
            pass
        self._stream = devnull

    def write(self, text):
        try:
            return self._stream.write(text)
        except BrokenPipeError:
            self._drop()
            return len(text)

    def flush(self):
        try:
            self._stream.flush()
        except BrokenPipeError:
            self._drop()

    def __getattr__(self, name):
        return getattr(self._stream, name)


def main(argv=None) -> int:
    from . import timings

    timings.start()  # JGRAN_TIMINGS=1: a one-line breakdown of the wall time on stderr at the end
    stdout = sys.stdout
    sys.stdout = _PipeSafeStdout(stdout)
    try:
        from .common import parse_with_config

        words = sys.argv[1:] if argv is None else list(argv)
        parser = build_parser(only=words[0] if words else None)  # `jgran`, `jgran --help`: all of them
        args = parse_with_config(parser, argv)
        try:
            _cpu_devices()
            compilation_cache()
            return int(args._main(args) or 0)
        except (ValueError, RuntimeError, OSError) as e:
            print(f"jgran {args.command}: error: {e}", file=sys.stderr)
            return 2 if isinstance(e, ValueError) else 1
    finally:
        timings.finish()
        if isinstance(sys.stdout, _PipeSafeStdout):
            sys.stdout = stdout


if __name__ == "__main__":
    sys.exit(main())
