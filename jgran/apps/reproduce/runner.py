"""Running the cases: batches through `jgran.integrate.solve.solve_batch`, each member checked with
`jgran.integrate.health`; `run_all` runs every case of the reproduction, one group of figures at a time."""

from __future__ import annotations

import time
from typing import Callable

import jax
import jax.numpy as jnp
import numpy as np

from ...core.grid import Grid
from ...core.laws import CutoffLaw, LongTailLaw
from ...core.params import Params
from ...core.state import initial_state
from ...integrate.health import BlowUpError, check_blowup, describe_blowup, first_bad
from ...integrate.solve import Run, SolverConfig, planned_steps, solve_batch
from .settings import Case, Settings, save_periods


def _stack(members):
    return jax.tree_util.tree_map(lambda *xs: jnp.stack([jnp.asarray(x) for x in xs]), *members)


def _member(tree, m):
    return jax.tree_util.tree_map(lambda a: a[m], tree)


def run_members(key, labels, grid, state0, members, *, method, periods, schedule, probe=None, steps=None,
                min_steps=1, probe_per_period=32, log=print):
    """Run `members` (unbatched `Params` sharing grid and scheme) as one batched solve.

    The steps per period are the library's plan, as for `jgran run` (`jgran.integrate.solve.planned_steps`:
    the stability limit of the most demanding member, and at least `MIN_STEPS_PER_PERIOD` so that the
    forcing is resolved), raised to reproduce's `min_steps`; `steps` fixes them instead (checked against the
    stability limit and the same resolution floor). A member that blows up keeps its error message;
    the others are unaffected.
    """
    stacked = _stack(members)
    period = float(np.asarray(members[0].period))
    if any(abs(float(np.asarray(p.period)) - period) > 1e-12 for p in members):
        raise ValueError("members of one batch must share omega (the step is a fraction of the period)")
    spp, _ = planned_steps(method, stacked, grid, state0, None if steps is None else period / steps, int(periods))
    spp = max(int(spp), int(min_steps)) if steps is None else int(spp)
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


def _paper_cell(grid: Grid, settings: Settings):
    """The cell holding the paper's probe point (x, z) = (15, 15) of its 32 x 32 box (cell centre 15.5)."""
    s = settings.box / 32.0
    return grid.cell_index(15.5 * s, 15.5 * s)



def _box_grid(settings: Settings, nx: int, nz: int, dx: float) -> Grid:
    return Grid(nx, nz, dx=dx, scheme=settings.scheme)


def _start(settings: Settings, grid: Grid):
    return initial_state(grid, settings.mean_density, settings.noise, settings.seed)


def _run_sweep(results, settings, grid, s0, sched, log):
    """The cutoff law over Gamma on the paper's box (Figs. 1b, 2, 3 and 4-5 at Nx/Nz = 1; the onset)."""
    log("cutoff law, Gamma sweep (Figs. 1b, 2, 3, 4-5 at Nx/Nz = 1; onset)")
    probe = _paper_cell(grid, settings)
    cutoff = CutoffLaw()
    members = [Params(gamma=g, law=cutoff) for g in settings.gammas]
    results["sweep"] = run_members("sweep", [f"cutoff Gamma={g:g}" for g in settings.gammas], grid, s0, members,
                                   method="rk3", periods=settings.periods, schedule=sched, probe=probe,
                                   min_steps=settings.min_steps_per_period, probe_per_period=settings.probe_per_period,
                                   log=log)
    results["probe_cell"] = probe


def _run_fig3(results, settings, grid, s0, fine, s0f, sched, log):
    """Fig. 3 with Euler, on the finer grid, and (if set) with the step divided by `settings.dt_check`."""
    n = settings.n
    log("Fig. 3: Euler and the finer grid")
    p3 = Params(gamma=settings.gamma_convection, law=CutoffLaw())
    results["fig3_euler"] = run_members("fig3-euler", [f"euler {n}x{n}"], grid, s0, [p3], method="euler",
                                        periods=settings.periods, schedule=sched, min_steps=settings.min_steps_per_period, log=log)
    for method in ("rk3", "euler") if settings.fine_euler else ("rk3",):
        results[f"fig3_fine_{method}"] = run_members(f"fig3-{method}-fine", [f"{method} {2 * n}x{2 * n}"], fine, s0f, [p3],
                                                     method=method, periods=settings.periods, schedule=sched,
                                                     min_steps=settings.min_steps_per_period, log=log)
    base = {m: first_result(results, "fig3_euler").steps_per_period if m == "euler" else results["sweep"][0].steps_per_period
            for m in ("rk3", "euler")}
    for k in settings.dt_check:
        for method in ("rk3", "euler"):
            results[f"fig3_dt_{method}_{k}"] = run_members(
                f"fig3-{method}-dt/{k}", [f"{method} {n}x{n} dt/{k}"], grid, s0, [p3], method=method, periods=settings.periods,
                schedule=sched, steps=k * base[method], log=log)


def _run_aspects(results, settings, sched, log):
    """Figs. 4-5: the other aspect ratios at Nz = n (and the tall 0.5 box, if set)."""
    n, dx = settings.n, settings.box / settings.n
    p3 = Params(gamma=settings.gamma_convection, law=CutoffLaw())
    log("Figs. 4-5: aspect ratios")
    shapes = [(f"aspect_{ar:g}", f"aspect-{ar:g}", f"Nx/Nz={ar:g}", int(round(ar * n)), n) for ar in settings.aspects if ar != 1.0]
    if settings.tall_box:
        shapes.append(("aspect_0.5_tall", "aspect-0.5-tall", "Nx/Nz=0.5 tall", n, 2 * n))
    for key, tag, label, nx, nz in shapes:
        g = _box_grid(settings, nx, nz, dx)
        results[key] = run_members(tag, [label], g, _start(settings, g), [p3], method="rk3", periods=settings.periods,
                                   schedule=sched, min_steps=settings.min_steps_per_period, log=log)


def _run_longtail(results, settings, grid, s0, fine, s0f, sched, sched_hf, log):
    """Figs. 6-9: the long-tail law, one batch per omega; Fig. 9's resolved rerun and Fig. 8's finer grid (if set)."""
    n = settings.n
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


def run_all(settings: Settings, log: Callable = print, done: Callable | None = None) -> dict:
    """Run every case of the reproduction; returns {name: [Case, ...]} plus the probe cell.

    `done(results)` is called after each group of figures' runs (reproduce records them as they come)."""
    n = settings.n
    dx = settings.box / n
    avg = settings.average_periods
    sched = save_periods(settings.periods, settings.dense, settings.save_every, average=avg)
    sched_hf = save_periods(settings.periods_hf, settings.dense // 2, settings.save_every_hf, settings.tail_hf, average=avg)
    grid = _box_grid(settings, n, n, dx)
    s0 = _start(settings, grid)
    fine = _box_grid(settings, 2 * n, 2 * n, dx / 2)
    s0f = _start(settings, fine)
    results = {}
    for group in (lambda: _run_sweep(results, settings, grid, s0, sched, log),
                  lambda: _run_fig3(results, settings, grid, s0, fine, s0f, sched, log),
                  lambda: _run_aspects(results, settings, sched, log),
                  lambda: _run_longtail(results, settings, grid, s0, fine, s0f, sched, sched_hf, log)):
        group()
        if done is not None:
            done(results)
    return results


def first_result(results, key):
    """The first case of a result entry, or None if that case was not run in this mode."""
    cases = results.get(key)
    return cases[0] if cases else None


def case_of(results, key, label_part=None):
    for c in results[key]:
        if label_part is None or label_part in c.label:
            return c
    raise KeyError((key, label_part))


