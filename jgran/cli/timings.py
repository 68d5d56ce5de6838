"""JGRAN_TIMINGS=1: where a command's wall time goes, as one JSON line on stderr at its end.

    jgran timings: {"total_s": ..., "import_s": ..., "compile_s": ..., "compiles": ..., "cache_hits": ...,
                    "solve_s": ..., "write_s": ..., "draw_s": ..., "other_s": ..., ...}

- import: process start to `main` (the interpreter, jax, jgran) plus every import done later
  (a wrapper of `builtins.__import__`, outermost imports only);
- compile: the union of JAX's tracing, lowering and XLA compile (or persistent-cache read) spans
  (`jax.monitoring` time spans), wherever they happen; `compiles` counts XLA executables built or
  read, `cache_hits` those read from the persistent cache;
- solve, write, draw, ...: the phases the subcommand marks with `phase(name)`, each less the
  imports and compiles inside it; other: the rest (parsing, checks, JAX start-up).
Off (the default), `phase` is a no-op and nothing is installed.
"""

from __future__ import annotations

import builtins
import contextlib
import json
import os
import sys
import time

COMPILE_EVENTS = ("/jax/core/compile/jaxpr_trace_duration", "/jax/core/compile/jaxpr_to_mlir_module_duration",
                  "/jax/core/compile/backend_compile_duration")
_state = None


def enabled() -> bool:
    return os.environ.get("JGRAN_TIMINGS", "").strip().lower() not in ("", "0", "off", "no", "false")


def _since_process_start() -> float | None:
    """Seconds since this process started (Linux /proc; None elsewhere)."""
    try:
        with open("/proc/self/stat") as f:
            start_ticks = float(f.read().rsplit(")", 1)[1].split()[19])
        with open("/proc/uptime") as f:
            uptime = float(f.read().split()[0])
        return max(uptime - start_ticks / os.sysconf("SC_CLK_TCK"), 0.0)
    except (OSError, ValueError, IndexError):
        return None


class _Timings:
    def __init__(self):
        now = time.time()
        before = _since_process_start()
        self.t0 = now - (before or 0.0)
        self.startup = before or 0.0
        self.imports, self.compiles, self.phases = [], [], []  # (start, end[, name]) in time.time()
        self.counts = {"compiles": 0, "cache_hits": 0, "cache_misses": 0}
        self._depth = 0
        self._import = builtins.__import__
        builtins.__import__ = self._timed_import

    def _timed_import(self, *args, **kwargs):
        if self._depth:
            return self._import(*args, **kwargs)
        self._depth += 1
        start = time.time()
        try:
            return self._import(*args, **kwargs)
        finally:
            self._depth -= 1
            end = time.time()
            if end - start > 1e-4:
                self.imports.append((start, end))

    def jax_listeners(self):
        import jax.monitoring

        def span(event, start, end, **_):
            if _state is self and event in COMPILE_EVENTS:  # listeners stay registered: only the live one counts
                self.compiles.append((start, end))
                if event == COMPILE_EVENTS[-1]:
                    self.counts["compiles"] += 1

        def count(event, **_):
            for key in (() if _state is not self else ("cache_hits", "cache_misses")):
                if event == f"/jax/compilation_cache/{key}":
                    self.counts[key] += 1

        jax.monitoring.register_event_time_span_listener(span)
        jax.monitoring.register_event_listener(count)

    def report(self) -> dict:
        builtins.__import__ = self._import
        end = time.time()
        imports, compiles = _union(self.imports), _union(self.compiles)
        busy = _union(imports + compiles)
        out = {"total_s": end - self.t0, "import_s": self.startup + _length(imports),
               "compile_s": _length(busy) - _length(imports), **self.counts}
        for a, b, name in self.phases:  # a phase inside another (write, then draw) is its own, not the outer's
            inner = [(c, d) for c, d, _ in self.phases if a <= c and d <= b and (c, d) != (a, b)]
            key = f"{name}_s"
            out[key] = out.get(key, 0.0) + (b - a) - _length(_clip(_union(busy + inner), a, b))
        out["other_s"] = out["total_s"] - sum(v for k, v in out.items() if k.endswith("_s") and k != "total_s")
        return {k: round(v, 3) if isinstance(v, float) else v for k, v in out.items()}


def _union(spans):
    out = []
    for a, b in sorted((s[0], s[1]) for s in spans):
        if out and a <= out[-1][1]:
            out[-1] = (out[-1][0], max(out[-1][1], b))
        else:
            out.append((a, b))
    return out


def _length(spans) -> float:
    return sum(b - a for a, b in spans)


def _clip(spans, lo, hi):
    return [(max(a, lo), min(b, hi)) for a, b in spans if b > lo and a < hi]


def start() -> None:
    """Install the import wrapper and JAX's listeners, if JGRAN_TIMINGS is set."""
    global _state
    if _state is None and enabled():
        _state = _Timings()
        _state.jax_listeners()


@contextlib.contextmanager
def phase(name: str):
    """Time the block as phase `name` (a no-op unless JGRAN_TIMINGS is set)."""
    if _state is None:
        yield
        return
    a = time.time()
    try:
        yield
    finally:
        _state.phases.append((a, time.time(), name))


def finish() -> None:
    """Print the breakdown (one JSON line on stderr) and uninstall the import wrapper."""
    global _state
    if _state is not None:
        print("jgran timings: " + json.dumps(_state.report()), file=sys.stderr, flush=True)
        _state = None
