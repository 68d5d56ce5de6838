"""The sizes, run lengths and reading thresholds of a reproduction (`FULL`, `FAST`), and `Case`, one simulated case."""

from __future__ import annotations

import dataclasses

from ...core.grid import Grid
from ...core.params import Params
from ...integrate.solve import Run, save_schedule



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
    hf_resolved_steps: int = 64  # steps per period of the omega = 15 time-step check (4x the planner's 16)
    min_steps_per_period: int = 1  # floor on the automatic steps per period
    spectrum_periods: int = 32
    probe_per_period: int = 32
    fine_euler: bool = True  # Fig. 3: Euler also on the finer grid
    tall_box: bool = True  # Fig. 4 also as Nx = n, Nz = 2n (the paper's "x = 16" is then the centre)
    dt_check: tuple = (2, 4)  # Fig. 3 again with the step divided by these factors (time convergence of both methods)
    hf_resolved: bool = True  # Figs. 9: the omega = 15 case again with `hf_resolved_steps`
    alpha_fine_periods: int = 10  # Fig. 8: alpha = 5.1, omega = 1 on the finer grid for this many periods (0: skip)
    scheme: str = "centred"  # the spatial scheme of every run (jgran.core.grid.SCHEMES)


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
    hf_resolved_steps=32,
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

