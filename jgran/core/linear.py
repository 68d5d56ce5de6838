"""The linear part of model B, written once for both schemes: viscosity and drag,

    L(vx) = mu lap vx,        L(vz) = mu lap vz - vz / tau,

the 5-point Laplacian with each wall's ghost condition (`jgran.core.boundaries`); periodic in x,
d^2/dx^2 is the centred scheme's Fourier one or the robust scheme's periodic 3-point stencil.
Each scheme's right-hand side is `with_linear(nonlinear(...))` (`jgran.core.model.rhs`,
`jgran.core.upwind.rhs`); IMEX methods step L implicitly with `jgran.core.implicit.solve`,
its exact inverse, and the nonlinear rest explicitly. Trailing batch axes are carried along.
"""

from __future__ import annotations

import jax.numpy as jnp

from ..core import spectral
from ..core.boundaries import plate_lid_factors, side_factors, with_ghosts, with_wall_faces
from ..core.state import State
from ..core.stencils import second_difference


def _d2x(v, grid, factors=None):
    """d^2 v / dx^2 of a field on x-faces (factors None) or cell centres in x (ghost factors)."""
    if grid.periodic:
        if grid.spectral_x:
            return spectral.d2dx2(v, grid.dx)
        return (jnp.roll(v, -1, 0) - 2 * v + jnp.roll(v, 1, 0)) * (1.0 / grid.dx**2)
    padded = with_wall_faces(v, 0) if factors is None else with_ghosts(v, 0, factors)
    return second_difference(padded, grid.dx, 0)


def linear_velocities(vx, vz, params, grid):
    """(L vx, L vz) (module docstring)."""
    lvx = params.mu * (_d2x(vx, grid) + second_difference(with_ghosts(vx, 1, plate_lid_factors(grid, params)), grid.dz, 1))
    lvz = params.mu * (_d2x(vz, grid, side_factors(grid, params)) + second_difference(with_wall_faces(vz, 1), grid.dz, 1))
    return lvx, lvz - vz * (1.0 / params.tau)


def with_linear(tendency: State, state: State, params, grid) -> State:
    """`tendency` (the nonlinear part of d/dt state) plus L(state): the whole right-hand side."""
    lvx, lvz = linear_velocities(state.vx, state.vz, params, grid)
    return State(rho=tendency.rho, vx=tendency.vx + lvx, vz=tendency.vz + lvz)
