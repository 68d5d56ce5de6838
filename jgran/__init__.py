"""jgran: the traffic equations (model B) of a vibrated granular bed, in JAX.

The public API is this module's names (`jgran.__all__`): the model (`Grid`, `Params`, the laws,
`initial_state`), the solvers (`simulate`, `solve`, `solve_batch`), sweeps, fits, the diagnostics,
Floquet analysis, files and pictures. The subpackages are the layers they come from:

    core/       the model: grid, state, params, laws, boundaries, the right-hand sides
    integrate/  time stepping: step choice, steppers, solve/simulate, checkpointed runs
    analysis/   diagnostics of a solution, exact Floquet analysis of the period map
    theory/     the paper's analytic results: the fixed-bed ODE, section III, Appendix B
    files/      the run and sweep file formats (writer and reader side by side)
    plots/      pictures and movies
    particles/  a particle simulation of the bed (LAMMPS) and its coarse-graining into model fields
    apps/       sweeps, fits, the paper's reproduction, studies
    cli/        the command line: parse, call one of the above, write

Each layer imports only from those above it in this list (`tests/test_layers.py` checks it).
float64 is switched on at import (`JGRAN_FLOAT32=1` in the environment keeps JAX's float32
default instead). Names other than the model's load on first use, so `import jgran` stays quick.
"""

import importlib as _importlib
import os as _os

import jax as _jax

from ._version import __version__  # noqa: F401  (jgran.__version__, the one version)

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

    Batched solves (`jgran.sweep`, and `jgran.solve_batch` given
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


from .core.grid import Grid  # noqa: E402
from .core.laws import LAWS, CutoffLaw, EnskogLaw, FunctionLaw, LongTailLaw, SplineLaw, register_law  # noqa: E402
from .core.params import Params  # noqa: E402
from .core.state import State, initial_state, uniform_fixed_bed  # noqa: E402

#: name -> (module, attribute; None: the module itself), loaded on first use (PEP 562)
_LAZY = {
    # time stepping
    "SolverConfig": ("integrate.solve", "SolverConfig"),
    "simulate": ("integrate.solve", "simulate"),
    "solve": ("integrate.solve", "solve"),
    "solve_batch": ("integrate.solve", "solve_batch"),
    "plan": ("integrate.solve", "plan"),
    "choose_steps_per_period": ("integrate.solve", "choose_steps_per_period"),
    "run_in_pieces": ("integrate.checkpoint", "run_in_pieces"),
    # diagnostics of a solution
    "diagnostics": ("analysis.diagnostics", None),
    "MeanFields": ("analysis.diagnostics", "MeanFields"),
    "mean_fields": ("analysis.diagnostics", "mean_fields"),
    "streamfunction": ("analysis.diagnostics", "streamfunction"),
    "convection_amplitude": ("analysis.diagnostics", "convection_amplitude"),
    "find_rolls": ("analysis.diagnostics", "find_rolls"),
    "count_rolls": ("analysis.diagnostics", "count_rolls"),
    "summary": ("analysis.diagnostics", "summary"),
    "floquet": ("analysis.floquet", None),
    "continuation": ("analysis.continuation", None),
    "special_point_gradient": ("analysis.continuation.gradients", "special_point_gradient"),
    "continue_special_point": ("analysis.continuation.two_param", "continue_special_point"),
    "fixed_bed_profile": ("theory.fixed_bed", "fixed_bed_profile"),
    # files
    "io": ("files.io", None),
    "open_run": ("files.io", "open_run"),
    "run_dataset": ("files.io", "run_dataset"),
    "sweep_dataset": ("files.io", "sweep_dataset"),
    "member_model": ("files.io", "member_model"),
    "write_dataset": ("files.io", "write_dataset"),
    "json_safe": ("files.io", "json_safe"),
    "read_branch": ("files.branch", "read_branch"),
    "write_branch": ("files.branch", "write_branch"),
    # pictures
    "plot_run": ("plots.plot", "plot_run"),
    "plot_bifurcation": ("plots.bifurcation", "plot_bifurcation"),
    "plot_regime_map": ("plots.regime_map", "plot_regime_map"),
    "regime_summary": ("plots.regime_map", "regime_summary"),
    "write_movie": ("plots.movie", "write_movie"),
    # applications
    "sweep": ("apps.sweep", "sweep"),
    "SweepResult": ("apps.sweep", "SweepResult"),
    "sweep_continuation": ("apps.sweep", "continuation"),
    "onset_analysis": ("apps.sweep", "onset_analysis"),
    "fit": ("apps.fit", "fit"),
    "FitResult": ("apps.fit", "FitResult"),
    "load_conditions": ("apps.fit", "load_conditions"),
    "plot_fit": ("apps.fit", "plot_fit"),
    "reproduce": ("apps.reproduce", "reproduce"),
}


def __getattr__(name):
    try:
        module, attr = _LAZY[name]
    except KeyError:
        raise AttributeError(f"module {__name__!r} has no attribute {name!r}") from None
    mod = _importlib.import_module(f"{__name__}.{module}")
    value = mod if attr is None else getattr(mod, attr)
    globals()[name] = value  # loaded once
    return value


def __dir__():
    return sorted(set(globals()) | set(_LAZY))


__all__ = [
    "PRECISIONS", "set_precision", "precision", "use_cpu_cores",
    "Grid", "State", "Params", "CutoffLaw", "LongTailLaw", "EnskogLaw", "FunctionLaw", "SplineLaw", "LAWS", "register_law",
    "initial_state", "uniform_fixed_bed",
    *_LAZY,
]
