"""Checkpoint/restart: a run integrated in pieces, each piece's end written to disk atomically.

A run of P periods is cut into pieces of N periods (`run_in_pieces`). After
each piece the whole of what the run has so far -- the state, the running
time integrals, the integrator's own state (the first-same-as-last stage of
rk3), the period reached, the snapshots and probe samples so far, the run's
plan and the command-line flags -- goes into one netCDF-4 file
(`write_checkpoint`): written to a temporary file in the same folder, fsynced,
then renamed over the previous checkpoint, so a kill at any moment leaves
either the old checkpoint or the new one, never a torn file.
`read_checkpoint` verifies a SHA-256 digest of the contents before anything
is used, so a truncated or corrupted file is refused with one clear message.

For the fixed-step methods (euler, rk3) a run in pieces, and a run killed and
resumed from its checkpoint, gives the same snapshots, probe series and
period means bitwise as one uninterrupted `simulate` call (the pieces use the
global step index for their step times; see `jgran.integrate.solve.solve`). The
adaptive tsit5 restarts its step-size controller at each piece: a resumed
tsit5 run is correct but not bitwise equal to an uninterrupted one.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import math
import os
import tempfile

import diffrax
import jax
import jax.numpy as jnp
import numpy as np
from jax.flatten_util import ravel_pytree

from ..core.grid import Grid
from ..core.params import Params
from .health import check_solution
from ..integrate.solve import (
    save_schedule,
    Carry,
    Integrals,
    Run,
    Solution,
    SolverConfig,
    SOLVERS,
    solve_jit,
    model_term,
    plan,
)
from ..core.state import State, check_state

FORMAT = "jgran checkpoint"
VERSION = 1
HDF5_SIGNATURE = b"\x89HDF\r\n\x1a\n"

# what one run may ask of this machine before anything is compiled
MAX_STEPS = 10**9
MEMORY_FRACTION = 0.5


def checkpoint_path(out) -> str:
    """The checkpoint written beside an output file: run.nc -> run.ckpt.nc."""
    root, _ = os.path.splitext(os.fspath(out))
    return root + ".ckpt.nc"


# ---------------------------------------------------------------- the plan of a run


def physical_memory() -> int | None:
    try:
        return int(os.sysconf("SC_PAGE_SIZE") * os.sysconf("SC_PHYS_PAGES"))
    except (ValueError, OSError, AttributeError):
        return None


def estimate_bytes(config: SolverConfig, grid: Grid) -> int:
    """Bytes a run holds at once: snapshots of state and integrals, step times, probe series, solver stages."""
    cells = sum(math.prod(s) for s in grid.shapes.values())
    snapshots = len(config.save_periods) * 2 * cells
    steps = config.periods * config.steps_per_period + 1 if config.steps_per_period > 0 else 0
    probe = 4 * config.periods * config.probe_per_period if config.probe is not None else 0
    return 8 * (snapshots + steps + probe + 16 * cells)


def plan_run(
    state0: State,
    params: Params,
    grid: Grid,
    *,
    max_steps: int = MAX_STEPS,
    max_bytes: int | None = None,
    **options,
) -> tuple[SolverConfig, float | None]:
    """Validate a run and choose its `SolverConfig` exactly as `jgran.integrate.solve.simulate` does, host side.

    `options` are `simulate`'s (periods, method, dt, save_every, ...; the same
    planner, `jgran.integrate.solve.plan`). Adds what a command line needs before it
    compiles anything: the number of steps (at most `max_steps`) and the
    memory the run holds (at most `max_bytes`, default half this machine's
    memory) are checked.

    **Returns:** `(config, dt)`, `dt` None for the adaptive tsit5.
    """
    config, dt_used, _ = plan(state0, params, grid, max_steps=max_steps, **options)
    need = estimate_bytes(config, grid)
    if max_bytes is None:
        ram = physical_memory()
        max_bytes = int(MEMORY_FRACTION * ram) if ram else None
    if max_bytes is not None and need > max_bytes:
        raise ValueError(
            f"this run would hold about {need / 2**30:.3g} GiB ({len(config.save_periods)} snapshots of "
            f"{grid.nx} x {grid.nz} cells, {config.periods * config.steps_per_period:.3g} steps), more than the "
            f"{max_bytes / 2**30:.3g} GiB allowed: use a smaller grid, fewer --periods or a larger --save-every"
        )
    return config, dt_used


# ---------------------------------------------------------------- checkpoints


@dataclasses.dataclass
class Checkpoint:
    """Everything needed to continue a run (host numpy arrays)."""

    config: SolverConfig  # of the whole run
    dt: float | None
    t0: float
    period: int  # periods done
    state: State  # at `period`
    integrals: Integrals  # running time integrals since t0, at `period`
    solver_state: np.ndarray  # the integrator's state, flattened with ravel_pytree (empty for euler)
    saved: dict  # t, period, rho, vx, vz, int_rho, int_jx, int_jz: the snapshots so far (of config.save_periods)
    probe: dict  # t, rho, vx, vz: probe samples so far (empty without a probe)
    flags: dict = dataclasses.field(default_factory=dict)  # the command-line flags of the run
    elapsed: float = 0.0  # wall seconds spent integrating so far


_SAVED = ("t", "period", "rho", "vx", "vz", "int_rho", "int_jx", "int_jz")
_PROBE = ("t", "rho", "vx", "vz")


def _config_json(config: SolverConfig) -> dict:
    d = dataclasses.asdict(config)
    d["save_periods"] = [int(p) for p in config.save_periods]
    d["probe"] = None if config.probe is None else [int(v) for v in config.probe]
    return d


def _config_from_json(d) -> SolverConfig:
    if not isinstance(d, dict):
        raise ValueError("its run plan is not a table")
    fields = {f.name for f in dataclasses.fields(SolverConfig)}
    if set(d) != fields:
        raise ValueError(f"its run plan has keys {sorted(d)}, this jgran expects {sorted(fields)}")
    d = dict(d)
    d["save_periods"] = tuple(int(p) for p in d["save_periods"])
    d["probe"] = None if d["probe"] is None else tuple(int(v) for v in d["probe"])
    return SolverConfig(**d)


def _arrays(ck: Checkpoint) -> dict:
    """name -> (dims, array) of everything the file holds."""
    out = {
        "rho": (("x", "z"), ck.state.rho),
        "vx": (("x_face", "z"), ck.state.vx),
        "vz": (("x", "z_face"), ck.state.vz),
        "int_rho": (("x", "z"), ck.integrals.rho),
        "int_jx": (("x_face", "z"), ck.integrals.jx),
        "int_jz": (("x", "z_face"), ck.integrals.jz),
        "solver_state": (("solver",), ck.solver_state),
        "saved_t": (("saved",), ck.saved["t"]),
        "saved_period": (("saved",), ck.saved["period"]),
    }
    for k, dims in (("rho", ("x", "z")), ("vx", ("x_face", "z")), ("vz", ("x", "z_face"))):
        out[f"saved_{k}"] = (("saved",) + dims, ck.saved[k])
        out[f"saved_int_{k.replace('v', 'j')}"] = (("saved",) + dims, ck.saved[f"int_{k.replace('v', 'j')}"])
    for k in _PROBE:
        if k in ck.probe:
            out[f"probe_{k}"] = (("probe",), ck.probe[k])
    return {k: (dims, np.ascontiguousarray(np.asarray(a))) for k, (dims, a) in out.items()}


def _digest(meta: str, arrays: dict) -> str:
    h = hashlib.sha256(meta.encode())
    for name in sorted(arrays):
        a = arrays[name][1]
        h.update(f"|{name}|{a.dtype.str}|{a.shape}|".encode())
        h.update(a.tobytes())
    return h.hexdigest()


def _meta(ck: Checkpoint) -> str:
    return json.dumps(
        {
            "period": int(ck.period),
            "config": _config_json(ck.config),
            "dt": ck.dt,
            "t0": float(ck.t0),
            "flags": ck.flags,
            "elapsed": float(ck.elapsed),
        },
        sort_keys=True,
    )


def write_checkpoint(path, ck: Checkpoint) -> None:
    """Write `ck` to `path` atomically: a temporary file in the same folder, fsync, rename, fsync the folder."""
    import netCDF4

    path = os.fspath(path)
    folder = os.path.dirname(os.path.abspath(path))
    os.makedirs(folder, exist_ok=True)
    arrays = _arrays(ck)
    meta = _meta(ck)
    fd, tmp = tempfile.mkstemp(prefix=os.path.basename(path) + ".", suffix=".part", dir=folder)
    os.close(fd)
    try:
        with netCDF4.Dataset(tmp, "w", format="NETCDF4") as nc:
            sizes = {}
            for dims, a in arrays.values():
                for d, n in zip(dims, a.shape):
                    sizes[d] = n
            for d, n in sizes.items():
                nc.createDimension(d, n)
            for name, (dims, a) in arrays.items():
                v = nc.createVariable(name, a.dtype, dims)
                if a.size:
                    v[...] = a
            nc.setncatts(
                {
                    "format": FORMAT,
                    "version": VERSION,
                    "period": int(ck.period),
                    "periods": int(ck.config.periods),
                    "meta": meta,
                    "sha256": _digest(meta, arrays),
                    "note": "jgran run --resume THIS_FILE continues the run",
                }
            )
        with open(tmp, "rb+") as f:
            os.fsync(f.fileno())
        os.replace(tmp, path)
        try:
            dfd = os.open(folder, os.O_RDONLY)
            try:
                os.fsync(dfd)
            finally:
                os.close(dfd)
        except OSError:  # some file systems cannot fsync a folder
            pass
    except BaseException:
        if os.path.exists(tmp):
            os.remove(tmp)
        raise


def read_checkpoint(path) -> Checkpoint:
    """Read and verify a checkpoint; any problem with the file is one ValueError naming it."""
    import netCDF4

    path = os.fspath(path)
    if not os.path.exists(path):
        raise ValueError(f"{path}: no such file")
    if os.path.isdir(path):
        raise ValueError(f"{path}: is a folder, not a checkpoint file")
    with open(path, "rb") as f:
        head = f.read(8)
    if head != HDF5_SIGNATURE:
        what = "empty" if not head else "not a netCDF-4 file"
        raise ValueError(f"{path}: not a jgran checkpoint ({what})")
    try:
        with netCDF4.Dataset(path, "r") as nc:
            nc.set_auto_mask(False)
            attrs = {k: nc.getncattr(k) for k in nc.ncattrs()}
            if attrs.get("format") != FORMAT:
                raise _NotCheckpoint()
            data = {name: (tuple(v.dimensions), np.array(v[...])) for name, v in nc.variables.items()}
    except _NotCheckpoint:
        raise ValueError(
            f"{path}: a netCDF file but not a jgran checkpoint (a run's output cannot be resumed; "
            "give the .ckpt.nc file that --checkpoint-every writes beside it)"
        ) from None
    except Exception as e:  # truncated, corrupt: netCDF/HDF5 say so in many ways
        msg = " ".join(str(e).split())
        raise ValueError(f"{path}: not a readable netCDF file, truncated or corrupt? ({type(e).__name__}: {msg})") from None
    if attrs.get("version") != VERSION:
        raise ValueError(f"{path}: checkpoint format version {attrs.get('version')!r}, this jgran reads version {VERSION}")
    meta_text = attrs.get("meta")
    if not isinstance(meta_text, str) or _digest(meta_text, data) != attrs.get("sha256"):
        raise ValueError(f"{path}: the checkpoint is corrupt (its SHA-256 digest does not match its contents)")
    try:
        meta = json.loads(meta_text)
        config = _config_from_json(meta["config"])
        period = int(meta["period"])
        dt = None if meta["dt"] is None else float(meta["dt"])
        t0, elapsed, flags = float(meta["t0"]), float(meta["elapsed"]), meta["flags"]
        a = {k: v[1] for k, v in data.items()}
        ck = Checkpoint(
            config=config,
            dt=dt,
            t0=t0,
            period=period,
            state=State(rho=a["rho"], vx=a["vx"], vz=a["vz"]),
            integrals=Integrals(rho=a["int_rho"], jx=a["int_jx"], jz=a["int_jz"]),
            solver_state=a["solver_state"],
            saved={k: a[f"saved_{k}"] for k in _SAVED},
            probe={k: a[f"probe_{k}"] for k in _PROBE if f"probe_{k}" in a},
            flags=flags if isinstance(flags, dict) else {},
            elapsed=elapsed,
        )
    except (KeyError, TypeError, ValueError) as e:
        raise ValueError(f"{path}: not a usable jgran checkpoint ({type(e).__name__}: {e})") from None
    return ck


class _NotCheckpoint(Exception):
    pass


def validate_checkpoint(ck: Checkpoint, grid: Grid, config: SolverConfig, path="checkpoint", params: Params | None = None) -> None:
    """Check that a checkpoint belongs to this run (its plan) and is self-consistent (ValueError if not).

    With `params`, the integrator's state is also checked against the shape
    this run's method keeps (traced, not compiled).
    """
    if _config_json(ck.config) != _config_json(config):
        diff = [k for k, v in _config_json(config).items() if _config_json(ck.config)[k] != v]
        raise ValueError(
            f"{path}: the checkpoint's run plan differs from what its flags give now ({', '.join(diff)}); "
            "was it written by another version of jgran?"
        )
    if not 0 < ck.period <= config.periods:
        raise ValueError(f"{path}: period reached {ck.period} is not within 1..{config.periods}")
    try:
        check_state(ck.state, grid)
    except ValueError as e:
        raise ValueError(f"{path}: its state: {e}") from None
    for name, shape in grid.shapes.items():
        key = {"rho": "rho", "vx": "jx", "vz": "jz"}[name]
        if np.shape(getattr(ck.integrals, key)) != shape:
            raise ValueError(f"{path}: integral of {key} has shape {np.shape(getattr(ck.integrals, key))}, the grid needs {shape}")
    expect = [p for p in config.save_periods if p <= ck.period]
    if list(np.asarray(ck.saved["period"])) != expect:
        raise ValueError(f"{path}: its snapshots are of periods {list(ck.saved['period'])[:6]}..., expected {expect[:6]}...")
    for k in ("t", "rho", "vx", "vz", "int_rho", "int_jx", "int_jz"):
        if np.shape(ck.saved[k])[:1] != (len(expect),):
            raise ValueError(f"{path}: saved {k} has {np.shape(ck.saved[k])[:1]} entries, expected {len(expect)}")
    n_probe = ck.period * config.probe_per_period if config.probe is not None else 0
    if config.probe is not None and any(np.shape(ck.probe.get(k, ())) != (n_probe,) for k in _PROBE):
        raise ValueError(f"{path}: its probe series does not have the {n_probe} samples of {ck.period} periods")
    for name, (_, arr) in _arrays(ck).items():
        if arr.dtype.kind == "f" and not np.all(np.isfinite(arr)):
            raise ValueError(f"{path}: {name} holds non-finite values")
    if params is not None:
        try:
            unflatten_solver_state(ck.solver_state, ck.state, params, grid, config, ck.t0)
        except ValueError as e:
            raise ValueError(f"{path}: {e}") from None


# ---------------------------------------------------------------- a run in pieces


def piece_config(config: SolverConfig, periods: int) -> SolverConfig:
    """The config of one piece of `periods` periods: every period end saved (the run's schedule is picked out)."""
    return dataclasses.replace(config, periods=int(periods), save_periods=save_schedule(int(periods), 1, 1), progress=False)


def initial_carry(state0: State, params: Params, grid: Grid, config: SolverConfig, t0=0.0) -> Carry:
    """A carry of the shapes a solve of this method keeps: zero integrals and the integrator's
    initial state (as `solver.init` makes it). Used for its structure (`jax.eval_shape`)."""
    integrals = jax.tree_util.tree_map(jnp.zeros_like, Integrals(state0.rho, state0.vx, state0.vz))
    t0 = jnp.asarray(t0, dtype=state0.rho.dtype)
    solver_state = SOLVERS[config.method]().init(
        model_term(config.method), t0, t0 + params.period, (state0, integrals), (params, grid)
    )
    return Carry(integrals=integrals, solver_state=solver_state)


def unflatten_solver_state(flat, state, params, grid, config, t0):
    """The integrator's state from its flat vector (ravel_pytree), shaped as this run's method keeps it."""
    template = jax.eval_shape(lambda s, p: initial_carry(s, p, grid, config, t0).solver_state, state, params)
    zeros = jax.tree_util.tree_map(lambda s: jnp.zeros(s.shape, s.dtype), template)
    ref, unravel = ravel_pytree(zeros)
    flat = np.asarray(flat)
    if flat.shape != ref.shape:
        raise ValueError(f"the integrator's state holds {flat.size} numbers, {config.method} needs {ref.size}")
    return unravel(jnp.asarray(flat, dtype=ref.dtype))


def run_in_pieces(
    state0: State,
    params: Params,
    grid: Grid,
    config: SolverConfig,
    dt: float | None,
    *,
    every: int,
    t0: float = 0.0,
    resume: Checkpoint | None = None,
    flags: dict | None = None,
    on_checkpoint=None,
    check: bool = True,
    clock=None,
) -> Run:
    """Integrate the run of `config` in pieces of `every` periods, calling `on_checkpoint(Checkpoint)` after each.

    `state0` is used only when not resuming. With `resume` (a `Checkpoint` of
    this run, see `validate_checkpoint`) the run continues from it. Blow-ups are
    checked after every piece (`BlowUpError` names time and cell; the last
    checkpoint stays as it was). Returns the whole `Run`, the same as
    `simulate` for euler and rk3 bitwise.
    """
    import time

    clock = clock or time.perf_counter
    if isinstance(every, bool) or not isinstance(every, (int, np.integer)) or every < 1:
        raise ValueError(f"checkpoint every {every!r} periods: must be a positive integer")
    schedule = set(config.save_periods)
    flags = dict(flags or {})
    p, state, carry, saved, probe, elapsed0 = _starting_point(resume, state0, params, grid, config, t0)
    start = clock()
    result = diffrax.RESULTS.successful
    while p < config.periods:
        n = min(int(every), config.periods - p)
        sol = solve_jit(state, params, grid, piece_config(config, n), t0, jnp.asarray(p), carry)
        if check:
            check_solution(sol, grid, law=params.law, where=f" in periods {p}..{p + n}")
        _keep(saved, probe, sol, p, n, schedule, config)
        state = jax.tree_util.tree_map(lambda a: a[-1], sol.state)
        carry = sol.carry
        result = sol.result
        p += n
        if on_checkpoint is not None:
            saved = {k: [np.concatenate(v)] for k, v in saved.items()}
            probe = {k: [np.concatenate(v)] for k, v in probe.items()}
            on_checkpoint(
                Checkpoint(
                    config=config,
                    dt=dt,
                    t0=float(t0),
                    period=p,
                    state=jax.tree_util.tree_map(np.asarray, state),
                    integrals=jax.tree_util.tree_map(np.asarray, carry.integrals),
                    solver_state=np.asarray(ravel_pytree(carry.solver_state)[0]),
                    saved={k: v[0] for k, v in saved.items()},
                    probe={k: v[0] for k, v in probe.items()},
                    flags=flags,
                    elapsed=elapsed0 + clock() - start,
                )
            )
    solution = _solution(saved, probe, config, result, carry)
    run = Run(solution=solution, grid=grid, params=params, config=config, dt=dt, t0=float(t0))
    run.elapsed = elapsed0 + clock() - start
    return run


def _starting_point(resume, state0, params, grid, config, t0):
    """(period, state, carry, saved, probe, elapsed) a run in pieces starts from: its checkpoint's, or the start."""
    if resume is not None:
        state = jax.tree_util.tree_map(jnp.asarray, resume.state)
        solver_state = unflatten_solver_state(resume.solver_state, state, params, grid, config, t0)
        carry = Carry(integrals=jax.tree_util.tree_map(jnp.asarray, resume.integrals), solver_state=solver_state)
        saved = {k: [np.asarray(resume.saved[k])] for k in _SAVED}
        probe = {k: [np.asarray(resume.probe[k])] for k in resume.probe}
        return int(resume.period), state, carry, saved, probe, float(resume.elapsed)
    # The first piece starts exactly as an uninterrupted solve does (carry=None: the
    # integrator initialises itself inside the compiled program); later pieces continue.
    probe = {k: [] for k in _PROBE} if config.probe is not None else {}
    return 0, state0, None, {k: [] for k in _SAVED}, probe, 0.0


def _keep(saved, probe, sol, p, n, schedule, config) -> None:
    """Append a piece's snapshots that the run's schedule keeps (host arrays), and its probe samples."""
    ts, st, ig = jax.tree_util.tree_map(np.asarray, (sol.t, sol.state, sol.integrals))
    keep = [r for r in range(n + 1) if p + r in schedule and (r > 0 or p == 0)]
    saved["t"].append(ts[keep])
    saved["period"].append(np.asarray([p + r for r in keep], dtype=np.int64))
    for k in ("rho", "vx", "vz"):
        saved[k].append(getattr(st, k)[keep])
    for k in ("rho", "jx", "jz"):
        saved[f"int_{k}"].append(getattr(ig, k)[keep])
    if config.probe is not None:
        probe["t"].append(np.asarray(sol.probe_t))
        for k in ("rho", "vx", "vz"):
            probe[k].append(np.asarray(sol.probe[k]))


def _solution(saved, probe, config, result, carry) -> Solution:
    """The whole run's `Solution` from the kept pieces (as `simulate` returns it)."""
    saved = {k: np.concatenate(v) for k, v in saved.items()}
    probe = {k: np.concatenate(v) for k, v in probe.items()}
    return Solution(
        t=jnp.asarray(saved["t"]),
        period_index=jnp.asarray(saved["period"]),
        state=State(rho=jnp.asarray(saved["rho"]), vx=jnp.asarray(saved["vx"]), vz=jnp.asarray(saved["vz"])),
        integrals=Integrals(rho=jnp.asarray(saved["int_rho"]), jx=jnp.asarray(saved["int_jx"]), jz=jnp.asarray(saved["int_jz"])),
        probe_t=jnp.asarray(probe["t"]) if config.probe is not None else jnp.zeros((0,)),
        probe={k: jnp.asarray(probe[k]) for k in ("rho", "vx", "vz")} if config.probe is not None else {},
        result=result,
        carry=carry,
    )
