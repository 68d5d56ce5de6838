"""The `--dry-run` time estimate: measured constants of the 2-core benchmark machine, kept here and only
here (nothing else in jgran depends on them), and the arithmetic that scales them to a run.

A rough clock, not a promise: the rates were measured at load 4-5 on one machine (benchmarks/), and a
busier or another machine runs slower or faster. `describe_duration` writes the answer in words.
"""

from __future__ import annotations

from ..core.grid import Grid
from .solve import SolverConfig

#: Wall time of one IMEX step over one explicit step of the scheme's default method (rk3 / ssprk3)
#: on the same grid, measured at 128^2 by `python -m benchmarks imex --part runs` (record runs-128 of
#: benchmarks/results/imex.json; ars443 scaled from its ratio to ssp3). The ratio moves with the machine's
#: load (ssp3 1.8-3.4 at 128^2, 2.5-3.6 at 256^2; docs/schemes.md): the planner's `--dry-run` time
#: estimate (`estimate_seconds` below) scales by it.
IMEX_STEP_COST = {"imex-ssp3": 2.9, "imex-ars232": 2.3, "imex-ark324": 3.5, "imex-ars443": 4.3}

#: Cell-steps per second of a fixed-step explicit run on the 2-core benchmark machine for grids that fit
#: in cache (centred rk3; upwind ssprk3 at about half its speed, 8.1 against 16.8 M cell-steps/s), falling as
#: 1 / (1 + cells / CACHE_CELLS) on larger grids: fitted to rk3's 1.35 and 9.9 ms per step on 128² and
#: 256² (records runs-128 and runs-256 of benchmarks/results/imex.json), and taken as constant beyond
#: 256² cells (out of cache the step is bound by memory bandwidth; not measured further). A rough
#: clock for the time estimate, not a promise.
CELL_STEPS_PER_S = {"centred": 16.8e6, "upwind": 8.1e6}
CACHE_CELLS = 42_600
MEMORY_BOUND_CELLS = 256 * 256

#: An IMEX step's cost over the explicit step grows with the grid: its dense 1-D transforms cost
#: O(n) per cell (jgran.core.implicit). IMEX_STEP_COST is at 128²; per cell along a side it moves
#: by this fraction (fitted: imex-ssp3 2.87x at 128², 3.65x at 256², the same files).
IMEX_COST_PER_CELL = 0.00213


def estimate_seconds(config: SolverConfig, grid: Grid) -> float | None:
    """Rough wall time of a fixed-step run on a 2-core CPU (None for adaptive steps); an IMEX
    step costs `IMEX_STEP_COST` explicit steps at 128² (its solves; docs/schemes.md), scaled by
    the side's cells (`IMEX_COST_PER_CELL`)."""
    if config.steps_per_period <= 0:
        return None
    cells = grid.nx * grid.nz
    cost = 1.0
    if config.method in IMEX_STEP_COST:
        side = 0.5 * (grid.nx + grid.nz)
        cost = IMEX_STEP_COST[config.method] * max(0.5, 1.0 + IMEX_COST_PER_CELL * (side - 128))
    rate = CELL_STEPS_PER_S[grid.scheme] / (1.0 + min(cells, MEMORY_BOUND_CELLS) / CACHE_CELLS)
    return cells * config.steps_per_period * config.periods * cost / rate


def describe_duration(seconds: float) -> str:
    if seconds < 120:
        return f"{seconds:.0f} s"
    if seconds < 7200:
        return f"{seconds / 60:.0f} min"
    if seconds < 2 * 86400:
        return f"{seconds / 3600:.1f} h"
    return f"{seconds / 86400:.1f} days"
