"""The data of a fit: one `Condition` per observed run, rebuilt from its file (`jgran.files.io`'s
run-file reader), and synthetic noise."""

from __future__ import annotations

import dataclasses
import math
from typing import Callable, Sequence

import numpy as np

from ...core.grid import Grid, scheme_name
from ...core.params import Params, numbers
from ...core.state import State
from ...files.io import grid_from_attrs, params_from_attrs, run_initial_state, run_probe, run_schedule, run_scheme
from ...integrate.solve import SolverConfig

OBSERVABLES = ("profile", "rho_mean", "flux", "probe_rho", "probe_vx", "probe_vz")
"""What a loss can compare:

- `profile`: the period-averaged density profile rho_bar(z), the x-mean of `rho_mean` (nz values);
- `rho_mean`: the whole period-averaged density field (nx * nz values);
- `flux`: the period-averaged mass flux (jx_mean, jz_mean) at cell centres (2 nx nz values);
- `probe_rho`, `probe_vx`, `probe_vz`: the time series at the probe cell over the last
  `probe_periods` periods (default: the averaging window).
"""


@dataclasses.dataclass
class Condition:
    """One observed run and everything needed to integrate the model exactly as it was.

    `params` has scalar leaves; `data` maps observable names to numpy arrays;
    `config` saves only the averaging window (and the probe, if observed).
    """

    name: str
    grid: Grid
    params: Params
    state0: State
    config: SolverConfig
    data: dict
    t0: float = 0.0
    probe_periods: int = 0
    file_values: dict = dataclasses.field(default_factory=dict)


def condition_from_dataset(
    ds,
    name: str = "file",
    observables: Sequence[str] = ("rho_mean",),
    probe_periods: int | None = None,
    checkpoints: int | None = None,
    law=None,
    steps_per_period: int | None = None,
    scheme: str | None = None,
) -> Condition:
    """Rebuild the model of one run file (an xarray Dataset from `jgran.files.io.open_run`).

    Grid, Params (`law` overrides the stored one), method, step (`dt` gives the
    steps per period), periods and averaging window come from the attributes.
    The initial state is the stored snapshot at period 0 (the exact state the
    run started from); without one it is rebuilt from `mean_density`, `noise`
    and `seed`. `steps_per_period` overrides the file's step (the model then no
    longer integrates exactly as the data were). The scheme (and flux limit) is the
    file's; a `scheme` that differs from it is refused.
    """
    a = ds.attrs
    check_observables(observables)
    file_scheme = run_scheme(a)
    if scheme is not None and scheme_name(scheme) != file_scheme:
        raise ValueError(f"{name}: written with the {file_scheme} scheme; fitting it with the {scheme_name(scheme)} scheme "
                         "would fit a different model to its data: drop --scheme or use a file written with that scheme")
    grid = grid_from_attrs(a, name, scheme=file_scheme)
    params = params_from_attrs(a, name, law=law)
    sched = run_schedule(a, name)
    periods, average = sched["periods"], sched["average_periods"]
    if steps_per_period is not None:
        spp = int(steps_per_period)
    elif sched["dt"] is None:
        spp = 0
    else:
        spp = int(round(2 * math.pi / float(params.omega) / sched["dt"]))
    state0, t0 = run_initial_state(ds, grid, name)

    probe, ppp, n_probe = None, 32, 0
    if any(k.startswith("probe_") for k in observables):
        probe, ppp = run_probe(ds, name)
        if probe is None:
            raise ValueError(f"{name}: a probe observable was asked for but the run saved no probe (run with --probe i,j)")
        probe_periods = average if probe_periods is None else int(probe_periods)
        if not 1 <= probe_periods <= periods:
            raise ValueError(f"probe_periods = {probe_periods}: must be between 1 and the run's {periods} periods")
        n_probe = probe_periods * ppp
    config = SolverConfig(method=sched["method"], periods=periods, steps_per_period=spp,
                          save_periods=(periods - average, periods), probe=probe, probe_per_period=ppp,
                          checkpoints=checkpoints)
    data = {k: _observed(ds, k, n_probe, name) for k in observables}
    values = {n: float(v) for n, v in zip(*_leaf_table(params))}
    return Condition(name, grid, params, state0, config, data, t0=t0, probe_periods=n_probe, file_values=values)


def _observed(ds, k, n_probe, name):
    """The observable `k` as the file stores it (refused if any value is not finite)."""
    if k == "profile":
        v = np.asarray(ds["rho_mean"].values).mean(axis=0)
    elif k == "rho_mean":
        v = np.asarray(ds["rho_mean"].values)
    elif k == "flux":
        v = np.stack([np.asarray(ds["jx_mean"].values), np.asarray(ds["jz_mean"].values)])
    else:
        v = np.asarray(ds[k].values)[-n_probe:]
    bad = np.count_nonzero(~np.isfinite(v))
    if bad:
        raise ValueError(f"{name}: the observable {k} holds {bad} non-finite values (NaN or inf): a run that went bad "
                         "cannot be fitted; rerun it (or fit other observables)")
    return v


def load_conditions(paths: Sequence, observables=("rho_mean",), probe_periods=None, checkpoints=None, law=None,
                    scheme=None) -> list[Condition]:
    """One `Condition` per run file (see `condition_from_dataset`; `scheme`, if given, must be every file's)."""
    from ...files.io import open_run

    out = []
    for p in paths:
        ds = open_run(p)
        try:
            out.append(condition_from_dataset(ds, str(p), observables, probe_periods, checkpoints, law, scheme=scheme))
        finally:
            ds.close()
    return out


def add_noise(conditions: Sequence[Condition], rel: float, seed: int = 0) -> list[Condition]:
    """Copies of `conditions` whose data carry Gaussian noise of standard deviation `rel` times
    each observable's RMS (homoscedastic, as the Gauss-Newton uncertainty assumes)."""
    rng = np.random.default_rng(seed)
    out = []
    for c in conditions:
        data = {k: v + rel * rms(v) * rng.standard_normal(v.shape) for k, v in c.data.items()}
        out.append(dataclasses.replace(c, data=data))
    return out


def rms(v):
    return float(np.sqrt(np.mean(np.square(v)))) or 1.0


def check_observables(observables):
    if not observables:
        raise ValueError("no observables: choose from " + ", ".join(OBSERVABLES))
    for k in observables:
        if k not in OBSERVABLES:
            raise ValueError(f"observable {k!r}: choose from {', '.join(OBSERVABLES)}")


def fittable(params: Params) -> dict[str, Callable]:
    """Names a fit may choose for these Params, each with its getter (`p -> leaf`): the names
    of `jgran.core.params.numbers` (the model's numbers, the law's leaves, also as `law.<name>`)."""
    return numbers(params)


def _leaf_table(params):
    table = fittable(params)
    names = [n for n in table if not n.startswith("law.")]
    return names, [0.0 if table[n](params) is None else float(np.asarray(table[n](params))) for n in names]
