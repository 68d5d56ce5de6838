"""Studies made of several runs: grid convergence (with Richardson extrapolation), the lid at
fixed mass, and maps over a grid property (the aspect ratio) that a vmapped sweep cannot vary.

Every run goes through `jgran.integrate.solve.simulate` or `jgran.apps.sweep.sweep`; this module only
chooses the cases and reads the results with `jgran.analysis.diagnostics`.
"""

from __future__ import annotations

import dataclasses
import math
import time
from collections.abc import Sequence

import numpy as np

from ..analysis.diagnostics import find_rolls, mean_fields, streamfunction
from ..core.grid import Grid
from ..core.params import Params
from ..integrate.solve import simulate
from ..core.state import initial_state


# ----------------------------------------------------------------------------------------------
# roll centres to better than a cell
# ----------------------------------------------------------------------------------------------


def _vertex(fm, f0, fp):
    """Offset (in cells, within +-1/2) of the extremum of the parabola through three values."""
    den = fm - 2 * f0 + fp
    return 0.0 if den == 0 else float(np.clip(0.5 * (fm - fp) / den, -0.5, 0.5))


def main_rolls(psi, grid: Grid, min_fraction: float = 0.05) -> dict:
    """The strongest counter-clockwise and clockwise roll of a mean flow, their centres refined
    by a parabola through |psi| at the peak corner and its neighbours (so that centres can be
    compared across grids to better than a cell): {"ccw": (x, z, peak), "cw": (...)} (absent
    where no roll of that sense)."""
    psi = np.asarray(psi)
    out = {}
    for roll in find_rolls(psi, grid, min_fraction):
        key = "ccw" if roll.peak > 0 else "cw"
        if key in out and abs(out[key][2]) >= abs(roll.peak):
            continue
        i, j = int(round(roll.x / float(grid.dx))), int(round(roll.z / float(grid.dz)))
        a = np.abs(psi)
        di = _vertex(a[i - 1, j], a[i, j], a[i + 1, j]) if 0 < i < a.shape[0] - 1 else 0.0
        dj = _vertex(a[i, j - 1], a[i, j], a[i, j + 1]) if 0 < j < a.shape[1] - 1 else 0.0
        out[key] = ((i + di) * float(grid.dx), (j + dj) * float(grid.dz), float(roll.peak))
    return out


# ----------------------------------------------------------------------------------------------
# grid convergence
# ----------------------------------------------------------------------------------------------


@dataclasses.dataclass
class GridStudy:
    """One case on a sequence of grids (each twice as fine as the last).

    `rows`: per grid, cells, dx, steps per period, amplitude max|psi|, roll count, main roll
    centres (x, z) and the wall time. `order`: the observed order of the amplitude from the
    last three grids, p = log2((A1 - A2) / (A2 - A3)); `extrapolated`: Richardson's
    A3 + (A3 - A2) / (2^p - 1) (None with fewer than three grids, or where the differences
    change sign, which means the grids are not in the asymptotic range).
    """

    rows: list
    order: float | None
    extrapolated: float | None
    case: dict

    def error(self, k: int) -> float | None:
        """Relative distance of grid k's amplitude from the extrapolated one."""
        if self.extrapolated is None:
            return None
        return abs(self.rows[k]["amplitude"] - self.extrapolated) / abs(self.extrapolated)

    def to_dict(self) -> dict:
        return {"case": self.case, "rows": self.rows, "order": self.order, "extrapolated": self.extrapolated,
                "relative_error": [self.error(k) for k in range(len(self.rows))]}

    def to_markdown(self) -> str:
        lines = ["| cells | dx | method | steps/period | max\\|ψ\\| | error vs extrapolated | rolls | main roll ccw (x, z) | "
                 "main roll cw (x, z) | wall (s) |", "|---|---|---|---|---|---|---|---|---|---|"]
        for k, r in enumerate(self.rows):
            err = self.error(k)

            def centre(key):
                c = r["rolls"].get(key)
                return "—" if c is None else f"({c[0]:.2f}, {c[1]:.2f})"

            lines.append(f"| {r['nx']}×{r['nz']} | {r['dx']:g} | {r.get('method', '—')} | {r['steps_per_period']} | {r['amplitude']:.6g} | "
                         f"{'—' if err is None else f'{100 * err:.2f} %'} | {r['n_rolls']} | {centre('ccw')} | "
                         f"{centre('cw')} | {r['wall_s']:.1f} |")
        if self.order is not None:
            lines.append("")
            lines.append(f"Observed order {self.order:.2f}; Richardson-extrapolated amplitude "
                         f"{self.extrapolated:.6g}." if self.extrapolated is not None else f"Observed order {self.order:.2f}.")
        return "\n".join(lines)


def richardson(amplitudes: Sequence[float], ratio: float = 2.0) -> tuple[float | None, float | None]:
    """(observed order, extrapolated value) from the last three values of a sequence of grids
    refined by `ratio` each; (None, None) if there are fewer than three or the differences do
    not shrink monotonically (not in the asymptotic range)."""
    if len(amplitudes) < 3:
        return None, None
    a1, a2, a3 = (float(a) for a in amplitudes[-3:])
    d1, d2 = a2 - a1, a3 - a2
    if d1 == 0 or d2 == 0 or d1 * d2 < 0 or abs(d2) >= abs(d1):
        return None, None
    p = math.log(d1 / d2) / math.log(ratio)
    return p, a3 + d2 / (ratio**p - 1)


def grid_study(params: Params | None = None, *, lx: float = 32.0, lz: float = 32.0, cells: Sequence[int] = (32, 64, 128),
               mean_density: float = 0.35, noise: float = 1e-3, seed: int = 0, periods: int = 200,
               average_periods: int = 4, method: str | Sequence[str | None] | None = None, log=None,
               on_row=None, **grid_kw) -> GridStudy:
    """Run one case of model B on grids of `cells` x `cells * lz / lx` cells covering the same
    box (lx x lz), and tabulate amplitude, rolls and their centres, with the observed order and
    the Richardson-extrapolated amplitude.

    `cells`: cells along x of each grid, each twice the last (the same box: dx = lx / cells).
    `method`: one time-stepping method for every grid, or one per grid (None: the scheme's
    default), e.g. explicit on the coarse grids and IMEX on the finest, where the explicit step
    is viscous-limited.
    `on_row(row)`: called with each grid's row as soon as it is done, so that a long study can keep
    its finished grids (e.g. write them to a file) if a later, finer grid fails or is cut off.
    `grid_kw`: the walls and the scheme (`x_boundary`, `z_boundary`, `lid_boundary`, `scheme`),
    as for `Grid`. Slip lengths are in `params`, in the box's units, so they stay fixed as the
    grid is refined.
    """
    params = Params() if params is None else params
    cells = [int(n) for n in cells]
    if any(b != 2 * a for a, b in zip(cells, cells[1:])):
        raise ValueError(f"cells = {cells}: each grid must have twice the cells of the last (for the observed order)")
    one_method = method is None or isinstance(method, str)
    methods = [method] * len(cells) if one_method else list(method)
    if len(methods) != len(cells):
        raise ValueError(f"method = {method}: give one method, or one per grid ({len(cells)} grids)")
    rows = []
    for n, method_n in zip(cells, methods):
        dx = lx / n
        nz = int(round(lz / dx))
        if not math.isclose(nz * dx, lz):
            raise ValueError(f"{n} cells across {lx} do not tile the height {lz}")
        grid = Grid(n, nz, dx=dx, **grid_kw)
        start = time.perf_counter()
        run = simulate(initial_state(grid, mean_density, noise, seed), params, grid, periods=periods,
                       average_periods=average_periods, method=method_n, progress=False)
        psi = np.asarray(streamfunction(mean_fields(run, average_periods).jx, grid))
        rows.append({"nx": n, "nz": nz, "dx": dx, "method": run.config.method,
                     "steps_per_period": int(run.config.steps_per_period),
                     "amplitude": float(np.max(np.abs(psi))), "n_rolls": len(find_rolls(psi, grid)),
                     "rolls": main_rolls(psi, grid), "wall_s": time.perf_counter() - start})
        if log:
            log(f"  {n}x{nz}: amplitude {rows[-1]['amplitude']:.6g} ({rows[-1]['wall_s']:.1f} s)")
        if on_row:
            on_row(rows[-1])
    order, extrapolated = richardson([r["amplitude"] for r in rows])
    case = {"lx": lx, "lz": lz, "mean_density": mean_density, "periods": periods, "average_periods": average_periods,
            "method": (method or "default") if one_method else [m or "default" for m in methods],
            **{k: str(v) for k, v in grid_kw.items()},
            "law": type(params.law).__name__, **{k: float(getattr(params, k)) for k in ("gamma", "omega", "te")}}
    return GridStudy(rows=rows, order=order, extrapolated=extrapolated, case=case)


# ----------------------------------------------------------------------------------------------
# the lid at fixed mass
# ----------------------------------------------------------------------------------------------


def bed_height(rho_mean, grid: Grid, fraction: float = 0.99) -> float:
    """Height below which `fraction` of the grains sit (from the period-averaged density)."""
    profile = np.asarray(rho_mean).mean(axis=0)
    cum = np.concatenate([[0.0], np.cumsum(profile)]) / profile.sum()
    return float(np.interp(fraction, cum, grid.z_faces()))


def lid_study(heights: Sequence[int], *, mass: float | None = None, nx: int = 32, dx: float = 1.0,
              params: Params | None = None, lids=("no-slip", "free-slip"), noise: float = 1e-3, seed: int = 0,
              periods: int = 200, average_periods: int = 4, method: str | None = None, scheme: str = "centred",
              x_boundary: str = "no-slip", log=None) -> list[dict]:
    """The same bed (fixed `mass`, the integral of rho) under lids at different heights.

    For each box height (`heights`: cells along z) one vmapped sweep runs every lid kind
    of `lids` at once (as slip lengths 0 = no-slip and inf = free-slip of a "slip" lid;
    the plate stays no-slip). Default mass: the paper's 32 x 32 box at fill 0.35.
    Returns one row per (height, lid): fill, amplitude, rolls, main roll centres, the bed
    height z_99 and the headroom Lz - z_99.
    """
    from ..apps.sweep import sweep

    params = Params() if params is None else params
    mass = 0.35 * 32 * 32 if mass is None else float(mass)
    slip = {"no-slip": 0.0, "free-slip": np.inf}
    unknown = [k for k in lids if k not in slip]
    if unknown:
        raise ValueError(f"lids = {unknown}: choose no-slip and/or free-slip")
    rows = []
    for nz in heights:
        grid = Grid(nx, int(nz), dx=dx, x_boundary=x_boundary, lid_boundary="slip", scheme=scheme)
        fill = mass / (nx * int(nz) * dx * dx)
        start = time.perf_counter()
        res = sweep(grid, params, {"lid_slip": [slip[k] for k in lids]}, mean_density=fill, noise=noise, seed=seed,
                    periods=periods, average_periods=average_periods, method=method, progress=False, segments=4)
        wall = time.perf_counter() - start
        for k, lid in enumerate(lids):
            row = {"nz": int(nz), "lz": grid.lz.item(), "lid": lid, "fill": fill, "status": res.member(k)["status"],
                   "amplitude": float(res.amplitude[k]), "n_rolls": int(res.n_rolls[k]), "wall_s": wall}
            if res.ok[k]:
                z99 = bed_height(res.rho_mean[k], grid)
                row.update(rolls=main_rolls(res.psi[k], grid), bed_height=z99, headroom=float(grid.lz) - z99)
            rows.append(row)
            if log:
                log(f"  Lz = {row['lz']:g}, {lid} lid: amplitude {row['amplitude']:.4g}")
    return rows


# ----------------------------------------------------------------------------------------------
# a map over the aspect ratio (a grid property: one sweep per width)
# ----------------------------------------------------------------------------------------------


def aspect_map(widths: Sequence[int], gamma: Sequence[float], *, nz: int = 32, dx: float = 1.0,
               params: Params | None = None, mean_density: float = 0.35, periods: int = 200,
               average_periods: int = 4, scheme: str = "centred", method: str | None = None, log=None, **sweep_kw):
    """A regime-map dataset over (Gamma, aspect ratio Nx/Nz): one vmapped Gamma sweep per box
    width `widths` (cells along x; nz cells high), joined on an `aspect_ratio` axis.

    Returns an xarray Dataset with dims (gamma, aspect_ratio) holding `amplitude`, `n_rolls`,
    `n_main_rolls`, `status`, `failure_reason` (what `jgran.plots.regime_map.plot_regime_map` draws) and the wall
    time per width in the attributes.
    """
    import xarray as xr

    from ..files.io import grid_attrs
    from ..apps.sweep import sweep

    params = Params() if params is None else params
    gamma = np.asarray(gamma, dtype=float)
    cols, walls = [], []
    for nx in widths:
        grid = Grid(int(nx), nz, dx=dx, scheme=scheme)
        start = time.perf_counter()
        res = sweep(grid, params, {"gamma": gamma}, mean_density=mean_density, periods=periods,
                    average_periods=average_periods, method=method, progress=False, **sweep_kw)
        walls.append(time.perf_counter() - start)
        cols.append(res)
        if log:
            log(f"  Nx/Nz = {nx / nz:g}: {res.size} members in {walls[-1]:.1f} s, {int((~res.ok).sum())} failed")
    ar = np.asarray([nx / nz for nx in widths], dtype=float)

    def stack(f):
        return np.stack([f(r) for r in cols], axis=1)

    ds = xr.Dataset(
        {
            "amplitude": (("gamma", "aspect_ratio"), stack(lambda r: r.amplitude)),
            "n_rolls": (("gamma", "aspect_ratio"), stack(lambda r: r.n_rolls)),
            "n_main_rolls": (("gamma", "aspect_ratio"), stack(lambda r: r.n_main_rolls)),
            "status": (("gamma", "aspect_ratio"), stack(lambda r: r.status).astype(np.int8)),
            "failure_reason": (("gamma", "aspect_ratio"), stack(lambda r: np.asarray([str(x) for x in r.reason]))),
        },
        coords={"gamma": gamma, "aspect_ratio": ar},
    )
    attrs = grid_attrs(cols[0].grid)
    attrs["nx"] = "Nx"  # varied: the map's title reads "Nx×32 grid"
    ds.attrs.update(attrs)
    ds.attrs.update(law=type(params.law).__name__, periods=periods, average_periods=average_periods,
                    swept="gamma aspect_ratio", widths=" ".join(str(int(w)) for w in widths),
                    wall_time_s=float(sum(walls)), mean_density=mean_density)
    return ds
