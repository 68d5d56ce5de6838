"""Regenerate the simulation figures of the paper (Figs. 1-9) and compare them, claim by claim.

`reproduce(out, fast=False)` runs every case, draws `fig01_*.png` ... `fig09_*.png`
into `out`, and writes `out/report.md` (the claims table and one section per
figure, generated from this run's numbers) and `out/numbers.json` (every number
the report quotes).

The cases, and how they share compiled solves (`jgran.integrate.solve.solve_batch`, one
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
so that `jgran.apps.reproduce.X` keeps working.
"""

from __future__ import annotations

import dataclasses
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
    "mach_number", "spectrum", "harmonic_numbers", "corner_rolls", "ReproduceError",
]


def reproduce(out: str, fast: bool = False, log: Callable = print, scheme: str = "centred",
              settings: Settings | None = None) -> dict:
    """Run the reproduction, write the PNGs, `report.md` and `numbers.json` into `out`.

    `settings` replaces `FAST` / `FULL` (tests use smaller ones); `scheme` is every run's spatial scheme.
    Nothing computed is lost to a later failure: `numbers.json` is written (atomically) when the
    simulations are done (how each case ran) and again after each figure's numbers, with `complete`
    false and `status` saying how far it got, until everything is written. A failure raises one
    line that names the stage and what is on disk (`ReproduceError`, a RuntimeError).

    **Returns:** a dict with `files` (PNG names), `rows` (the claims table), `numbers`
    (JSON-ready), `wall_s`, `settings` and `results` (the simulated cases).
    """
    base = settings if settings is not None else (FAST if fast else FULL)
    settings = dataclasses.replace(base, scheme=scheme_name(scheme))
    os.makedirs(out, exist_ok=True)
    book = _Book(out, settings)
    start, cpu0 = time.perf_counter(), time.process_time()
    try:
        results = run_all(settings, log=log, done=book.runs)
        t1 = time.perf_counter()
        book.stage = "the numbers"
        num = analyse(results, settings, done=book.figure)
        t2 = time.perf_counter()
        book.stage = "the figures"
        files = draw_figures(results, num, settings, out, failed=book.figure_failed)
        book.stage = "the claims table"
        rows = claims(num, settings)
        log(f"simulations {t1 - start:.0f} s, analysis {t2 - t1:.0f} s, figures {time.perf_counter() - t2:.0f} s "
            f"(CPU time of this process {time.process_time() - cpu0:.0f} s)")
        wall = time.perf_counter() - start
        book.stage = "report.md"
        report = render_report(num, rows, settings, files, wall)
        with open(os.path.join(out, "report.md"), "w") as f:
            f.write(report)
    except Exception as e:  # noqa: BLE001 - whatever failed, what was computed stays on disk and is named
        raise book.failure(e) from e
    public = book.write(num, complete=True, rows=rows, wall=wall)
    log(f"wrote {len(files)} figures, report.md and numbers.json to {out} in {wall:.0f} s")
    return {"files": files, "rows": rows, "numbers": public, "wall_s": wall, "settings": settings, "results": results,
            "figure_errors": list(book.figure_errors)}


class ReproduceError(RuntimeError):
    """A stage of the reproduction failed; the message (one line) says which and what was kept."""


def _short(e: BaseException) -> str:
    """One line of an exception's text (equinox's runtime errors without their pages of advice)."""
    text = str(e)
    for marker in ("\n\n-------------------", "An error occurred during the runtime of your JAX program"):
        text = text.split(marker)[0]
    text = text.rsplit("EquinoxRuntimeError: ", 1)[-1]
    return f"{type(e).__name__}: {' '.join(text.split())}"


class _Book:
    """numbers.json as the reproduction goes: the runs, then each figure's numbers as they come."""

    def __init__(self, out: str, settings: Settings):
        self.out, self.settings = out, settings
        self.path = os.path.join(out, "numbers.json")
        self.stage = "the simulations"
        self.cases: dict = {}
        self.num: dict = {}
        self.figures_done: list = []
        self.figure_errors: list = []

    def runs(self, results: dict) -> None:
        """After each batch of simulations: how every case so far ran (no fields; they stay in memory)."""
        for key, cases in results.items():
            if isinstance(cases, list):
                self.cases[key] = [{"label": c.label, "nx": c.grid.nx, "nz": c.grid.nz, "method": c.method,
                                    "steps_per_period": c.steps_per_period, "dt": c.dt, "periods": c.periods,
                                    "batch_wall_s": c.batch_wall_s, "error": c.error} for c in cases]
        self.write(self.num, status=f"simulations: {sum(len(v) for v in self.cases.values())} case(s) done")

    def figure(self, name: str, num: dict) -> None:
        """After each figure's numbers."""
        self.num = num
        self.figures_done.append(name)
        self.write(num, status=f"numbers of {', '.join(self.figures_done)} done")

    def figure_failed(self, name: str, e: BaseException) -> None:
        self.figure_errors.append(f"{name}: {_short(e)}")

    def write(self, num: dict, complete: bool = False, status: str | None = None, rows=None, wall=None) -> dict:
        from ...files.io import write_json

        public = public_numbers(num)
        public["complete"] = complete
        public["status"] = "complete" if complete else status
        public["runs"] = self.cases
        if rows is not None:
            public["claims"] = rows
        public["scheme"] = self.settings.scheme
        public["precision"] = str(np.asarray(jnp.zeros(())).dtype)
        if self.figure_errors:
            public["figure_errors"] = list(self.figure_errors)
        if wall is not None:
            public["wall_s"] = wall
        write_json(self.path, public)  # strict JSON, jgran's one rule (NaN -> null), with jgran_version
        return public

    def failure(self, e: BaseException) -> Exception:
        """Record the failure in numbers.json; the one-line error that says what is on disk."""
        kept = []
        if self.cases:
            kept.append(f"how its {sum(len(v) for v in self.cases.values())} simulated case(s) ran")
        if self.figures_done:
            kept.append(f"the numbers of {', '.join(self.figures_done)}")
        try:
            self.write(self.num, status=f"failed in {self.stage}: {_short(e)}")
            where = f"{self.path} holds " + (" and ".join(kept) if kept else "nothing computed yet")
        except Exception as e2:  # noqa: BLE001 - the disk itself failed: say so
            where = f"and {self.path} could not be written either ({_short(e2)})"
        cls = ValueError if isinstance(e, ValueError) else ReproduceError
        return cls(f"{self.stage} failed ({_short(e)}); {where}")


