"""Right-hand side of model B (eqs. 1-4) on the staggered grid, one function per term.

    d_t rho + d_x(rho vx) + d_z(rho vz) = 0
    d_t vx + vx d_x vx + vz d_z vx = -(T/rho) d_x rho + mu lap vx
    d_t vz + vx d_x vz + vz d_z vz = (V(rho,t) - vz)/tau - (T/rho) d_z rho + mu lap vz
    V(rho, t) = V0(rho) (-1 + Gamma sin wt)

All differences are centred (2nd order). The mass equation is in flux form with
zero flux through every wall, so the total mass changes only by rounding. Face
densities are arithmetic means of the two neighbouring cells.
"""

from __future__ import annotations

import jax.numpy as jnp

from ..core import spectral
from ..core.boundaries import plate_lid_factors, side_factors, with_ghosts, with_wall_faces
from ..core.grid import Grid
from ..core.linear import with_linear
from ..core.params import Params
from ..core.state import State
from ..core.stencils import centred_difference, second_difference, x_mean, z_mean  # noqa: F401  (model's, as before)


def face_density(left, right, v, flux_limit=None):
    """Density carried through a face: the mean of its two cells, optionally limited.

    With `flux_limit` kappa the mean is capped at kappa times the upwind (donor)
    cell, so the outflow of a cell vanishes with its density and rho stays
    positive near the lid; smooth states are untouched (the cap is inactive
    where neighbouring densities differ by less than a factor 2 kappa - 1).
    """
    mean = 0.5 * (right + left)
    if flux_limit is None:
        return mean
    return jnp.minimum(mean, flux_limit * jnp.where(v >= 0, left, right))


def face_fluxes(state: State, grid: Grid, dt=None):
    """Mass fluxes rho v on the stored vx and vz faces, as the grid's scheme computes them.

    Centred: face density the mean of its two cells (walls); periodic in x the
    spectral half-cell shift of rho, and the product dealiased. The upwind
    scheme: `jgran.core.upwind.face_fluxes` (`dt`, the integrator's step, feeds its
    positivity limiter; the centred scheme ignores it).
    """
    if grid.scheme == "upwind":
        from ..core import upwind

        return upwind.face_fluxes(state, grid, dt)
    rho, kappa = state.rho, grid.flux_limit
    if grid.periodic:
        fx = spectral.dealias(spectral.shift(rho, 0.5, grid.dx) * state.vx)
    else:
        fx = face_density(rho[:-1], rho[1:], state.vx, kappa) * state.vx
    return fx, face_density(rho[:, :-1], rho[:, 1:], state.vz, kappa) * state.vz


def mass_fluxes(state: State, grid: Grid):
    """Mass fluxes rho v on every face, walls (zero) included: shapes (nx+1, nz), (nx, nz+1)."""
    fx, fz = face_fluxes(state, grid)
    return with_wall_faces(fx, axis=0), with_wall_faces(fz, axis=1)


def continuity(fx, fz, grid: Grid):
    """-div(rho v) at cell centres, in conservative (finite-volume) form."""
    return -(fx[1:] - fx[:-1]) * (1.0 / grid.dx) - (fz[:, 1:] - fz[:, :-1]) * (1.0 / grid.dz)


def pressure_x(state: State, params: Params, grid: Grid):
    """-(T/rho) d_x rho on interior x-faces."""
    return -params.te / x_mean(state.rho) * ((state.rho[1:] - state.rho[:-1]) * (1.0 / grid.dx))


def pressure_z(state: State, params: Params, grid: Grid):
    """-(T/rho) d_z rho on interior z-faces."""
    return -params.te / z_mean(state.rho) * ((state.rho[:, 1:] - state.rho[:, :-1]) * (1.0 / grid.dz))


def forcing_drive(t, state: State, params: Params):
    """V(rho, t)/tau on interior z-faces, V0 taken at the face density (the drag -vz/tau is linear).
    (-1 + Gamma sin wt)/tau is one number per member, formed before it meets the cells."""
    return params.law(z_mean(state.rho)) * (params.forcing(t) / params.tau)


def rhs(t, state: State, params: Params, grid: Grid, dt=None) -> State:
    """Time derivative of the state, d(rho, vx, vz)/dt, by the grid's scheme: `nonlinear` plus the
    linear part L (viscosity and drag, `jgran.core.linear`).

    `dt`: the integrator's step, used by the upwind scheme's positivity limiter
    (`jgran.core.upwind`); the centred scheme ignores it.
    """
    return with_linear(nonlinear(t, state, params, grid, dt), state, params, grid)


def nonlinear(t, state: State, params: Params, grid: Grid, dt=None) -> State:
    """The right-hand side without its linear part L (`jgran.core.linear`): mass flux, advection,
    pressure and the forcing's drive V/tau, by the grid's scheme (IMEX methods step it explicitly)."""
    if grid.scheme == "upwind":
        from ..core import upwind

        return upwind.nonlinear(t, state, params, grid, dt)
    if grid.periodic:
        return nonlinear_periodic(t, state, params, grid)
    vx_walls = with_wall_faces(state.vx, axis=0)  # (nx+1, nz): zero normal velocity on the side walls
    vz_walls = with_wall_faces(state.vz, axis=1)  # (nx, nz+1): zero on the plate and the lid
    vx_ghosts = with_ghosts(state.vx, axis=1, factors=plate_lid_factors(grid, params))  # tangential at plate and lid
    vz_ghosts = with_ghosts(state.vz, axis=0, factors=side_factors(grid, params))  # tangential at the side walls

    fx, fz = mass_fluxes(state, grid)
    drho = continuity(fx, fz, grid)

    # vx equation on interior x-faces; vz brought there by a 4-point average.
    vz_on_x = x_mean(z_mean(vz_walls))
    dvx = (
        -state.vx * centred_difference(vx_walls, grid.dx, axis=0)
        - vz_on_x * centred_difference(vx_ghosts, grid.dz, axis=1)
        + pressure_x(state, params, grid)
    )

    # vz equation on interior z-faces; vx brought there by a 4-point average.
    vx_on_z = z_mean(x_mean(vx_walls))
    dvz = (
        -vx_on_z * centred_difference(vz_ghosts, grid.dx, axis=0)
        - state.vz * centred_difference(vz_walls, grid.dz, axis=1)
        + pressure_z(state, params, grid)
        + forcing_drive(t, state, params)
    )
    return State(rho=drho, vx=dvx, vz=dvz)


def nonlinear_periodic(t, state: State, params: Params, grid: Grid) -> State:
    """`nonlinear` in a laterally periodic box: Fourier pseudo-spectral in x, the same staggered
    finite volumes in z (plate and lid walls).

    Centre <-> face moves along x are exact spectral half-cell shifts
    (`jgran.core.spectral`). The state lives in the 2/3-rule band: every nonlinear tendency
    is projected onto it (dealiased; L keeps a field of the band in it), and `solve`
    projects the initial state. The mass flux's x divergence has no k = 0 part, so mass
    is conserved to rounding.
    """
    dx, dz = grid.dx, grid.dz
    rho, vx, vz = state.rho, state.vx, state.vz
    vz_walls = with_wall_faces(vz, axis=1)
    vx_ghosts = with_ghosts(vx, axis=1, factors=plate_lid_factors(grid, params))

    rho_xf = spectral.shift(rho, 0.5, dx)  # rho on the vx faces
    fx, fz = face_fluxes(state, grid)
    fz = with_wall_faces(fz, axis=1)
    drho = -spectral.ddx(fx, dx, -0.5) - (fz[:, 1:] - fz[:, :-1]) * (1.0 / dz)

    vz_on_x = spectral.shift(z_mean(vz_walls), 0.5, dx)
    dvx = (
        -vx * spectral.ddx(vx, dx)
        - vz_on_x * centred_difference(vx_ghosts, dz, axis=1)
        - params.te / rho_xf * spectral.ddx(rho, dx, 0.5)
    )
    vx_on_z = z_mean(spectral.shift(vx, -0.5, dx))
    dvz = (
        -vx_on_z * spectral.ddx(vz, dx)
        - vz * centred_difference(vz_walls, dz, axis=1)
        + pressure_z(state, params, grid)
        + forcing_drive(t, state, params)
    )
    return State(rho=spectral.dealias(drho), vx=spectral.dealias(dvx), vz=spectral.dealias(dvz))
