"""jgran: the traffic equations (model B) of a vibrated granular bed, in JAX.

float64 is switched on at import (`JGRAN_FLOAT32=1` in the environment keeps
JAX's float32 default instead).
"""

import importlib as _importlib
import importlib.abc as _importlib_abc
import importlib.util as _importlib_util
import os as _os
import sys as _sys

import jax as _jax

from ._version import __version__  # noqa: F401

if _os.environ.get("JGRAN_FLOAT32", "0") != "1":
    _jax.config.update("jax_enable_x64", True)



PRECISIONS = ("float64", "float32")


def set_precision(name: str) -> str:
    """Compute in `name` ("float64", jgran's default, or "float32") from here on.

    JAX's `jax_enable_x64` is one switch for the whole process: call this before building
    any `Grid`, `Params` or `State` (arrays made before keep their dtype). Returns `name`.
    """
    if name not in PRECISIONS:
        raise ValueError(f"precision = {name!r}: choose one of {', '.join(PRECISIONS)}")
    _jax.config.update("jax_enable_x64", name == "float64")
    return name


def precision() -> str:
    """The precision new arrays get now: "float64" or "float32"."""
    return "float64" if _jax.config.jax_enable_x64 else "float32"


def use_cpu_cores(n: int | None = None) -> int:
    """Give JAX `n` CPU devices (default: one per core this process may use).

    Batched solves (`jgran.sweep.sweep`, and `jgran.solve.solve_batch` given
    `devices=jax.local_devices()`) then split their members over the cores,
    one device each: on 2 cores about 1.5x the
    throughput of one device with XLA's own threading, with bitwise the same
    numbers. JAX fixes its devices when it starts, so call this right after
    `import jgran`, before any computation. Returns `n`.
    """
    if n is None:
        n = len(_os.sched_getaffinity(0)) if hasattr(_os, "sched_getaffinity") else (_os.cpu_count() or 1)
    if isinstance(n, bool) or int(n) != n or n < 1:
        raise ValueError(f"use_cpu_cores({n!r}): give a positive number of devices")
    try:
        _jax.config.update("jax_num_cpu_devices", int(n))
    except RuntimeError:
        raise RuntimeError(
            f"jgran.use_cpu_cores({n}) came after JAX's first computation, when its devices are already fixed: "
            "call it right after `import jgran` (or set XLA_FLAGS=--xla_force_host_platform_device_count=N)"
        ) from None
    return int(n)


# The package's layers, bottom to top (each imports only from those above it in this list,
# except where a docstring says why):
#   core/       the model: grid, state, params, laws, boundaries, the right-hand sides
#   integrate/  time stepping: step choice, steppers, solve/simulate, checkpointed runs
#   analysis/   diagnostics of a solution, exact Floquet analysis of the period map
#   theory/     the paper's analytic results: the fixed-bed ODE, section III, Appendix B
#   files/      the run and sweep file formats (writer and reader side by side)
#   plots/      pictures and movies
#   apps/       sweeps, fits, the paper's reproduction, studies
#   cli/        the command line: parse, call one of the above, write
# The modules were flat (jgran.solve, jgran.sweep, ...) before; those names stay importable
# as aliases of the moved modules (the same module objects, so monkeypatching works too).
LAYOUT = {
    "core": ("grid", "state", "params", "laws", "boundaries", "model", "upwind", "spectral"),
    "integrate": ("stepper", "timestep", "solve", "checkpoint"),
    "analysis": ("diagnostics", "floquet"),
    "theory": ("stability", "appendix_b", "fixed_bed"),
    "files": ("io",),
    "plots": ("plot", "movie", "regime_map"),
    "apps": ("sweep", "fit", "reproduce", "studies"),
}
_MOVED = {f"{__name__}.{m}": f"{__name__}.{sub}.{m}" for sub, mods in LAYOUT.items() for m in mods}


class _Alias(_importlib_abc.MetaPathFinder, _importlib_abc.Loader):
    """`import jgran.solve` gives the module jgran.integrate.solve itself (not a copy)."""

    def find_spec(self, fullname, path=None, target=None):
        if fullname in _MOVED:
            return _importlib_util.spec_from_loader(fullname, self)
        return None

    def create_module(self, spec):
        module = _importlib.import_module(_MOVED[spec.name])
        self._spec = module.__spec__
        return module

    def exec_module(self, module):
        module.__spec__ = self._spec  # the import system set the alias's spec on it: give it its own back


_sys.meta_path.insert(0, _Alias())


def __getattr__(name):  # `jgran.solve` as an attribute, before anything imported it
    if f"{__name__}.{name}" in _MOVED:
        return _importlib.import_module(f"{__name__}.{name}")
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")


from .core.grid import Grid  # noqa: E402
from .core.laws import CutoffLaw, EnskogLaw, FunctionLaw, LongTailLaw  # noqa: E402
from .core.params import Params  # noqa: E402
from .core.state import State, initial_state, uniform_fixed_bed  # noqa: E402

__all__ = [
    "Grid",
    "State",
    "Params",
    "CutoffLaw",
    "LongTailLaw",
    "EnskogLaw",
    "FunctionLaw",
    "initial_state",
    "uniform_fixed_bed",
    "use_cpu_cores",
]
