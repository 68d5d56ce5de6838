"""Time integration of model B with diffrax.

`solve` is the pure JAX core (jit-, vmap- and grad-able); `simulate` is the
user-facing run: it validates the input before any compile, chooses a stable
step, and checks the result for blow-ups.

Alongside the fields, the integrator carries the time integrals of rho and of
the mass fluxes rho v (d/dt of each is the integrand). Their differences
between two saved times give exact period averages: the averaged flux obeys
the discrete continuity equation to rounding, so its streamfunction is clean.
"""

from __future__ import annotations

import dataclasses
import math
import warnings
from typing import Sequence

import diffrax
import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

from ..core import spectral
from ..core.grid import Grid
from ..core.model import face_fluxes, nonlinear, rhs
from ..core.params import Params, check_params
from ..core.state import State, check_state
from .health import BlowUpError, check_blowup, check_solution  # noqa: F401  (BlowUpError, check_blowup: also solve's names, which tests and a notebook import)
from .batch import batch_axes, batch_size, members_mesh, split_over  # noqa: F401  (batch_axes: jgran.integrate.solve's)
from ..integrate.stepper import METHODS, SOLVERS, diffeqsolve, model_terms  # noqa: F401  (the method registry; jgran.integrate.solve's, as before)
from ..integrate.timestep import advective_limit, describe_limit, stability_limit

SAFETY = 0.9
# A run's planner also resolves the forcing: at least this many steps a period (the stability
# limit alone gives 2 at omega = 15, which does not sample sin(wt)). `choose_steps_per_period`
# applies it for the upwind scheme; `planned_steps` (run, sweep) for every scheme.
MIN_STEPS_PER_PERIOD = 16
#: The least members that `solve_members` runs as the fastest array axis ("lanes") by default. With
#: fewer, XLA's CPU code leaves the short member loop scalar and vmap is 1.2-4x faster (float64 and
#: float32, both schemes, 32^2-128^2, 2-8 members); from 16 on lanes is as fast or faster (up to 2.4x),
#: but for the centred scheme at 128^2.
#: `python -m benchmarks step --part lanes` measures it.
LANES_MIN_MEMBERS = 16


def default_method(grid: Grid) -> str:
    """The time integrator a scheme runs with unless told otherwise: rk3 (the paper's) for the
    centred scheme, ssprk3 for the upwind one (its positivity needs convex Euler stages)."""
    return "ssprk3" if grid.scheme == "upwind" else "rk3"


class Integrals(eqx.Module):
    """Time integrals of rho (centres) and of the mass fluxes (interior faces) since the start."""

    rho: jnp.ndarray
    jx: jnp.ndarray
    jz: jnp.ndarray


class Carry(eqx.Module):
    """What a continued solve needs besides the state: the running integrals and the
    integrator's own state (e.g. the first-same-as-last stage of rk3), so that a run
    cut into pieces is bitwise identical to one in a single piece."""

    integrals: Integrals
    solver_state: object


class Solution(eqx.Module):
    """What a solve returns. Leading axis of `state`/`integrals`: the saved times `t`."""

    t: jnp.ndarray
    period_index: jnp.ndarray
    state: State
    integrals: Integrals
    probe_t: jnp.ndarray
    probe: dict
    result: diffrax.RESULTS
    carry: Carry


@dataclasses.dataclass(frozen=True)
class SolverConfig:
    """Static choices of a solve (shapes and schemes: changing one recompiles)."""

    method: str = "rk3"
    periods: int = 200
    steps_per_period: int = 0  # fixed-step methods; 0 for adaptive
    save_periods: tuple = (0, 200)
    probe: tuple | None = None
    probe_per_period: int = 32
    rtol: float = 1e-6
    atol: float = 1e-9
    max_steps: int = 1_000_000
    progress: bool = False
    checkpoints: int | None = None  # reverse-mode checkpoints (RecursiveCheckpointAdjoint); None: diffrax chooses
    # how derivatives pass through the solve: "checkpoint" (reverse mode, jax.grad), "forward"
    # (diffrax.ForwardMode: jax.jvp / jax.jacfwd, p tangents in one program, no reverse pass) or
    # "direct" (diffrax.DirectAdjoint, fixed steps: a bounded loop, so both modes and the transpose of
    # a jvp, which jax.scipy's GMRES traces, go through: Floquet's period map and continuation)
    adjoint: str = "checkpoint"

    def __post_init__(self):
        if self.adjoint not in ("checkpoint", "forward", "direct"):
            raise ValueError(f"SolverConfig.adjoint must be 'checkpoint', 'forward' or 'direct', not {self.adjoint!r}")

    def diffrax_adjoint(self):
        """The diffrax adjoint this configuration asks for."""
        if self.adjoint == "forward":
            return diffrax.ForwardMode()
        if self.adjoint == "direct":
            return diffrax.DirectAdjoint()
        return diffrax.RecursiveCheckpointAdjoint(checkpoints=self.checkpoints)


def _augmented(part, t, y, args):
    """d/dt of (state, integrals), `part` (`rhs` or `nonlinear`) giving the state's; `args` = (params,
    grid) or (params, grid, dt), dt the fixed step (the upwind scheme's positivity limiter needs it)."""
    state, _ = y
    params, grid = args[:2]
    dt = args[2] if len(args) > 2 else None
    jx, jz = face_fluxes(state, grid, dt)
    return part(t, state, params, grid, dt), Integrals(rho=state.rho, jx=jx, jz=jz)


def vector_field(t, y, args):
    """d/dt of (state, integrals) (`_augmented` of `rhs`)."""
    return _augmented(rhs, t, y, args)


def nonlinear_field(t, y, args):
    """`vector_field` without the linear part of the state's tendency: IMEX methods' explicit part."""
    return _augmented(nonlinear, t, y, args)


def model_term(method: str):
    """The diffrax term of `solve` for `method` (`jgran.integrate.stepper.model_terms`)."""
    return model_terms(method, vector_field, nonlinear_field)


def cell_values(state: State, grid: Grid, i: int, j: int) -> dict:
    """rho, vx, vz at the centre of cell (i, j) (velocities averaged from its two faces).

    Indexes the x, z axes first, so trailing batch axes are carried along.
    """
    zero = jnp.zeros_like(state.rho[i, j])
    if grid.periodic:
        left, right = state.vx[i - 1, j], state.vx[i, j]  # face i - 1 = -1 is the face at x = Lx
    else:
        left = state.vx[i - 1, j] if i > 0 else zero
        right = state.vx[i, j] if i < grid.nx - 1 else zero
    below = state.vz[i, j - 1] if j > 0 else zero
    above = state.vz[i, j] if j < grid.nz - 1 else zero
    return {"rho": state.rho[i, j], "vx": 0.5 * (left + right), "vz": 0.5 * (below + above)}


def period_times(t0, period, k, per: int):
    """t0 + period k / per, exact at whole periods (XLA may rewrite k / per as k * (1 / per))."""
    q, r = k // per, k % per
    return t0 + period * (q + r / per)


def solve(
    state0: State, params: Params, grid: Grid, config: SolverConfig, t0=0.0, start_period=0, carry: Carry | None = None
) -> Solution:
    """Integrate `config.periods` forcing periods (pure JAX; no checks).

    The run's clock starts at `t0`; this piece starts `start_period` periods
    later, from `state0` and, when continuing, the `carry` of the previous
    piece (`solution.carry`). Saved period indices count from `start_period`.
    """
    period = params.period
    t0 = jnp.asarray(t0, dtype=state0.rho.dtype)
    if carry is None:
        if grid.spectral_x:  # the periodic spectral scheme evolves the dealiased band only
            state0 = spectral.project(state0)
        integrals0 = jax.tree_util.tree_map(jnp.zeros_like, Integrals(state0.rho, state0.vx, state0.vz))
        solver_state = None
    else:
        integrals0, solver_state = carry.integrals, carry.solver_state
    y0 = (state0, integrals0)
    start = jnp.asarray(start_period)

    if config.steps_per_period > 0:
        return _solve_segments(y0, solver_state, params, grid, config, t0, start)
    # adaptive steps: snapshots interpolated at the scheduled period ends
    controller = diffrax.PIDController(rtol=config.rtol, atol=config.atol)
    t_start = t0 + period * start
    t_end = t0 + period * (start + config.periods)
    snapshots = diffrax.SubSaveAt(ts=t0 + period * (start + jnp.asarray(config.save_periods, dtype=t0.dtype)))
    subs = [snapshots]
    if config.probe is not None:
        i, j = config.probe
        k = start * config.probe_per_period + jnp.arange(1, config.periods * config.probe_per_period + 1)
        probe_ts = period_times(t0, period, k, config.probe_per_period)
        subs.append(diffrax.SubSaveAt(ts=probe_ts, fn=lambda t, y, args: cell_values(y[0], grid, i, j)))
    subs.append(diffrax.SubSaveAt(t1=True, fn=lambda t, y, args: y[1]))  # final integrals, exact
    meter = diffrax.TqdmProgressMeter(refresh_steps=200) if config.progress else diffrax.NoProgressMeter()
    sol = diffeqsolve(
        model_term(config.method),
        SOLVERS[config.method](),
        t_start,
        t_end,
        period / 64,
        y0,
        args=(params, grid),
        saveat=diffrax.SaveAt(subs=subs, solver_state=True),
        solver_state=solver_state,
        stepsize_controller=controller,
        max_steps=config.max_steps,
        throw=False,
        progress_meter=meter,
        adjoint=config.diffrax_adjoint(),
    )
    (states, integrals), ts = sol.ys[0], sol.ts[0]
    if config.probe is not None:
        probe_t, probe = sol.ts[1], sol.ys[1]
    else:
        probe_t, probe = jnp.zeros((0,)), {}
    return Solution(
        t=ts,
        period_index=start + jnp.asarray(config.save_periods),
        state=states,
        integrals=integrals,
        probe_t=probe_t,
        probe=probe,
        result=sol.result,
        carry=Carry(integrals=jax.tree_util.tree_map(lambda a: a[0], sol.ys[-1]), solver_state=sol.solver_state),
    )


def _first_failure(results):
    """The first result along the leading axis that is not success, else success."""
    failed = jnp.argmax(results != diffrax.RESULTS.successful)
    return jax.tree_util.tree_map(lambda v: v[failed], results)


_BAR = {}


def _progress_tick(done, total):
    """Host side of the progress bar of a fixed-step run: `done` of `total` periods."""
    from tqdm.auto import tqdm

    done, total = int(np.max(done)), int(np.max(total))
    bar = _BAR.get("bar")
    if bar is None or bar.total != total or done <= bar.n - 1:
        if bar is not None:
            bar.close()
        bar = _BAR["bar"] = tqdm(total=total, unit="period", leave=False)
    if done > bar.n:
        bar.update(done - bar.n)
    if done >= total:
        bar.close()
        _BAR.pop("bar", None)


def _fixed_steps(term, solver, y, solver_state, args, step_ts, subs, adjoint):
    """One `diffeqsolve` over the given step times (`StepTo`), saving `subs` and the solver state."""
    return diffeqsolve(
        term, solver, step_ts[0], step_ts[-1], None, y, args=args,
        saveat=diffrax.SaveAt(subs=subs, solver_state=True), solver_state=solver_state,
        stepsize_controller=diffrax.StepTo(ts=step_ts), max_steps=step_ts.shape[0] - 1, throw=False, adjoint=adjoint,
    )


def step_states(state0: State, params: Params, grid: Grid, config: SolverConfig, t0=0.0) -> State:
    """The states at every fixed step of `config.periods` periods from `state0` at `t0`, the start
    included (leading axis: the steps, periods * steps_per_period + 1): `solve`'s steps, each saved."""
    spp = config.steps_per_period
    if spp <= 0:
        raise ValueError("step_states needs fixed steps (steps_per_period > 0)")
    period = params.period
    t0 = jnp.asarray(t0, dtype=state0.rho.dtype)
    term, solver = model_term(config.method), SOLVERS[config.method]()
    args = (params, grid, period / spp)
    step_ts = period_times(t0, period, jnp.arange(config.periods * spp + 1), spp)
    y0 = (state0, Integrals(*(jnp.zeros_like(a) for a in (state0.rho, state0.vx, state0.vz))))
    subs = [diffrax.SubSaveAt(steps=True, fn=lambda t, y, a: y[0])]
    sol = _fixed_steps(term, solver, y0, solver.init(term, step_ts[0], step_ts[1], y0, args), args, step_ts, subs,
                       config.diffrax_adjoint())
    return jax.tree_util.tree_map(lambda a, b: jnp.concatenate([a[None], b]), state0, sol.ys[0])


def _solve_segments(y0, solver_state, params: Params, grid: Grid, config: SolverConfig, t0, start) -> Solution:
    """Fixed steps, saved as a `lax.scan` over segments of K periods (K the gcd of the
    schedule), one `diffeqsolve` per segment that keeps only its end (`SaveAt(t1)`).

    The same steps and states as one long solve saving every K periods
    (`SubSaveAt(steps=...)`): each segment starts from the state and
    first-same-as-last stage where the previous one stopped, on the same global
    step times (bitwise equal to jgran's earlier step-saving solve side by side;
    to rounding against a program built differently, which XLA may fuse and
    round differently). It skips the per-step save bookkeeping of step saving (a
    conditional and a masked write of the whole state every step: 1.15-1.26x
    per step). With `config.progress` each segment runs period by period, with
    a tick of a tqdm bar after each.
    """
    period, spp = params.period, config.steps_per_period
    save_periods = np.asarray(config.save_periods)
    every = int(np.gcd.reduce(np.append(save_periods, config.periods)))
    n_seg = config.periods // every
    term, solver = model_term(config.method), SOLVERS[config.method]()
    args = (params, grid, period / spp)
    adjoint = config.diffrax_adjoint()
    if solver_state is None:
        k = start * spp + jnp.arange(2)
        t_first = period_times(t0, period, k, spp)
        solver_state = solver.init(term, t_first[0], t_first[1], y0, args)
    ppp = config.probe_per_period

    def piece(y, state_s, p0, m):
        """m periods from the run's period p0: (end state, solver state, probe samples, result)."""
        k = p0 * spp + jnp.arange(m * spp + 1)
        step_ts = period_times(t0, period, k, spp)
        subs = [diffrax.SubSaveAt(t1=True)]
        if config.probe is not None:
            i, j = config.probe
            kp = p0 * ppp + jnp.arange(1, m * ppp + 1)
            subs.append(diffrax.SubSaveAt(ts=period_times(t0, period, kp, ppp),
                                          fn=lambda t, yy, a: cell_values(yy[0], grid, i, j)))
        sol = _fixed_steps(term, solver, y, state_s, args, step_ts, subs, adjoint)
        y1 = jax.tree_util.tree_map(lambda a: a[-1], sol.ys[0])
        return y1, sol.solver_state, (sol.ys[1] if config.probe is not None else {}), sol.result

    def segment(carry, s):
        y, state_s = carry
        p0 = start + s * every
        if not config.progress:
            y1, state1, probe, result = piece(y, state_s, p0, every)
        else:  # one period at a time, a tick of the progress bar after each (the same steps)
            def one(c, r):
                y1, s1, pr, res = piece(*c, p0 + r, 1)
                jax.debug.callback(_progress_tick, p0 + r + 1 - start, config.periods)
                return (y1, s1), (pr, res)

            (y1, state1), (probe, results) = jax.lax.scan(one, (y, state_s), jnp.arange(every))
            probe = jax.tree_util.tree_map(lambda a: a.reshape((-1,) + a.shape[2:]), probe)
            result = _first_failure(results)
        return (y1, state1), (y1, probe, result)

    (y_end, state_end), (ends, probes, results) = jax.lax.scan(segment, (y0, solver_state), jnp.arange(n_seg))
    # snapshots: the start and every segment end, then the schedule picked out
    snaps = jax.tree_util.tree_map(lambda a, b: jnp.concatenate([a[None], b]), y0, ends)
    states, integrals = jax.tree_util.tree_map(lambda a: a[save_periods // every], snaps)
    result = _first_failure(results)
    if config.probe is not None:
        kp = start * ppp + jnp.arange(1, config.periods * ppp + 1)
        probe_t = period_times(t0, period, kp, ppp)
        probe = jax.tree_util.tree_map(lambda a: a.reshape((-1,) + a.shape[2:]), probes)
    else:
        probe_t, probe = jnp.zeros((0,)), {}
    return Solution(
        t=period_times(t0, period, (start + jnp.asarray(save_periods)) * spp, spp),
        period_index=start + jnp.asarray(config.save_periods),
        state=states,
        integrals=integrals,
        probe_t=probe_t,
        probe=probe,
        result=result,
        carry=Carry(integrals=y_end[1], solver_state=state_end),
    )


solve_jit = eqx.filter_jit(solve)


def solve_members(state0: State, params, grid, config, t0=0.0, lanes: bool | None = None):
    """`solve` of every member, on this device: vmap, or the members as the fastest array axis (lanes).

    `t0` may be one time or one per member (vmap only). lanes=None: lanes where they apply
    (a shared omega, fixed steps, a shared t0) and pay (`LANES_MIN_MEMBERS` members or more on
    this device), the same numbers to rounding.
    """
    p_axes, s_axes = batch_axes(params), batch_axes(state0)
    t_axis = 0 if jnp.ndim(t0) > 0 else None
    if lanes is None:
        lanes = (np.ndim(params.omega) == 0 and config.steps_per_period > 0 and t_axis is None
                 and batch_size(params, state0) >= LANES_MIN_MEMBERS)
    if not lanes:
        fn = eqx.filter_vmap(lambda s, p, t: solve(s, p, grid, config, t), in_axes=(s_axes, p_axes, t_axis))
        return fn(state0, params, t0)
    n = batch_size(params, state0)
    s_in = jax.tree_util.tree_map(
        lambda a, ax: jnp.moveaxis(a, 0, -1) if ax == 0 else jnp.broadcast_to(a[..., None], a.shape + (n,)), state0, s_axes
    )
    sol = solve(s_in, params, grid, config, t0)
    # fields: (saves, nx, nz, n) -> (n, saves, nx, nz); per-save scalars -> (n, saves)
    move = lambda a: jnp.moveaxis(a, -1, 0) if jnp.ndim(a) else jnp.broadcast_to(a, (n,))  # noqa: E731
    return Solution(
        t=jnp.broadcast_to(sol.t, (n,) + sol.t.shape),
        period_index=jnp.broadcast_to(sol.period_index, (n,) + sol.period_index.shape),
        state=jax.tree_util.tree_map(move, sol.state),
        integrals=jax.tree_util.tree_map(move, sol.integrals),
        probe_t=jnp.broadcast_to(sol.probe_t, (n,) + sol.probe_t.shape),
        probe=jax.tree_util.tree_map(move, sol.probe),
        result=jax.tree_util.tree_map(lambda a: jnp.broadcast_to(a, (n,) + jnp.shape(a)), sol.result),
        carry=jax.tree_util.tree_map(move, sol.carry),
    )


def solve_batch(state0: State, params: Params, grid: Grid, config: SolverConfig, t0=0.0, lanes: bool | None = None,
                devices: Sequence | None = None) -> Solution:
    """`solve` over every batched leaf of `params` (and of `state0`, if batched), in one compiled call.

    Each member's fields, integrals and `result` come back with a leading batch
    axis. All batched leaves must share the batch size (broadcast them first,
    e.g. with `jnp.full`).

    Two layouts, the same numbers (to rounding): `lanes=True` carries the batch
    as the innermost (fastest) array axis and lets the right-hand side
    broadcast over it (up to 2.4x faster on the CPU from 16 members on); it needs
    one clock for all members, so by default it is used when w is shared and
    there are at least `LANES_MIN_MEMBERS` members on a device. Otherwise
    `jax.vmap` (`solve_members`; 1.2-4x faster than lanes for 2-8 members).

    `devices` (e.g. `jax.local_devices()`; default None: the default device
    only): the members are split over as many of them as divide the batch
    size (`jgran.integrate.batch.split_over`), each device running its own members; the numbers
    are bitwise those of one device. On a CPU, `jgran.use_cpu_cores()` before
    any computation makes one device per core (about 1.35-1.5x the throughput
    of XLA's own threading on 2 cores). Reverse-mode `jax.grad` through a
    split solve fails inside diffrax's checkpointed adjoint; differentiate an
    unsplit one.
    """
    n = batch_size(params, state0)
    mesh = None if devices is None else batch_mesh(n, devices)
    return _solve_batch_jit(state0, params, grid, config, t0, lanes, mesh)


def batch_mesh(n: int, devices: Sequence | None = None):
    """A one-axis `Mesh` over as many of `devices` (None: the local ones) as divide `n`; None for one."""
    return members_mesh(jax.local_devices() if devices is None else devices, n)


@eqx.filter_jit
def _solve_batch_jit(state0, params, grid, config, t0, lanes, mesh) -> Solution:
    (p_dyn, p_static), (s_dyn, s_static) = eqx.partition(params, eqx.is_array), eqx.partition(state0, eqx.is_array)

    def local(s_dyn, p_dyn, grid, t0):
        s, p = eqx.combine(s_dyn, s_static), eqx.combine(p_dyn, p_static)
        return solve_members(s, p, grid, config, t0, lanes)

    axes = (batch_axes(s_dyn), batch_axes(p_dyn), None, None)
    return split_over(mesh, local, (s_dyn, p_dyn, grid, jnp.asarray(t0)), axes)


@eqx.filter_jit  # one program (the planner runs before the solve: op by op it compiled ~10)
def _law_max(law, rho_top):
    """max |V0(rho)| over 0 <= rho <= rho_top (257 points), for each member of a batched law."""
    rho = jnp.linspace(0.0, rho_top, 257)
    if any(np.ndim(leaf) > 0 for leaf in jax.tree_util.tree_leaves(law)):
        return eqx.filter_vmap(lambda p: jnp.max(jnp.abs(p(rho))), in_axes=(batch_axes(law),))(law)
    return jnp.max(jnp.abs(law(rho)))


def speed_bound(state0: State, params: Params) -> np.ndarray:
    """An a-priori bound on |v| for the stability estimate.

    |v0| + max V0 (1 + Gamma / sqrt(1 + w^2 tau^2)): the fall speed plus the
    amplitude of the drag-driven response to the forcing (eq. 11).
    """
    rho_max = float(np.max(np.asarray(state0.rho)))
    v0 = _law_max(params.law, jnp.asarray(max(1.2 * rho_max, 1e-3)))
    v_state = max(float(np.max(np.abs(np.asarray(state0.vx)), initial=0.0)), float(np.max(np.abs(np.asarray(state0.vz)), initial=0.0)))
    response = np.abs(np.asarray(params.gamma)) / np.sqrt(1 + (np.asarray(params.omega) * np.asarray(params.tau)) ** 2)
    return np.asarray(v0) * (1 + response) + v_state


def is_batched(params: Params) -> bool:
    return any(np.ndim(leaf) > 0 for leaf in jax.tree_util.tree_leaves(params))


def choose_steps_per_period(method, params: Params, grid: Grid, state0: State, dt=None) -> tuple[int, float]:
    """Steps per forcing period for a fixed-step method, and the stable limit it respects.

    Chosen steps are at least `MIN_STEPS_PER_PERIOD` (the forcing sin(wt) resolved), the floor
    every subcommand applies. A given `dt` is checked against the stability limit (a ValueError
    names the limit) and rounded down so that a whole number of steps fits one period.
    Batched parameters get the step of their most demanding member (`member_steps`).
    """
    spp, limit = member_steps(method, params, grid, state0, dt)
    return max(1, int(spp.max())), float(limit.min())


def member_steps(method, params: Params, grid: Grid, state0: State, dt=None) -> tuple[np.ndarray, np.ndarray]:
    """Each member's own steps per period and stable limit (arrays over the members of batched
    `params`; one entry if unbatched), as `choose_steps_per_period` reckons them."""
    leaves = np.broadcast_arrays(
        *(np.asarray(getattr(params, k), dtype=float) for k in ("omega", "tau", "mu", "te")), speed_bound(state0, params)
    )
    omega, tau, mu, te, vmax = (np.ravel(a) for a in leaves)
    spp, limits = [1] * omega.size, np.empty(omega.size)  # Python ints: absurd numbers give huge counts, refused later
    for m in range(omega.size):
        lim = stability_limit(method, float(grid.dx), float(grid.dz), mu[m], tau[m], te[m], vmax[m],
                              spectral_x=grid.spectral_x)
        if grid.scheme == "upwind":  # its upwind stencils are monotone only below a Courant number
            lim["courant"] = advective_limit(float(grid.dx), float(grid.dz), vmax[m])
            lim["dt_max"] = min(lim["dt_max"], lim["courant"])
        period = 2 * math.pi / omega[m]
        if dt is not None:
            if not (np.isfinite(dt) and dt > 0):
                raise ValueError(f"dt = {dt}: the time step must be a positive number")
            if dt > lim["dt_max"]:
                which = f" (sweep member {m})" if omega.size > 1 else ""
                raise ValueError(
                    f"dt = {dt:g} is unstable{which}: {describe_limit(method, lim)}. "
                    f"Give a smaller --dt, or none to have one chosen."
                )
            spp[m] = max(1, math.ceil(period / dt - 1e-9))
            if grid.scheme == "upwind":
                resolving_steps(period, dt)
        else:  # never fewer steps than resolve the forcing sin(wt), for any caller (run, continuation, Floquet)
            spp[m] = max(MIN_STEPS_PER_PERIOD, math.ceil(period / (SAFETY * lim["dt_max"])))
        limits[m] = lim["dt_max"]
    big = max(spp) >= 2**62
    return np.asarray(spp, dtype=object if big else np.int64), limits


def check_fill(law, fill) -> None:
    """Refuse fills (mean densities, any shape) at or above a cutoff law's rho_c: such a bed is locked."""
    cutoff = getattr(law, "cutoff", None)
    if cutoff is None or np.ndim(cutoff):
        return
    fill = np.asarray(fill, dtype=float)
    if np.any(fill >= float(cutoff)):
        raise ValueError(
            f"mean density {np.max(fill):g} >= rho_c = {float(cutoff):g}: the whole bed is locked (V0 = 0), "
            "nothing can move; choose a mean density below rho_c"
        )


def resolving_steps(period: float, dt: float) -> None:
    """Refuse a step that samples the forcing sin(wt) fewer than `MIN_STEPS_PER_PERIOD` times a period."""
    if period / dt < MIN_STEPS_PER_PERIOD * (1 - 1e-9):
        raise ValueError(
            f"dt = {dt:g} gives {period / dt:.3g} steps per forcing period, fewer than the {MIN_STEPS_PER_PERIOD} "
            f"that resolve the forcing sin(wt): give --dt <= {period / MIN_STEPS_PER_PERIOD:.4g}, or none to have one chosen"
        )


def planned_steps(method, params: Params, grid: Grid, state0: State, dt, periods: int, max_steps: int | None = None,
                  per_member: bool = False):
    """`choose_steps_per_period` for a run of `periods` periods, refusing (ValueError, one line) numbers
    for which no usable step exists and runs of more than `max_steps` steps. **Returns:** (spp, limit);
    with `per_member`, (spp, limit, each member's own spp) (`member_steps`, floor included)."""
    with warnings.catch_warnings(), np.errstate(all="ignore"):
        warnings.simplefilter("ignore")
        try:
            member_spp, limits = member_steps(method, params, grid, state0, dt)  # refuses an unstable dt
        except (ArithmeticError, FloatingPointError) as e:
            raise ValueError(
                f"no stable time step exists for these numbers ({type(e).__name__} in the stability estimate): "
                "some parameter, the spacing --dx or the density is outside any usable range"
            ) from None
    spp, limit = int(member_spp.max()), float(limits.min())
    if dt is not None:
        resolving_steps(float(np.min(2 * np.pi / np.asarray(params.omega, dtype=float))), dt)
    spp = max(spp, MIN_STEPS_PER_PERIOD)
    if not (math.isfinite(limit) or limit == math.inf) or limit <= 0:
        raise ValueError(f"the stability estimate gave dt <= {limit}: some parameter is outside any usable range")
    n_steps = periods * spp
    if max_steps is not None and n_steps > max_steps:
        raise ValueError(
            f"{periods} periods at {spp if spp < 10**6 else f'{float(spp):.3g}'} steps each is {float(n_steps):.3g} steps "
            f"(stable dt <= {limit:.3g}), "
            f"more than the {max_steps:.0e} this tool will take on: use fewer --periods, a coarser --dx, "
            "or gentler parameters"
        )
    if per_member:
        return spp, limit, np.maximum(member_spp, MIN_STEPS_PER_PERIOD)
    return spp, limit


@dataclasses.dataclass
class Run:
    """A finished simulation: the solution plus everything needed to read it."""

    solution: Solution
    grid: Grid
    params: Params
    config: SolverConfig
    dt: float | None
    t0: float = 0.0

    @property
    def final_state(self) -> State:
        return jax.tree_util.tree_map(lambda a: a[..., -1, :, :], self.solution.state)


def save_schedule(periods: int, save_every: int, average_periods: int, dense: int = 0, tail: int = 0) -> tuple:
    """Period indices at which the state is saved: 0, every `save_every`, the averaging window and the
    end; also each of the first `dense` and of the last `tail` periods (reproduce's time series)."""
    marks = set(range(0, periods + 1, save_every)) | {periods, max(periods - average_periods, 0)}
    marks |= set(range(0, min(dense, periods) + 1)) | set(range(max(periods - tail, 0), periods + 1))
    return tuple(sorted(marks))


#: IMEX methods written and validated for the centred scheme only: their explicit part is not SSP, so the
#: upwind (robust) scheme's positivity, proved for SSP steps (ssprk3, euler, imex-ssp3), does not hold.
CENTRED_ONLY_METHODS = ("imex-ars232", "imex-ark324", "imex-ars443")


def check_method_scheme(method: str, grid: Grid) -> None:
    """Refuse a method the grid's scheme does not support (one-line ValueError, before any compile)."""
    if grid.scheme == "upwind" and method in CENTRED_ONLY_METHODS:
        raise ValueError(f"method {method} with the robust (upwind) scheme: its positivity holds for SSP steps only "
                         "(ssprk3, euler, imex-ssp3), and this IMEX method's explicit part is not SSP; give "
                         "--method imex-ssp3 (or ssprk3), or --scheme centred")


def check_run_numbers(method, grid: Grid, **counts) -> str:
    """The method (None: the scheme's default) and the run's counts (periods, average_periods, ...:
    positive integers, the averaging window within the run), checked for a run or a sweep."""
    method = default_method(grid) if method is None else method
    if method not in METHODS:
        raise ValueError(f"method = {method!r}: choose one of {', '.join(METHODS)}")
    check_method_scheme(method, grid)
    for name, v in counts.items():
        if isinstance(v, bool) or not isinstance(v, (int, np.integer)) or v < 1:
            raise ValueError(f"{name} = {v!r}: must be a positive integer")
    if counts.get("average_periods", 0) > counts.get("periods", math.inf):
        raise ValueError(f"average_periods = {counts['average_periods']} exceeds periods = {counts['periods']}")
    return method


def plan(
    state0: State,
    params: Params,
    grid: Grid,
    *,
    periods: int = 200,
    method: str | None = None,
    dt: float | None = None,
    save_every: int = 1,
    average_periods: int = 4,
    probe: Sequence[int] | None = None,
    probe_per_period: int = 32,
    rtol: float = 1e-6,
    atol: float = 1e-9,
    progress: bool | None = None,
    max_steps: int | None = None,
) -> tuple[SolverConfig, float | None, float | None]:
    """Check a run's input and choose its `SolverConfig`, host side, before any compile.

    The arguments are `simulate`'s, and `max_steps`: refuse a fixed-step run of
    more steps (checked before the save schedule is built). **Returns:**
    `(config, dt, limit)`: the step used and the stable limit of the estimate
    (both None for the adaptive tsit5). Raises `ValueError` with what to change.
    """
    method = check_run_numbers(method, grid, periods=periods, save_every=save_every, average_periods=average_periods)
    check_params(params, grid)
    check_state(state0, grid)
    if not is_batched(params):
        check_fill(params.law, np.mean(np.asarray(state0.rho)))
    if probe is not None:
        i, j = (int(v) for v in probe)
        if not (0 <= i < grid.nx and 0 <= j < grid.nz):
            raise ValueError(f"probe cell {probe} is outside the grid ({grid.nx} x {grid.nz} cells)")
        probe = (i, j)

    if method == "tsit5":
        if dt is not None:
            raise ValueError("method tsit5 chooses its own steps; give --dt only with euler or rk3")
        spp, dt_used, limit = 0, None, None
        n_steps_est = periods * 64
    else:
        spp, limit = planned_steps(method, params, grid, state0, dt, periods, max_steps)
        dt_used = float(np.min(np.asarray(params.period))) / spp
        n_steps_est = periods * spp
    config = SolverConfig(
        method=method,
        periods=int(periods),
        steps_per_period=int(spp),
        save_periods=save_schedule(int(periods), int(save_every), int(average_periods)),
        probe=probe,
        probe_per_period=int(probe_per_period),
        rtol=float(rtol),
        atol=float(atol),
        progress=bool(n_steps_est > 20000 if progress is None else progress),
    )
    return config, dt_used, limit


def simulate(
    state0: State,
    params: Params,
    grid: Grid,
    *,
    periods: int = 200,
    method: str | None = None,
    dt: float | None = None,
    save_every: int = 1,
    average_periods: int = 4,
    probe: Sequence[int] | None = None,
    probe_per_period: int = 32,
    rtol: float = 1e-6,
    atol: float = 1e-9,
    progress: bool | None = None,
    t0: float = 0.0,
    check: bool = True,
) -> Run:
    """Run model B from `state0` for a whole number of forcing periods.

    **Arguments:**

    - `state0`, `params`, `grid`: the initial fields, physical parameters and grid.
    - `periods`: number of forcing periods 2 pi / w to integrate.
    - `method`: `"euler"` (explicit, 1st order), `"rk3"` (Bogacki-Shampine,
      3rd order; the paper's two methods), `"ssprk3"` (Shu-Osher SSP, 3rd
      order), `"tsit5"` (adaptive, 5th order), or an IMEX method (viscosity and drag
      implicit, the step set by sound and advection only: `"imex-ssp3"`, 3rd order, SSP,
      for either scheme; `"imex-ars232"`, 2nd order, centred, the cheapest step; `"imex-ark324"` and
      `"imex-ars443"`, 3rd order, centred; docs/schemes.md). None: `default_method(grid)`,
      rk3 for the centred scheme, ssprk3 for the upwind one.
    - `dt`: fixed step; refused if unstable; rounded down to divide the period.
      Chosen from the stability estimate (`jgran.integrate.timestep`) when None.
    - `save_every`: keep a snapshot every this many periods (and the last).
    - `average_periods`: make sure the window for period averages is saved.
    - `probe`: a cell (i, j) whose rho, vx, vz are sampled `probe_per_period`
      times per period.
    - `rtol`, `atol`: tolerances of the adaptive method.
    - `progress`: show a progress bar (default: for runs over 20000 steps).

    **Returns:** a `Run`. Raises `ValueError` on bad input, before compiling,
    and `BlowUpError` if the state goes bad.
    """
    config, dt_used, _ = plan(state0, params, grid, periods=periods, method=method, dt=dt, save_every=save_every,
                              average_periods=average_periods, probe=probe, probe_per_period=probe_per_period,
                              rtol=rtol, atol=atol, progress=progress)
    solution = solve_jit(state0, params, grid, config, t0)
    run = Run(solution=solution, grid=grid, params=params, config=config, dt=dt_used, t0=float(t0))
    if check and not is_batched(params):
        check_solution(solution, grid, law=params.law)
    return run
