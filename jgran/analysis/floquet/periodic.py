"""The time-periodic state y = P(y) of the period map: spin-up, then Newton-shooting with
matrix-free GMRES (Jacobian-vector products by `jax.jvp` of the period map)."""

from __future__ import annotations

import dataclasses
import time

import jax
import jax.numpy as jnp
import numpy as np

from ...core.params import Params
from ...core.state import State
from .period_map import PeriodMap, STATIC_ARGS, period_map_jvp, project_class, band


def _newton_operator(y, params, grid, spp, method):
    """d -> (Pi (M - I) Pi + m m^T/|m|^2) d (m: the mass functional, M = dP/dy at y)."""
    n_rho = grid.nx * grid.nz
    ab = (1.0, 0.0)

    def op(d):
        pd = project_class(d, grid, ab)
        mass = jnp.zeros_like(d).at[:n_rho].set(jnp.mean(d[:n_rho]))
        return project_class(period_map_jvp(y, params, grid, pd, spp, method) - pd, grid, ab) + mass

    return op


def _newton_step(y, params, grid, r, tol, spp, method, restart, maxiter):
    """GMRES (``jax.scipy.sparse.linalg.gmres``) for the Newton correction: op(d) = -r.

    ``lineax.GMRES`` on a ``FunctionLinearOperator`` was tried in its place (docs/floquet.md):
    the same periodic state and cost on 8 x 8, but on 16 x 16 at Gamma = 3 it took 172 jvps
    where this takes 132 (its stopping test also asks the change of d over a restart cycle to
    be small: one more restart cycle of 40 there), so this one stays."""
    op = _newton_operator(y, params, grid, spp, method)
    d, _ = jax.scipy.sparse.linalg.gmres(op, -r, tol=tol, atol=0.0, restart=restart, maxiter=maxiter,
                                         solve_method="batched")
    lin_res = jnp.linalg.norm(op(d) + r) / jnp.maximum(jnp.linalg.norm(r), 1e-300)
    return d, lin_res


ROUNDING_FLOOR = 100.0
"""The smallest Newton tolerance, in units of the dtype's epsilon: the period map's rounding (about 2 eps
per period on 8 x 8 in float32, measured) leaves the residual there."""

_newton_step_jit = jax.jit(_newton_step, static_argnames=STATIC_ARGS + ("restart", "maxiter"))


@dataclasses.dataclass
class PeriodicState:
    """A time-periodic state y = P(y) and how it was found."""

    y: np.ndarray  # flattened state at phase 0 (t = 0 mod the period)
    state: State
    spinup_periods: int
    spinup_residual: float  # |P(y) - y| / |y| after the spin-up, before Newton
    residuals: list  # |P(y) - y| / |y| at each Newton iterate (first = after spin-up)
    linear_residuals: list  # relative GMRES residual of each Newton step
    converged: bool
    seconds: float
    tol_used: float = float("nan")

    def to_dict(self) -> dict:
        return {
            "spinup_periods": self.spinup_periods,
            "spinup_residual": self.spinup_residual,
            "newton_residuals": [float(r) for r in self.residuals],
            "gmres_residuals": [float(r) for r in self.linear_residuals],
            "converged": bool(self.converged),
            "tol": self.tol_used,
            "seconds": self.seconds,
        }


def find_periodic_state(pm: PeriodMap, params: Params, y0, *, spinup_periods: int = 200, tol: float = 1e-11,
                        max_newton: int = 8, gmres_tol: float = 1e-9, restart: int = 40,
                        maxiter: int = 4, symmetrise: bool = False) -> PeriodicState:
    """Spin up for `spinup_periods` periods from `y0`, then Newton-shooting on P(y) - y = 0.

    Each Newton step solves ``(Pi (M - I) Pi + m m^T/|m|^2) dy = -(P(y) - y)`` by GMRES
    (matrix-free, ``jax.jvp`` of the period map); the mass of `y0` is kept.
    Stops when ``|P(y) - y| / |y| < tol``. Works whether or not the periodic
    state is stable (an unstable one is still a root of P(y) - y).
    With `symmetrise`, the spun-up state is replaced by its mirror-symmetric part before
    Newton (the period map commutes with the mirror, so Newton then stays on the
    symmetric branch: the basic state whose symmetry-breaking modes are wanted).

    `tol` is raised to `ROUNDING_FLOOR` times the working dtype's epsilon where it is below it
    (float32: 1.2e-5; float64: 2.2e-14, below any tolerance that could be met, so float64 results
    are unchanged): in float32 |P(y) - y| / |y| stalls at about 2e-7 and a tolerance of 1e-11 is
    never met. `tol_used` records the one applied.
    """
    t_start = time.perf_counter()
    y = band(jnp.asarray(y0), pm.grid)
    tol = max(float(tol), ROUNDING_FLOOR * float(jnp.finfo(y.dtype).eps))  # (periodic box: the state lives in the dealiased band)
    if spinup_periods > 0:
        y = pm.iterate(y, params, int(spinup_periods))
    if symmetrise:
        y = 0.5 * (y + pm.mirror_vector(y))
    residuals, lin = [], []
    converged = False
    spin_res = None
    for it in range(max_newton + 1):
        py = pm.apply(y, params)
        r = py - y
        r = pm.project_mass(r)  # removes the rounding drift of the mass (exactly 0 in exact arithmetic)
        rel = float(jnp.linalg.norm(r) / jnp.linalg.norm(y))
        if not np.isfinite(rel):
            break
        residuals.append(rel)
        if spin_res is None:
            spin_res = rel
        if rel < tol:
            converged = True
            break
        if it == max_newton:
            break
        d, lres = _newton_step_jit(jnp.asarray(y), params, pm.grid, r, gmres_tol, restart=restart,
                                         maxiter=maxiter, spp=pm.steps_per_period, method=pm.method)
        lin.append(float(lres))
        y = y + d
    return PeriodicState(
        y=np.asarray(y), state=pm.unflatten(y), spinup_periods=int(spinup_periods),
        spinup_residual=float(spin_res if spin_res is not None else np.nan), residuals=residuals,
        linear_residuals=lin, converged=converged, seconds=time.perf_counter() - t_start, tol_used=tol,
    )
