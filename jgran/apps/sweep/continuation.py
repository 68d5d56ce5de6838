"""Continuation in Gamma: up, then down, each member from the previous one's final state (hysteresis)."""

from __future__ import annotations

import dataclasses
import math
import sys
import time

import jax
import jax.numpy as jnp
import numpy as np

from ...core.grid import Grid
from ...core.params import Params, check_params
from ...core.state import State, check_state, initial_state
from ...integrate.health import (
    FAILED,
)
from ...integrate.solve import default_method, planned_steps
from .members import sweep_values, batched_params
from .run import MAX_STEPS, progress_bar, sweep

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
    g = np.unique(np.asarray(sweep_values(gamma)["gamma"], dtype=float))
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
    bar = progress_bar(len(order), show, "continuation", unit="member")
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
