"""Starting a branch of periodic states: the model's range for the continued number, the steps per
period for a whole branch (stable at every point of it), and the first periodic state (spin-up and
Newton by `floquet.find_periodic_state`)."""

from __future__ import annotations

import numpy as np

from ...core.params import check_params, with_number
from ..floquet import find_periodic_state
from .problems import PeriodicProblem, unstable_step

#: Values of the continued number at which the step is checked when the branch is planned: its two
#: ends and this many between (the stability limit need not be monotone in the number).
PLAN_SAMPLES = 9


def check_branch_values(name: str, params, grid, values, fill: float | None = None) -> None:
    """Refuse (one-line ValueError, before any compile) a start, stop or `--at` value of the number
    `name` that no run could use: the model's own range (tau > 0, gamma >= 0, a slip length on a wall
    of another kind, a cutoff rho_c at or below the `fill`, ...), exactly as `jgran run` refuses it.
    `values`: (flag, value) pairs."""
    from ...integrate.solve import check_fill

    for flag, v in values:
        p = with_number(params, name, v)
        try:
            check_params(p, grid)
            if fill is not None:  # a locking density at or below the fill locks the whole bed
                check_fill(p.law, fill)
        except ValueError as e:
            raise ValueError(f"{flag} {v:g}: {e} (a branch of {name} stays inside the model's range)") from None


def plan_values(start: float, stop: float) -> np.ndarray:
    """The values of the continued number at which a branch's step is planned and checked."""
    return np.linspace(float(start), float(stop), PLAN_SAMPLES)


def default_steps_per_period(method: str, params, grid, state0, name: str, values) -> int:
    """`choose_steps_per_period` over the range of `values` of the number `name` (its ends and
    `PLAN_SAMPLES` points between), the most demanding: the step count stays fixed along the branch
    (so the discrete map is one family) and must be stable at every point of it. At least
    `MIN_STEPS_PER_PERIOD`, as every run."""
    from ...integrate.solve import choose_steps_per_period

    lo, hi = min(values), max(values)
    return max(choose_steps_per_period(method, with_number(params, name, v), grid, state0)[0]
               for v in plan_values(lo, hi))


def check_steps_per_period(method: str, params, grid, state0, name: str, values, spp: int, flag: str) -> None:
    """Refuse a given step count (from --steps-per-period or --dt) that `jgran run` would refuse at
    some value of the branch: fewer steps than resolve the forcing, or a step above the stability
    limit at a planned value (the message names the value, the limit and the count that works)."""
    from ...integrate.solve import MIN_STEPS_PER_PERIOD

    if spp < MIN_STEPS_PER_PERIOD:
        raise ValueError(f"{flag}: {spp} steps per forcing period, fewer than the {MIN_STEPS_PER_PERIOD} that "
                         f"resolve the forcing sin(wt): give --steps-per-period >= {MIN_STEPS_PER_PERIOD}, or none "
                         "to have one chosen")
    lo, hi = min(values), max(values)
    for v in plan_values(lo, hi):
        bad = unstable_step(method, with_number(params, name, v), grid, state0, spp)
        if bad is not None:
            dt, limit, need = bad
            raise ValueError(f"{flag}: at {name} = {v:.6g} the step {dt:.4g} ({spp} per period) is unstable: the "
                             f"stable limit there is dt <= {limit:.4g}. Give --steps-per-period >= "
                             f"{default_steps_per_period(method, params, grid, state0, name, values)} for the "
                             f"whole branch (at least {need} there), or none to have one chosen")


def start_periodic(problem: PeriodicProblem, y0, p: float, *, spinup_periods: int = 200, tol: float = 1e-10,
                   max_newton: int = 8):
    """The periodic state at `name` = p from `y0`: spin-up, the mirror-symmetric part taken on a
    symmetric problem, then Newton (`find_periodic_state`); the problem's mass is bound to y0's.
    Returns the PeriodicState (its `converged` says whether Newton reached `tol`). Its GMRES
    settings are find_periodic_state's own (so that its compiled Newton step is shared)."""
    problem.bind(np.asarray(y0))
    return find_periodic_state(problem.pm, problem.params_at(p), y0, spinup_periods=int(spinup_periods), tol=tol,
                               max_newton=max_newton, symmetrise=problem.symmetric)
