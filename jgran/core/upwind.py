"""The robust scheme (`Grid(scheme="upwind")`, alias `"robust"`): model B on the same
staggered grid, well-balanced, positivity-preserving and upwinded.

Same fields, same equations (velocity form, eqs. 1-4), same walls as `jgran.core.model`;
four terms are discretised differently, each for a reason measured in
docs/schemes.md:

1. **Pressure in log form.** -(T/rho) d rho = -T d ln rho, differenced as
   -T (ln rho[k+1] - ln rho[k]) / h on the face between two cells. At rest at
   Gamma = 0 the z equation is then the face-local balance

       T (ln rho[j+1] - ln rho[j]) / dz = -V0(rho_f) / tau,      rho_f = sqrt(rho[j] rho[j+1]),

   which has a discrete solution however steeply the profile falls (the
   centred scheme's -(T / mean rho) d rho is bounded by 2T/dz and cannot hold a
   profile falling by more than a factor 3 per cell: the long-tail law at
   alpha = 5.1 needs a factor 13). With v = 0 every other term vanishes
   exactly, so that state is kept to rounding (well-balanced), and it is the
   eq. 7 profile to O(dz^2) (`jgran.theory.fixed_bed.discrete_profile`).
   The log difference is capped at |d ln rho| <= 2 + 2 h V* (1 + Gamma) / (tau T),
   twice the steepest balance any face can need (V* the largest |V0| the
   face can see): inactive at rest and where the solution is smooth, it keeps
   the force finite at a vacuum front (rho -> 0 next to a bed), so vacuum
   never produces non-finite velocities (the desingularisation of this scheme).
2. **Mass flux upwinded and positivity-limited.** The face density is the
   upwind cell's MUSCL value rho +- s/2 (van Leer slope s, so it lies between
   the two cells and is >= 0). Given the step dt of the integrator, the
   outflow of each cell is then scaled down, where needed, so that one Euler
   step of dt cannot take out more than (1 - EPS) of its mass (a
   positivity-preserving flux limiter in the manner of Hu, Adams & Shu 2013);
   the inflow of the neighbour is scaled by the same factor, so mass stays
   exact. With the SSP Runge-Kutta method "ssprk3" (convex combinations of
   Euler steps of dt) rho stays > 0 for *any* state and any dt. Under the
   planner's CFL step the limiter is inactive (tests/test_upwind.py).
3. **Advection upwinded.** v . grad v with MUSCL-limited (van Leer) upwind
   differences, 2nd order where smooth, monotone at fronts: the forced
   motion of a light bed is supersonic (Mach ~ 8), where centred advection
   oscillates.
4. **V0 at the geometric-mean face density** rho_f above (the midpoint value of
   an exponential profile; 2nd order like the arithmetic mean elsewhere).

Viscosity and drag (the linear part, `jgran.core.linear`) are the centred scheme's.
Laterally periodic boxes use the same finite volumes with periodic neighbours
(not the centred scheme's Fourier treatment).
"""

from __future__ import annotations

import jax
import jax.numpy as jnp

from ..core import elementary
from ..core.boundaries import plate_lid_factors, side_factors
from ..core.grid import Grid
from ..core.linear import with_linear
from ..core.stencils import x_mean, z_mean
from ..core.params import Params
from ..core.state import State

EPS = 1e-3  # a limited cell keeps at least this fraction of its mass in one Euler step


# ----------------------------------------------------------------------------------------------
# stencils along axis 0 (x) or 1 (z); trailing batch axes are carried along
# ----------------------------------------------------------------------------------------------


def _take(a, sl, axis):
    return a[sl] if axis == 0 else a[:, sl]


def _roll(a, shift, axis):
    return jnp.roll(a, shift, axis=axis)


def _pad(a, axis: int, kind: str, n: int = 2):
    """`n` ghost rows on both ends of `axis`.

    `even`: mirror image across a wall half a cell beyond the last value (zero
    gradient: free-slip, densities); `odd`: the negative mirror image (zero at
    the wall: no-slip); `periodic`: the other end's values.
    """
    if kind == "periodic":  # written into a pad, as `_pad_wall` does
        first, last = _take(a, slice(0, n), axis), _take(a, slice(-n, None), axis)
        widths = [(0, 0)] * a.ndim
        widths[axis] = (n, n)
        p = jnp.pad(a, widths)
        if axis == 0:
            return p.at[:n].set(last).at[-n:].set(first)
        return p.at[:, :n].set(last).at[:, -n:].set(first)
    s = -1.0 if kind == "odd" else 1.0
    return _pad_wall(a, axis, (s, s), n)


def _pad_wall(a, axis: int, factors, n: int = 2):
    """`n` ghost rows of a wall-tangential velocity: the mirror image times each wall's ghost
    factor (`jgran.core.boundaries.ghost_factor`: -1 no-slip, 1 free-slip, between or beyond for slip).

    A zero pad with the ghost rows written into it (`.at[].set`, in place), not a concatenate:
    XLA's CPU backend fuses a concatenate into every stencil that reads it and re-evaluates it
    at each shifted access; the pad is one materialised copy that the stencils read (`python -m benchmarks step`)."""
    lo, hi = factors
    first, last = _take(a, slice(0, n), axis), _take(a, slice(-n, None), axis)
    widths = [(0, 0)] * a.ndim
    widths[axis] = (n, n)
    p = jnp.pad(a, widths)
    g_lo, g_hi = lo * jnp.flip(first, axis), hi * jnp.flip(last, axis)
    if axis == 0:
        return p.at[:n].set(g_lo).at[-n:].set(g_hi)
    return p.at[:, :n].set(g_lo).at[:, -n:].set(g_hi)


def with_wall_faces(v, axis: int):
    """`jgran.core.boundaries.with_wall_faces` as a zero pad: one materialised copy that the stencils
    read (see `_pad_wall`; the concatenate fused into them made this scheme's step 1.3x slower)."""
    widths = [(0, 0)] * v.ndim
    widths[axis] = (1, 1)
    return jnp.pad(v, widths)


def _pad_normal(v, axis: int, periodic: bool = False):
    """A wall-normal face velocity with the zero wall faces and one odd ghost beyond each wall,
    written into a zero pad (see `_pad_wall`).

        -v[0] | 0 (wall) | v[0] ... v[-1] | 0 (wall) | -v[-1]
    """
    if periodic:
        return _pad(v, axis, "periodic")
    widths = [(0, 0)] * v.ndim
    widths[axis] = (2, 2)
    p = jnp.pad(v, widths)
    if axis == 0:
        return p.at[:1].set(-v[:1]).at[-1:].set(-v[-1:])
    return p.at[:, :1].set(-v[:, :1]).at[:, -1:].set(-v[:, -1:])


def _materialised(a):
    """`a` as a buffer of its own: a one-row zero pad (x) with that row written, which XLA's CPU backend runs in
    place on a materialised copy. The stencils then read `a` at their shifts instead of each re-evaluating the
    fused expression that makes it (a bare `a`, or an optimisation barrier, which XLA's CPU pipeline drops, would be
    fused into every reader)."""
    p = jnp.pad(a, [(1, 0)] + [(0, 0)] * (a.ndim - 1))
    return p.at[:1].set(a[:1])[1:]


def van_leer(a, b):
    """The van Leer (harmonic-mean) slope of two one-sided differences: 2ab/(a + b) if ab > 0, else 0.

    It lies between 0 and 2 min(|a|, |b|), so a MUSCL face value u +- s/2 lies
    between the two cells it joins; it is smooth where ab > 0, which keeps
    `jax.grad` finite (the double `where` keeps 0/0 out of the cotangents).
    """
    ab = a * b
    pos = ab > 0
    den = jnp.where(pos, a + b, 1.0)
    return jnp.where(pos, 2.0 * ab / den, 0.0)


def upwind_difference(u_padded, a, h, axis: int):
    """MUSCL-limited upwind derivative of u at its points, for advection by speed `a`.

    `u_padded` has two ghost values on both ends of `axis`; `a` has the shape
    of the unpadded points. For a >= 0 the difference of the left-biased face
    values (u[k] + s[k]/2) - (u[k-1] + s[k-1]/2), for a < 0 of the
    right-biased ones; s the van Leer slopes. 2nd order where smooth; the
    update u - dt a D is a convex average for dt |a| / h <= 1/2 (TVD).
    """
    n = u_padded.shape[axis] - 4
    # The barriers steer XLA's CPU fusion (fewer recomputed stencil values, `python -m benchmarks step`); the same numbers, to the rounding of the fused order on slip walls.
    u_padded = jax.lax.optimization_barrier(u_padded)
    d = jnp.diff(u_padded, axis=axis)  # d[p] = u[p + 1] - u[p], padded indices
    s = van_leer(_take(d, slice(0, -1), axis), _take(d, slice(1, None), axis))  # slope at padded point p + 1
    s = jax.lax.optimization_barrier(s)
    minus = _take(d, slice(1, n + 1), axis) + 0.5 * (_take(s, slice(1, n + 1), axis) - _take(s, slice(0, n), axis))
    plus = _take(d, slice(2, n + 2), axis) - 0.5 * (_take(s, slice(2, n + 2), axis) - _take(s, slice(1, n + 1), axis))
    return jnp.where(a >= 0, minus, plus) * (1.0 / h)


# ----------------------------------------------------------------------------------------------
# mass
# ----------------------------------------------------------------------------------------------


def _muscl_faces(rho, axis: int, periodic: bool):
    """(left, right) MUSCL densities on the faces between neighbouring cells along `axis`.

    Walls: the nx - 1 interior faces; periodic: nx faces, face k between cell k and k + 1 (mod nx).
    The cells at a wall take a mirror ghost, so their slope is 0 there.
    """
    p = _pad(rho, axis, "periodic" if periodic else "even", n=1)
    d = jnp.diff(p, axis=axis)
    s = van_leer(_take(d, slice(0, -1), axis), _take(d, slice(1, None), axis))  # one slope per cell
    up, down = rho + 0.5 * s, rho - 0.5 * s  # values at the cell's upper and lower face
    if periodic:
        return up, _roll(down, -1, axis)
    return _take(up, slice(0, -1), axis), _take(down, slice(1, None), axis)


def _donor_density(rho, v, axis: int):
    """The MUSCL density that a face velocity `v` carries between wall-bounded cells along `axis`: the donor
    cell's value, rho + s/2 from the cell before the face (v >= 0) or rho - s/2 from the one after, as
    `_muscl_faces` gives them; the donor's two differences are chosen before its slope is formed (one slope per
    face, not two)."""
    n = rho.shape[axis]
    d = jnp.diff(_pad(rho, axis, "even", n=1), axis=axis)  # d[j] = rho[j] - rho[j - 1], mirror ghosts: d = 0 at walls
    dj = [_take(d, slice(j, n - 1 + j), axis) for j in range(3)]  # face i: d[i], d[i + 1], d[i + 2]
    up = v >= 0
    s = van_leer(jnp.where(up, dj[0], dj[1]), jnp.where(up, dj[1], dj[2]))
    return jnp.where(up, _take(rho, slice(0, -1), axis) + 0.5 * s, _take(rho, slice(1, None), axis) - 0.5 * s)


def _outflow_scale(rho, fx_all, fz_all, grid: Grid, dt):
    """Per cell, the factor theta in (0, 1] that caps its outflow in one Euler step of dt at (1 - EPS) rho."""
    pos, neg = (lambda f: jnp.maximum(f, 0.0)), (lambda f: jnp.maximum(-f, 0.0))
    if grid.periodic:
        out_x = pos(fx_all) + neg(_roll(fx_all, 1, 0))
    else:
        out_x = pos(fx_all[1:]) + neg(fx_all[:-1])
    out = out_x / grid.dx + (pos(fz_all[:, 1:]) + neg(fz_all[:, :-1])) / grid.dz
    need = dt * out
    cap = (1.0 - EPS) * rho
    limited = need > cap
    return jnp.where(limited, cap / jnp.where(limited, need, 1.0), 1.0)


def face_fluxes(state: State, grid: Grid, dt=None):
    """Mass fluxes rho v on the stored vx and vz faces, as the upwind scheme computes them.

    Upwind MUSCL face densities; with `dt` (the integrator's step) the outflow of
    each cell limited so that an Euler step of dt keeps rho > 0 (module docstring).
    """
    fx, fz = wall_face_fluxes(state, grid, dt)
    return (fx if grid.periodic else fx[1:-1]), fz[:, 1:-1]


def wall_face_fluxes(state: State, grid: Grid, dt=None):
    """`face_fluxes` on every face, the walls' zero fluxes included: shapes (nx + 1, nz) (periodic: (nx, nz))
    and (nx, nz + 1).

    The limiter scales the padded fluxes that the outflow was summed from, so the fluxes are padded once
    (a pad is a full copy) and the continuity equation reads them as they are."""
    rho = state.rho
    if grid.periodic:
        lx, rx = _muscl_faces(rho, 0, True)
        fx = state.vx * jnp.where(state.vx >= 0, lx, rx)
    else:
        fx = state.vx * _donor_density(rho, state.vx, 0)
    fz = state.vz * _donor_density(rho, state.vz, 1)
    fx_all = fx if grid.periodic else with_wall_faces(fx, 0)
    fz_all = with_wall_faces(fz, 1)
    if dt is None:
        return fx_all, fz_all
    # each face takes its donor cell's factor; a wall face (flux 0) takes the ring of 1s around the cells
    theta = jnp.pad(_outflow_scale(rho, fx_all, fz_all, grid, dt), [(1, 1), (1, 1)] + [(0, 0)] * (rho.ndim - 2),
                    constant_values=1.0)
    if grid.periodic:
        theta_x_left, theta_x_right = theta[1:-1, 1:-1], _roll(theta[1:-1, 1:-1], -1, 0)
    else:
        theta_x_left, theta_x_right = theta[:-1, 1:-1], theta[1:, 1:-1]
    theta_z_left, theta_z_right = theta[1:-1, :-1], theta[1:-1, 1:]
    fx_all = fx_all * jnp.where(fx_all >= 0, theta_x_left, theta_x_right)
    fz_all = fz_all * jnp.where(fz_all >= 0, theta_z_left, theta_z_right)
    return fx_all, fz_all


def continuity(fx, fz, grid: Grid):
    """-div(rho v) at cell centres from the stored face fluxes (walls carry no flux)."""
    return wall_continuity(fx if grid.periodic else with_wall_faces(fx, 0), with_wall_faces(fz, 1), grid)


def wall_continuity(fx_all, fz_all, grid: Grid):
    """`continuity` from the fluxes on every face (`wall_face_fluxes`)."""
    dfx = (fx_all - _roll(fx_all, 1, 0)) if grid.periodic else (fx_all[1:] - fx_all[:-1])
    return -dfx * (1.0 / grid.dx) - (fz_all[:, 1:] - fz_all[:, :-1]) * (1.0 / grid.dz)


# ----------------------------------------------------------------------------------------------
# momentum
# ----------------------------------------------------------------------------------------------


def log_density(rho):
    """ln rho, with rho floored at the smallest normal number (a cell emptied to underflow).

    The vectorised polynomial `jgran.core.elementary.log` (XLA's float64 log is a scalar call), in a buffer of its
    own (`_materialised`): several stencils read it at shifted points, and fused into each of them it would be
    re-evaluated at every access."""
    return _materialised(elementary.log(jnp.maximum(rho, jnp.finfo(rho.dtype).tiny)))


def _capped(dl, h, v_star, params: Params):
    """The log difference, capped at 2 + 2 h V* (1 + Gamma) / (tau T) (module docstring, item 1)."""
    cap = 2.0 + 2.0 * h * v_star * (1.0 + jnp.abs(params.gamma)) / (params.tau * params.te)
    return jnp.clip(dl, -cap, cap)


def rhs(t, state: State, params: Params, grid: Grid, dt=None) -> State:
    """Time derivative of the state, d(rho, vx, vz)/dt, of the upwind scheme: `nonlinear` plus the
    linear part (viscosity and drag, `jgran.core.linear`).

    `dt`: the step of the integrator, for the positivity limiter of the mass
    flux (None: no limiter; `jgran.integrate.solve` passes it for fixed steps).
    """
    return with_linear(nonlinear(t, state, params, grid, dt), state, params, grid)


def nonlinear(t, state: State, params: Params, grid: Grid, dt=None) -> State:
    """The upwind scheme's right-hand side without its linear part: mass flux, advection, pressure
    and the forcing's drive V/tau (`dt` as in `rhs`)."""
    rho, vx, vz = state.rho, state.vx, state.vz
    dx, dz, per = grid.dx, grid.dz, grid.periodic
    lnr = log_density(rho)

    # mass
    drho = wall_continuity(*wall_face_fluxes(state, grid, dt), grid)

    # V0 at the z-faces (geometric-mean density) and the largest speed a face can need
    # rho_f = sqrt(rho_j) sqrt(rho_j+1): rho floored at the smallest normal, so rho_f never underflows to 0
    # and its derivative stays finite (sqrt(rho_j rho_j+1) could)
    root = jnp.sqrt(jnp.maximum(rho, jnp.finfo(rho.dtype).tiny))
    v0_face = params.law(root[:, 1:] * root[:, :-1])
    v0_vacuum = jnp.abs(params.law(jnp.zeros_like(params.gamma)))
    dlz = _capped(lnr[:, 1:] - lnr[:, :-1], dz, jnp.maximum(jnp.abs(v0_face), v0_vacuum), params)
    dlx = (_roll(lnr, -1, 0) - lnr) if per else (lnr[1:] - lnr[:-1])
    dlx = _capped(dlx, dx, v0_vacuum, params)

    # velocities brought to the other component's faces, as the centred scheme does; the zero wall faces
    # read from the normal stencils' padded copies (`_pad_normal`: one copy of each field, not two)
    vx_normal, vz_normal = _pad_normal(vx, 0, per), _pad_normal(vz, 1)
    vz_c = z_mean(vz_normal[:, 1:-1])  # vz at cell centres
    if per:
        vz_on_x = 0.5 * (vz_c + _roll(vz_c, -1, 0))
        vx_on_z = z_mean(0.5 * (vx + _roll(vx, 1, 0)))
        vz_xside = _pad(vz, 0, "periodic")
    else:
        vz_on_x = x_mean(vz_c)
        vx_on_z = z_mean(x_mean(vx_normal[1:-1]))
        vz_xside = _pad_wall(vz, 0, side_factors(grid, params))
    vx_zside = _pad_wall(vx, 1, plate_lid_factors(grid, params))

    dvx = (
        -vx * upwind_difference(vx_normal, vx, dx, 0)
        - vz_on_x * upwind_difference(vx_zside, vz_on_x, dz, 1)
        - params.te * dlx * (1.0 / dx)
    )
    dvz = (
        -vx_on_z * upwind_difference(vz_xside, vx_on_z, dx, 0)
        - vz * upwind_difference(vz_normal, vz, dz, 1)
        - params.te * dlz * (1.0 / dz)
        + v0_face * (params.forcing(t) / params.tau)
    )
    return State(rho=drho, vx=dvx, vz=dvz)
