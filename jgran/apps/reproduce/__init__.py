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
  batch per omega in {1, 15}. The steps per period are the library's plan, as for
  `jgran run` (`jgran.integrate.solve.planned_steps`: stable, and at least
  `MIN_STEPS_PER_PERIOD` = 16 so that the forcing is resolved); at omega = 15 that
  floor decides (the stability limit alone allowed about 3 steps a period on 32^2).
  The alpha = 0.5 case is also run with `hf_resolved_steps` (64 in `FULL`, 4x the
  planner's floor): does the small floor the mean flow decays to depend on the step?

`FAST` shrinks the grid (16^2 cells of the same box) and the run lengths; its
numbers are for checking that everything runs, not for comparison with the paper.

The package, by concern: `settings` (Settings, FAST/FULL, Case, thresholds), `runner` (batched
solves through `jgran.integrate.solve`, checked by `jgran.integrate.health`), `numbers` (the
measurements of each case, on the library's diagnostics), `figures` (the PNGs), `claims` (the
verdicts), `report` (the Markdown), `text` (shared wording). The names below are re-exported
so that `jgran.reproduce.X` keeps working.
"""

from __future__ import annotations

import dataclasses
import json
import os
import time
from typing import Callable

import jax.numpy as jnp
import numpy as np

from ...core.grid import scheme_name
from .claims import claims
from .figures import STREAM_DENSITY, draw_figures, draw_flow
from .numbers import (public_numbers, analyse, corner_rolls, harmonic_numbers, history_numbers, interval_amplitudes,
                      mach_number, roll_table, spectrum, wall_flow)
from .report import INCONSISTENCIES, render_report
from .runner import run_all, run_members
from .settings import DIED, FAST, FULL, QUIET, SIGNIFICANT, WALL_BAND, Case, Settings, save_periods
from .text import describe_rolls

__all__ = [
    "reproduce", "Settings", "FAST", "FULL", "Case", "save_periods", "SIGNIFICANT", "WALL_BAND", "QUIET", "DIED",
    "run_members", "run_all", "analyse", "claims", "render_report", "draw_figures", "draw_flow", "STREAM_DENSITY",
    "INCONSISTENCIES", "wall_flow", "roll_table", "describe_rolls", "interval_amplitudes", "history_numbers",
    "mach_number", "spectrum", "harmonic_numbers", "corner_rolls",
]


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
    public = public_numbers(num)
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
