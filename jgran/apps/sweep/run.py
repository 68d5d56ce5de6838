"""The run loop of `sweep`: members in step groups and chunks, each chunk over its segments through
the one batch runner (`jgran.integrate.batch`), failures located afterwards (`jgran.integrate.health`).
"""

from __future__ import annotations

import dataclasses
import sys
import time
from typing import Sequence

import diffrax
import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
from jax.sharding import Mesh, PartitionSpec

from ...analysis.diagnostics import (
    MAIN_FRACTION,
    convection_amplitude,
    roll_counts as member_roll_counts,
    lid_residual,
    streamfunction,
    window_mean,
)
from ...core.grid import Grid
from ...core.params import Params, check_params
from ...core.state import State, check_state
from ...integrate.batch import (
    AXIS,
    batch_axes,
    members_mesh,
    place,
    split_over,
    to_host,
)
from ...integrate.health import (
    FAILED,
    FINISHED,
    bad_cells,
    is_periodic,
    locate_failure,
    nonfinite,
    result_message,
)
from ...integrate.checkpoint import MAX_STEPS  # steps of one sweep member, as `jgran run` allows
from ...integrate.solve import (
    check_run_numbers,
    SolverConfig,
    check_fill,
    planned_steps,
    save_schedule,
    solve_members,
)
from .members import (
    STATE_NAMES,
    pad_members,
    take_members,
    batched_params,
    batched_state,
    member_table,
    parameter_path,
)
from .result import SweepResult


def segment_length(periods: int, average_periods: int, segments: int) -> int:
    """The divisor of `periods` closest to periods / segments that still holds the averaging window."""
    if segments <= 1:
        return periods
    target = periods / segments
    divisors = [d for d in range(max(average_periods, 1), periods + 1) if periods % d == 0]
    return min(divisors, key=lambda d: (abs(d - target), -d))


def segment_config(method, length, steps_per_period, average_periods, rtol, atol, max_steps) -> SolverConfig:
    """The SolverConfig of one segment: saves only its start, the start of its averaging window, its end."""
    return SolverConfig(
        method=method,
        periods=int(length),
        steps_per_period=int(steps_per_period),
        save_periods=save_schedule(int(length), int(length), int(average_periods)),
        rtol=float(rtol),
        atol=float(atol),
        max_steps=int(max_steps),
    )


# --------------------------------------------------------------------------------------------------
# the compiled segment
# --------------------------------------------------------------------------------------------------


def _segment_summary(sol, grid, k0, k1):
    """One member's segment, reduced on the device: final state, window means, psi, amplitude, health."""
    mean = window_mean(sol, k0, k1)
    psi = streamfunction(mean.jx, grid)
    final = jax.tree_util.tree_map(lambda a: a[-1], sol.state)
    bad = bad_cells(final, is_periodic(grid))
    return {
        "state": final,
        "rho_mean": mean.rho,
        "jx_mean": mean.jx,
        "jz_mean": mean.jz,
        "psi": psi,
        "amplitude": convection_amplitude(psi),
        "lid_residual": lid_residual(psi),
        "bad": jnp.any(bad),
        "nonfinite": nonfinite(final),
        "cell": jnp.argmax(bad.ravel()),
        "stopped": sol.result != diffrax.RESULTS.successful,
        "result": sol.result,
    }


@eqx.filter_jit
def _run_segment(state, params, t0, grid, config, k0, k1, mesh):
    """Every member of a chunk over one segment (the one batch runner), reduced per member; split
    over `mesh` (None: one device).

    The layout is `solve_members`' own choice: the members as the fastest array axis (lanes) when
    they share one clock (`params.omega` and `t0` scalars, fixed steps: `shared_leaves` makes them
    so), else vmap, each member on its own clock t0 (one per member)."""
    dynamic, static = eqx.partition(params, eqx.is_array)

    def local(state, dynamic, t0, grid):
        sol = solve_members(state, eqx.combine(dynamic, static), grid, config, t0)
        return jax.vmap(lambda m: _segment_summary(m, grid, k0, k1))(sol)

    t_axis = 0 if jnp.ndim(t0) else None
    return split_over(mesh, local, (state, dynamic, t0, grid), (0, batch_axes(dynamic), t_axis, None))


def shared_leaves(params: Params) -> Params:
    """The chunk's params with every member-axis leaf whose members all hold one value (bitwise) made
    a scalar again: the members then share it, and with a shared omega one clock (the lanes layout of
    `solve_members`, ~1.6x the vmap layout on the CPU). Host numpy in, host numpy out."""

    def shrink(a):
        if isinstance(a, np.ndarray) and a.ndim == 1 and a.size and a.dtype.itemsize in (1, 2, 4, 8):
            bits = np.ascontiguousarray(a).view(f"u{a.dtype.itemsize}")
            if np.all(bits == bits[0]):
                return a[:1].reshape(())  # a 0-d array: still a traced leaf, not a compiled-in constant
        return a

    return jax.tree_util.tree_map(shrink, params)


def device_mesh(devices=None) -> Mesh | None:
    """A one-axis mesh over `devices` (default: every device of every process); None for a single device."""
    return members_mesh(devices)


# --------------------------------------------------------------------------------------------------
# the sweep
# --------------------------------------------------------------------------------------------------


def progress_bar(total, enabled, desc, unit="segment"):
    if not enabled or total < 1:
        return None
    try:
        from tqdm.auto import tqdm
    except ImportError:  # pragma: no cover - tqdm is a dependency
        return None
    return tqdm(total=total, desc=desc, unit=unit, file=sys.stderr, leave=True, dynamic_ncols=True)




def _check_size(size: int, grid: Grid) -> None:
    """Refuse, before allocating anything, a sweep whose results alone would not fit in memory."""
    from ...integrate.checkpoint import MEMORY_FRACTION, physical_memory

    per_member = 8 * (4 * (grid.nx + 1) * (grid.nz + 1) + 64)  # mean fields, psi and the scalars, float64
    ram = physical_memory()
    if ram and size * per_member > MEMORY_FRACTION * ram:
        raise ValueError(
            f"{size} members on {grid.nx} x {grid.nz} cells hold {size * per_member / 2**30:.3g} GiB of results, more than "
            f"the {MEMORY_FRACTION * ram / 2**30:.3g} GiB allowed here: sweep fewer values (or several sweeps)"
        )


def _check_members(bparams: Params, grid: Grid, per_member: dict, size: int) -> None:
    """`check_params` over the batch; a refusal names the first member it refuses and its values
    (not the whole broadcast batch)."""
    try:
        check_params(bparams, grid)
    except ValueError as e:
        if size == 1:
            raise
        for m in range(size):
            try:
                check_params(take_members(bparams, m), grid)
            except ValueError as one:
                vals = ", ".join(f"{n} = {float(v[m]):g}" for n, v in per_member.items())
                raise ValueError(f"sweep member {m} ({vals}): {one}") from None
        raise e


def _check_fill(params: Params, per_member: dict, mean_density, state0, size: int) -> None:
    """The members' fills, checked as `jgran run` checks one (`jgran.integrate.solve.check_fill`): each member's
    fill against its own rho_c where rho_c is swept, naming the first locked member."""
    if state0 is not None:
        fill = np.mean(np.asarray(state0.rho), axis=(-2, -1))
    else:
        fill = per_member.get("mean_density", mean_density)
    if "rho_c" not in per_member:
        check_fill(params.law, fill)
        return
    fill = np.broadcast_to(np.asarray(fill, dtype=float), (size,))
    locked = np.nonzero(fill >= per_member["rho_c"])[0]
    if locked.size:
        m = int(locked[0])
        vals = ", ".join(f"{n} = {float(v[m]):g}" for n, v in per_member.items())
        raise ValueError(
            f"sweep member {m} ({vals}): mean density {fill[m]:g} >= rho_c = {float(per_member['rho_c'][m]):g}: "
            f"the whole bed is locked (V0 = 0), nothing can move (locked at rho_c = "
            f"{', '.join(f'{v:g}' for v in np.unique(np.asarray(per_member['rho_c'])[locked]))}); "
            "sweep rho_c above the mean density, or lower --mean-density"
        )


def _default_chunk(size, n_dev, grid, config, memory_limit):
    cells = sum(a * b for a, b in grid.shapes.values())
    n_saved = len(config.save_periods)
    per_member = 8 * cells * (2 * n_saved + 24)  # saves of state + integrals, and the solver's working copies
    chunk = max(1, int(memory_limit // per_member))
    padded = -(-size // n_dev) * n_dev
    chunk = max(n_dev, (min(chunk, padded) // n_dev) * n_dev)
    return chunk


#: Members whose own planned steps per period differ by more than this factor run in separate
#: groups (one compile each), so that a member is not stepped at another's much finer step.
STEP_GROUP_RATIO = 2.0


def step_groups(member_spp, ratio: float = STEP_GROUP_RATIO) -> list[np.ndarray]:
    """Members (indices) grouped by their steps per period: sorted, a new group begins where a
    member needs more than `ratio` times the steps of its group's first. One group (all
    members, in order) when they are all within the ratio."""
    member_spp = np.asarray(member_spp)
    order = np.argsort(member_spp, kind="stable")
    groups, start = [], 0
    for k in range(1, order.size + 1):
        if k == order.size or member_spp[order[k]] > ratio * member_spp[order[start]]:
            groups.append(np.sort(order[start:k]))
            start = k
    return groups if len(groups) > 1 else [np.arange(member_spp.size)]


def sweep(
    grid: Grid,
    params: Params | None = None,
    values=None,
    *,
    product: bool = True,
    state0: State | None = None,
    mean_density=0.35,
    noise=1e-3,
    seed=0,
    periods: int = 200,
    average_periods: int = 4,
    method: str | None = None,
    dt: float | None = None,
    steps_per_period: int | None = None,
    segments: int = 10,
    chunk_size: int | None = None,
    devices: Sequence | None = None,
    progress: bool | None = None,
    locate_failures: bool = True,
    min_fraction: float = 0.05,
    rtol: float = 1e-6,
    atol: float = 1e-9,
    max_steps: int = 1_000_000,
    memory_limit: float = 2**31,
) -> SweepResult:
    """Run a batch of parameter values of model B in one compiled, vectorised (and sharded) call.

    **Arguments:**

    - `grid`, `params`: the model; `params` holds the values not swept
      (default `Params()`), with scalar leaves.
    - `values`: what to sweep: an array of Gamma values, or a dict
      `{name: values}` with names of `Params` fields (`gamma`, `omega`, `tau`,
      `mu`, `te`), law leaves (`beta`, `rho_c`, `alpha`, ...; see
      `parameter_path`) or `mean_density` (one initial state per value).
    - `product`: with two names, sweep their product (True) or zip them.
    - `state0`: the initial state of every member (default `initial_state(grid,
      mean_density, noise, seed)`); may be batched (members first).
    - `periods`, `average_periods`: forcing periods to integrate, and how many
      at the end are averaged for the mean flow.
    - `method`, `dt`: as `jgran.integrate.solve.simulate`; one step per member's period
      fraction for the whole batch, chosen for its most demanding member.
    - `steps_per_period`: force the step count per period (no stability check).
    - `segments`: cut the run into about this many equal segments (progress,
      amplitude history, failure checks between them).
    - `chunk_size`: members per compiled call (default: all, unless the memory
      estimate exceeds `memory_limit` bytes); rounded up to a multiple of the
      device count.
    - `devices`: devices to split the batch over (default: all visible, every
      process; one device: no sharding).
    - `progress`: show a progress bar (default: when stderr is a terminal).
    - `locate_failures`: re-run each failed member alone to find the step and
      cell of its failure.
    - `min_fraction`: the smallest roll counted, relative to max |psi|.

    **Returns:** a `SweepResult`. Raises `ValueError` for bad input before compiling.
    """
    start = time.perf_counter()
    params = Params() if params is None else params
    plan = _plan_sweep(grid, params, values, product, state0, mean_density, noise, seed, periods, average_periods,
                       method, dt, steps_per_period, segments, rtol, atol, max_steps)
    devs = list(jax.devices() if devices is None else devices)
    if not devs:
        raise ValueError("devices is empty: give at least one device, or None for all")
    if chunk_size is not None and (isinstance(chunk_size, bool) or int(chunk_size) < 1):
        raise ValueError(f"chunk_size = {chunk_size!r}: must be a positive integer")
    mesh = device_mesh(devs)
    n_dev = len(devs) if mesh is not None else 1
    one = devs[0] if mesh is None else None  # no mesh: everything committed to this one device
    pieces = []  # (member indices, config, chunk) of every compiled call, group by group
    for g, cfg in zip(plan.groups, plan.configs):
        chunk = _default_chunk(g.size, n_dev, grid, cfg, memory_limit) if chunk_size is None else -(-int(chunk_size) // n_dev) * n_dev
        pieces += [(g[lo:lo + chunk], cfg, chunk) for lo in range(0, g.size, chunk)]

    acc = _Accumulator(grid, plan.size, plan.n_seg)
    show = (sys.stderr.isatty() if progress is None else bool(progress)) and jax.process_index() == 0
    bar = progress_bar(len(pieces) * plan.n_seg, show, f"sweep of {plan.size} ({n_dev} device{'s' if n_dev > 1 else ''})")
    try:
        for idx, cfg, chunk in pieces:
            _run_chunk(plan, acc, idx, cfg, chunk, mesh, one, bar)
    finally:
        if bar is not None:
            bar.close()
    _mark_failures(plan, acc, locate_failures)
    return _result(plan, acc, min_fraction, time.perf_counter() - start, n_dev)


@dataclasses.dataclass
class _Plan:
    """A sweep's members and steps, checked and chosen before anything is compiled."""

    grid: Grid
    shape: tuple
    axes: dict
    per_member: dict
    size: int
    bparams: Params
    bstate: State
    spp: int  # the batch's steps per period (0: adaptive)
    groups: list  # member indices run together (similar own steps)
    configs: list  # one segment config per group
    config: SolverConfig  # the most demanding group's
    length: int  # periods per segment
    n_seg: int
    k0: int  # the averaging window, as save indices of a segment
    k1: int
    period: np.ndarray  # each member's forcing period
    periods: int
    average_periods: int
    product: bool


def _plan_sweep(grid, params, values, product, state0, mean_density, noise, seed, periods, average_periods,
                method, dt, steps_per_period, segments, rtol, atol, max_steps) -> _Plan:
    """Check a sweep's input and choose its members, steps, step groups and segments (host side).

    The same checks as `jgran.integrate.solve.plan` for a single run (`check_run_numbers`, `check_params`,
    `check_state`, `planned_steps`), over every member."""
    method = check_run_numbers(method, grid, periods=periods, average_periods=average_periods, segments=segments)
    shape, axes, per_member = member_table(values, product)
    for name in per_member:
        if name not in STATE_NAMES:
            parameter_path(name, params)  # raises for an unknown name
    size = int(np.prod(shape))
    _check_size(size, grid)
    _check_fill(params, per_member, mean_density, state0, size)
    bparams = batched_params(params, per_member, size)
    _check_members(bparams, grid, per_member, size)
    bstate = batched_state(grid, state0, per_member, size, mean_density, noise, seed)
    check_state(State(*(np.asarray(getattr(bstate, f)) for f in ("rho", "vx", "vz"))), grid)

    member_spp = None  # each member's own planned steps, where the plan is jgran's
    if method == "tsit5":
        if dt is not None or steps_per_period:
            raise ValueError("method tsit5 chooses its own steps; give dt or steps_per_period only with euler or rk3")
        spp = 0
    elif steps_per_period is not None:
        if isinstance(steps_per_period, bool) or int(steps_per_period) < 1:
            raise ValueError(f"steps_per_period = {steps_per_period!r}: must be a positive integer")
        spp = int(steps_per_period)
    else:
        spp, _, member_spp = planned_steps(method, bparams, grid, bstate, dt, periods, MAX_STEPS, per_member=True)
    # members far apart in their own step (e.g. a map over omega and Gamma) run in groups of their own
    groups = step_groups(member_spp) if member_spp is not None else [np.arange(size)]
    group_spp = [spp] if len(groups) == 1 else [int(member_spp[g].max()) for g in groups]
    length = segment_length(periods, average_periods, segments)
    configs = [segment_config(method, length, s, average_periods, rtol, atol, max_steps) for s in group_spp]
    config = configs[int(np.argmax(group_spp))]
    k0, k1 = len(config.save_periods) - 2, len(config.save_periods) - 1
    if average_periods < length:
        k0 = config.save_periods.index(length - average_periods)
    return _Plan(grid=grid, shape=tuple(shape), axes=axes, per_member=per_member, size=size, bparams=bparams,
                 bstate=bstate, spp=spp, groups=groups, configs=configs, config=config, length=length,
                 n_seg=periods // length, k0=k0, k1=k1, period=2 * np.pi / np.asarray(bparams.omega),
                 periods=int(periods), average_periods=int(average_periods), product=bool(product))


class _Accumulator:
    """The host arrays a sweep fills, chunk by chunk (NaN until a member finishes)."""

    def __init__(self, grid: Grid, size: int, n_seg: int):
        nx, nz = grid.nx, grid.nz
        self.out = {
            "rho_mean": np.full((size, nx, nz), np.nan),
            "jx_mean": np.full((size,) + grid.shapes["vx"], np.nan),
            "jz_mean": np.full((size,) + grid.shapes["vz"], np.nan),
            "psi": np.full((size, nx + 1, nz + 1), np.nan),
            "amplitude": np.full(size, np.nan),
            "lid_residual": np.full(size, np.nan),
        }
        self.final = {f: np.zeros((size,) + grid.shapes[f]) for f in ("rho", "vx", "vz")}
        self.history = np.full((size, n_seg), np.nan)
        self.status = np.zeros(size, dtype=np.int8)
        self.failed_time = np.full(size, np.nan)
        self.failed_after = np.full(size, np.nan)
        self.failed_cell = np.full((size, 2), -1, dtype=int)
        self.reason = np.array([""] * size, dtype=object)
        self.failed_segment = {}  # member -> (segment index, host state at its start, diffrax result or None (success), cell, config)
        self.steps = np.zeros(size, dtype=int)


def _run_chunk(plan: _Plan, acc: _Accumulator, idx, cfg, chunk, mesh, one, bar) -> None:
    """One chunk of members (padded to `chunk`) through all segments; a member that goes bad is
    recorded with the state at the start of its segment, and restarted from its initial state."""
    batch_spec, shared_spec = PartitionSpec(AXIS), PartitionSpec()
    grid_dev = place(plan.grid, mesh, shared_spec, one)
    n = idx.size
    acc.steps[idx] = cfg.steps_per_period
    s_host = pad_members(take_members(plan.bstate, idx), chunk)
    per_host = pad_members(plan.period[idx], chunk)
    p_host = shared_leaves(pad_members(take_members(plan.bparams, idx), chunk))
    p_dev = jax.tree_util.tree_map(
        lambda a: place(a, mesh, batch_spec if np.ndim(a) else shared_spec, one) if eqx.is_array(a) else a, p_host)
    clock = per_host if np.ndim(p_host.omega) else per_host[0]  # a shared omega: one clock for all members
    s_dev = place(s_host, mesh, batch_spec, one)
    dead = np.zeros(chunk, dtype=bool)
    for k in range(plan.n_seg):
        t0 = place(np.asarray(k * plan.length * clock), mesh, batch_spec if np.ndim(clock) else shared_spec, one)
        res = _run_segment(s_dev, p_dev, t0, grid_dev, cfg, plan.k0, plan.k1, mesh)
        bad = to_host(res["bad"]) | to_host(res["stopped"])
        acc.history[idx, k] = to_host(res["amplitude"])[:n]
        new = np.nonzero(bad & ~dead)[0]
        if new.size:
            rows = [m for m in new if m < n]
            if rows:
                s_start = jax.tree_util.tree_map(to_host, s_dev)
                results, stopped, cells = jax.tree_util.tree_map(to_host, res["result"]), to_host(res["stopped"]), to_host(res["cell"])
                for m in rows:
                    acc.failed_segment[int(idx[m])] = (k, take_members(s_start, m), jax.tree_util.tree_map(lambda a: np.asarray(a[m]), results) if stopped[m] else None, int(cells[m]), cfg)
            dead[new] = True
            # a dead member restarts from its initial state: it is discarded anyway, and a NaN
            # state would keep an adaptive solver rejecting steps up to max_steps
            s_next = jax.tree_util.tree_map(to_host, res["state"])
            s_next = jax.tree_util.tree_map(lambda a, b: np.where(dead.reshape((-1,) + (1,) * (a.ndim - 1)), b, a), s_next, s_host)
            s_dev = place(s_next, mesh, batch_spec, one)
        else:
            s_dev = res["state"]
        if bar is not None:
            bar.update(1)
            ok_amp = acc.history[:, k][np.isfinite(acc.history[:, k])]
            bar.set_postfix(failed=len(acc.failed_segment), max_amp=f"{ok_amp.max():.3g}" if ok_amp.size else "-")
    for key in acc.out:
        acc.out[key][idx] = to_host(res[key])[:n]
    for f in acc.final:
        acc.final[f][idx] = to_host(getattr(res["state"], f))[:n]


def _mark_failures(plan: _Plan, acc: _Accumulator, locate_failures: bool) -> None:
    """Failed members: located to the step and cell (a re-run alone, `locate_failure`), or to their
    segment; their results blanked (NaN), the rest kept."""
    for m, (k, s_start, result, cell, cfg) in sorted(acc.failed_segment.items()):
        acc.status[m] = FAILED
        t_start = k * plan.length * plan.period[m]
        t_end = (k + 1) * plan.length * plan.period[m]
        if locate_failures:
            p_m = take_members(plan.bparams, m)
            p_m = jax.tree_util.tree_map(lambda a: jnp.asarray(a) if eqx.is_array(a) else a, p_m)
            s_m = State(*(jnp.asarray(getattr(s_start, f)) for f in ("rho", "vx", "vz")))
            acc.failed_time[m], acc.failed_after[m], acc.failed_cell[m], acc.reason[m] = locate_failure(
                s_m, p_m, t_start, plan.grid, cfg, t_end)
        else:
            acc.failed_time[m], acc.failed_after[m] = t_end, t_start
            acc.failed_cell[m] = (cell // plan.grid.nz, cell % plan.grid.nz)
            acc.reason[m] = result_message(result) if result is not None else "bad state at the end of the segment"
        for key in acc.out:
            acc.out[key][m] = np.nan
        for f in acc.final:
            acc.final[f][m] = np.nan
        acc.history[m, k:] = np.nan


def roll_counts(psi, ok, grid: Grid, fractions) -> list[np.ndarray]:
    """`count_rolls(psi[m], grid, f)` of every member m for each f of `fractions` (-1 where not `ok`), by
    `jgran.analysis.diagnostics.roll_counts` (no flood fill: ~0.9 s of a 64-member sweep skipped)."""
    out = [np.full(len(psi), -1, dtype=int) for _ in fractions]
    for m in np.nonzero(ok)[0]:
        for k, n in enumerate(member_roll_counts(psi[m], grid, fractions)):
            out[k][m] = n
    return out


def _result(plan: _Plan, acc: _Accumulator, min_fraction: float, wall_time: float, n_dev: int) -> SweepResult:
    grid, out, size = plan.grid, acc.out, plan.size

    n_rolls, n_main = roll_counts(out["psi"], acc.status == FINISHED, grid, (min_fraction, MAIN_FRACTION))
    return SweepResult(
        names=tuple(plan.axes),
        axes=plan.axes,
        values=plan.per_member,
        shape=plan.shape,
        amplitude=out["amplitude"],
        n_rolls=n_rolls,
        n_main_rolls=n_main,
        status=acc.status,
        failed_time=acc.failed_time,
        failed_after=acc.failed_after,
        failed_cell=acc.failed_cell,
        reason=acc.reason,
        lid_residual=out["lid_residual"],
        history=acc.history,
        history_periods=np.arange(1, plan.n_seg + 1) * plan.length,
        rho_mean=out["rho_mean"],
        jx_mean=out["jx_mean"],
        jz_mean=out["jz_mean"],
        psi=out["psi"],
        final_state=State(**acc.final),
        grid=grid,
        params=plan.bparams,
        config=plan.config,
        dt=plan.period / acc.steps if plan.spp else np.full(size, np.nan),
        periods=plan.periods,
        average_periods=plan.average_periods,
        wall_time=wall_time,
        devices=n_dev,
        product=plan.product,
        steps_per_period=acc.steps,
    )
