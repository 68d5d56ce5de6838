"""The one health check of a run: which cells went bad, when and where first, and what helps.

A cell is bad when its density is not finite and positive, or when a face next to it carries
a non-finite velocity (`bad_cells`; the same rule on the device, inside a compiled sweep
segment, and on the host, over a solution's snapshots). Everything that reports a blow-up
goes through it:

- `first_bad(solution, grid)`: host side, the first saved snapshot with a bad cell (time,
  period, the last good snapshot, the cell, the cause), or None;
- `check_blowup`: raises `BlowUpError` with that, in words (`where_in_box`) and with advice
  for the scheme (`blowup_advice`); `simulate`, checkpointed runs and `reproduce` use it;
- `locate_failure`: a sweep member that failed within a segment, re-run alone from the
  segment's start with its health at every step, to name the step and cell.
"""

from __future__ import annotations

import functools
import math

import diffrax
import equinox as eqx
import jax.numpy as jnp
import numpy as np

from ..core.grid import Grid
from ..core.state import State
from .stepper import SOLVERS, diffeqsolve, state_term

VACUUM = "vacuum: the density reached zero or below"
NONFINITE = "non-finite state (NaN or inf)"
# the outcome of one member of a batch (a sweep member's `status`, as written to the sweep file)
FINISHED, FAILED = 0, 1
STATUS_MEANINGS = ("finished", "failed")


class BlowUpError(RuntimeError):
    """The state became non-finite or the density left (0, inf)."""


def is_periodic(grid) -> bool:
    return bool(getattr(grid, "periodic", False))


def bad_cells(state: State, periodic: bool = False):
    """Cells whose density is not finite and positive, or next to a face with a non-finite velocity.

    vx face i lies between cells i and i + 1 (with walls: interior faces only; periodic in x:
    face nx - 1 joins the last cell to the first). The last two axes are (x, z); any leading
    axes (snapshots, members) are carried. JAX arrays in, JAX out; NumPy in, NumPy out.
    """
    xp = np if isinstance(state.rho, np.ndarray) else jnp
    bad = ~xp.isfinite(state.rho) | (state.rho <= 0)
    bvx = ~xp.isfinite(state.vx)
    bvz = ~xp.isfinite(state.vz)
    if periodic:
        bad = bad | bvx | xp.roll(bvx, 1, axis=-2)
    else:
        zx = xp.zeros_like(bvx[..., :1, :])
        bad = bad | xp.concatenate([bvx, zx], axis=-2) | xp.concatenate([zx, bvx], axis=-2)
    zz = xp.zeros_like(bvz[..., :1])
    return bad | xp.concatenate([bvz, zz], axis=-1) | xp.concatenate([zz, bvz], axis=-1)


def nonfinite(state: State):
    """True where any field of the state is NaN or inf (device side, one flag)."""
    return ~(jnp.all(jnp.isfinite(state.rho)) & jnp.all(jnp.isfinite(state.vx)) & jnp.all(jnp.isfinite(state.vz)))


def first_bad(solution, grid: Grid | None = None) -> dict | None:
    """The first saved snapshot of `solution` with a bad cell (host side), or None if all are good.

    **Returns:** {"index", "t_bad", "period_bad", "t_good", "period_good" (the snapshot before;
    0 if the first is bad), "cell" [i, j], "cause" (`VACUUM` or `NONFINITE`)}.
    """
    state = State(*(np.asarray(getattr(solution.state, f)) for f in ("rho", "vx", "vz")))
    bad = bad_cells(state, is_periodic(grid))
    per_save = bad.any(axis=(-2, -1))
    if not per_save.any():
        return None
    k = int(np.argmax(per_save))
    i, j = (int(v) for v in np.argwhere(bad[k])[0])
    rho = state.rho[k, i, j]
    t, p = np.asarray(solution.t), np.asarray(solution.period_index)
    return {"index": k, "t_bad": float(t[k]), "period_bad": int(p[k]),
            "t_good": float(t[k - 1]) if k > 0 else 0.0, "period_good": int(p[k - 1]) if k > 0 else 0,
            "cell": [i, j], "cause": VACUUM if np.isfinite(rho) and rho <= 0 else NONFINITE}


def describe_blowup(b: dict | None) -> str:
    """`first_bad`'s answer in one phrase."""
    if not b:
        return "?"
    return f"between t = {b['t_good']:.3g} and {b['t_bad']:.3g} (periods {b['period_good']}–{b['period_bad']}): {b['cause']}"


def check_blowup(solution, grid: Grid, member: str = "", law=None) -> None:
    """Raise BlowUpError naming when and where a solution first went bad (host side)."""
    b = first_bad(solution, grid)
    if b is None:
        return
    i, j = b["cell"]
    raise BlowUpError(
        f"run{member} blew up before t = {b['t_bad']:.6g} (period {b['period_bad']}), "
        f"first bad cell (i, j) = ({i}, {j}) at x = {(i + 0.5) * float(grid.dx):g}, z = {(j + 0.5) * float(grid.dz):g} "
        f"({where_in_box(grid, i, j)}): {b['cause']}. {blowup_advice(grid, law)}"
    )


def check_solution(solution, grid: Grid, law=None, where: str = "") -> None:
    """`check_blowup`, then the solver's own verdict (an adaptive solver may stop early): the one
    health check of a finished single run or piece (`simulate`, `run_in_pieces`)."""
    check_blowup(solution, grid, law=law)
    if not bool(np.asarray(solution.result == diffrax.RESULTS.successful)):
        raise BlowUpError(f"the solver stopped early{where}: {solution.result}")


def where_in_box(grid: Grid, i: int, j: int) -> str:
    """Plain words for where cell (i, j) sits: at the plate, the lid, a side wall, or in the interior."""
    parts = []
    if j == 0:
        parts.append("at the plate")
    elif j == grid.nz - 1:
        parts.append("at the lid")
    if not grid.periodic and i in (0, grid.nx - 1):
        parts.append("at the side wall")
    return ", ".join(parts) or "in the interior"


def blowup_advice(grid: Grid, law=None) -> str:
    """What helps when a run blows up, for the grid's scheme (and the law, where the law is the cause)."""
    from ..core.laws import EnskogLaw

    if isinstance(law, EnskogLaw) and not law.voids:
        return ("The Enskog law V0 = (g/gamma)(4 - 17 rho + 8 rho^2)/(4 (1 - rho)^2) is negative above rho = 0.269 "
                "(the forcing pushes dense grains up) and infinite at rho = 1, which a bed filled above about 0.27 is "
                "driven into: no scheme can integrate past it. Use a fill below 0.27 (e.g. --mean-density 0.2 "
                "with --scheme robust runs).")
    if grid.scheme == "centred":
        return ("The centred scheme loses positivity where the density falls steeply or a vacuum opens (strong "
                "shaking, small T, a thin bed): rerun with --scheme robust (well-balanced, positivity-preserving; "
                "docs/schemes.md), or keep the centred scheme with --flux-limit 2.")
    return ("The upwind scheme keeps rho > 0 at its planned step, so the velocities grew past what the step resolves: "
            "give a smaller --dt, a finer grid, or gentler parameters.")


# ------------------------------------------------------------------------------- locating a failure


def _health(t, y, args):
    # floats, not bools/ints: diffrax fills the unused save slots with inf. args: (params, grid, dt),
    # as the IMEX solvers need them (they build the implicit operator from them)
    bad = bad_cells(y, is_periodic(args[1]))
    as_float = functools.partial(jnp.asarray, dtype=y.rho.dtype)
    return {"bad": as_float(jnp.any(bad)), "nonfinite": as_float(nonfinite(y)), "cell": as_float(jnp.argmax(bad.ravel()))}


@eqx.filter_jit
def _health_run(state, params, t0, grid, config):
    """Re-run one member over one segment, keeping only its health at every step (fixed step)
    or 64 times a period (adaptive): the same solver and step times as `jgran.integrate.solve.solve`."""

    period = params.period
    t1 = t0 + config.periods * period
    if grid.spectral_x:  # as `solve` does: the periodic spectral scheme evolves the dealiased band only
        from ..core import spectral

        state = spectral.project(state)
    step = period / config.steps_per_period if config.steps_per_period > 0 else None  # the upwind limiter's dt
    term = state_term(config.method)  # ODETerm(rhs), or MultiTerm(nonlinear, linear) for IMEX
    if config.steps_per_period > 0:
        n = config.periods * config.steps_per_period
        controller = diffrax.StepTo(ts=t0 + period * (np.arange(n + 1) / config.steps_per_period))
        saveat, dt0, max_steps = diffrax.SaveAt(steps=True, fn=_health), None, n + 1
    else:
        controller = diffrax.PIDController(rtol=config.rtol, atol=config.atol)
        ts = t0 + period * (np.arange(1, config.periods * 64 + 1) / 64)
        saveat, dt0, max_steps = diffrax.SaveAt(ts=ts, fn=_health), period / 64, config.max_steps
    sol = diffeqsolve(
        term, SOLVERS[config.method](), t0, t1, dt0, state, args=(params, grid, step), saveat=saveat,
        stepsize_controller=controller, max_steps=max_steps, throw=False,
    )
    return sol.ts, sol.ys, sol.result


def result_message(result) -> str:
    """A diffrax result (`sol.result` of one solve, host side) in words."""
    msg = diffrax.RESULTS[result].split("\n")[0]
    return f"the solver stopped early: {msg}"


def locate_failure(state, params, t0, grid, config, t_end):
    """When, where and why a member first went bad within a segment (host side).

    **Returns:** (time of the first bad step, the last good time, (i, j), reason).
    """
    ts, health, result = _health_run(state, params, jnp.asarray(t0), grid, config)
    ts = np.asarray(ts)
    reached = np.isfinite(ts)
    bad = (np.asarray(health["bad"]) > 0.5) & reached
    if bad.any():
        k = int(np.argmax(bad))
        c = int(np.asarray(health["cell"])[k])
        reason = NONFINITE if np.asarray(health["nonfinite"])[k] > 0.5 else VACUUM
        before = float(ts[k - 1]) if k > 0 else float(t0)
        return float(ts[k]), before, (c // grid.nz, c % grid.nz), reason
    if not bool(result == diffrax.RESULTS.successful):
        last = float(ts[reached][-1]) if reached.any() else float(t0)
        return math.nan, last, (-1, -1), result_message(result)
    return float(t_end), float(t0), (-1, -1), "bad at the end of the segment (not reproduced when re-run alone)"


__all__ = ["BlowUpError", "VACUUM", "NONFINITE", "bad_cells", "nonfinite", "first_bad", "describe_blowup",
           "check_blowup", "check_solution", "where_in_box", "blowup_advice", "locate_failure", "result_message", "is_periodic"]
