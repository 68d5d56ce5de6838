"""Coarse-graining discs to fields on the model's grid of cells: exact disc-cell overlap areas.

The kernel is the disc itself: grain i gives cell c the weight w_ic = |disc_i ∩ cell_c|, the exact
area of their intersection (closed form, `overlap_areas`). The outermost cells reach to infinity
(the first column to x = -inf, the last to +inf, the bottom row to z = -inf, the top row to +inf),
so every grain's area pi r_i^2 is shared out in full, also for a grain that overlaps a wall or
sits above the top row: the sum over cells of the area fraction times the cell area is the grains'
total area to rounding, in every frame.

Per frame and cell, with A_c the cell's area:

    area fraction   phi_c = sum_i w_ic / A_c
    mass flux       J_c   = sum_i w_ic v_i / A_c            (area fraction times velocity)

Means over frames are plain frame averages (frames equally spaced in time: a period mean when the
frames cover whole periods evenly). Phase-resolved means sort the frames into K bins of the
forcing phase. The granular temperature (per degree of freedom, 2-D) is

    T_c = sum_frames sum_i w_ic |v_i - u_c,k|^2 / (2 sum_frames sum_i w_ic),   u_c,k = J_c,k / phi_c,k

with u_c,k the mean velocity of cell c in the frame's phase bin k: the fluctuation about the
phase-resolved mean flow (one pass, from the sums of w, w v and w |v|^2).

Positions and velocities are taken in the frame of the box (the model's frame, the plate at
z = 0) when a `Plate` is given: z - z_p(t), vz - dz_p/dt.
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np


@dataclasses.dataclass(frozen=True)
class Plate:
    """The plate's motion, LAMMPS's `wiggle` convention: z_p(t) = z0 + A (1 - cos(omega (t - t0))).

    Its acceleration is A omega^2 cos(omega (t - t0)), so in the box frame gravity is
    g (-1 + Gamma sin(phase)) with the model's phase = omega (t - t0) - pi/2, Gamma = A omega^2 / g.
    """

    amplitude: float
    omega: float
    t0: float = 0.0
    z0: float = 0.0

    def position(self, t):
        return self.z0 + self.amplitude * (1.0 - np.cos(self.omega * (np.asarray(t) - self.t0)))

    def velocity(self, t):
        return self.amplitude * self.omega * np.sin(self.omega * (np.asarray(t) - self.t0))

    def phase(self, t):
        """The model's forcing phase omega t_model in [0, 2 pi): V = V0 (-1 + Gamma sin(phase))."""
        return np.mod(self.omega * (np.asarray(t) - self.t0) - 0.5 * math.pi, 2 * math.pi)


@dataclasses.dataclass
class Frames:
    """Discs over time: frame k holds the grains `start[k]:start[k+1]` of the flat arrays.

    `t` (frames,); `x`, `z`, `vx`, `vz`, `r` flat over all frames (grains may differ per frame).
    """

    t: np.ndarray
    start: np.ndarray
    x: np.ndarray
    z: np.ndarray
    vx: np.ndarray
    vz: np.ndarray
    r: np.ndarray
    source: str = ""

    @property
    def n_frames(self) -> int:
        return len(self.t)

    def frame(self, k):
        s = slice(int(self.start[k]), int(self.start[k + 1]))
        return self.x[s], self.z[s], self.vx[s], self.vz[s], self.r[s]

    def select(self, keep) -> "Frames":
        """The frames where `keep` (a boolean per frame) is true."""
        keep = np.asarray(keep, bool)
        idx = [np.arange(self.start[k], self.start[k + 1]) for k in np.flatnonzero(keep)]
        g = np.concatenate(idx) if idx else np.zeros(0, int)
        counts = np.diff(self.start)[keep]
        return Frames(self.t[keep], np.concatenate([[0], np.cumsum(counts)]), self.x[g], self.z[g], self.vx[g], self.vz[g],
                      self.r[g], source=self.source)

    @classmethod
    def from_table(cls, t, x, z, vx, vz, r, source=""):
        """From one row per grain and frame (rows of one frame share t; sorted by t here, stably)."""
        t = np.asarray(t, float)
        cols = [np.asarray(c, float) for c in (x, z, vx, vz, r)]
        if any(c.shape != t.shape for c in cols):
            raise ValueError(f"{source or 'table'}: the columns t, x, z, vx, vz, radius differ in length")
        if t.size == 0:
            raise ValueError(f"{source or 'table'}: no grains (an empty table)")
        order = np.argsort(t, kind="stable")
        t, cols = t[order], [c[order] for c in cols]
        times, first = np.unique(t, return_index=True)
        start = np.append(first, t.size)
        return cls(times, start, *cols, source=source)


def disc_quadrant_area(a, b, r):
    """Area of the disc of radius r centred at 0 below-left of (a, b): |disc ∩ {x <= a, z <= b}|.

    Exact: the strip integral of the chord, split where the line z = b cuts the circle.
    `a`, `b` may be +-inf; arrays broadcast.
    """
    r = np.asarray(r, float)
    a = np.clip(a, -r, r)
    b = np.clip(b, -r, r)
    xb = np.sqrt(np.maximum(r * r - b * b, 0.0))

    def H(x):  # antiderivative of the half chord sqrt(r^2 - x^2)
        x = np.clip(x, -r, r)
        return 0.5 * (x * np.sqrt(np.maximum(r * r - x * x, 0.0)) + r * r * np.arcsin(np.clip(x / np.where(r > 0, r, 1.0), -1, 1)))

    def part(lo, hi):  # [lo, hi] ∩ [-r, a]: (lower, upper) with upper >= lower
        up = np.minimum(hi, a)
        return lo, np.maximum(up, lo)

    # |x| > xb: the chord lies wholly below z = b (b > 0: all of it, 2 h) or wholly above (nothing)
    l1, u1 = part(-r, -xb)
    l3, u3 = part(xb, r)
    outer = np.where(b > 0, 2.0 * ((H(u1) - H(l1)) + (H(u3) - H(l3))), 0.0)
    # |x| < xb: the chord crosses z = b: the part below is b + h
    l2, u2 = part(-xb, xb)
    inner = b * (u2 - l2) + (H(u2) - H(l2))
    return outer + inner


def rectangle_overlap(x0, x1, z0, z1, xc, zc, r):
    """Exact area of disc (xc, zc, r) ∩ [x0, x1] x [z0, z1] (edges may be +-inf)."""
    ax0, ax1 = x0 - xc, x1 - xc
    bz0, bz1 = z0 - zc, z1 - zc
    F = disc_quadrant_area
    return F(ax1, bz1, r) - F(ax0, bz1, r) - F(ax1, bz0, r) + F(ax0, bz0, r)


@dataclasses.dataclass(frozen=True)
class CellGrid:
    """The model's cells in the box frame: nx x nz cells of size dx x dz (grain lengths), the plate at
    z = 0 and the left wall at x = 0. For the weights the outer cells extend to infinity."""

    nx: int
    nz: int
    dx: float
    dz: float

    def __post_init__(self):
        if self.nx < 1 or self.nz < 1:
            raise ValueError(f"cells {self.nx} x {self.nz}: need at least one cell each way")
        if not (self.dx > 0 and self.dz > 0 and math.isfinite(self.dx) and math.isfinite(self.dz)):
            raise ValueError(f"cell size {self.dx} x {self.dz}: must be positive and finite")

    @property
    def cell_area(self) -> float:
        return self.dx * self.dz

    def edges(self, axis):
        n, h = (self.nx, self.dx) if axis == 0 else (self.nz, self.dz)
        e = np.arange(n + 1) * h
        e = e.astype(float)
        e[0], e[-1] = -np.inf, np.inf
        return e

    def x_centres(self):
        return (np.arange(self.nx) + 0.5) * self.dx

    def z_centres(self):
        return (np.arange(self.nz) + 0.5) * self.dz


def overlap_areas(grid: CellGrid, x, z, r):
    """(weights, ix, iz): the overlap area of each grain with each cell it may touch.

    Arrays of shape (grains, m, m): grain i, the candidate cell (ix, iz); weights sum over the
    last two axes to pi r_i^2 (to rounding).
    """
    x, z, r = (np.asarray(v, float) for v in (x, z, r))
    if np.any(~np.isfinite(x) | ~np.isfinite(z) | ~np.isfinite(r)):
        raise ValueError("a grain position or radius is not finite (NaN or inf)")
    if np.any(r <= 0):
        raise ValueError(f"a grain radius is <= 0 (min {r.min():g}): every disc needs a positive radius")
    rmax = float(r.max()) if r.size else 0.0
    mx = int(math.floor(2 * rmax / grid.dx)) + 2
    mz = int(math.floor(2 * rmax / grid.dz)) + 2
    i0 = np.clip(np.floor((x - r) / grid.dx).astype(int), -(mx - 1), grid.nx - 1)
    k0 = np.clip(np.floor((z - r) / grid.dz).astype(int), -(mz - 1), grid.nz - 1)
    ix = i0[:, None, None] + np.arange(mx)[None, :, None]
    iz = k0[:, None, None] + np.arange(mz)[None, None, :]
    ix, iz = np.broadcast_arrays(ix, iz)
    ex, ez = grid.edges(0), grid.edges(1)
    inside = (ix >= 0) & (ix < grid.nx) & (iz >= 0) & (iz < grid.nz)
    jx, jz = np.clip(ix, 0, grid.nx - 1), np.clip(iz, 0, grid.nz - 1)
    w = rectangle_overlap(ex[jx], ex[jx + 1], ez[jz], ez[jz + 1], x[:, None, None], z[:, None, None], r[:, None, None])
    w = np.where(inside, w, 0.0)
    return w, jx, jz


@dataclasses.dataclass
class CoarseFields:
    """Coarse-grained fields on (nx, nz) cells; `*_phase` on (K, nx, nz) phase bins.

    `phi`: area fraction; `jx`, `jz`: mass flux (area fraction x velocity, grain lengths per time);
    `temperature`: granular temperature (velocity^2); `frames_phase`: frames in each phase bin.
    """

    grid: CellGrid
    phi: np.ndarray
    jx: np.ndarray
    jz: np.ndarray
    temperature: np.ndarray
    phi_phase: np.ndarray
    jx_phase: np.ndarray
    jz_phase: np.ndarray
    frames_phase: np.ndarray
    phase_edges: np.ndarray
    n_frames: int
    grain_area: float  # total grain area per frame, averaged over frames
    t_first: float
    t_last: float


def coarse_grain(frames: Frames, grid: CellGrid, plate: Plate | None = None, phases: int = 8) -> CoarseFields:
    """Frames of discs -> area fraction, mass flux and granular temperature on `grid`.

    **Arguments:** `frames` (see `Frames`), `grid` (the model's cells, in grain lengths),
    `plate`: its motion (positions and velocities taken in the box frame; None: as given),
    `phases`: K bins of the model's forcing phase (needs `plate`; without one all frames are bin 0).

    **Returns:** `CoarseFields`; frame means are unweighted means over frames.
    """
    if frames.n_frames == 0:
        raise ValueError(f"{frames.source or 'frames'}: no frames to coarse-grain")
    if phases < 1:
        raise ValueError(f"phases = {phases}: need at least 1")
    nx, nz = grid.nx, grid.nz
    K = phases if plate is not None else 1
    a = np.zeros((K, nx, nz))
    px = np.zeros((K, nx, nz))
    pz = np.zeros((K, nx, nz))
    e = np.zeros((K, nx, nz))
    count = np.zeros(K, int)
    area = 0.0
    edges = np.linspace(0, 2 * math.pi, K + 1)
    for k in range(frames.n_frames):
        t = float(frames.t[k])
        x, z, vx, vz, r = frames.frame(k)
        if plate is not None:
            z = z - plate.position(t)
            vz = vz - plate.velocity(t)
            b = min(int(plate.phase(t) / (2 * math.pi) * K), K - 1)
        else:
            b = 0
        w, ix, iz = overlap_areas(grid, x, z, r)
        flat = (ix * nz + iz).ravel()
        ww = w.ravel()
        vxx = np.broadcast_to(vx[:, None, None], w.shape).ravel()
        vzz = np.broadcast_to(vz[:, None, None], w.shape).ravel()
        a[b] += np.bincount(flat, ww, nx * nz).reshape(nx, nz)
        px[b] += np.bincount(flat, ww * vxx, nx * nz).reshape(nx, nz)
        pz[b] += np.bincount(flat, ww * vzz, nx * nz).reshape(nx, nz)
        e[b] += np.bincount(flat, ww * (vxx * vxx + vzz * vzz), nx * nz).reshape(nx, nz)
        count[b] += 1
        area += float(np.sum(np.pi * r * r))
    A = grid.cell_area
    n = frames.n_frames
    with np.errstate(invalid="ignore", divide="ignore"):
        fluct = np.where(a > 0, e - (px * px + pz * pz) / np.where(a > 0, a, 1.0), 0.0)
        atot = a.sum(axis=0)
        temperature = np.where(atot > 0, 0.5 * fluct.sum(axis=0) / np.where(atot > 0, atot, 1.0), 0.0)
        per = np.maximum(count, 1)[:, None, None] * A
    return CoarseFields(
        grid=grid, phi=a.sum(0) / (n * A), jx=px.sum(0) / (n * A), jz=pz.sum(0) / (n * A),
        temperature=np.maximum(temperature, 0.0),
        phi_phase=a / per, jx_phase=px / per, jz_phase=pz / per, frames_phase=count, phase_edges=edges,
        n_frames=n, grain_area=area / n, t_first=float(frames.t[0]), t_last=float(frames.t[-1]),
    )
