"""Starting a branch of periodic states: the steps per period for a whole branch, and the first
periodic state (spin-up and Newton by `floquet.find_periodic_state`)."""

from __future__ import annotations

import numpy as np

from ...core.params import with_number
from ..floquet import find_periodic_state
from .problems import PeriodicProblem


def default_steps_per_period(method: str, params, grid, state0, name: str, values) -> int:
    """`choose_steps_per_period` at each of `values` of the number `name`, the most demanding
    (the step count stays fixed along the branch, so the discrete map is one family)."""
    from ...integrate.solve import choose_steps_per_period

    return max(choose_steps_per_period(method, with_number(params, name, v), grid, state0)[0] for v in values)


def start_periodic(problem: PeriodicProblem, y0, p: float, *, spinup_periods: int = 200, tol: float = 1e-10,
                   max_newton: int = 8):
    """The periodic state at `name` = p from `y0`: spin-up, the mirror-symmetric part taken on a
    symmetric problem, then Newton (`find_periodic_state`); the problem's mass is bound to y0's.
    Returns the PeriodicState (its `converged` says whether Newton reached `tol`). Its GMRES
    settings are find_periodic_state's own (so that its compiled Newton step is shared)."""
    problem.bind(np.asarray(y0))
    return find_periodic_state(problem.pm, problem.params_at(p), y0, spinup_periods=int(spinup_periods), tol=tol,
                               max_newton=max_newton, symmetrise=problem.symmetric)
