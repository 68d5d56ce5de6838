"""Regenerate the simulation figures of the paper (Figs. 1-9) and compare them, claim by claim.

`reproduce(out, fast=False)` runs every case, draws `fig01_*.png` ... `fig09_*.png`
into `out`, and writes `out/report.md` (the claims table and one section per
figure, generated from this run's numbers) and `out/numbers.json` (every number
the report quotes).

The cases, and how they share compiled solves (`jgran.solve.solve_batch`, one
compile per grid and scheme):

- cutoff law on the paper's 32 x 32 box, a batched sweep over Gamma (rk3, probe
  at the paper's cell (15, 15)): Gamma = 0 is Fig. 1b (the PDE relaxed at rest),
  Gamma = 1 is Fig. 2 (the bouncing state), the whole sweep is the onset check of
  section II.B(a), Gamma = 2.25 is Fig. 3 (rk3, 32^2) and Figs. 4-5 at Nx/Nz = 1;
- Fig. 3 also with Euler, and both methods on 64^2 cells of the same box;
- Figs. 4-5: Nx/Nz = 0.5, 2, 4 at Nz = 32, Gamma = 2.25;
- Figs. 6-9: long-tail law, beta = 0.5, Gamma = 2, alpha in {0.1, 0.5, 5.1}, one
  batch per omega in {1, 15}; at omega = 15 the stability-limited step is about a
  period (2 steps per period on 32^2), so the alpha = 0.5 case is rerun with 16
  steps per period to show what the time step changes.

`FAST` shrinks the grid (16^2 cells of the same box) and the run lengths; its
numbers are for checking that everything runs, not for comparison with the paper.
"""

from __future__ import annotations

import dataclasses
import json
import math
import os
import platform
import time
from typing import Callable

import jax
import jax.numpy as jnp
import numpy as np

import equinox as eqx

from ..analysis.diagnostics import MAIN_FRACTION, find_rolls, mean_fields
from ..theory.fixed_bed import fixed_bed_profile, locked_height
from ..core.grid import Grid, scheme_name
from ..core.laws import CutoffLaw, LongTailLaw
from ..core.model import rhs
from ..core.params import Params
from ..integrate.health import BlowUpError, check_blowup, describe_blowup, first_bad
from ..integrate.solve import Run, save_schedule, SolverConfig, choose_steps_per_period, solve_batch
from ..core.state import initial_state, uniform_fixed_bed

# The analysis below runs on host (NumPy) copies of the solutions: eager jax.numpy calls would
# compile a small kernel for every operation and grid shape, which costs more than the analysis.
# Each NumPy helper is the walled-box case of a `jgran.diagnostics` function (checked against it
# in tests/test_reproduce.py); every box of the reproduction has walls.


def np_streamfunction(jx, dz):
    """`diagnostics.streamfunction` for walls: psi on the (nx + 1, nz + 1) corners, zero on walls and plate."""
    jx = np.asarray(jx)
    pad = [(0, 0)] * (jx.ndim - 2) + [(1, 1), (1, 0)]
    return np.cumsum(np.pad(jx, pad), axis=-1) * float(dz)


def _centred(mean, grid):
    """`diagnostics.centred_fluxes` for walls: the mean mass flux averaged to cell centres."""
    jx = np.pad(np.asarray(mean.jx), [(1, 1), (0, 0)])
    jz = np.pad(np.asarray(mean.jz), [(0, 0), (1, 1)])
    return 0.5 * (jx[1:] + jx[:-1]), 0.5 * (jz[:, 1:] + jz[:, :-1])


# ----------------------------------------------------------------------------- settings


@dataclasses.dataclass(frozen=True)
class Settings:
    """Sizes and run lengths of one reproduction (`FULL` or `FAST`)."""

    label: str
    n: int = 32  # cells per side of the paper's 32 x 32 box
    box: float = 32.0
    periods: int = 300  # omega = 1 runs
    periods_hf: int = 2000  # omega = 15 runs (2000 * 0.419 = 838 time units)
    dense: int = 40  # the first periods are saved one by one (mean-flow history)
    save_every: int = 4  # then every this many (a divisor of `periods`)
    save_every_hf: int = 20
    tail_hf: int = 20  # last periods saved one by one at omega = 15 (one-period averages)
    gammas: tuple = (0.0, 0.25, 0.5, 0.75, 1.0, 1.25, 1.5, 1.75, 2.0, 2.25, 2.5)
    gamma_bouncing: float = 1.0
    gamma_convection: float = 2.25
    gamma_longtail: float = 2.0
    alphas: tuple = (0.1, 0.5, 5.1)
    omegas: tuple = (1.0, 15.0)
    aspects: tuple = (0.5, 1.0, 2.0, 4.0)
    mean_density: float = 0.35
    noise: float = 1e-3
    seed: int = 0
    average_periods: int = 4
    hf_resolved_steps: int = 16  # steps per period of the time-resolved omega = 15 check
    min_steps_per_period: int = 1  # floor on the automatic steps per period
    spectrum_periods: int = 32
    probe_per_period: int = 32
    fine_euler: bool = True  # Fig. 3: Euler also on the finer grid
    tall_box: bool = True  # Fig. 4 also as Nx = n, Nz = 2n (the paper's "x = 16" is then the centre)
    dt_check: tuple = (2, 4)  # Fig. 3 again with the step divided by these factors (time convergence of both methods)
    hf_resolved: bool = True  # Figs. 9: the omega = 15 case again with `hf_resolved_steps`
    alpha_fine_periods: int = 10  # Fig. 8: alpha = 5.1, omega = 1 on the finer grid for this many periods (0: skip)
    scheme: str = "centred"  # the spatial scheme of every run (jgran.grid.SCHEMES)


FULL = Settings(label="full")
FAST = Settings(
    label="fast",
    n=16,
    periods=60,
    periods_hf=200,
    dense=60,
    save_every=1,
    save_every_hf=10,
    tail_hf=10,
    gammas=(0.0, 0.5, 1.0, 1.5, 2.25),
    hf_resolved_steps=8,
    min_steps_per_period=4,
    spectrum_periods=16,
    fine_euler=False,
    tall_box=False,
    hf_resolved=False,
    dt_check=(),
    alpha_fine_periods=0,
)

SIGNIFICANT = 0.2  # a roll is "significant" from this fraction on (the verdicts' second count)
WALL_BAND = 4.0  # width (box units) of the band along each side wall used for the wall-flow direction
QUIET = 0.05  # |mean flux| below this fraction of its maximum counts as no convection
DIED = 1e-3  # a mean flow below this fraction of its start-up peak has died out

# ----------------------------------------------------------------------------- running cases


@dataclasses.dataclass
class Case:
    """One simulated case: the member's `Run` (None if it blew up) and how it was run."""

    key: str
    label: str
    grid: Grid
    params: Params
    run: Run | None
    method: str
    steps_per_period: int
    dt: float
    periods: int
    batch_wall_s: float
    batch_size: int
    error: str | None = None
    blowup: dict | None = None


def save_periods(periods: int, dense: int, every: int, tail: int = 0, average: int = 4) -> tuple:
    """Saved period indices: each of the first `dense` and last `tail`, every `every`, and the average window."""
    return save_schedule(periods, every, average, dense=dense, tail=tail)


def _stack(members):
    return jax.tree_util.tree_map(lambda *xs: jnp.stack([jnp.asarray(x) for x in xs]), *members)


def _member(tree, m):
    return jax.tree_util.tree_map(lambda a: a[m], tree)


def run_members(key, labels, grid, state0, members, *, method, periods, schedule, probe=None, steps=None,
                min_steps=1, probe_per_period=32, log=print):
    """Run `members` (unbatched `Params` sharing grid and scheme) as one batched solve.

    The steps per period are those of the most demanding member (`choose_steps_per_period`),
    raised to `min_steps`; `steps` fixes them instead (checked against the stability limit).
    A member that blows up keeps its error message; the others are unaffected.
    """
    stacked = _stack(members)
    period = float(np.asarray(members[0].period))
    if any(abs(float(np.asarray(p.period)) - period) > 1e-12 for p in members):
        raise ValueError("members of one batch must share omega (the step is a fraction of the period)")
    if steps is None:
        spp, _ = choose_steps_per_period(method, stacked, grid, state0)
        spp = max(spp, int(min_steps))
    else:
        spp, _ = choose_steps_per_period(method, stacked, grid, state0, dt=period / steps)
    config = SolverConfig(method=method, periods=int(periods), steps_per_period=int(spp), save_periods=tuple(schedule),
                          probe=probe, probe_per_period=int(probe_per_period))
    start = time.perf_counter()
    sol = solve_batch(state0, stacked, grid, config)
    jax.block_until_ready(sol.t)
    wall = time.perf_counter() - start
    log(f"  [{key}] {len(members)} member(s), {grid.nx}x{grid.nz} cells, {method}, {spp} steps/period "
        f"(dt = {period / spp:.4g}), {periods} periods: {wall:.1f} s")
    cases = []
    sol = jax.tree_util.tree_map(np.asarray, sol)  # host arrays: the analysis is NumPy, no eager dispatch
    for m, (label, p) in enumerate(zip(labels, members)):
        msol = _member(sol, m)
        error, blowup = None, None
        try:
            check_blowup(msol, grid, member=f" {label}")
        except BlowUpError as e:
            error = str(e)
            blowup = first_bad(msol, grid)
        run = Run(solution=msol, grid=grid, params=p, config=config, dt=period / spp)
        cases.append(Case(key=key, label=label, grid=grid, params=p, run=None if error else run, method=method,
                          steps_per_period=int(spp), dt=period / spp, periods=int(periods), batch_wall_s=wall,
                          batch_size=len(members), error=error, blowup=blowup))
        if error:
            log(f"    {label}: blew up {describe_blowup(blowup)}")
    return cases


# ----------------------------------------------------------------------------- measuring a mean flow


def wall_flow(psi, grid: Grid, band: float = WALL_BAND) -> dict:
    """Direction of the mean mass flux along each side wall and in the middle.

    With Jz = -d_x psi and psi = 0 on the walls, the upward flux through the band
    0 < x < w next to the left wall is -psi(w, z), and next to the right wall
    +psi(Lx - w, z); averaged over z and divided by max |psi| it is a signed,
    dimensionless number. "up"/"down" when its size is at least `QUIET`, else "none".
    """
    psi = np.asarray(psi)
    amp = float(np.max(np.abs(psi)))
    k = int(max(1, min(round(band / float(grid.dx)), grid.nx // 4)))
    left = -float(np.mean(psi[k, :])) / amp if amp > 0 else 0.0
    right = float(np.mean(psi[grid.nx - k, :])) / amp if amp > 0 else 0.0
    c0, c1 = grid.nx // 2 - k // 2, grid.nx // 2 - k // 2 + k
    centre = -float(np.mean(psi[c1, :] - psi[c0, :])) / amp if amp > 0 else 0.0

    def word(v):
        return "none" if abs(v) < QUIET else ("up" if v > 0 else "down")

    return {"left": word(left), "right": word(right), "centre": word(centre),
            "left_flux": left, "right_flux": right, "centre_flux": centre, "band": k * float(grid.dx)}


def roll_table(psi, grid: Grid, min_fraction: float = 0.05) -> list[dict]:
    """The rolls of `jgran.diagnostics.find_rolls` (the one definition: local extrema of psi) as
    the report lists them: sense "ccw"/"cw", position as box fractions (x/Lx, z/Lz), strength
    |psi| / max |psi|; sorted by x."""
    psi = np.asarray(psi, dtype=float)
    amp = float(np.max(np.abs(psi)))
    if not (amp > 0 and np.isfinite(amp)):
        return []
    return [{"sense": "ccw" if r.peak > 0 else "cw", "x": r.x / float(grid.lx), "z": r.z / float(grid.lz),
             "strength": abs(r.peak) / amp} for r in find_rolls(psi, grid, min_fraction, min_amplitude=0.0)]


def describe_rolls(rolls, main_only=False) -> str:
    rs = [r for r in rolls if r["strength"] >= MAIN_FRACTION] if main_only else rolls
    if not rs:
        return "none"
    parts = []
    for r in rs:
        share = "" if r["strength"] >= MAIN_FRACTION else f" {r['strength']:.0%}"
        parts.append(f"{r['sense']} ({r['x']:.2f}, {r['z']:.2f}){share}")
    return ", ".join(parts)


def interval_amplitudes(run):
    """max |psi| of the mean flow over each saved interval (NumPy, all intervals at once).

    The same numbers as `jgran.diagnostics.period_amplitudes` for walled boxes:
    psi = cumulative z-sum of the interval-mean x-flux, zero on the walls.
    """
    sol, grid = run.solution, run.grid
    t = np.asarray(sol.t)
    ix = np.asarray(sol.integrals.jx)
    jx = np.diff(ix, axis=0) / np.diff(t)[:, None, None]
    return t[1:], np.abs(np_streamfunction(jx, grid.dz)).max(axis=(-2, -1))


def history_numbers(t, a) -> dict:
    """Growth or decay of the mean-flow amplitude over a run (per saved interval)."""
    t, a = np.asarray(t), np.asarray(a)
    n = len(a)
    mid = a[n // 2] if n else float("nan")
    end = a[-1] if n else float("nan")
    peak = float(np.max(a)) if n else float("nan")
    ratio = float(end / mid) if mid > 0 else float("nan")
    trend = "steady" if abs(ratio - 1) < 0.05 else ("decaying" if ratio < 1 else "growing")
    return {"end": float(end), "mid": float(mid), "peak": peak, "end_over_mid": ratio, "end_over_peak": float(end / peak) if peak > 0 else float("nan"),
            "trend": trend, "t_mid": float(t[n // 2]) if n else float("nan")}


_FIXED_BED_CACHE: dict = {}


_FIXED_BED_NZ = (8, 12, 16, 24, 32, 48, 64, 96, 128)  # column sizes sampled in one solve
_FIXED_BED_DENSE = 257


def _fixed_bed_heights(lz):
    parts = [np.linspace(0.0, lz, _FIXED_BED_DENSE)] + [(np.arange(nz) + 0.5) * lz / nz for nz in _FIXED_BED_NZ]
    return np.concatenate(parts)


def _fixed_bed(law, tau, te, lz, mean_density, nz=None):
    """eq. 7 profile at the cell centres of an nz-cell column, or at 257 heights for nz = None.

    One `fixed_bed_profile` solve per law gives every column size at once (its
    compile depends on the number of heights; this keeps that number fixed).
    """
    leaves = tuple(round(float(np.asarray(v)), 12) for v in jax.tree_util.tree_leaves(law))
    key = (type(law).__name__, leaves, tau, te, lz, round(mean_density, 12))
    if key not in _FIXED_BED_CACHE:
        _FIXED_BED_CACHE[key] = fixed_bed_profile(law, tau, te, lz, mean_density, z=_fixed_bed_heights(lz))[1]
    rho = _FIXED_BED_CACHE[key]
    if nz is None:
        return np.linspace(0.0, lz, _FIXED_BED_DENSE), rho[:_FIXED_BED_DENSE]
    if nz in _FIXED_BED_NZ:
        k = _FIXED_BED_DENSE + sum(_FIXED_BED_NZ[: _FIXED_BED_NZ.index(nz)])
        return rho[k : k + nz]
    return fixed_bed_profile(law, tau, te, lz, mean_density, z=(np.arange(nz) + 0.5) * lz / nz)[1]


def _flow_numbers(case: Case, settings: Settings) -> dict:
    """Everything the report says about one case's mean flow (4-period average at the end)."""
    out = {"label": case.label, "nx": case.grid.nx, "nz": case.grid.nz, "dx": float(case.grid.dx), "method": case.method,
           "steps_per_period": case.steps_per_period, "dt": case.dt, "periods": case.periods,
           "batch_wall_s": case.batch_wall_s, "batch_size": case.batch_size, "error": case.error,
           "blowup": case.blowup, "mach": mach_number(case.params, settings.mean_density)}
    if case.run is None:
        out["ok"] = False
        return out
    run, grid = case.run, case.grid
    mean = mean_fields(run, settings.average_periods)
    psi = np_streamfunction(mean.jx, grid.dz)
    amp = float(np.abs(psi).max())
    rolls = roll_table(psi, grid)
    jx_c, jz_c = _centred(mean, grid)
    speed = np.hypot(jx_c, jz_c)
    col = speed.max(axis=1) / max(float(speed.max()), 1e-300)  # convection intensity along x
    t, a = interval_amplitudes(run)
    rho_mean = np.asarray(mean.rho)
    rho_last = np.asarray(run.final_state.rho)
    ic = grid.nx // 2
    law = case.params.law
    try:
        if not isinstance(law, CutoffLaw):
            raise ValueError("the profile deviation is reported for the cutoff law only")
        fb = _fixed_bed(law, float(case.params.tau), float(case.params.te), float(grid.lz),
                        float(np.mean(np.asarray(run.solution.state.rho[0]))), grid.nz)
        profile_dev = float(np.max(np.abs(rho_mean[ic] - fb)))
    except ValueError:
        fb, profile_dev = None, float("nan")
    cutoff = getattr(law, "cutoff", None)
    quiet_bottom = None
    if cutoff is not None:
        locked = rho_mean[ic] >= float(cutoff) - 1e-2
        locked_top = float(grid.z_centres()[locked].max() + 0.5 * float(grid.dz)) / float(grid.lz) if locked.any() else 0.0
        # share of the locked layer (centre column) where the mean flux is below QUIET of its maximum
        quiet_bottom = float(np.mean(speed[ic][locked] < QUIET * speed.max())) if locked.any() else float("nan")
    else:
        locked_top = 0.0
    mass = np.asarray(run.solution.state.rho).sum(axis=(-2, -1))
    band = max(1, int(round(grid.nx / 8)))
    total = float(speed.sum()) or 1.0
    wall_share = float((speed[:band].sum() + speed[-band:].sum()) / total)
    out.update(
        ok=True,
        amplitude=amp,
        n_rolls=len(rolls),
        n_main=sum(r["strength"] >= MAIN_FRACTION for r in rolls),
        n_sig=sum(r["strength"] >= SIGNIFICANT for r in rolls),
        rolls=rolls,
        walls=wall_flow(psi, grid),
        history=history_numbers(t, a),
        lid_residual=float(np.abs(psi[:, -1]).max() / max(amp, 1e-300)),
        mass_drift=float(np.max(np.abs(mass - mass[0])) / mass[0]),
        rho_min=float(rho_last.min()),
        rho_max=float(rho_last.max()),
        profile_dev=profile_dev,
        snapshot_swing=float(np.max(np.abs(rho_last[ic] - rho_mean[ic]))),
        locked_top=locked_top,
        quiet_bottom=quiet_bottom,
        quiet_width=float(np.mean(col < QUIET)),
        wall_share=wall_share,
        max_speed=float(speed.max()),
        main_z=float(np.mean([r["z"] for r in rolls if r["strength"] >= MAIN_FRACTION])) if rolls else float("nan"),
        main_x=[r["x"] for r in rolls if r["strength"] >= MAIN_FRACTION],
    )
    out["_psi"] = psi  # for drawing; dropped from numbers.json
    out["_mean"] = mean
    out["_fb"] = fb
    out["_intensity"] = col
    out["_history"] = (t, a)
    return out


def mach_number(params: Params, rho: float) -> float:
    """Largest speed of the bouncing solution (eq. 11) at density rho over the sound speed sqrt(T).

    |w0| <= V0(rho) (1 + Gamma / sqrt(1 + w^2 tau^2)); above 1 the forced motion is supersonic
    and the bed can drive shocks against the lid and plate, which centred fluxes do not keep positive.
    """
    v0 = float(np.asarray(params.law(jnp.asarray(rho))))
    g, w, tau, te = (float(np.asarray(getattr(params, k))) for k in ("gamma", "omega", "tau", "te"))
    return v0 * (1 + g / math.sqrt(1 + (w * tau) ** 2)) / math.sqrt(te)


def spectrum(signal, per_period: int, periods: int):
    """One-sided amplitude spectrum of the last `periods` whole periods; frequencies in units of omega."""
    x = np.asarray(signal)[-periods * per_period:]
    x = x - x.mean()
    amp = 2 * np.abs(np.fft.rfft(x)) / len(x)
    freq = np.arange(len(amp)) / periods
    return freq, amp


def harmonic_numbers(signal, per_period: int, periods: int, n_harmonics: int = 5) -> dict:
    """Amplitudes at omega and its harmonics, and the share of the signal's power they hold."""
    freq, amp = spectrum(signal, per_period, periods)
    idx = [k * periods for k in range(1, n_harmonics + 1) if k * periods < len(amp)]
    power = amp[1:] ** 2
    harm = amp[idx]
    return {"harmonics": [float(h) for h in harm], "relative": [float(h / harm[0]) if harm[0] > 0 else float("nan") for h in harm],
            "power_at_harmonics": float(np.sum(amp[idx] ** 2) / np.sum(power)) if np.sum(power) > 0 else float("nan"),
            "all_harmonics_power": float(np.sum(amp[periods::periods] ** 2) / np.sum(power)) if np.sum(power) > 0 else float("nan")}


# ----------------------------------------------------------------------------- the reproduction


def _paper_cell(grid: Grid, settings: Settings):
    """The cell holding the paper's probe point (x, z) = (15, 15) of its 32 x 32 box (cell centre 15.5)."""
    s = settings.box / 32.0
    return grid.cell_index(15.5 * s, 15.5 * s)


def run_all(settings: Settings, log: Callable = print) -> dict:
    """Run every case of the reproduction; returns {name: [Case, ...]} plus derived numbers."""
    box, n = settings.box, settings.n
    dx = box / n
    cutoff = CutoffLaw()
    avg = settings.average_periods
    sched = save_periods(settings.periods, settings.dense, settings.save_every, average=avg)
    sched_hf = save_periods(settings.periods_hf, settings.dense // 2, settings.save_every_hf, settings.tail_hf, average=avg)
    results = {}

    def box_grid(nx, nz, dx):
        return Grid(nx, nz, dx=dx, scheme=settings.scheme)

    log("cutoff law, Gamma sweep (Figs. 1b, 2, 3, 4-5 at Nx/Nz = 1; onset)")
    grid = box_grid(n, n, dx=dx)
    s0 = initial_state(grid, settings.mean_density, settings.noise, settings.seed)
    probe = _paper_cell(grid, settings)
    members = [Params(gamma=g, law=cutoff) for g in settings.gammas]
    results["sweep"] = run_members("sweep", [f"cutoff Gamma={g:g}" for g in settings.gammas], grid, s0, members,
                                   method="rk3", periods=settings.periods, schedule=sched, probe=probe,
                                   min_steps=settings.min_steps_per_period, probe_per_period=settings.probe_per_period,
                                   log=log)
    results["probe_cell"] = probe

    log("Fig. 3: Euler and the finer grid")
    p3 = Params(gamma=settings.gamma_convection, law=cutoff)
    results["fig3_euler"] = run_members("fig3-euler", [f"euler {n}x{n}"], grid, s0, [p3], method="euler",
                                        periods=settings.periods, schedule=sched, min_steps=settings.min_steps_per_period, log=log)
    fine = box_grid(2 * n, 2 * n, dx=dx / 2)
    s0f = initial_state(fine, settings.mean_density, settings.noise, settings.seed)
    for method in ("rk3", "euler") if settings.fine_euler else ("rk3",):
        results[f"fig3_fine_{method}"] = run_members(f"fig3-{method}-fine", [f"{method} {2 * n}x{2 * n}"], fine, s0f, [p3],
                                                     method=method, periods=settings.periods, schedule=sched,
                                                     min_steps=settings.min_steps_per_period, log=log)

    base = {m: _first(results, "fig3_euler").steps_per_period if m == "euler" else results["sweep"][0].steps_per_period
            for m in ("rk3", "euler")}
    for k in settings.dt_check:
        for method in ("rk3", "euler"):
            results[f"fig3_dt_{method}_{k}"] = run_members(
                f"fig3-{method}-dt/{k}", [f"{method} {n}x{n} dt/{k}"], grid, s0, [p3], method=method, periods=settings.periods,
                schedule=sched, steps=k * base[method], log=log)

    log("Figs. 4-5: aspect ratios")
    for ar in settings.aspects:
        if ar == 1.0:
            continue
        g = box_grid(int(round(ar * n)), n, dx=dx)
        s = initial_state(g, settings.mean_density, settings.noise, settings.seed)
        results[f"aspect_{ar:g}"] = run_members(f"aspect-{ar:g}", [f"Nx/Nz={ar:g}"], g, s, [p3], method="rk3",
                                                periods=settings.periods, schedule=sched,
                                                min_steps=settings.min_steps_per_period, log=log)

    if settings.tall_box:
        g = box_grid(n, 2 * n, dx=dx)
        s = initial_state(g, settings.mean_density, settings.noise, settings.seed)
        results["aspect_0.5_tall"] = run_members("aspect-0.5-tall", ["Nx/Nz=0.5 tall"], g, s, [p3], method="rk3",
                                                 periods=settings.periods, schedule=sched,
                                                 min_steps=settings.min_steps_per_period, log=log)

    log("Figs. 6-9: long-tail law")
    for w in settings.omegas:
        members = [Params(gamma=settings.gamma_longtail, omega=w, law=LongTailLaw(alpha=a, beta=0.5)) for a in settings.alphas]
        hf = w > 1.0
        results[f"longtail_w{w:g}"] = run_members(
            f"longtail-w{w:g}", [f"alpha={a:g} omega={w:g}" for a in settings.alphas], grid, s0, members, method="rk3",
            periods=settings.periods_hf if hf else settings.periods, schedule=sched_hf if hf else sched,
            min_steps=settings.min_steps_per_period, log=log)
    w = max(settings.omegas)
    if settings.hf_resolved:
        p9 = Params(gamma=settings.gamma_longtail, omega=w, law=LongTailLaw(alpha=0.5, beta=0.5))
        results["fig9_resolved"] = run_members("fig9-resolved", [f"alpha=0.5 omega={w:g} {settings.hf_resolved_steps} steps/period"],
                                               grid, s0, [p9], method="rk3", periods=settings.periods_hf, schedule=sched_hf,
                                               steps=settings.hf_resolved_steps, log=log)
    if settings.alpha_fine_periods and max(settings.alphas) > 1:
        a = max(settings.alphas)
        p8 = Params(gamma=settings.gamma_longtail, omega=1.0, law=LongTailLaw(alpha=a, beta=0.5))
        k = settings.alpha_fine_periods
        results["fig8_fine"] = run_members("fig8-fine", [f"alpha={a:g} omega=1 {2 * n}x{2 * n}"], fine, s0f, [p8], method="rk3",
                                           periods=k, schedule=tuple(range(k + 1)), log=log)
    return results


def _first(results, key):
    """The first case of a result entry, or None if that case was not run in this mode."""
    cases = results.get(key)
    return cases[0] if cases else None


def _case(results, key, label_part=None):
    for c in results[key]:
        if label_part is None or label_part in c.label:
            return c
    raise KeyError((key, label_part))


def analyse(results: dict, settings: Settings) -> dict:
    """Numbers for the report from the cases of `run_all`."""
    cache = {}

    def flow_numbers(case, settings):  # noqa: F811 - each case measured once
        if case is None:
            return {"ok": False, "skipped": True}
        if id(case) not in cache:
            cache[id(case)] = _flow_numbers(case, settings)
        return cache[id(case)]

    num = {"settings": dataclasses.asdict(settings)}
    sweep = {float(np.asarray(c.params.gamma)): c for c in results["sweep"]}

    # Fig. 1a
    rho = np.linspace(0.0, 0.6, 601)
    law = CutoffLaw()
    num["fig1a"] = {"rho_c": 0.501, "beta": 2 / 3, "v0_at_0": float(law(0.0)), "rho": rho, "v0": np.asarray(law(jnp.asarray(rho)))}

    # Fig. 1b: the PDE at Gamma = 0 against eq. 7
    c0 = sweep[0.0]
    grid = c0.grid
    rho_pde = np.asarray(c0.run.final_state.rho)
    z = grid.z_centres()
    fb = _fixed_bed(law, 1.0, 2.0, float(grid.lz), settings.mean_density, grid.nz)
    zd, fbd = _fixed_bed(law, 1.0, 2.0, float(grid.lz), settings.mean_density)
    st = c0.run.final_state
    num["fig1b"] = {
        "max_diff": float(np.max(np.abs(rho_pde - fb[None, :]))),
        "max_diff_rel": float(np.max(np.abs(rho_pde - fb[None, :])) / 0.501),
        "lateral_spread": float(np.max(rho_pde.max(axis=0) - rho_pde.min(axis=0))),
        "checkerboard": float(np.max(np.abs(np.diff(rho_pde[grid.nx // 2] - fb, 2)))),
        "max_speed": float(max(np.abs(np.asarray(st.vx)).max(), np.abs(np.asarray(st.vz)).max())),
        "locked_ode": locked_height(zd, fbd, 0.501, 1e-6),
        "locked_pde": float(z[rho_pde[grid.nx // 2] >= 0.501 - 1e-6].max() + 0.5 * float(grid.dz)) if np.any(rho_pde[grid.nx // 2] >= 0.501 - 1e-6) else 0.0,
        "rho_lid_ode": float(fb[-1]), "rho_lid_pde": float(rho_pde[grid.nx // 2, -1]),
        "periods": c0.periods, "t_end": float(np.asarray(c0.run.solution.t)[-1]),
        "_z": z, "_pde": rho_pde, "_ode": (zd, fbd),
    }

    # section II.A: the uniform bed at rho_c is exactly stationary
    ub = uniform_fixed_bed(grid, 0.501)
    worst = {}
    rhs_jit = eqx.filter_jit(rhs)
    for g in (0.0, settings.gamma_convection):
        d = rhs_jit(0.7, ub, Params(gamma=g), grid)
        worst[f"{g:g}"] = float(max(jnp.max(jnp.abs(d.rho)), jnp.max(jnp.abs(d.vx)), jnp.max(jnp.abs(d.vz))))
    num["uniform_bed"] = worst

    # Fig. 2: the bouncing state
    cb = sweep[settings.gamma_bouncing]
    sol = cb.run.solution
    pt = np.asarray(sol.probe_t)
    ppp = settings.probe_per_period
    K = min(settings.spectrum_periods, cb.periods)
    fb2 = flow_numbers(cb, settings)
    i, j = results["probe_cell"]
    mean = fb2["_mean"]
    jxc, jzc = _centred(mean, cb.grid)
    rho_bar = float(np.asarray(mean.rho)[i, j])
    vz = np.asarray(sol.probe["vz"])
    rr = np.asarray(sol.probe["rho"])
    last = slice(-ppp, None)
    num["fig2"] = {
        "gamma": settings.gamma_bouncing, "cell": [int(i), int(j)],
        "cell_xz": [float(grid.x_centres()[i]), float(grid.z_centres()[j])],
        "vz": harmonic_numbers(vz, ppp, K), "rho": harmonic_numbers(rr, ppp, K),
        "vz_amplitude": float(0.5 * (vz[last].max() - vz[last].min())),
        "rho_amplitude": float(0.5 * (rr[last].max() - rr[last].min())),
        "rho_mean_cell": rho_bar,
        "mean_speed_cell": float(math.hypot(jxc[i, j], jzc[i, j]) / rho_bar),
        "flow": _public(fb2),
        "_t": pt, "_vz": vz, "_rho": rr, "_spec_vz": spectrum(vz, ppp, K), "_spec_rho": spectrum(rr, ppp, K),
    }
    num["fig2"]["mean_over_oscillation"] = num["fig2"]["mean_speed_cell"] / num["fig2"]["vz_amplitude"]

    # onset: amplitude of the mean flow against Gamma
    onset = []
    for g, c in sorted(sweep.items()):
        f = flow_numbers(c, settings)
        onset.append({"gamma": g, "amplitude": f.get("amplitude", float("nan")), "n_main": f.get("n_main"),
                      "trend": f.get("history", {}).get("trend"), "end_over_mid": f.get("history", {}).get("end_over_mid"),
                      "_history": f.get("_history")})
    gs = np.array([o["gamma"] for o in onset])
    amps = np.array([o["amplitude"] for o in onset])
    pos = gs > 0
    slope = float(np.polyfit(np.log(gs[pos]), np.log(amps[pos]), 1)[0]) if pos.sum() >= 2 else float("nan")
    local = np.diff(np.log(amps[pos])) / np.diff(np.log(gs[pos])) if pos.sum() >= 2 else np.array([])
    a_ref = amps[np.argmin(np.abs(gs - settings.gamma_convection))]
    below = [o for o in onset if 0 < o["gamma"] < 1.5]
    num["onset"] = {"rows": onset, "exponent": slope, "local_exponents": [float(v) for v in local],
                    "ratio_below": [(o["gamma"], o["amplitude"] / a_ref) for o in below],
                    "gamma0_amplitude": float(amps[gs == 0][0]) if np.any(gs == 0) else float("nan")}

    # Fig. 3: methods and resolution
    f3 = {"rk3_n": flow_numbers(sweep[settings.gamma_convection], settings),
          "euler_n": flow_numbers(_first(results, "fig3_euler"), settings),
          "rk3_2n": flow_numbers(_first(results, "fig3_fine_rk3"), settings),
          "euler_2n": flow_numbers(_first(results, "fig3_fine_euler"), settings)}
    num["fig3"] = f3
    dtc = [{"method": m, "factor": 1, **_public({k: v for k, v in f3[f"{m}_n"].items() if k in ("amplitude", "dt", "steps_per_period", "n_main")})}
           for m in ("rk3", "euler") if f3[f"{m}_n"].get("ok")]
    for k in settings.dt_check:
        for m in ("rk3", "euler"):
            f = flow_numbers(_first(results, f"fig3_dt_{m}_{k}"), settings)
            if f.get("ok"):
                dtc.append({"method": m, "factor": k, "amplitude": f["amplitude"], "dt": f["dt"], "steps_per_period": f["steps_per_period"],
                            "n_main": f["n_main"]})
    num["fig3_dt"] = dtc

    # Figs. 4-5: aspect ratios
    num["aspect"] = {}
    for ar in settings.aspects:
        c = sweep[settings.gamma_convection] if ar == 1.0 else results[f"aspect_{ar:g}"][0]
        f = f3["rk3_n"] if ar == 1.0 else flow_numbers(c, settings)
        if f.get("ok"):
            f["corner_rolls"] = _corner_rolls(f["rolls"])
        num["aspect"][f"{ar:g}"] = f
    ct = _first(results, "aspect_0.5_tall")
    if ct is not None:
        num["aspect"]["0.5 tall"] = flow_numbers(ct, settings)

    # Figs. 6-9: long-tail law
    lt = {}
    for w in settings.omegas:
        for c in results[f"longtail_w{w:g}"]:
            a = float(np.asarray(c.params.law.alpha))
            f = flow_numbers(c, settings)
            if f.get("ok") and w > 1.0:
                f["one_period"] = _one_period_spread(c.run, settings.tail_hf)
            lt[f"{a:g}_{w:g}"] = f
    c9 = _first(results, "fig9_resolved")
    f9 = flow_numbers(c9, settings)
    if f9.get("ok"):
        f9["one_period"] = _one_period_spread(c9.run, settings.tail_hf)
    lt["0.5_resolved"] = f9
    num["longtail"] = lt
    # eq. 13 with epsilon = 0: a block on the plate is launched only if Gamma > sqrt(1 + w^2 tau^2)
    num["launch_threshold"] = {f"{w:g}": math.sqrt(1 + w**2) for w in settings.omegas}
    c8 = _first(results, "fig8_fine")
    if c8 is not None:
        num["fig8_fine"] = {"nx": c8.grid.nx, "periods": c8.periods, "steps_per_period": c8.steps_per_period,
                            "ok": c8.error is None, "blowup": c8.blowup}
    return num


def _corner_rolls(rolls) -> dict:
    """Small rolls in the top corners and whether they turn against the main roll on their side."""
    main = [r for r in rolls if r["strength"] >= MAIN_FRACTION]
    out = {"n": 0, "counter_rotating": 0, "list": []}
    for r in rolls:
        if r["strength"] >= MAIN_FRACTION or r["z"] < 0.6 or 0.25 < r["x"] < 0.75:
            continue
        side = [m for m in main if (m["x"] < 0.5) == (r["x"] < 0.5)]
        counter = bool(side) and all(m["sense"] != r["sense"] for m in side)
        out["n"] += 1
        out["counter_rotating"] += int(counter)
        out["list"].append(r)
    return out


def _one_period_spread(run, tail: int) -> dict:
    """max |psi| of each of the last `tail` one-period means: do they scatter (random) or repeat?"""
    from ..analysis.diagnostics import window_mean

    sp = list(run.config.save_periods)
    amps = []
    for p in range(run.config.periods - tail, run.config.periods):
        if p in sp and p + 1 in sp:
            m = window_mean(run.solution, sp.index(p), sp.index(p + 1))
            amps.append(float(np.abs(np_streamfunction(m.jx, run.grid.dz)).max()))
    amps = np.asarray(amps)
    return {"n": int(len(amps)), "mean": float(amps.mean()) if len(amps) else float("nan"),
            "cv": float(amps.std() / amps.mean()) if len(amps) and amps.mean() > 0 else float("nan")}


def _public(d):
    """A copy without the private (drawing) entries, for JSON."""
    if isinstance(d, dict):
        return {k: _public(v) for k, v in d.items() if not str(k).startswith("_")}
    if isinstance(d, (list, tuple)):
        return [_public(v) for v in d]
    if isinstance(d, np.ndarray):
        return d.tolist() if d.size <= 64 else None
    if isinstance(d, (np.floating, np.integer)):
        return d.item()
    return d


# ----------------------------------------------------------------------------- figures


def _dataset(case: Case, f: dict):
    """A minimal xarray Dataset of a case's mean flow, as `jgran.plot` draws it."""
    import xarray as xr

    grid, run = case.grid, case.run
    jx, jz = _centred(f["_mean"], grid)
    return xr.Dataset(
        {"jx_mean": (("x", "z"), jx), "jz_mean": (("x", "z"), jz), "psi": (("x_corner", "z_corner"), f["_psi"]),
         "rho_mean": (("x", "z"), np.asarray(f["_mean"].rho)), "rho": (("t", "x", "z"), np.asarray(run.final_state.rho)[None])},
        coords={"x": grid.x_centres(), "z": grid.z_centres(), "x_corner": grid.x_faces(), "z_corner": grid.z_faces(),
                "t": [float(np.asarray(run.solution.t)[-1])]},
        attrs={"gamma": float(np.asarray(case.params.gamma)), "amplitude": f["amplitude"], "n_rolls": f["n_rolls"]},
    )


STREAM_DENSITY = {"full": 1.0, "fast": 0.5}


def draw_flow(ax, grid, jx, jz, psi, title, density=1.0):
    """Streamlines of a mean mass flux normalised by its maximum (as the paper draws them) over psi/max|psi|.

    Like `jgran.plot.draw_mean_flow`, from arrays and with a chosen streamline density.
    """
    x, z = grid.x_centres(), grid.z_centres()
    jx, jz = np.asarray(jx).T, np.asarray(jz).T
    speed = np.hypot(jx, jz)
    smax = float(speed.max()) or 1.0
    lim = float(np.abs(psi).max()) or 1.0
    ax.contourf(grid.x_faces(), grid.z_faces(), np.asarray(psi).T / lim, levels=np.linspace(-1, 1, 21), cmap="RdBu_r", alpha=0.35)
    ax.streamplot(x, z, jx / smax, jz / smax, color=speed / smax, cmap="viridis", density=density, linewidth=0.8, arrowsize=0.8)
    ax.set_xlim(0, float(grid.lx))
    ax.set_ylim(0, float(grid.lz))
    ax.set_aspect("equal")
    ax.set_xlabel("x")
    ax.set_ylabel("z")
    ax.set_title(title, fontsize=8)


def _flow_panel(ax, case, f, title, density=1.0):
    if not f.get("ok"):
        text = "not run in this mode" if f.get("skipped") else (
            "blew up\n" + describe_blowup(f.get("blowup")).replace(": ", ":\n")
            + f"\n\nMach number of the forced motion (eq. 11): {_fmt(f.get('mach'), 2)}")
        ax.text(0.5, 0.5, text, ha="center", va="center", fontsize=7, transform=ax.transAxes)
        ax.set_title(title, fontsize=8)
        ax.set_xticks([])
        ax.set_yticks([])
        return
    jx, jz = _centred(f["_mean"], case.grid)
    draw_flow(ax, case.grid, jx, jz, f["_psi"], f"{title}\n{f['n_main']} main rolls ({f['n_rolls']} ≥5%), max|ψ| = {f['amplitude']:.3g}",
              density)


def _save(fig, path, dpi=90):
    """Write a PNG quantised to a 256-colour palette (`jgran.plot.save_png`); returns its file name."""
    import matplotlib.pyplot as plt

    from ..plots.plot import save_png

    try:
        save_png(fig, path, dpi, palette=True)
    finally:
        plt.close(fig)
    return os.path.basename(path)


def draw_figures(results: dict, num: dict, settings: Settings, out: str) -> list[str]:
    """Every PNG of the reproduction into `out`; returns their file names."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from ..plots.plot import draw_profile

    files = []
    sweep = {float(np.asarray(c.params.gamma)): c for c in results["sweep"]}
    dens = STREAM_DENSITY.get(settings.label, 1.0)

    def panel(*args, **kw):
        return _flow_panel(*args, density=dens, **kw)

    # Fig. 1
    fig, (a, b) = plt.subplots(1, 2, figsize=(8, 3.6))
    f1 = num["fig1a"]
    a.plot(f1["rho"], f1["v0"], "k-")
    a.axvline(0.501, color="0.6", lw=0.8, ls="--")
    a.set_xlabel("ρ")
    a.set_ylabel("V₀(ρ)")
    a.set_title("(a) cutoff law, ρ_c = 0.501, β = 2/3", fontsize=9)
    g = num["fig1b"]
    zd, fbd = g["_ode"]
    b.plot(fbd, zd, "k-", lw=1, label="eq. 7 (ODE, mass constraint)")
    b.plot(g["_pde"].mean(axis=0), g["_z"], "o", mfc="none", ms=3.5, label=f"PDE at Γ = 0, t = {g['t_end']:.0f}")
    b.set_xlabel("ρ")
    b.set_ylabel("z")
    b.set_title(f"(b) fixed bed: max |Δρ| = {g['max_diff']:.2g}", fontsize=9)
    b.legend(fontsize=7)
    fig.tight_layout()
    files.append(_save(fig, os.path.join(out, "fig01_mean_speed_fixed_bed.png")))

    # Fig. 2
    f2 = num["fig2"]
    ppp = settings.probe_per_period
    fig, ax = plt.subplots(2, 2, figsize=(8.5, 6))
    n_show = 6 * ppp
    t = f2["_t"][-n_show:]
    ax[0, 0].plot(t, f2["_vz"][-n_show:], "k-", lw=0.9)
    ax[0, 0].set_title(f"(a) v_z at cell {tuple(f2['cell'])}, Γ = {f2['gamma']:g}", fontsize=9)
    ax[0, 0].set_xlabel("t")
    ax[0, 1].plot(t, f2["_rho"][-n_show:], "k-", lw=0.9)
    ax[0, 1].set_title("(b) ρ at the same cell", fontsize=9)
    ax[0, 1].set_xlabel("t")
    for key, lab in (("_spec_vz", "v_z"), ("_spec_rho", "ρ")):
        fr, am = f2[key]
        ax[1, 0].semilogy(fr[1:], am[1:] / am[1:].max(), lw=0.9, label=lab)
    ax[1, 0].set_xlim(0, 8)
    ax[1, 0].set_ylim(1e-8, 2)
    ax[1, 0].set_xlabel("frequency / ω")
    ax[1, 0].set_title(f"(c) spectrum, last {min(settings.spectrum_periods, settings.periods)} periods", fontsize=9)
    ax[1, 0].legend(fontsize=7)
    for o in num["onset"]["rows"]:
        if o["_history"] is None or o["gamma"] == 0:
            continue
        tt, aa = o["_history"]
        period = 2 * np.pi
        ax[1, 1].semilogy(tt / period, aa, lw=1.6 if o["gamma"] == f2["gamma"] else 0.7,
                          color="k" if o["gamma"] == f2["gamma"] else None, label=f"Γ = {o['gamma']:g}")
    ax[1, 1].set_xlabel("period")
    ax[1, 1].set_ylabel("max|ψ| of each saved interval's mean")
    ax[1, 1].set_title("(d) mean-flow amplitude against time", fontsize=9)
    ax[1, 1].legend(fontsize=6, ncol=2)
    fig.tight_layout()
    files.append(_save(fig, os.path.join(out, "fig02_bouncing.png")))

    fig, (a, b) = plt.subplots(1, 2, figsize=(8, 3.4))
    rows = num["onset"]["rows"]
    gs = np.array([r["gamma"] for r in rows])
    am = np.array([r["amplitude"] for r in rows])
    a.plot(gs, am, "ko-", ms=4)
    a.axvline(1.5, color="0.6", ls="--", lw=0.8)
    a.text(1.52, am.max() * 0.9, "paper's Γ_c ≈ 1.5", fontsize=7)
    a.set_xlabel("Γ")
    a.set_ylabel("max|ψ| (4-period mean)")
    a.set_title("mean-flow amplitude against Γ (cutoff law)", fontsize=9)
    pos = gs > 0
    b.loglog(gs[pos], am[pos], "ko", ms=4)
    p = num["onset"]["exponent"]
    gg = np.array([gs[pos].min(), gs[pos].max()])
    c = np.exp(np.mean(np.log(am[pos]) - p * np.log(gs[pos])))
    b.loglog(gg, c * gg**p, "r-", lw=0.8, label=f"fit ∝ Γ^{p:.2f}")
    b.set_xlabel("Γ")
    b.legend(fontsize=7)
    b.set_title("log-log", fontsize=9)
    fig.tight_layout()
    files.append(_save(fig, os.path.join(out, "fig02_onset.png")))

    # Fig. 3
    f3 = num["fig3"]
    n = settings.n
    cases3 = {"rk3_n": sweep[settings.gamma_convection], "euler_n": _first(results, "fig3_euler"),
              "rk3_2n": _first(results, "fig3_fine_rk3"), "euler_2n": _first(results, "fig3_fine_euler")}
    fig, ax = plt.subplots(2, 2, figsize=(8, 8))
    for (k, c), axx in zip(cases3.items(), ax.ravel()):
        m, res = k.split("_")
        cells = n if res == "n" else 2 * n
        panel(axx, c, f3[k], f"{m}, {cells}×{cells} cells, Γ = {settings.gamma_convection:g}")
    fig.tight_layout()
    files.append(_save(fig, os.path.join(out, "fig03_mean_flow.png")))
    fig, ax = plt.subplots(1, 2, figsize=(7, 3.8))
    for axx, k in zip(ax, ("rk3_n", "rk3_2n")):
        if f3[k].get("ok"):
            draw_profile(axx, _dataset(cases3[k], f3[k]), fixed_bed=num["fig1b"]["_ode"])
            axx.set_title(f"{cases3[k].grid.nx}² cells: " + axx.get_title(), fontsize=8)
    fig.tight_layout()
    files.append(_save(fig, os.path.join(out, "fig03_density.png")))

    # Fig. 4
    c4 = results["aspect_0.5"][0]
    f4 = num["aspect"]["0.5"]
    c4t = _first(results, "aspect_0.5_tall")
    f4t = num["aspect"].get("0.5 tall", {"ok": False, "skipped": True})
    fig, ax = plt.subplots(1, 3, figsize=(9.5, 5.2), gridspec_kw={"width_ratios": [0.55, 1, 1.1]})
    panel(ax[0], c4, f4, f"(a) {c4.grid.nx}×{c4.grid.nz}")
    if c4t is not None:
        panel(ax[1], c4t, f4t, f"(b) {c4t.grid.nx}×{c4t.grid.nz}")
    else:
        ax[1].axis("off")
    for c, f, mark in ((c4, f4, "+"), (c4t, f4t, "x")):
        if c is not None and f.get("ok"):
            i = c.grid.nx // 2
            z = c.grid.z_centres()
            ax[2].plot(f["_mean"].rho[i], z, mark, ms=4, label=f"{c.grid.nx}×{c.grid.nz}: period mean")
            ax[2].plot(np.asarray(c.run.final_state.rho)[i], z, "o", mfc="none", ms=3, label=f"{c.grid.nx}×{c.grid.nz}: t = {float(np.asarray(c.run.solution.t)[-1]):.0f}")
            zf, rf = _fixed_bed(CutoffLaw(), 1.0, 2.0, float(c.grid.lz), settings.mean_density)
            ax[2].plot(rf, zf, "k-", lw=0.7)
    ax[2].set_xlabel("ρ")
    ax[2].set_ylabel("z")
    ax[2].set_title("(c) density in the centre column\n(lines: eq. 7)", fontsize=8)
    ax[2].legend(fontsize=6)
    fig.tight_layout()
    files.append(_save(fig, os.path.join(out, "fig04_aspect_0.5.png")))

    # Fig. 5
    fig = plt.figure(figsize=(9, 7))
    gs5 = fig.add_gridspec(3, 2, height_ratios=[1.1, 0.75, 0.45])
    a = fig.add_subplot(gs5[0, :])
    panel(a, results["aspect_2"][0], num["aspect"]["2"], "(a) Nx/Nz = 2")
    b = fig.add_subplot(gs5[1, :])
    panel(b, results["aspect_4"][0], num["aspect"]["4"], "(b) Nx/Nz = 4")
    c = fig.add_subplot(gs5[2, :])
    for ar in ("1", "2", "4"):
        f = num["aspect"][ar]
        if f.get("ok"):
            xs = (np.arange(len(f["_intensity"])) + 0.5) / len(f["_intensity"])
            c.plot(xs, f["_intensity"], label=f"Nx/Nz = {ar}")
    c.axhline(QUIET, color="0.6", ls="--", lw=0.8)
    c.set_xlabel("x / Lx")
    c.set_ylabel("column max |J̄| / max")
    c.legend(fontsize=7)
    c.set_title("(c) convection intensity across the box", fontsize=8)
    fig.tight_layout()
    files.append(_save(fig, os.path.join(out, "fig05_aspect_2_4.png")))

    # Figs. 6-8
    for fig_no, alpha in ((6, 0.1), (7, 0.5), (8, 5.1)):
        if alpha not in settings.alphas:
            continue
        fig, ax = plt.subplots(1, 2, figsize=(8, 4.4))
        for axx, w, tag in zip(ax, settings.omegas, "ab"):
            c = _case(results, f"longtail_w{w:g}", f"alpha={alpha:g} ")
            panel(axx, c, num["longtail"][f"{alpha:g}_{w:g}"], f"({tag}) α = {alpha:g}, ω = {w:g}, Γ = {settings.gamma_longtail:g}")
        fig.tight_layout()
        files.append(_save(fig, os.path.join(out, f"fig{fig_no:02d}_longtail_alpha_{alpha:g}.png")))

    # Fig. 9
    w = max(settings.omegas)
    fig, (a, b) = plt.subplots(1, 2, figsize=(8.5, 4.2))
    if num["longtail"]["0.5_resolved"].get("ok"):
        panel(a, _first(results, "fig9_resolved"), num["longtail"]["0.5_resolved"],
                    f"(a) α = 0.5, ω = {w:g}, {settings.hf_resolved_steps} steps/period")
    else:
        panel(a, _case(results, f"longtail_w{w:g}", "alpha=0.5 "), num["longtail"][f"0.5_{w:g}"],
                    f"(a) α = 0.5, ω = {w:g}, automatic dt")
    period = 2 * np.pi / w
    for key, lab in [(f"{al:g}_{w:g}", f"α = {al:g}, auto dt") for al in settings.alphas] + [("0.5_resolved", f"α = 0.5, {settings.hf_resolved_steps} steps/period")]:
        f = num["longtail"].get(key, {})
        if f.get("ok"):
            tt, aa = f["_history"]
            b.semilogy(tt / period, np.maximum(aa, 1e-300), lw=0.9, label=lab)
    b.set_xlabel("period")
    b.set_ylabel("max|ψ| of each saved interval's mean")
    b.set_title(f"(b) mean-flow amplitude at ω = {w:g}", fontsize=9)
    b.legend(fontsize=7)
    fig.tight_layout()
    files.append(_save(fig, os.path.join(out, "fig09_high_frequency.png")))
    return files


# ----------------------------------------------------------------------------- claims and the report


def _fmt(x, digits=3):
    if x is None:
        return "—"
    if isinstance(x, str):
        return x
    if not np.isfinite(x):
        return "nan"
    return f"{x:.{digits}g}"


def _walls(f):
    w = f["walls"]
    return f"left wall {w['left']}, right wall {w['right']}, centre {w['centre']}"


def _lt_claim(f, want_rolls, paper, fig, extra=None, wall_more=None):
    """Verdict for a long-tail roll-count claim (and, at high frequency, for "more flow near the walls").

    A pattern counts only if it lasts: a mean flow that has died down (below 1% of its start-up
    peak) or is still falling (to less than half over the second half of the run) has no pattern.
    """
    if not f.get("ok"):
        return ("not reproduced", f"blew up {describe_blowup(f.get('blowup'))}; Mach number of the forced motion (eq. 11) "
                f"{_fmt(f.get('mach'), 2)}",
                "the forced motion is supersonic: the bed is thrown against the lid faster than sound, the centred mass fluxes "
                "do not keep the density positive, and the run breaks down (see the Figs. 6–9 section)")
    h = f["history"]
    ours = (f"{f['n_main']} main rolls ({f['n_rolls']} ≥5%): {describe_rolls(f['rolls'], True)}; max|ψ| = {_fmt(f['amplitude'])}, "
            f"{h['trend']} (end/mid {_fmt(h['end_over_mid'])}, end/peak {_fmt(h['end_over_peak'])}); {_walls(f)}")
    if f["lid_residual"] > 0.05:
        ours += f"; lid residual of ψ {_fmt(f['lid_residual'], 2)} (window not periodic)"
    if extra:
        ours += "; " + extra
    if h["end_over_peak"] < DIED:
        return "differ", ours, f"the mean flow has died down to {_fmt(h['end_over_peak'])} of its start-up peak: no lasting {want_rolls}-roll pattern"
    if h["end_over_mid"] < 0.5:
        return "differ", ours, f"the mean flow is still dying out (×{_fmt(h['end_over_mid'], 2)} over the second half): no lasting pattern"
    count = _count_verdict(f, want_rolls)
    why = "" if count == "agree" else _count_why(f, want_rolls)
    if wall_more is None:
        return count, ours, why
    verdict = "agree" if count == "agree" and wall_more else ("differ" if count == "differ" and not wall_more else "partly")
    if not wall_more:
        why = (why + "; " if why else "") + "the share of the mean flux near the side walls is not higher than at ω = 1"
    return verdict, ours, why


def _fig5a_verdict(f, cr):
    """Two main rolls "at the centre" (read as: in the middle half of the width) and two counter-rotating corner rolls."""
    main_x = f["main_x"]
    central = bool(main_x) and all(0.25 < x < 0.75 for x in main_x)
    counts = f["n_main"] == 2 and cr["counter_rotating"] >= 2
    if counts and central:
        return "agree", ""
    if counts:
        return "partly", ("roll count and corner rolls agree, but the main rolls sit at mid-height next to the side walls "
                          f"(x/Lx = {', '.join(_fmt(x, 2) for x in main_x)}), not in the middle of the box; \"at the center\" "
                          "agrees only if it means mid-height")
    return ("partly" if f["n_main"] == 2 else "differ"), ""


def _dt_summary(dtc) -> str:
    """"; with dt/4: rk3 ..., euler ..." from the time-step check, if it was run."""
    finest = {}
    for d in dtc:
        if d["factor"] > finest.get(d["method"], {"factor": 1})["factor"]:
            finest[d["method"]] = d
    if not finest:
        return ""
    k = max(d["factor"] for d in finest.values())
    return f"; with the step divided by {k}: " + ", ".join(f"{m} {_fmt(d['amplitude'], 4)}" for m, d in sorted(finest.items()))


def _count_verdict(f, want) -> str:
    """agree: as many main rolls as the paper; partly: as many significant ones; else differ."""
    if f["n_main"] == want:
        return "agree"
    return "partly" if f["n_sig"] == want else "differ"


def _count_why(f, want) -> str:
    if f["n_sig"] == want:
        return f"{f['n_main']} main rolls, but {f['n_sig']} with at least {SIGNIFICANT:.0%} of max|ψ|"
    return f"{f['n_main']} main and {f['n_sig']} significant (≥{SIGNIFICANT:.0%}) rolls, not {want}"


def claims(num: dict, settings: Settings) -> list[dict]:
    """The claims table: paper item, what the paper says, our numbers, verdict, why."""
    rows = []

    def add(item, paper, ours, verdict, why="", fig=""):
        rows.append({"item": item, "paper": paper, "ours": ours, "verdict": verdict, "why": why, "figure": fig})

    f1 = num["fig1a"]
    add("Fig. 1a", "V₀(ρ) = (ρ_c − ρ)^β θ(ρ_c − ρ), ρ_c = 0.501, β = 2/3",
        f"drawn from `CutoffLaw()`: V₀(0) = {f1['v0_at_0']:.4f}, V₀ = 0 for ρ ≥ ρ_c", "agree", "a formula", "fig01")
    g = num["fig1b"]
    add("Fig. 1b, eq. 7", "static profile from eq. 7 (mass constraint); the PDE agrees \"to a very high accuracy\"",
        f"PDE relaxed at Γ = 0 ({g['periods']} periods) vs eq. 7: max |Δρ| = {_fmt(g['max_diff'])} ({_fmt(100 * g['max_diff_rel'])}% of ρ_c); "
        f"locked layer up to z = {_fmt(g['locked_pde'])} (ODE {_fmt(g['locked_ode'])}); lateral spread {_fmt(g['lateral_spread'])}; "
        f"residual |v| {_fmt(g['max_speed'])}",
        "agree" if g["max_diff_rel"] < 0.02 else "differ",
        "eq. 7 read as d_z ln ρ = −V₀/(τT) (inconsistency 1); the difference is the 2nd-order discretisation error, "
        "largest at the kink where the locked layer ends; no checkerboard (staggered grid)", "fig01")
    ub = num["uniform_bed"]
    add("§II.A", "uniform bed ρ = ρ_c, v = 0 is a stationary solution (cutoff law)",
        "max |d/dt| of the discrete right-hand side at ρ = ρ_c: " + ", ".join(f"{v:.1e} at Γ = {k}" for k, v in ub.items()),
        "agree" if max(ub.values()) < 1e-12 else "differ",
        "V₀(ρ_c) = 0 removes the forcing, so it stays at rest even under vibration (the \"bouncing\" block of eq. 11 has zero "
        "amplitude at ρ₀ = ρ_c)")

    f3 = num["fig3"]
    a, b = f3["rk3_n"], f3["euler_n"]
    if a.get("ok") and b.get("ok"):
        rel = abs(a["amplitude"] - b["amplitude"]) / a["amplitude"]
        same = a["n_main"] == b["n_main"] and a["walls"]["left"] == b["walls"]["left"] and a["walls"]["right"] == b["walls"]["right"]
        add("§II.B methods", "centre differences (1st order in time) and Runge–Kutta (3rd order) give consistent conclusions",
            f"{settings.n}² cells, Γ = {settings.gamma_convection:g}: Euler {b['n_main']} main rolls, max|ψ| = {_fmt(b['amplitude'], 4)}; "
            f"rk3 {a['n_main']} main rolls, max|ψ| = {_fmt(a['amplitude'], 4)}; relative difference {_fmt(rel)}"
            + _dt_summary(num.get("fig3_dt", [])),
            ("agree" if rel < 0.05 else "partly") if same else "differ",
            "same rolls and wall directions; the amplitude of the (second-order, streaming-like) mean flow carries the time "
            "error of each method at its stability-limited step (see the time-step check in the Fig. 3 section)"
            if same and rel >= 0.05 else "", "fig03")
    c, d = f3["rk3_n"], f3["rk3_2n"]
    if c.get("ok") and d.get("ok"):
        rel = abs(c["amplitude"] - d["amplitude"]) / d["amplitude"]
        same = c["n_main"] == d["n_main"] and c["walls"]["left"] == d["walls"]["left"]
        add("§II.B resolution", "lower or higher grid numbers: \"no significant changes\"",
            f"same box, {settings.n}² vs {2 * settings.n}² cells (rk3): main rolls {c['n_main']} vs {d['n_main']}, "
            f"max|ψ| {_fmt(c['amplitude'], 4)} vs {_fmt(d['amplitude'], 4)} (relative difference {_fmt(rel)}); "
            f"roll centres {describe_rolls(c['rolls'], True)} vs {describe_rolls(d['rolls'], True)}",
            ("agree" if rel < 0.1 else "partly") if same else "differ",
            "the pattern is resolved on the paper's grid; the amplitude carries the 2nd-order spatial error", "fig03")

    f2 = num["fig2"]
    add("Fig. 2", "bouncing state (Γ < Γ_c): v_z and ρ at (15, 15) oscillate at ω \"and some harmonics\"",
        f"Γ = {f2['gamma']:g}, cell {tuple(f2['cell'])}: v_z amplitude {_fmt(f2['vz_amplitude'])}, harmonics 1–5 relative to ω: "
        + ", ".join(_fmt(v, 2) for v in f2["vz"]["relative"])
        + f"; share of the power at multiples of ω: v_z {_fmt(f2['vz']['all_harmonics_power'], 6)}, ρ {_fmt(f2['rho']['all_harmonics_power'], 6)}",
        "agree" if f2["vz"]["all_harmonics_power"] > 0.99 else "differ", "time-periodic state locked to the forcing", "fig02")
    fl = f2["flow"]
    h = fl["history"]
    persists = h["end_over_mid"] > 0.5 and fl["amplitude"] > 0
    add("Fig. 2, §II.B(a)", "below Γ_c \"the convection pattern disappears\" after a long time: no lasting mean flow",
        f"Γ = {f2['gamma']:g}: max|ψ| = {_fmt(fl['amplitude'])} ({_fmt(fl['amplitude'] / num['fig3']['rk3_n']['amplitude'])} of Γ = {settings.gamma_convection:g}), "
        f"{h['trend']} (end/mid {_fmt(h['end_over_mid'], 4)}); {fl['n_main']} main rolls, {_walls(fl)}; mean speed at the probe "
        f"{_fmt(f2['mean_speed_cell'])} = {_fmt(f2['mean_over_oscillation'])} of the v_z oscillation; at Γ = 0 the flow does decay "
        f"(max|ψ| = {_fmt(num['onset']['gamma0_amplitude'])})",
        "differ" if persists else "agree",
        "a steady streaming flow, driven by the oscillation against the no-slip walls, persists at every Γ > 0; it is weak, "
        "not zero" if persists else "", "fig02")
    o = num["onset"]
    add("§II.B(a) onset", "convection sets in at a numerically determined Γ_c ≈ 1.5 (bouncing solutions below)",
        f"max|ψ| grows smoothly from Γ = 0: fit ∝ Γ^{o['exponent']:.2f}; local exponents "
        + ", ".join(_fmt(v, 2) for v in o["local_exponents"])
        + "; relative to Γ = 2.25: " + ", ".join(f"{_fmt(r, 2)} at {gg:g}" for gg, r in o["ratio_below"]),
        "differ", "no threshold in the mean flow of this model and scheme; the exact (Floquet) onset of the bouncing state is "
        "computed elsewhere (docs/stability.md, inconsistency 7)", "fig02_onset")

    a = f3["rk3_n"]
    if a.get("ok"):
        add("Fig. 3a rolls", f"Γ = {settings.gamma_convection:g}: two convection rolls",
            f"{a['n_main']} main rolls: {describe_rolls(a['rolls'], True)}; all ≥5%: {describe_rolls(a['rolls'])}; max|ψ| = {_fmt(a['amplitude'], 4)}",
            _count_verdict(a, 2), "positions as (x/Lx, z/Lz) of the ψ extrema; small rolls listed with their share",
            "fig03")
        up = a["walls"]["left"] == "up" and a["walls"]["right"] == "up"
        add("Fig. 3a direction", "flow close to the walls is upward (the text also says the centre moves up, which mass "
            "conservation forbids)", f"{_walls(a)} (band flux / max|ψ|: {_fmt(a['walls']['left_flux'], 2)}, "
            f"{_fmt(a['walls']['right_flux'], 2)}, centre {_fmt(a['walls']['centre_flux'], 2)})",
            "agree" if up else "differ", "up at the walls, down in the middle", "fig03")
        add("Fig. 3b", "period-averaged density stays close to the static solution; the instantaneous one swings around it",
            f"centre column: max |ρ̄ − ρ_eq.7| = {_fmt(a['profile_dev'])}; snapshot − mean up to {_fmt(a['snapshot_swing'])}",
            "agree" if a["profile_dev"] < 0.05 else "differ", "", "fig03_density")

    asp = num["aspect"]
    f1_ = asp.get("1", {})
    for key, label in (("0.5", "Fig. 4a"), ("0.5 tall", "Fig. 4a, tall box")):
        f4 = asp.get(key, {})
        if not (f4.get("ok") and f1_.get("ok")):
            continue
        higher = f4["main_z"] > f1_["main_z"] + 0.05
        box = f"{f4['nx']}×{f4['nz']} cells"
        add(label, "Nx/Nz = 0.5: the two rolls move to the top of the container",
            f"{box}: main rolls {describe_rolls(f4['rolls'], True)} (mean height z/Lz = {_fmt(f4['main_z'], 2)}; Nx/Nz = 1: "
            f"{_fmt(f1_['main_z'], 2)}); max|ψ| = {_fmt(f4['amplitude'])}",
            "agree" if higher and f4["n_main"] == 2 else ("partly" if higher else "differ"),
            "" if key == "0.5" else "the paper's profile \"at x = 16\" is the centre of this 32-wide box", "fig04")
        add(label.replace("4a", "4b"), "particles near the bottom almost locked; density varies less at the bottom than at the top",
            f"{box}: locked layer (ρ̄ ≥ ρ_c − 0.01) up to z/Lz = {_fmt(f4['locked_top'], 2)}, with |J̄| < {QUIET:.0%} of max in "
            f"{_fmt(100 * f4['quiet_bottom'], 3)}% of it; max |ρ̄ − ρ_eq.7| = {_fmt(f4['profile_dev'])}",
            "agree" if f4["quiet_bottom"] > 0.5 else "differ", "", "fig04")
    f5 = asp.get("2", {})
    if f5.get("ok"):
        cr = f5["corner_rolls"]
        add("Fig. 5a", "Nx/Nz = 2: two main rolls at the centre plus two small counter-rotating rolls at the top corners",
            f"{f5['n_main']} main rolls {describe_rolls(f5['rolls'], True)}; top-corner small rolls: {cr['n']} "
            f"({cr['counter_rotating']} counter-rotating): {describe_rolls(cr['list'])}; max|ψ| = {_fmt(f5['amplitude'])}",
            *_fig5a_verdict(f5, cr), "fig05")
    f6 = asp.get("4", {})
    if f6.get("ok"):
        add("Fig. 5b", "Nx/Nz = 4: two rolls only near the side walls, a wide middle with zero convection",
            f"{f6['n_main']} main rolls at x/Lx = {', '.join(_fmt(v, 2) for v in f6['main_x'])}; width with column max |J̄| < "
            f"{QUIET:.0%} of max: {_fmt(100 * f6['quiet_width'], 3)}% of Lx; max|ψ| = {_fmt(f6['amplitude'])}",
            "agree" if f6["n_main"] == 2 and f6["quiet_width"] > 0.3 else "differ", "", "fig05")

    lt = num["longtail"]
    w_hi = max(settings.omegas)
    ref = f3["rk3_n"]
    lt05 = lt.get("0.5_1", {})
    if lt05.get("ok") and ref.get("ok"):
        diff_dir = lt05["walls"]["left"] != ref["walls"]["left"] or lt05["walls"]["right"] != ref["walls"]["right"]
        add("§II.C direction", "with the long-tail law \"the direction of the convection rolls is quite different\" from the cutoff law",
            f"long tail α = 0.5, ω = 1: {_walls(lt05)}, main rolls {describe_rolls(lt05['rolls'], True)}; cutoff Γ = "
            f"{settings.gamma_convection:g}: {_walls(ref)}, main rolls {describe_rolls(ref['rolls'], True)}",
            "agree" if diff_dir else "differ",
            "" if diff_dir else "the same sense at the walls (up); what changes is where the rolls sit", "fig07")
    specs = [("Fig. 6a", 0.1, 1.0, 2, "α = 0.1, ω = 1: two rolls"),
             ("Fig. 6b", 0.1, w_hi, 2, f"α = 0.1, ω = {w_hi:g}: two rolls, higher flow rate close to the boundaries"),
             ("Fig. 7a", 0.5, 1.0, 4, "α = 0.5, ω = 1: four rolls"),
             ("Fig. 7b", 0.5, w_hi, 2, f"α = 0.5, ω = {w_hi:g}: two rolls, higher flow rate close to the boundaries"),
             ("Fig. 8a", 5.1, 1.0, 4, "α = 5.1, ω = 1: four rolls persist"),
             ("Fig. 8b", 5.1, w_hi, 2, f"α = 5.1, ω = {w_hi:g}: two rolls, higher flow rate close to the boundaries")]
    for item, al, w, want, paper in specs:
        f = lt.get(f"{al:g}_{w:g}")
        if f is None:
            continue
        extra, wall_more = None, None
        if w > 1 and f.get("ok"):
            lo = lt.get(f"{al:g}_1", {})
            extra = f"share of ∫|J̄| within Lx/8 of the side walls {_fmt(f['wall_share'], 2)} (ω = 1: {_fmt(lo.get('wall_share'), 2)})"
            wall_more = bool(lo.get("ok")) and f["wall_share"] > lo["wall_share"]
        verdict, ours, why = _lt_claim(f, want, paper, item, extra, wall_more)
        thr = num.get("launch_threshold", {}).get(f"{w:g}")
        if w > 1 and thr and f.get("ok"):
            why += f"; Γ = {settings.gamma_longtail:g} is far below the launch threshold √(1 + ω²τ²) = {thr:.2f} of eq. 13 at this ω"
        f8 = num.get("fig8_fine")
        if al == max(settings.alphas) and w == 1.0 and f8 and not f.get("ok"):
            ours += (f"; on {f8['nx']}² cells (dx halved, {f8['steps_per_period']} steps/period) it "
                     + (f"blew up too, {describe_blowup(f8['blowup'])}" if not f8["ok"] else f"survived the {f8['periods']} periods tried"))
        add(item, paper, ours, verdict, why, f"fig{item[5]:0>2}")
    f = lt.get(f"0.5_{w_hi:g}")
    fr = lt.get("0.5_resolved")
    if f is not None:
        parts = []
        pair = [("auto dt", f)] + ([(f"{settings.hf_resolved_steps} steps/period", fr)] if fr and not fr.get("skipped") else [])
        for lab, g_ in pair:
            if g_.get("ok"):
                h = g_["history"]
                op = g_.get("one_period", {})
                parts.append(f"{lab} (dt = {_fmt(g_['dt'])}): max|ψ| falls from {_fmt(h['peak'])} to {_fmt(h['end'])} "
                             f"(×{_fmt(h['end_over_peak'])}), then {h['trend']}; last {op.get('n')} one-period means vary by "
                             f"{_fmt(100 * op.get('cv', float('nan')), 2)}% (coefficient of variation)")
            else:
                parts.append(f"{lab}: blew up")
        decays = all(g_.get("ok") and g_["history"]["end_over_peak"] < DIED for _, g_ in pair)
        random_ = all(g_.get("ok") and g_.get("one_period", {}).get("cv", 0) > 0.1 for _, g_ in pair)
        add("Fig. 9b", f"α = 0.5, ω = {w_hi:g}: the four-roll pattern disappears; one-period means look random and the convection "
            "decays with the periods", "; ".join(parts),
            "agree" if decays and random_ else ("partly" if decays else "differ"),
            ("the mean flow decays by orders of magnitude to a small floor whose level depends on the time step (time-discretisation "
             "streaming), and the one-period means repeat: periodic, not random" if decays and not random_ else "")
            + f"; at ω = {w_hi:g} the launch threshold of eq. 13 is Γ = √(1 + ω²τ²) = {num['launch_threshold'][f'{w_hi:g}']:.2f} "
            f"(at ω = 1: {num['launch_threshold']['1']:.2f}), so Γ = {settings.gamma_longtail:g} never lifts the bed", "fig09")
    return rows


INCONSISTENCIES = [
    ("1", "Eq. 7 prints V₀(ρ) = (c₀/ρ)∇ρ; the static balance of the z equation gives ∂zρ = −ρV₀(ρ)/(τT) (Appendix B's Q(z) agrees).",
     "`jgran.fixed_bed` solves the static balance d_z ln ρ = −V₀/(τT) with the mass constraint; Fig. 1b compares the PDE with it."),
    ("2", "Eq. 9 multiplies D₀(q) by T_e although D₀ (eq. 10b) already contains T_e.", "`jgran.stability` (docs/stability.md)."),
    ("3", "V̂ is defined after eq. 11 with a factor Γ, yet eqs. 21c, e, f multiply it by Γ again.", "`jgran.stability` (docs/stability.md)."),
    ("4", "Eqs. 20–21 are not a complete linearisation of eqs. 15–18.", "`jgran.stability`: printed and re-derived coefficients (docs/stability.md)."),
    ("5", "The quoted launch/landing times do not satisfy Δ(t₁) = 0 of eq. 14 with their own t₀.", "`jgran.stability` (docs/stability.md)."),
    ("6", "Fig. 11's V₀(ρ₀) = 0.5, V₀′(ρ₀) = −10 at ρ₀ = 0.53 are not values of the cutoff law.", "`jgran.stability` treats them as free numbers (docs/stability.md)."),
    ("7", "Γ_c ≈ 1.5 (simulation) and Γ_c = 2.27 (analysis) belong to different parameters.",
     "Here: the simulated mean flow shows no threshold at 1.5 at all (row \"§II.B(a) onset\"); the exact onset of the discrete model "
     "(Floquet multipliers) is `jgran.floquet` / docs/stability.md."),
    ("8 (found here)", "Fig. 6: the text says α = 0.2, the caption α = 0.1.", "The caption's α = 0.1 is used (the issue and docs/paper-notes.md list 0.1)."),
    ("9 (found here)", "Figs. 7b and 9b have the same printed parameters (α = β = 0.5, Γ = 2, ω = 15) but opposite descriptions "
     "(two rolls near the boundaries vs. a random, decaying mean flow).", "One run serves both rows; at most one of them can agree."),
    ("10 (found here)", "Fig. 3's text: flow near the wall is upward \"and at the center ... the particles try to move up\".",
     "A period-averaged mass flux has zero net vertical flux across any height, so both cannot be up; the wall direction is compared."),
    ("11 (found here)", "Fig. 4 (Nx/Nz = 0.5) gives neither Nx nor Nz; its profile is taken \"at a fixed point x = 16\", the side "
     "wall of a box 16 cells wide but the centre of one 32 wide.", "Both readings are run: 16 × 32 cells (Nz = 32, as for the "
     "other aspect ratios) and 32 × 64; the profile is the centre column."),
    ("12 (found here)", "Figs. 6–9 write the vibration strength as \"A = 2.0\" (A is the amplitude elsewhere).", "Read as Γ = 2 (docs/paper-notes.md, readings)."),
    ("— (not given)", "The fill (mean density) is not printed; nor the fill of the long-tail runs.",
     "Mean density 0.35 for every case (the Fig. 1b reading of docs/paper-notes.md), seeded noise 1e-3."),
]


def _lt_label(key, settings):
    a, w = key.split("_")
    if w == "resolved":
        return f"{a}, ω = {max(settings.omegas):g}, {settings.hf_resolved_steps} steps/period"
    return f"{a}, ω = {w}"


def render_report(num: dict, rows: list[dict], settings: Settings, files: list[str], wall_s: float, image_prefix: str = "") -> str:
    """The Markdown report: claims table, then one section per figure, then the printed inconsistencies."""
    L = []
    L.append(f"# Reproduction of Figs. 1–9 ({settings.label} run)\n")
    L.append(f"Generated by `jgran reproduce{' --fast' if settings.label == 'fast' else ''}` in {wall_s:.0f} s "
             f"({platform.machine()}, JAX {jax.__version__}, {jax.default_backend()}, float64). "
             f"Box 32 × 32 (paper units), {settings.n}² cells unless stated, fill ρ̄ = {settings.mean_density:g}, noise "
             f"{settings.noise:g} (seed {settings.seed}), μ = τ = 1, T = 2, no-slip walls and lid; ω = 1 runs {settings.periods} "
             f"periods, ω = 15 runs {settings.periods_hf}; mean flows are {settings.average_periods}-period averages at the end, "
             f"ψ their streamfunction (J̄ = (∂zψ, −∂xψ), ψ > 0 counter-clockwise).\n")
    if settings.label == "fast":
        L.append("**Fast run: coarse grids and short runs, for checking that everything works. Its numbers are not the "
                 "reproduction; see REPRODUCTION.md for the full run.**\n")
    L.append("**How the numbers are read.** A roll is a local extremum of ψ (ccw where ψ > 0, cw where ψ < 0) with |ψ| at "
             f"least 5% of max|ψ|; *main* rolls reach {MAIN_FRACTION:.0%} of max|ψ|, *significant* ones {SIGNIFICANT:.0%}. Rolls are "
             f"listed as sense (x/Lx, z/Lz) of the extremum, with their share of max|ψ| when below {MAIN_FRACTION:.0%}. A roll-count "
             "claim *agrees* when the number of main rolls is the paper's, is *partly* reproduced when only the number of "
             f"significant rolls is. The flow direction at a wall is the sign of the mean vertical flux in a band {WALL_BAND:g} wide "
             f"along it (\"none\" below {QUIET:.0%} of max|ψ|). A mean flow that falls below {DIED:g} of its start-up peak has "
             "*died out*; one still falling to less than half over the second half of the run is *dying out*; neither has a "
             "pattern.\n")
    L.append("## Claims\n")
    L.append("| # | paper item | the paper says | our result | verdict | why / notes |")
    L.append("|---|---|---|---|---|---|")
    for k, r in enumerate(rows, 1):
        cells = [str(k), r["item"], r["paper"], r["ours"], f"**{r['verdict']}**", r["why"]]
        L.append("| " + " | ".join(c.replace("|", "\\|").replace("\n", " ") for c in cells) + " |")
    tally = {}
    for r in rows:
        tally[r["verdict"]] = tally.get(r["verdict"], 0) + 1
    L.append("\nTally: " + ", ".join(f"{v} {k}" for k, v in tally.items()) + ".\n")

    def img(stem):
        for f in files:
            if f.startswith(stem):
                L.append(f"![{f}]({image_prefix}{f})\n")

    def runinfo(f):
        if not f:
            return ""
        if f.get("skipped"):
            return "not run in this mode"
        return (f"{f['nx']}×{f['nz']} cells, {f['method']}, {f['steps_per_period']} steps/period (dt = {_fmt(f['dt'])}), "
                f"{f['periods']} periods, batch of {f['batch_size']} in {f['batch_wall_s']:.1f} s")

    L.append("## Fig. 1 — mean-speed law and fixed bed\n")
    img("fig01")
    g = num["fig1b"]
    L.append(f"- PDE at Γ = 0 from the uniform state, {g['periods']} periods (t = {g['t_end']:.0f}), against eq. 7 at the cell "
             f"centres: max |Δρ| = {_fmt(g['max_diff'])}, lateral spread across columns {_fmt(g['lateral_spread'])}, largest "
             f"second difference down the centre column {_fmt(g['checkerboard'])} (no cell-by-cell alternation), residual "
             f"speed {_fmt(g['max_speed'])}.")
    L.append(f"- Locked layer (ρ = ρ_c) up to z = {_fmt(g['locked_pde'])} in the PDE, {_fmt(g['locked_ode'])} in the ODE; lid "
             f"density {_fmt(g['rho_lid_pde'])} (PDE) vs {_fmt(g['rho_lid_ode'])} (ODE). The paper's \"density decreases "
             "linearly\" holds only near the edge of the locked layer ((ρ_c − ρ)^(1−β) is linear there); above it the profile is "
             "nearly exponential.")
    L.append("- §II.A: the discrete right-hand side at the uniform bed ρ = ρ_c vanishes: "
             + ", ".join(f"max |d/dt| = {v:.1e} at Γ = {k}" for k, v in num["uniform_bed"].items()) + ".\n")

    L.append("## Fig. 2 — the bouncing state and the onset\n")
    img("fig02_bouncing")
    f2 = num["fig2"]
    fl = f2["flow"]
    L.append(f"- Γ = {f2['gamma']:g}, probe cell {tuple(f2['cell'])} (centre x = {f2['cell_xz'][0]:g}, z = {f2['cell_xz'][1]:g}); "
             f"{runinfo(fl)} (the whole Γ sweep is one batch).")
    L.append(f"- v_z oscillates with amplitude {_fmt(f2['vz_amplitude'])}, ρ with {_fmt(f2['rho_amplitude'])} about "
             f"{_fmt(f2['rho_mean_cell'])}. Harmonics 1–5 of v_z relative to ω: " + ", ".join(_fmt(v, 2) for v in f2["vz"]["relative"])
             + "; of ρ: " + ", ".join(_fmt(v, 2) for v in f2["rho"]["relative"])
             + f". Power at multiples of ω: {_fmt(f2['vz']['all_harmonics_power'], 6)} (v_z), {_fmt(f2['rho']['all_harmonics_power'], 6)} (ρ).")
    h = fl["history"]
    L.append(f"- Mean flow: max|ψ| = {_fmt(fl['amplitude'])}, {h['trend']} over the second half of the run "
             f"(end/mid = {_fmt(h['end_over_mid'], 5)}), {fl['n_main']} main rolls {describe_rolls(fl['rolls'], True)}, "
             f"{_walls(fl)}. The mean speed at the probe cell is {_fmt(f2['mean_speed_cell'])}, "
             f"{_fmt(f2['mean_over_oscillation'])} of the v_z oscillation amplitude: the \"bouncing\" state carries a weak but "
             "lasting streaming flow.\n")
    img("fig02_onset")
    o = num["onset"]
    L.append("| Γ | max\\|ψ\\| | main rolls | trend (end/mid) |")
    L.append("|---|---|---|---|")
    for r in o["rows"]:
        L.append(f"| {r['gamma']:g} | {_fmt(r['amplitude'], 4)} | {r['n_main']} | {r['trend']} ({_fmt(r['end_over_mid'], 4)}) |")
    L.append(f"\nFit over Γ > 0: max|ψ| ∝ Γ^{o['exponent']:.2f}. At Γ = 0 the start-up flow decays (max|ψ| = "
             f"{_fmt(o['gamma0_amplitude'])} at the end), so the flow at Γ > 0 is driven by the vibration.\n")

    L.append("## Fig. 3 — convection at Γ = 2.25: methods and resolution\n")
    img("fig03_mean_flow")
    img("fig03_density")
    L.append("| case | run | main rolls | max\\|ψ\\| | walls | max \\|ρ̄ − ρ_eq.7\\| | lid residual |")
    L.append("|---|---|---|---|---|---|---|")
    for k, f in num["fig3"].items():
        if f.get("ok"):
            L.append(f"| {k} | {runinfo(f)} | {f['n_main']}: {describe_rolls(f['rolls'], True)} | {_fmt(f['amplitude'], 4)} | "
                     f"{f['walls']['left']}/{f['walls']['right']} | {_fmt(f['profile_dev'])} | {_fmt(f['lid_residual'])} |")
        else:
            L.append(f"| {k} | {runinfo(f)} | blew up | | | | |")
    L.append("")
    dtc = num.get("fig3_dt", [])
    if any(d["factor"] > 1 for d in dtc):
        L.append(f"Time-step check ({settings.n}² cells, Γ = {settings.gamma_convection:g}, {settings.periods} periods): max|ψ| with "
                 "the automatic step and with it divided by 2 and 4.\n")
        L.append("| method | steps/period | dt | max\\|ψ\\| | main rolls |")
        L.append("|---|---|---|---|---|")
        for d in sorted(dtc, key=lambda d: (d["method"], d["factor"])):
            L.append(f"| {d['method']} | {d['steps_per_period']} | {_fmt(d['dt'], 4)} | {_fmt(d['amplitude'], 5)} | {d['n_main']} |")
        L.append("")

    L.append("## Fig. 4 — Nx/Nz = 0.5\n")
    img("fig04")
    f1_ = num["aspect"].get("1", {})
    for key in ("0.5", "0.5 tall"):
        f = num["aspect"].get(key, {})
        if f.get("ok") and f1_.get("ok"):
            L.append(f"- {f['nx']}×{f['nz']} cells: main rolls {describe_rolls(f['rolls'], True)}, mean height z/Lz = "
                     f"{_fmt(f['main_z'], 2)} (Nx/Nz = 1: {_fmt(f1_['main_z'], 2)}); locked layer up to z/Lz = {_fmt(f['locked_top'], 2)}, "
                     f"quiet (|J̄| < {QUIET:.0%} of max) in {_fmt(100 * f['quiet_bottom'], 3)}% of it; max|ψ| = {_fmt(f['amplitude'])}.")
    L.append("")
    L.append("## Fig. 5 — Nx/Nz = 2 and 4\n")
    img("fig05")
    L.append("| Nx/Nz | run | main rolls | all rolls ≥5% | max\\|ψ\\| | walls | quiet width | locked top z/Lz |")
    L.append("|---|---|---|---|---|---|---|---|")
    for ar, f in num["aspect"].items():
        if f.get("ok"):
            L.append(f"| {ar} | {runinfo(f)} | {f['n_main']}: {describe_rolls(f['rolls'], True)} | {describe_rolls(f['rolls'])} | "
                     f"{_fmt(f['amplitude'], 4)} | {f['walls']['left']}/{f['walls']['right']} | {_fmt(100 * f['quiet_width'], 3)}% | "
                     f"{_fmt(f['locked_top'], 2)} |")
        else:
            L.append(f"| {ar} | {runinfo(f)} | blew up | | | | | |")
    L.append("")

    L.append("## Figs. 6–9 — long-tail law V₀ = α/(1 + βρ²), β = 0.5, Γ = 2\n")
    for stem in ("fig06", "fig07", "fig08", "fig09"):
        img(stem)
    L.append("| α, ω | run | main rolls | all rolls ≥5% | max\\|ψ\\| | history (end/peak, trend) | walls | wall share | ρ range |")
    L.append("|---|---|---|---|---|---|---|---|---|")
    for k, f in num["longtail"].items():
        if f.get("ok"):
            h = f["history"]
            L.append(f"| {_lt_label(k, settings)} | {runinfo(f)} | {f['n_main']}: {describe_rolls(f['rolls'], True)} | "
                     f"{describe_rolls(f['rolls'])} | {_fmt(f['amplitude'])} | {_fmt(h['end_over_peak'])}, {h['trend']} | "
                     f"{f['walls']['left']}/{f['walls']['right']} | {_fmt(f['wall_share'], 2)} | {_fmt(f['rho_min'])}–{_fmt(f['rho_max'])} |")
        else:
            L.append(f"| {_lt_label(k, settings)} | {runinfo(f)} | blew up {describe_blowup(f.get('blowup'))}; Mach number "
                     f"{_fmt(f.get('mach'), 2)} | | | | | | |")
    L.append("\n*Wall share*: the part of ∫|J̄| carried within Lx/8 of the side walls.\n")

    L.append("## Printed inconsistencies and how each is handled\n")
    L.append("| # | the paper | handled |")
    L.append("|---|---|---|")
    for k, paper, how in INCONSISTENCIES:
        L.append(f"| {k} | {paper} | {how} |")
    L.append("\nFigs. 10–11 (the analytic stability study) are not part of this report: see docs/stability.md.\n")
    return "\n".join(L)


def reproduce(out: str, fast: bool = False, log: Callable = print, scheme: str = "centred") -> dict:
    """Run the reproduction, write the PNGs, `report.md` and `numbers.json` into `out`.

    **Returns:** a dict with `files` (PNG names), `rows` (the claims table), `numbers`
    (JSON-ready) and `wall_s`.
    """
    settings = dataclasses.replace(FAST if fast else FULL, scheme=scheme_name(scheme))
    os.makedirs(out, exist_ok=True)
    start, cpu0 = time.perf_counter(), time.process_time()
    results = run_all(settings, log=log)
    t1 = time.perf_counter()
    num = analyse(results, settings)
    t2 = time.perf_counter()
    files = draw_figures(results, num, settings, out)
    rows = claims(num, settings)
    log(f"simulations {t1 - start:.0f} s, analysis {t2 - t1:.0f} s, figures {time.perf_counter() - t2:.0f} s "
        f"(CPU time of this process {time.process_time() - cpu0:.0f} s)")
    wall = time.perf_counter() - start
    report = render_report(num, rows, settings, files, wall)
    with open(os.path.join(out, "report.md"), "w") as f:
        f.write(report)
    public = _public(num)
    public["claims"] = rows
    public["scheme"] = settings.scheme
    public["precision"] = str(np.asarray(jnp.zeros(())).dtype)
    public["wall_s"] = wall
    with open(os.path.join(out, "numbers.json"), "w") as f:
        json.dump(public, f, indent=1, default=_json_default)
    log(f"wrote {len(files)} figures, report.md and numbers.json to {out} in {wall:.0f} s")
    return {"files": files, "rows": rows, "numbers": public, "wall_s": wall, "settings": settings}


def _json_default(o):
    if isinstance(o, (np.floating, np.integer)):
        return o.item()
    if isinstance(o, np.ndarray):
        return o.tolist()
    return str(o)
