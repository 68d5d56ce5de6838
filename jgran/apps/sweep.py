"""Parameter sweeps of model B: a whole bifurcation diagram in one compiled, vectorised call.

`sweep` runs a batch of members through `jgran.solve.solve` under `vmap`: the
vibration strength Gamma by default, any scalar leaf of `Params` (law leaves
such as `beta`, `rho_c`, `alpha` included), the mean density of the initial
state, one at a time, zipped, or the product of two. The batch axis is split
over every visible device (`jax.shard_map` over a one-axis `Mesh`, inputs
placed with `NamedSharding`), so the same call runs on one CPU, one GPU or a
multi-host cluster, and gives the same numbers on each.

Time is cut into `segments` of equal length. Each segment is one call of the
same compiled function, continuing from the previous segment's final state;
between segments the host records each member's convection amplitude (a
convergence history and the progress display) and which members went bad. A
member that blows up only marks itself: `vmap` keeps members independent, so
its NaNs never reach the others. Its failure is then located to the step by
re-running that member alone over the segment in which it failed.

`continuation` steps Gamma up and then down, each member starting from the
previous one's final state (hysteresis: a subcritical onset shows two
branches). `onset_analysis` decides from the amplitudes whether the mean flow
appears at a sharp threshold or grows smoothly from Gamma = 0.
"""

from __future__ import annotations

import dataclasses
import math
import sys
import time
from typing import Callable, Mapping, Sequence

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
from jax.sharding import Mesh, PartitionSpec

from ..analysis.diagnostics import MAIN_FRACTION, convection_amplitude, count_rolls, lid_residual, streamfunction, window_mean
from ..core.grid import Grid
from ..core.laws import with_optional_leaves
from ..files.io import sweep_dataset  # noqa: F401  (the sweep file is io's; re-exported, as documented)
from ..core.params import NUMBERS, SLIP_LENGTHS, Params, check_params, number_path, numbers
from ..integrate.health import bad_cells, is_periodic, locate_failure, nonfinite, result_message  # noqa: F401  (bad_cells, locate_failure: jgran.sweep's, as before)
from ..integrate.batch import AXIS, members_mesh, place, solve_members, split_over, to_host  # noqa: F401  (to_host: jgran.sweep's)
from ..integrate.solve import METHODS, save_schedule, SolverConfig, check_fill, default_method, planned_steps
from ..core.state import State, check_state, initial_state

PARAM_NAMES = NUMBERS  # the model's own numbers; law leaves are resolved from the law
STATE_NAMES = ("mean_density",)
FINISHED, FAILED = 0, 1
STATUS_MEANINGS = ("finished", "failed")


# --------------------------------------------------------------------------------------------------
# what a sweep returns
# --------------------------------------------------------------------------------------------------


@dataclasses.dataclass
class SweepResult:
    """Per-member results of a sweep; every array has the flat member axis first.

    `shape` is the sweep's own shape (`(n,)`, or `(n1, n2)` for a product);
    `reshape(a)` folds a member axis into it. Members are ordered as
    `np.meshgrid(..., indexing="ij")` orders a product.

    **Fields:**

    - `names`, `axes`: the swept names and, for each, its values along its own
      axis (for a zipped sweep, the member values).
    - `values`: name -> (members,) value of every member.
    - `amplitude`: max |psi| of the mean mass flux over the last
      `average_periods` periods (NaN for failed members).
    - `n_rolls`: number of rolls (`jgran.diagnostics.count_rolls`; -1 if failed);
      `n_main_rolls`: of those, the main ones (at least `MAIN_FRACTION` of max |psi|).
    - `status`: `FINISHED` (0) or `FAILED` (1); `failed_time` (the first step
      at which the state was bad), `failed_after` (the last time it was known
      good), `failed_cell` (i, j), `reason`.
    - `lid_residual`: periodicity of the averaging window (0 if exactly periodic).
    - `history`: (members, segments) amplitude of each segment's last window;
      `history_periods` the period at which each segment ends.
    - `rho_mean` (members, nx, nz), `jx_mean` (members,) + grid.shapes["vx"], `jz_mean`
      (members, nx, nz-1) on the staggered grid, `psi` (members, nx+1, nz+1).
    - `final_state`: the State at the end, batched (NaN for failed members; their fields and
      amplitude too, while `history` keeps the segments before the failure).
    - `grid`, `params` (every leaf batched), `config` (the segment's; of the finest-stepped
      group where members run in groups of their own step), `dt` and `steps_per_period`
      (members,), `periods`, `average_periods`, `wall_time`, `devices`.
    """

    names: tuple
    axes: dict
    values: dict
    shape: tuple
    amplitude: np.ndarray
    n_rolls: np.ndarray
    status: np.ndarray
    failed_time: np.ndarray
    failed_after: np.ndarray
    failed_cell: np.ndarray
    reason: np.ndarray
    lid_residual: np.ndarray
    history: np.ndarray
    history_periods: np.ndarray
    rho_mean: np.ndarray
    jx_mean: np.ndarray
    jz_mean: np.ndarray
    psi: np.ndarray
    final_state: State
    grid: Grid
    params: Params
    config: SolverConfig
    dt: np.ndarray
    periods: int
    average_periods: int
    wall_time: float
    devices: int
    product: bool = True
    steps_per_period: np.ndarray | None = None
    n_main_rolls: np.ndarray | None = None

    @property
    def size(self) -> int:
        return int(self.amplitude.shape[0])

    @property
    def ok(self) -> np.ndarray:
        """True for members that finished."""
        return self.status == FINISHED

    def reshape(self, a):
        """Fold the leading member axis of `a` into the sweep's shape."""
        a = np.asarray(a)
        return a.reshape(tuple(self.shape) + a.shape[1:])

    def member(self, k: int) -> dict:
        """The scalar results of member k, as a dict (values, amplitude, rolls, status...)."""
        out = {name: float(v[k]) for name, v in self.values.items()}
        out.update(
            amplitude=float(self.amplitude[k]),
            n_rolls=int(self.n_rolls[k]),
            status=STATUS_MEANINGS[int(self.status[k])],
            lid_residual=float(self.lid_residual[k]),
        )
        if self.status[k] == FAILED:
            out.update(
                failed_time=float(self.failed_time[k]),
                failed_after=float(self.failed_after[k]),
                failed_cell=tuple(int(c) for c in self.failed_cell[k]),
                reason=str(self.reason[k]),
            )
        return out

    def failures(self) -> list[str]:
        """One line per failed member: values, time, cell, reason."""
        lines = []
        for k in np.nonzero(self.status == FAILED)[0]:
            vals = ", ".join(f"{n} = {float(v[k]):g}" for n, v in self.values.items())
            i, j = self.failed_cell[k]
            lines.append(
                f"member {k} ({vals}) failed at t = {self.failed_time[k]:.6g} (good until t = {self.failed_after[k]:.6g}), "
                f"cell (i, j) = ({i}, {j}): {self.reason[k]}"
            )
        return lines


# --------------------------------------------------------------------------------------------------
# building the batch
# --------------------------------------------------------------------------------------------------


def parameter_path(name: str, params: Params) -> Callable:
    """`where` function (for `eqx.tree_at`) of a swept name: `jgran.params.number_path` (a Params
    number, a law leaf by its name or dotted path; optional law numbers that are off included,
    `batched_params` makes them leaves), with the sweep's own names in the error."""
    try:
        return number_path(name, params)
    except ValueError:
        known = list(STATE_NAMES) + [n for n in numbers(params) if not n.startswith("law.")]
        raise ValueError(f"cannot sweep {name!r}: not a scalar parameter of this model (law {type(params.law).__name__}); "
                         f"choose one of {', '.join(known)}") from None


def _as_values(values) -> dict:
    if values is None:
        raise ValueError("give the values to sweep: an array of Gamma values or a dict {name: values}")
    if not isinstance(values, Mapping):
        values = {"gamma": values}
    out = {}
    for name, v in values.items():
        a = np.asarray(v, dtype=float)
        if a.ndim == 0:
            a = a[None]
        if a.ndim != 1 or a.size == 0:
            raise ValueError(f"sweep values of {name!r} must be a non-empty 1-D sequence (got shape {a.shape})")
        key = str(name).replace("-", "_")
        if not np.all(np.isfinite(a) | ((a == np.inf) & (key in SLIP_LENGTHS))):  # a slip length may be inf: free-slip
            raise ValueError(f"sweep values of {name!r} must be finite (got {a})")
        out[str(name).replace("-", "_")] = a
    return out


def member_table(values, product: bool = True) -> tuple[tuple, dict, dict]:
    """(shape, axes, per-member values) of a sweep specification.

    A product of up to two names (`indexing="ij"` order), or with
    `product=False` a zip of any number of equally long value lists.
    """
    axes = _as_values(values)
    names = tuple(axes)
    if product:
        if len(names) > 2:
            raise ValueError(f"a product sweep takes at most two names (got {', '.join(names)}); use product=False to zip them")
        grids = np.meshgrid(*axes.values(), indexing="ij")
        shape = grids[0].shape
        return shape, axes, {n: g.ravel() for n, g in zip(names, grids)}
    sizes = {a.size for a in axes.values()}
    if len(sizes) != 1:
        raise ValueError(f"zipped sweep values must all have the same length (got {', '.join(f'{n}: {a.size}' for n, a in axes.items())})")
    return (sizes.pop(),), axes, dict(axes)


def batched_params(params: Params, per_member: dict, size: int) -> Params:
    """Every scalar array leaf of `params` broadcast to (size,), then the swept leaves set (host numpy)."""

    def widen(x):
        if eqx.is_array(x):
            if np.ndim(x) != 0:
                raise ValueError(
                    f"a Params leaf of shape {np.shape(x)} is already batched: give a scalar model and pass the swept values to sweep()"
                )
            return np.full((size,), np.asarray(x, dtype=float))
        return x

    swept = [n.replace("-", "_").removeprefix("law.") for n in per_member]
    params = eqx.tree_at(lambda p: p.law, params, with_optional_leaves(params.law, swept))
    out = jax.tree_util.tree_map(widen, params)
    for name, v in per_member.items():
        if name in STATE_NAMES:
            continue
        out = eqx.tree_at(parameter_path(name, params), out, np.asarray(v, dtype=float))
    return out


def batched_state(grid: Grid, state0: State | None, per_member: dict, size: int, mean_density, noise, seed) -> State:
    """The initial states of the members, (size, ...) host numpy: one shared state, or one per mean density."""
    if "mean_density" in per_member:
        if state0 is not None:
            raise ValueError("give either state0 or a mean_density sweep, not both (the sweep builds its own initial states)")
        md = np.asarray(per_member["mean_density"], dtype=float)
        if np.any(md <= 0):
            raise ValueError(f"mean_density values must be positive (got {md})")
        states = jax.vmap(lambda m: initial_state(grid, m, noise, seed))(jnp.asarray(md))
        return jax.tree_util.tree_map(np.asarray, states)
    if state0 is None:
        state0 = initial_state(grid, mean_density, noise, seed)
    check_state(state0, grid)
    if np.ndim(state0.rho) == 3:
        if np.shape(state0.rho)[0] != size:
            raise ValueError(f"a batched state0 has {np.shape(state0.rho)[0]} members, the sweep {size}")
        return jax.tree_util.tree_map(np.asarray, state0)
    return jax.tree_util.tree_map(lambda a: np.broadcast_to(np.asarray(a), (size,) + np.shape(a)).copy(), state0)


def _take(tree, idx):
    return jax.tree_util.tree_map(lambda a: a[idx] if eqx.is_array(a) else a, tree)


def _pad(tree, size):
    """Pad the member axis to `size` by repeating the last member (padding is discarded afterwards)."""

    def pad(a):
        if not eqx.is_array(a):
            return a
        n = a.shape[0]
        if n == size:
            return a
        return np.concatenate([a, np.repeat(a[-1:], size - n, axis=0)], axis=0)

    return jax.tree_util.tree_map(pad, tree)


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
        "result": sol.result._value,
    }


@eqx.filter_jit
def _run_segment(state, params, t0, grid, config, k0, k1, mesh):
    """Every member of a chunk over one segment (the one batch runner, vmap layout: each member
    on its own clock t0), reduced per member; split over `mesh` (None: one device)."""
    dynamic, static = eqx.partition(params, eqx.is_array)

    def local(state, dynamic, t0, grid):
        sol = solve_members(state, eqx.combine(dynamic, static), grid, config, t0, lanes=False)
        return jax.vmap(lambda m: _segment_summary(m, grid, k0, k1))(sol)

    return split_over(mesh, local, (state, dynamic, t0, grid), (0, 0, 0, None))


def device_mesh(devices=None) -> Mesh | None:
    """A one-axis mesh over `devices` (default: every device of every process); None for a single device."""
    return members_mesh(devices)


_place = place  # the sweep's old name


# --------------------------------------------------------------------------------------------------
# the sweep
# --------------------------------------------------------------------------------------------------


def _progress_bar(total, enabled, desc, unit="segment"):
    if not enabled or total < 1:
        return None
    try:
        from tqdm.auto import tqdm
    except ImportError:  # pragma: no cover - tqdm is a dependency
        return None
    return tqdm(total=total, desc=desc, unit=unit, file=sys.stderr, leave=True, dynamic_ncols=True)


MAX_STEPS = 10**9  # steps of one sweep member, as `jgran run` allows


def _check_size(size: int, grid: Grid) -> None:
    """Refuse, before allocating anything, a sweep whose results alone would not fit in memory."""
    from ..integrate.checkpoint import MEMORY_FRACTION, physical_memory

    per_member = 8 * (4 * (grid.nx + 1) * (grid.nz + 1) + 64)  # mean fields, psi and the scalars, float64
    ram = physical_memory()
    if ram and size * per_member > MEMORY_FRACTION * ram:
        raise ValueError(
            f"{size} members on {grid.nx} x {grid.nz} cells hold {size * per_member / 2**30:.3g} GiB of results, more than "
            f"the {MEMORY_FRACTION * ram / 2**30:.3g} GiB allowed here: sweep fewer values (or several sweeps)"
        )


def _check_fill(params: Params, per_member: dict, mean_density, state0) -> None:
    """The members' fills, checked as `jgran run` checks one (`jgran.solve.check_fill`)."""
    if "rho_c" in per_member:
        return
    if state0 is not None:
        fill = np.mean(np.asarray(state0.rho), axis=(-2, -1))
    else:
        fill = per_member.get("mean_density", mean_density)
    check_fill(params.law, fill)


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
    - `method`, `dt`: as `jgran.solve.simulate`; one step per member's period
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
    method = default_method(grid) if method is None else method
    if method not in METHODS:
        raise ValueError(f"method = {method!r}: choose one of {', '.join(METHODS)}")
    for name, v in (("periods", periods), ("average_periods", average_periods), ("segments", segments)):
        if isinstance(v, bool) or not isinstance(v, (int, np.integer)) or v < 1:
            raise ValueError(f"{name} = {v!r}: must be a positive integer")
    if average_periods > periods:
        raise ValueError(f"average_periods = {average_periods} exceeds periods = {periods}")
    shape, axes, per_member = member_table(values, product)
    for name in per_member:
        if name not in STATE_NAMES:
            parameter_path(name, params)  # raises for an unknown name
    size = int(np.prod(shape))
    _check_size(size, grid)
    _check_fill(params, per_member, mean_density, state0)
    bparams = batched_params(params, per_member, size)
    check_params(bparams, grid)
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
    period = 2 * np.pi / np.asarray(bparams.omega)
    length = segment_length(periods, average_periods, segments)
    n_seg = periods // length
    configs = [segment_config(method, length, s, average_periods, rtol, atol, max_steps) for s in group_spp]
    config = configs[int(np.argmax(group_spp))]
    k0, k1 = len(config.save_periods) - 2, len(config.save_periods) - 1
    if average_periods < length:
        k0 = config.save_periods.index(length - average_periods)

    devs = list(jax.devices() if devices is None else devices)
    if not devs:
        raise ValueError("devices is empty: give at least one device, or None for all")
    mesh = device_mesh(devs)
    n_dev = len(devs) if mesh is not None else 1
    one = devs[0] if mesh is None else None  # no mesh: everything committed to this one device
    if chunk_size is not None and (isinstance(chunk_size, bool) or int(chunk_size) < 1):
        raise ValueError(f"chunk_size = {chunk_size!r}: must be a positive integer")
    pieces = []  # (member indices, config, chunk) of every compiled call, group by group
    for g, cfg in zip(groups, configs):
        chunk = _default_chunk(g.size, n_dev, grid, cfg, memory_limit) if chunk_size is None else -(-int(chunk_size) // n_dev) * n_dev
        pieces += [(g[lo:lo + chunk], cfg, chunk) for lo in range(0, g.size, chunk)]
    n_chunks = len(pieces)
    batch_spec, shared_spec = PartitionSpec(AXIS), PartitionSpec()
    grid_dev = _place(grid, mesh, shared_spec, one)

    nx, nz = grid.nx, grid.nz
    out = {
        "rho_mean": np.full((size, nx, nz), np.nan),
        "jx_mean": np.full((size,) + grid.shapes["vx"], np.nan),
        "jz_mean": np.full((size,) + grid.shapes["vz"], np.nan),
        "psi": np.full((size, nx + 1, nz + 1), np.nan),
        "amplitude": np.full(size, np.nan),
        "lid_residual": np.full(size, np.nan),
    }
    final = {f: np.zeros((size,) + grid.shapes[f]) for f in ("rho", "vx", "vz")}
    history = np.full((size, n_seg), np.nan)
    status = np.zeros(size, dtype=np.int8)
    failed_time = np.full(size, np.nan)
    failed_after = np.full(size, np.nan)
    failed_cell = np.full((size, 2), -1, dtype=int)
    reason = np.array([""] * size, dtype=object)
    failed_segment = {}  # member -> (segment index, host state at its start, code, cell, config)
    steps = np.zeros(size, dtype=int)

    show = (sys.stderr.isatty() if progress is None else bool(progress)) and jax.process_index() == 0
    bar = _progress_bar(n_chunks * n_seg, show, f"sweep of {size} ({n_dev} device{'s' if n_dev > 1 else ''})")
    try:
        for idx, cfg, chunk in pieces:
            n = idx.size
            steps[idx] = cfg.steps_per_period
            p_host = _pad(_take(bparams, idx), chunk)
            s_host = _pad(_take(bstate, idx), chunk)
            per_host = _pad(period[idx], chunk)
            p_dev = _place(p_host, mesh, batch_spec, one)
            s_dev = _place(s_host, mesh, batch_spec, one)
            dead = np.zeros(chunk, dtype=bool)
            for k in range(n_seg):
                t0 = _place(k * length * per_host, mesh, batch_spec, one)
                res = _run_segment(s_dev, p_dev, t0, grid_dev, cfg, k0, k1, mesh)
                bad = to_host(res["bad"]) | (to_host(res["result"]) != 0)
                amp = to_host(res["amplitude"])
                history[idx, k] = amp[:n]
                new = np.nonzero(bad & ~dead)[0]
                if new.size:
                    rows = [m for m in new if m < n]
                    if rows:
                        s_start = jax.tree_util.tree_map(to_host, s_dev)
                        codes, cells = to_host(res["result"]), to_host(res["cell"])
                        for m in rows:
                            failed_segment[int(idx[m])] = (k, _take(s_start, m), int(codes[m]), int(cells[m]), cfg)
                    dead[new] = True
                    # a dead member restarts from its initial state: it is discarded anyway, and a NaN
                    # state would keep an adaptive solver rejecting steps up to max_steps
                    s_next = jax.tree_util.tree_map(to_host, res["state"])
                    s_next = jax.tree_util.tree_map(lambda a, b: np.where(dead.reshape((-1,) + (1,) * (a.ndim - 1)), b, a), s_next, s_host)
                    s_dev = _place(s_next, mesh, batch_spec, one)
                else:
                    s_dev = res["state"]
                if bar is not None:
                    bar.update(1)
                    ok_amp = history[:, k][np.isfinite(history[:, k])]
                    bar.set_postfix(failed=len(failed_segment), max_amp=f"{ok_amp.max():.3g}" if ok_amp.size else "-")
            for key in out:
                out[key][idx] = to_host(res[key])[:n]
            for f in final:
                final[f][idx] = to_host(getattr(res["state"], f))[:n]
    finally:
        if bar is not None:
            bar.close()

    for m, (k, s_start, code, cell, cfg) in sorted(failed_segment.items()):
        status[m] = FAILED
        t_start = k * length * period[m]
        t_end = (k + 1) * length * period[m]
        if locate_failures:
            p_m = _take(bparams, m)
            p_m = jax.tree_util.tree_map(lambda a: jnp.asarray(a) if eqx.is_array(a) else a, p_m)
            s_m = State(*(jnp.asarray(getattr(s_start, f)) for f in ("rho", "vx", "vz")))
            failed_time[m], failed_after[m], failed_cell[m], reason[m] = locate_failure(s_m, p_m, t_start, grid, cfg, t_end)
        else:
            failed_time[m], failed_after[m] = t_end, t_start
            failed_cell[m] = (cell // nz, cell % nz)
            reason[m] = result_message(code) if code else "bad state at the end of the segment"
        for key in out:
            out[key][m] = np.nan
        for f in final:
            final[f][m] = np.nan
        history[m, k:] = np.nan
    n_rolls = np.array(
        [count_rolls(out["psi"][m], grid, min_fraction) if status[m] == FINISHED else -1 for m in range(size)], dtype=int
    )
    return SweepResult(
        names=tuple(axes),
        axes=axes,
        values=per_member,
        shape=tuple(shape),
        amplitude=out["amplitude"],
        n_rolls=n_rolls,
        n_main_rolls=np.array([count_rolls(out["psi"][m], grid, MAIN_FRACTION) if status[m] == FINISHED else -1
                               for m in range(size)], dtype=int),
        status=status,
        failed_time=failed_time,
        failed_after=failed_after,
        failed_cell=failed_cell,
        reason=reason,
        lid_residual=out["lid_residual"],
        history=history,
        history_periods=np.arange(1, n_seg + 1) * length,
        rho_mean=out["rho_mean"],
        jx_mean=out["jx_mean"],
        jz_mean=out["jz_mean"],
        psi=out["psi"],
        final_state=State(**final),
        grid=grid,
        params=bparams,
        config=config,
        dt=period / steps if spp else np.full(size, np.nan),
        periods=int(periods),
        average_periods=int(average_periods),
        wall_time=time.perf_counter() - start,
        devices=n_dev,
        product=bool(product),
        steps_per_period=steps,
    )


def subset(result: SweepResult, index) -> SweepResult:
    """The members `index` (indices or a boolean mask) of a sweep, as a one-axis sweep of their own."""
    idx = np.arange(result.size)[np.asarray(index)]
    take = lambda a: np.asarray(a)[idx]  # noqa: E731
    values = {n: take(v) for n, v in result.values.items()}
    fields = {
        f.name: take(getattr(result, f.name))
        for f in dataclasses.fields(result)
        if isinstance(getattr(result, f.name), np.ndarray) and getattr(result, f.name).shape[:1] == (result.size,)
    }
    return dataclasses.replace(
        result,
        values=values,
        axes=dict(values),
        shape=(idx.size,),
        product=len(values) == 1,
        final_state=jax.tree_util.tree_map(take, result.final_state),
        params=jax.tree_util.tree_map(lambda a: take(a) if eqx.is_array(a) else a, result.params),
        **fields,
    )


# --------------------------------------------------------------------------------------------------
# continuation in Gamma
# --------------------------------------------------------------------------------------------------


@dataclasses.dataclass
class Continuation:
    """Two branches of a continuation: Gamma stepped up from the initial state, then back down.

    Each member starts from the previous member's final state and runs
    `periods` periods; a failed member's successor restarts from the initial
    state. Arrays are in the order run (`gamma_up` ascending, `gamma_down`
    descending).
    """

    gamma_up: np.ndarray
    amplitude_up: np.ndarray
    n_rolls_up: np.ndarray
    status_up: np.ndarray
    gamma_down: np.ndarray
    amplitude_down: np.ndarray
    n_rolls_down: np.ndarray
    status_down: np.ndarray
    periods: int
    steps_per_period: int
    wall_time: float

    def branches(self):
        """(gamma ascending, amplitude up, amplitude down) on the common Gamma values (NaN where missing)."""
        g = np.unique(np.concatenate([self.gamma_up, self.gamma_down]))
        up = np.full(g.size, np.nan)
        down = np.full(g.size, np.nan)
        up[np.searchsorted(g, self.gamma_up)] = self.amplitude_up
        if self.gamma_down.size:
            down[np.searchsorted(g, self.gamma_down)] = self.amplitude_down
        return g, up, down

    def hysteresis(self, rel_tol: float = 0.05) -> dict:
        """Where the up and down branches differ by more than `rel_tol` of the largest amplitude.

        **Returns:** a dict with `max_rel_difference`, the Gamma values where the
        branches differ (`gamma_split`) and `hysteresis` (bool).
        """
        g, up, down = self.branches()
        both = np.isfinite(up) & np.isfinite(down)
        if not both.any():
            return {"max_rel_difference": math.nan, "gamma_split": [], "hysteresis": False, "rel_tol": rel_tol}
        scale = np.nanmax(np.abs(np.concatenate([up[both], down[both]]))) or 1.0
        rel = np.abs(up - down) / scale
        split = g[both & (rel > rel_tol)]
        return {
            "max_rel_difference": float(np.nanmax(rel[both])),
            "gamma_split": [float(x) for x in split],
            "hysteresis": bool(split.size),
            "rel_tol": rel_tol,
        }


def continuation(
    grid: Grid,
    params: Params | None = None,
    gamma=None,
    *,
    state0: State | None = None,
    mean_density=0.35,
    noise=1e-3,
    seed=0,
    periods: int = 100,
    average_periods: int = 4,
    method: str | None = None,
    dt: float | None = None,
    steps_per_period: int | None = None,
    down: bool = True,
    chunk_size: int | None = None,
    device=None,
    progress: bool | None = None,
    min_fraction: float = 0.05,
) -> Continuation:
    """Continuation in Gamma, up and then down, each member from the previous one's final state.

    A sequential chain of one-member `sweep`s on one device: they share one
    compiled segment (one step size for the whole chain, chosen for the
    largest Gamma), so only the first member compiles.

    **Arguments:** as `sweep`, with `gamma` the values (run in ascending order,
    then descending if `down`), `periods` per member, and `device` the device
    to run on (default the first local one).

    **Returns:** a `Continuation`.
    """
    start = time.perf_counter()
    params = Params() if params is None else params
    g = np.unique(np.asarray(_as_values(gamma)["gamma"], dtype=float))
    method = default_method(grid) if method is None else method
    if method != "tsit5" and steps_per_period is None:
        probe = batched_params(params, {"gamma": g}, g.size)
        check_params(probe, grid)
        s_probe = initial_state(grid, mean_density, noise, seed) if state0 is None else state0
        check_state(s_probe, grid)
        steps_per_period, _ = planned_steps(method, probe, grid, s_probe, dt, periods, MAX_STEPS)
    fresh = initial_state(grid, mean_density, noise, seed) if state0 is None else state0
    devices = [jax.local_devices()[0] if device is None else device]
    order = list(g) + (list(g[::-1]) if down else [])
    show = (sys.stderr.isatty() if progress is None else bool(progress)) and jax.process_index() == 0
    bar = _progress_bar(len(order), show, "continuation", unit="member")
    rows = []
    state = fresh
    try:
        for gam in order:
            r = sweep(
                grid, params, {"gamma": [gam]}, state0=state, periods=periods, average_periods=average_periods,
                method=method, steps_per_period=steps_per_period or None, segments=1, chunk_size=chunk_size,
                devices=devices, progress=False, min_fraction=min_fraction, locate_failures=False,
            )
            rows.append((gam, float(r.amplitude[0]), int(r.n_rolls[0]), int(r.status[0])))
            state = fresh if r.status[0] == FAILED else jax.tree_util.tree_map(lambda a: jnp.asarray(a[0]), r.final_state)
            if bar is not None:
                bar.update(1)
                bar.set_postfix(gamma=f"{gam:.3g}", amp=f"{rows[-1][1]:.3g}")
    finally:
        if bar is not None:
            bar.close()
    up, dn = rows[: g.size], rows[g.size:]

    def cols(rs):
        if not rs:
            return np.zeros(0), np.zeros(0), np.zeros(0, dtype=int), np.zeros(0, dtype=np.int8)
        a = list(zip(*rs))
        return np.asarray(a[0]), np.asarray(a[1]), np.asarray(a[2], dtype=int), np.asarray(a[3], dtype=np.int8)

    gu, au, nu, su = cols(up)
    gd, ad, nd, sd = cols(dn)
    return Continuation(gu, au, nu, su, gd, ad, nd, sd, int(periods), int(steps_per_period or 0), time.perf_counter() - start)


# --------------------------------------------------------------------------------------------------
# the onset of convection
# --------------------------------------------------------------------------------------------------


def _linear_fit(x, y):
    """Least squares y = a x + b: (a, b), their covariance, and the residuals."""
    A = np.stack([x, np.ones_like(x)], axis=1)
    coef, *_ = np.linalg.lstsq(A, y, rcond=None)
    res = y - A @ coef
    dof = max(x.size - 2, 1)
    s2 = float(res @ res) / dof
    cov = s2 * np.linalg.pinv(A.T @ A)  # pinv: an ill-conditioned range (e.g. Gamma 0.01..0.05) is not an error
    return coef, cov, res


def onset_analysis(
    gamma,
    amplitude,
    ok=None,
    *,
    floor: float | None = None,
    small: float | None = None,
    min_points: int = 4,
    floor_factor: float = 10.0,
    local_window: int = 7,
) -> dict:
    """Sharp threshold or smooth growth? Decide from a sweep's amplitudes A(Gamma).

    Two models are fitted to the members with Gamma <= `small` (default: the
    lowest third of the swept range):

    - smooth: A = c Gamma^p, a straight line in log-log (a forced, "streaming"
      mean flow has p = 2: the forcing is linear in Gamma, the mean flux
      quadratic);
    - sharp (supercritical): A^2 = k (Gamma - Gamma_c), a straight line in
      (Gamma, A^2), with Gamma_c and its standard error from the covariance of
      the fit (delta method).

    A threshold inside the range shows as members at the numerical floor
    (A <= `floor_factor` * `floor`, where `floor` is the amplitude at
    Gamma = 0 when known) below a Gamma where A rises; then the sharp model is
    fitted on the first resolved members above it. If every member is
    resolved and the power law fits, the verdict is `"smooth"`.

    **Returns:** a dict: `verdict` ("smooth", "sharp" or "unclear"), the power
    law (`exponent`, `exponent_err`, `prefactor`, `power_rms` of its log
    residuals), the threshold fit (`gamma_c`, `gamma_c_err`, `slope`,
    `threshold_rms` of its relative residuals in A), the fit ranges, local
    exponents d ln A / d ln Gamma (least-squares slopes over `local_window`
    neighbouring members), and a sentence `summary`.
    """
    gamma = np.asarray(gamma, dtype=float)
    amp = np.asarray(amplitude, dtype=float)
    ok = np.ones(gamma.shape, bool) if ok is None else np.asarray(ok, bool)
    keep = ok & np.isfinite(amp) & (gamma > 0)
    order = np.argsort(gamma[keep])
    g, a = gamma[keep][order], amp[keep][order]
    out = {"n_members": int(g.size), "floor": None if floor is None else float(floor)}
    if g.size < min_points:
        out.update(verdict="unclear", summary=f"only {g.size} usable members: too few to judge the onset")
        return out
    floor_level = floor_factor * float(floor) if floor is not None and floor > 0 else 0.0
    resolved = a > floor_level
    small = g[0] + (g[-1] - g[0]) / 3 if small is None else float(small)

    # threshold inside the range: unresolved members below, resolved above
    threshold_inside = (not resolved[0]) and resolved.any()
    if threshold_inside:
        first = int(np.argmax(resolved))
        window = np.arange(first, min(first + max(min_points, 6), g.size))
    else:
        window = np.nonzero((g <= small) & resolved)[0]
        if window.size < min_points:
            window = np.nonzero(resolved)[0][:min_points]
    gw, aw = g[window], a[window]
    if gw.size < 2 or np.count_nonzero(aw > 0) < 2:
        out.update(verdict="unclear", summary=(
            f"only {int(np.count_nonzero(resolved))} of {g.size} members rise above the numerical floor"
            + (f" (10 x the Gamma = 0 amplitude {floor:.3g})" if floor_level else "")
            + ": no mean flow to fit an onset to"))
        return out
    out["fit_range"] = [float(gw[0]), float(gw[-1])]
    out["fit_points"] = int(gw.size)

    # smooth: ln A = p ln Gamma + ln c
    pos = aw > 0
    (p, lnc), cov, res = _linear_fit(np.log(gw[pos]), np.log(aw[pos]))
    out.update(exponent=float(p), exponent_err=float(np.sqrt(cov[0, 0])), prefactor=float(np.exp(lnc)),
               power_rms=float(np.sqrt(np.mean(res**2))))

    # sharp: A^2 = k Gamma + b, Gamma_c = -b / k
    (k, b), cov2, _ = _linear_fit(gw, aw**2)
    gc = -b / k if k != 0 else math.nan
    grad = np.array([b / k**2, -1.0 / k]) if k != 0 else np.array([math.nan, math.nan])
    gc_err = float(np.sqrt(grad @ cov2 @ grad))
    model = np.sqrt(np.clip(k * (gw - gc), 0.0, None))
    out.update(gamma_c=float(gc), gamma_c_err=gc_err, slope=float(k),
               threshold_rms=float(np.sqrt(np.mean(((aw - model) / aw) ** 2))))

    # local exponents over the whole range: slope of ln A against ln Gamma over `local_window` neighbours
    lg, la = np.log(g[resolved]), np.log(a[resolved])
    if lg.size >= 3:
        h = max(1, min(local_window, lg.size) // 2)
        slopes = [np.polyfit(lg[max(0, i - h): i + h + 1], la[max(0, i - h): i + h + 1], 1)[0] for i in range(lg.size)]
        out["local_exponent"] = {"gamma": [float(x) for x in np.exp(lg)], "exponent": [float(x) for x in slopes], "window": 2 * h + 1}

    if threshold_inside:
        out["verdict"] = "sharp"
        out["summary"] = (
            f"sharp onset: A is at the numerical floor below Gamma = {g[int(np.argmax(resolved))]:.3g}; "
            f"A^2 = k (Gamma - Gamma_c) on {gw[0]:.3g}..{gw[-1]:.3g} gives Gamma_c = {gc:.3f} +- {gc_err:.3f}"
        )
    elif out["power_rms"] < 0.1 and p > 0 and out["power_rms"] <= out["threshold_rms"]:
        out["verdict"] = "smooth"
        out["summary"] = (
            f"no threshold: A > 0 down to the smallest Gamma = {g[0]:.3g} and grows as a power law, "
            f"A = {np.exp(lnc):.3g} Gamma^{p:.3f} (+- {out['exponent_err']:.3f}) on {gw[0]:.3g}..{gw[-1]:.3g} "
            f"(rms log residual {out['power_rms']:.2g}); the threshold model A^2 = k (Gamma - Gamma_c) fits worse "
            f"(rms relative residual {out['threshold_rms']:.2g}, formal Gamma_c = {gc:.3f} +- {gc_err:.3f})"
        )
    else:
        out["verdict"] = "unclear"
        out["summary"] = (
            f"neither model is clearly preferred on {gw[0]:.3g}..{gw[-1]:.3g}: power law p = {p:.3f} "
            f"(rms log residual {out['power_rms']:.2g}), threshold Gamma_c = {gc:.3f} +- {gc_err:.3f} "
            f"(rms relative residual {out['threshold_rms']:.2g})"
        )
    return out


# --------------------------------------------------------------------------------------------------
# files and pictures
# --------------------------------------------------------------------------------------------------


def plot_bifurcation(ds, path, insets: int = 4, onset: dict | None = None, paper_gamma_c: float | None = 1.5, dpi: int = 100):
    """The bifurcation diagram of a Gamma sweep: amplitude against Gamma, with inset mean flows.

    Top: the mean-flow streamlines of `insets` members spread over the range.
    Bottom left: max|psi| against Gamma (colour: number of rolls; failed
    members as red crosses; continuation branches if present; the paper's
    Gamma_c). Bottom right: the same in log-log with the power-law fit of
    `onset_analysis`.
    """
    import matplotlib
    import matplotlib.ticker

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from ..plots.plot import draw_mean_flow

    if "gamma" not in ds.dims:
        raise ValueError("plot_bifurcation needs a sweep with a 'gamma' dimension")
    other = [d for d in ds["amplitude"].dims if d != "gamma"]
    line = ds.isel({d: 0 for d in other}) if other else ds
    g = line["gamma"].values
    amp = line["amplitude"].values
    ok = line["status"].values == FINISHED
    rolls = line["n_rolls"].values

    fig = plt.figure(figsize=(11, 7.6))
    n_in = max(1, min(insets, int(ok.sum()) or 1))
    top = fig.add_gridspec(1, n_in, left=0.05, right=0.98, top=0.95, bottom=0.60, wspace=0.25)
    local = (onset or {}).get("local_exponent")
    ratios = [1.6, 1, 0.75] if local else [1.6, 1]
    bottom = fig.add_gridspec(1, len(ratios), left=0.07, right=0.98, top=0.50, bottom=0.08, width_ratios=ratios, wspace=0.3)
    candidates = np.nonzero(ok)[0]
    picks = candidates[np.unique(np.round(np.linspace(0, candidates.size - 1, n_in)).astype(int))] if candidates.size else []
    for n, k in enumerate(picks):
        ax = fig.add_subplot(top[0, n])
        member = line.isel(gamma=int(k))
        member.attrs.update(gamma=float(g[k]), n_rolls=int(rolls[k]), amplitude=float(amp[k]))
        draw_mean_flow(ax, member, title=f"Γ = {g[k]:.3g}: {int(rolls[k])} rolls, max|ψ| = {amp[k]:.2g}")
        ax.tick_params(labelsize=7)
        ax.xaxis.label.set_size(8)
        ax.yaxis.label.set_size(8)

    ax = fig.add_subplot(bottom[0, 0])
    r_lo, r_hi = (int(rolls[ok].min()), int(rolls[ok].max())) if ok.any() else (0, 1)
    cmap = plt.get_cmap("viridis", r_hi - r_lo + 1)
    sc = ax.scatter(g[ok], amp[ok], c=rolls[ok], cmap=cmap, vmin=r_lo - 0.5, vmax=r_hi + 0.5, s=18, zorder=3, label="sweep (from rest)")
    if (~ok).any():
        ax.plot(g[~ok], np.zeros((~ok).sum()), "rx", ms=7, label="failed")
    if "amplitude_up" in ds and "gamma" in ds["amplitude_up"].dims:
        ax.plot(g, ds["amplitude_up"].values, "-", color="tab:orange", lw=2.2, zorder=4, alpha=0.8, label="continuation, Γ up")
        ax.plot(g, ds["amplitude_down"].values, "--", color="tab:red", lw=1.0, zorder=5, label="continuation, Γ down")
    for d in other:
        for i in range(1, ds.sizes[d]):
            sub = ds.isel({d: i})
            ax.plot(g, sub["amplitude"].values, ".-", lw=0.8, label=f"{d} = {float(ds[d].values[i]):g}")
    if onset and onset.get("verdict") == "sharp" and np.isfinite(onset.get("gamma_c", np.nan)):
        gg = np.linspace(onset["gamma_c"], g.max(), 200)
        ax.plot(gg, np.sqrt(np.clip(onset["slope"] * (gg - onset["gamma_c"]), 0, None)), "k-", lw=0.8,
                label=f"A² ∝ Γ − Γc, Γc = {onset['gamma_c']:.3f} ± {onset['gamma_c_err']:.3f}")
    if paper_gamma_c is not None:
        ax.axvline(paper_gamma_c, color="0.5", ls=":", lw=1)
        ax.text(paper_gamma_c, 0.03, f" paper's Γc ≈ {paper_gamma_c:g}", fontsize=7, color="0.4", va="bottom",
                transform=ax.get_xaxis_transform())
    ax.set_xlabel("Γ")
    ax.set_ylabel("max |ψ| of the mean mass flux")
    title = f"bifurcation diagram: {ds.attrs.get('nx')}×{ds.attrs.get('nz')}, {ds.attrs.get('periods')} periods, mean over last {ds.attrs.get('average_periods')}"
    ax.set_title(title, fontsize=9)
    cb = fig.colorbar(sc, ax=ax, pad=0.01, ticks=range(r_lo, r_hi + 1))
    cb.set_label("rolls", fontsize=8)
    ax.legend(fontsize=7, loc="upper left")

    ax = fig.add_subplot(bottom[0, 1])
    pos = ok & (amp > 0) & (g > 0)  # a log axis: Gamma = 0 and A = 0 members are left out of this panel
    ax.loglog(g[pos], amp[pos], "o", ms=3, label="sweep")
    if onset and "exponent" in onset and np.count_nonzero(pos) >= 2:
        lo, hi = onset["fit_range"]
        gg = np.geomspace(g[pos].min(), g[pos].max(), 50)
        ax.loglog(gg, onset["prefactor"] * gg ** onset["exponent"], "k--", lw=0.8,
                  label=f"fit on {lo:.2g}..{hi:.2g}: Γ^{onset['exponent']:.2f}±{onset['exponent_err']:.2f}")
        ax.axvspan(lo, hi, color="0.9", zorder=0)
    if onset and onset.get("floor"):
        ax.axhline(onset["floor"], color="0.6", ls=":", lw=1, label="Γ = 0 floor")
    ticks = [t for t in (0.01, 0.02, 0.05, 0.1, 0.25, 0.5, 1, 2, 3, 5, 10) if g[pos].size and g[pos].min() * 0.9 <= t <= g[pos].max() * 1.1]
    if ticks:
        ax.set_xticks(ticks)
        ax.set_xticklabels([f"{t:g}" for t in ticks])
        ax.xaxis.set_minor_formatter(matplotlib.ticker.NullFormatter())
    ax.set_xlabel("Γ")
    ax.set_ylabel("max |ψ|")
    verdict = (onset or {}).get("verdict")
    ax.set_title(f"onset: {verdict}" if verdict else "log-log", fontsize=9)
    ax.legend(fontsize=7)
    if local:
        ax = fig.add_subplot(bottom[0, 2])
        ax.plot(local["gamma"], local["exponent"], ".-", ms=3, lw=0.8)
        ax.axhline(2, color="0.5", ls=":", lw=1)
        ax.set_xlabel("Γ")
        ax.set_ylabel("d ln A / d ln Γ")
        ax.set_title(f"local exponent ({local.get('window', '?')}-point fits)", fontsize=9)
    from ..plots.plot import save_png

    try:
        save_png(fig, path, dpi, palette=True)
    finally:
        plt.close(fig)
