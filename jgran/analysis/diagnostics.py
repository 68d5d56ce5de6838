"""Period averages, the streamfunction of the mean mass flux, convection amplitude and rolls.

Over a time-periodic state d_t rho averages to zero, so the period-averaged
mass flux Jbar = <rho v> is divergence-free and has a streamfunction psi with

    Jbar_x = d_z psi,   Jbar_z = -d_x psi,   psi = 0 on every wall.

On the staggered grid psi lives on cell corners (nx + 1, nz + 1) and is summed
up the columns of x-face fluxes from the plate; its value at the lid
measures how far the window is from periodic (it is the net flux that the
averaging left over).
"""

from __future__ import annotations

import dataclasses

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

from ..core.boundaries import all_x_faces, centre_vx, centre_vz
from ..core.grid import Grid


class MeanFields(eqx.Module):
    """Time averages over a window: rho at centres, mass fluxes on interior faces."""

    rho: jnp.ndarray
    jx: jnp.ndarray
    jz: jnp.ndarray
    duration: jnp.ndarray


def window_mean(solution, k0: int, k1: int) -> MeanFields:
    """Average between saved times number k0 < k1 (exact: from the carried time integrals)."""
    integ = solution.integrals
    # host indices as NumPy (traced by the jit: one program for every window; jnp.asarray compiled its own)
    k0, k1 = (k if isinstance(k, jax.Array) else np.asarray(k, dtype=jax.dtypes.canonicalize_dtype(int)) for k in (k0, k1))
    return _window_mean(integ.rho, integ.jx, integ.jz, solution.t, k0, k1)


# The functions of this module are jitted, each one program: called on a finished run (host side)
# they would otherwise compile op by op, ~40 small programs per process; inside a traced caller
# (a vmapped sweep, a gradient) they are inlined as before. The window's indices are traced, so
# one program serves every window.
@eqx.filter_jit
def _window_mean(rho, jx, jz, t, k0, k1) -> MeanFields:
    dt = t[..., k1] - t[..., k0]

    def avg(a):
        return (a[..., k1, :, :] - a[..., k0, :, :]) / dt[..., None, None]

    return MeanFields(rho=avg(rho), jx=avg(jx), jz=avg(jz), duration=dt)


def window_indices(save_periods, periods: int, end: int | None = None) -> tuple[int, int]:
    """Indices into the saved times of the window of the last `periods` periods before `end`."""
    save_periods = list(save_periods)
    end = save_periods[-1] if end is None else end
    start = end - periods
    if start not in save_periods or end not in save_periods:
        raise ValueError(
            f"periods {start}..{end} were not both saved (saved: {save_periods[:5]}...); "
            "run with save_every=1 or a matching average_periods"
        )
    return save_periods.index(start), save_periods.index(end)


def mean_fields(run, periods: int = 4, end: int | None = None) -> MeanFields:
    """Period average of rho and rho v over the last `periods` periods of a `Run`."""
    k0, k1 = window_indices(run.config.save_periods, periods, end)
    return window_mean(run.solution, k0, k1)


@eqx.filter_jit
def streamfunction(jx, grid: Grid):
    """psi on cell corners (nx + 1, nz + 1) from the x-face fluxes: psi = 0 on the plate, d_z psi = Jbar_x.

    With walls psi is also 0 on them; in a periodic box its first and last
    columns are the same line x = 0 = Lx.
    """
    jx_all = all_x_faces(jx, grid)
    zero = jnp.zeros(jx_all.shape[:-1] + (1,), jx_all.dtype)
    return jnp.concatenate([zero, jnp.cumsum(jx_all, axis=-1) * grid.dz], axis=-1)


@eqx.filter_jit
def convection_amplitude(psi):
    """max |psi|: the strength of the mean circulation (a mass flux times a length)."""
    return jnp.max(jnp.abs(psi), axis=(-2, -1))


@eqx.filter_jit
def lid_residual(psi):
    """max |psi| on the lid relative to max |psi|: zero for an exactly periodic window."""
    return jnp.max(jnp.abs(psi[..., :, -1]), axis=-1) / jnp.maximum(convection_amplitude(psi), 1e-300)


def centred_fluxes(mean: MeanFields, grid: Grid):
    """Mean mass flux at cell centres (for drawing streamlines)."""
    return to_centres(mean.jx, mean.jz, grid)


@eqx.filter_jit
def to_centres(vx, vz, grid: Grid):
    """x- and z-face arrays (velocities or fluxes, any leading axes) averaged to cell centres."""
    return centre_vx(vx, grid), centre_vz(vz)


@dataclasses.dataclass
class Roll:
    """One convection roll: a connected region of one sign of psi."""

    sense: str  # "counter-clockwise" (psi > 0) or "clockwise" (psi < 0), x to the right and z up
    peak: float
    x: float
    z: float
    cells: int


def _components(mask, periodic_x=False):
    """Connected components (4-neighbour) of a 2-D boolean mask: a label array and the count."""
    labels = np.zeros(mask.shape, dtype=int)
    n = 0
    for start in zip(*np.nonzero(mask)):
        if labels[start]:
            continue
        n += 1
        stack = [start]
        labels[start] = n
        while stack:
            i, j = stack.pop()
            for a, b in ((i + 1, j), (i - 1, j), (i, j + 1), (i, j - 1)):
                if periodic_x:
                    a %= mask.shape[0]
                if 0 <= a < mask.shape[0] and 0 <= b < mask.shape[1] and mask[a, b] and not labels[a, b]:
                    labels[a, b] = n
                    stack.append((a, b))
    return labels, n


def _extrema(v, periodic_x=False):
    """Corners where `v` is at a local maximum over its 8 neighbours (the walls, beyond the
    array, count as 0; periodic in x: wrapped). On a plateau the first corner counts: strict
    against the neighbours that come earlier, >= against the later ones."""
    pad = np.pad(v, ((0, 0), (1, 1)), constant_values=0.0)
    pad = np.concatenate([pad[-1:], pad, pad[:1]]) if periodic_x else np.pad(pad, ((1, 1), (0, 0)), constant_values=0.0)
    nx1, nz1 = v.shape
    ok = np.ones(v.shape, dtype=bool)
    for di in (-1, 0, 1):
        for dj in (-1, 0, 1):
            if di == 0 and dj == 0:
                continue
            nb = pad[1 + di : 1 + di + nx1, 1 + dj : 1 + dj + nz1]
            ok &= (v > nb) if (di, dj) < (0, 0) else (v >= nb)
    return ok


def find_rolls(psi, grid: Grid, min_fraction: float = 0.05, min_amplitude: float = 1e-6) -> list[Roll]:
    """The rolls of a mean flow: the local extrema of psi, one closed family of streamlines around
    each (a positive maximum a counter-clockwise roll, a negative minimum a clockwise one), whose
    |psi| is at least `min_fraction` of the largest and at least `min_amplitude` (psi is a mass
    flux times a length; 1e-6 is about 1e-7 of the fall flux of a 32-cell bed: below it there is
    no mean flow). Two rolls of one sense that a thin band of that sign joins (a corner eddy
    joined along the lid to the far main roll) are two rolls, as a picture shows them.
    `cells`: the size of the sign region the roll sits in. Sorted by x.

    With Jbar = (d_z psi, -d_x psi), a region of psi > 0 circulates counter-clockwise in
    the (x, z) plane drawn with x to the right and z up (psi falls above its peak, so the
    flux there runs to -x). The one definition of a roll in jgran (runs, sweeps, maps,
    Floquet, reproduce).
    """
    psi = np.asarray(psi, dtype=float)
    if grid.periodic:
        psi = psi[:-1]  # the last column is the first again
    amp = float(np.max(np.abs(psi)))
    if amp < min_amplitude or not np.isfinite(amp):
        return []
    xs, zs = grid.x_faces(), grid.z_faces()
    rolls = []
    for sign, sense in ((1, "counter-clockwise"), (-1, "clockwise")):
        v = sign * psi
        labels, _ = _components(v > 1e-6 * amp, periodic_x=grid.periodic)
        keep = _extrema(v, grid.periodic) & (v >= max(min_fraction * amp, min_amplitude))
        for i, j in zip(*np.nonzero(keep)):
            rolls.append(Roll(sense=sense, peak=float(psi[i, j]), x=float(xs[i]), z=float(zs[j]),
                              cells=int((labels == labels[i, j]).sum())))
    rolls.sort(key=lambda r: (r.x, r.z))
    return rolls


#: A roll is "main" if its |psi| is at least this fraction of max |psi| (the maps' digits, reproduce's
#: "main rolls"); the smaller ones that `find_rolls` also counts (from 5 %) are eddies.
MAIN_FRACTION = 0.5


def count_rolls(psi, grid: Grid, min_fraction: float = 0.05) -> int:
    """Number of rolls (see `find_rolls`)."""
    return len(find_rolls(psi, grid, min_fraction))


def roll_counts(psi, grid: Grid, fractions, min_amplitude: float = 1e-6) -> list[int]:
    """`count_rolls(psi, grid, f)` for each f of `fractions`, from `find_rolls`' own peaks and thresholds
    but without the flood fill of the sign regions, which a count does not need (host Python, ~3 ms on
    32² per call: a sweep counts every member at two fractions)."""
    psi = np.asarray(psi, dtype=float)
    if grid.periodic:
        psi = psi[:-1]  # the last column is the first again
    amp = float(np.max(np.abs(psi)))
    if amp < min_amplitude or not np.isfinite(amp):
        return [0 for _ in fractions]
    peaks = np.concatenate([sign * psi[_extrema(sign * psi, grid.periodic)] for sign in (1, -1)])
    return [int(np.sum(peaks >= max(f * amp, min_amplitude))) for f in fractions]


def period_amplitudes(run):
    """Convection amplitude of each saved interval's mean flow (to watch a mean flow grow or decay)."""
    sp = run.config.save_periods
    out_t, out_a = [], []
    for k in range(1, len(sp)):
        m = window_mean(run.solution, k - 1, k)
        out_t.append(float(np.asarray(run.solution.t)[k]))
        out_a.append(float(convection_amplitude(streamfunction(m.jx, run.grid))))
    return np.asarray(out_t), np.asarray(out_a)


def summary(run, periods: int = 4, min_fraction: float = 0.05) -> dict:
    """The numbers a user first asks of a run: amplitude, rolls, mass, periodicity."""
    mean = mean_fields(run, periods)
    psi = streamfunction(mean.jx, run.grid)
    rolls = find_rolls(psi, run.grid, min_fraction)
    rho = np.asarray(run.solution.state.rho)
    mass = rho.sum(axis=(-2, -1))
    return {
        "amplitude": float(convection_amplitude(psi)),
        "n_rolls": len(rolls),
        "rolls": [dataclasses.asdict(r) for r in rolls],
        "lid_residual": float(lid_residual(psi)),
        "mass_drift": float(np.max(np.abs(mass - mass[0])) / mass[0]),
        "rho_min": float(rho[-1].min()),
        "rho_max": float(rho[-1].max()),
    }
