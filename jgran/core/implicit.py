"""The stiff linear part of model B, applied and inverted exactly (for IMEX time stepping).

    L(vx) = mu lap vx,        L(vz) = mu lap vz - vz / tau,

the 5-point Laplacian with each wall's ghost condition (`jgran.core.boundaries`), exactly
as both schemes' right-hand sides build it (periodic in x: the centred scheme's Fourier
d^2/dx^2, the upwind scheme's periodic 3-point stencil). V(rho, t)/tau and everything else
stays explicit. L is separable: on each field it is mu (A_x / dx^2 (x) I + I (x) A_z / dz^2)
(minus 1/tau for vz), with A_x, A_z symmetric 1-D matrices:

    vx: x  Dirichlet at the wall faces (or periodic);   z  cell-centred, ghost factors (plate, lid)
    vz: x  cell-centred, ghost factors (side, side) (or periodic);   z  Dirichlet at plate and lid faces

`solve` inverts (I - c L) u = r (c = a dt, a stage's diagonal weight). A 1-D matrix that
holds no traced number (walls no-slip / free-slip, Dirichlet, periodic) is diagonalised
once in NumPy at trace time (A = Q diag(lam) Q^T, Q orthogonal), so its direction costs
two dense products with constant matrices; a direction with a Navier slip wall, whose
ghost factor s is an array leaf (swept, fitted, different per member), is solved as a
tridiagonal system per mode of the other direction (`jax.lax.linalg.tridiagonal_solve`,
diagonally dominant, so no pivoting is needed). Both are exact to rounding and go
through vmap, jax.grad and jax.jvp; mu, tau and dt only scale the diagonal, so members
that differ in them share every matrix. Trailing batch axes (the "lanes" layout) are
carried along, parameters broadcasting against them from the right as in `jgran.model`.
"""

from __future__ import annotations

import functools

import jax.numpy as jnp
import numpy as np
from jax.lax.linalg import tridiagonal_solve

from ..core import spectral
from ..core.boundaries import plate_lid_factors, side_factors, with_ghosts, with_wall_faces
from ..core.model import second_difference


# ------------------------------------------------------------------------- the 1-D matrices (unit spacing)


def dirichlet_matrix(m: int) -> np.ndarray:
    """(u[k+1] - 2u[k] + u[k-1]) on m interior nodes, zero at both wall nodes."""
    return np.diag(-2.0 * np.ones(m)) + np.diag(np.ones(m - 1), 1) + np.diag(np.ones(m - 1), -1)


def ghost_matrix(m: int, lo: float, hi: float) -> np.ndarray:
    """The same on m cell centres, the ghost beyond each wall = factor x the first interior value."""
    a = dirichlet_matrix(m)
    a[0, 0] += lo
    a[-1, -1] += hi
    return a


def periodic_matrix(m: int, spectral_x: bool) -> np.ndarray:
    """Periodic d^2/dx^2 on m points: the Fourier one (`jgran.core.spectral.d2dx2`) or the 3-point one."""
    if not spectral_x:
        a = dirichlet_matrix(m)
        a[0, -1] += 1.0
        a[-1, 0] += 1.0
        return a
    k = 2 * np.pi * np.fft.rfftfreq(m)
    return np.fft.irfft(-(k**2)[:, None] * np.fft.rfft(np.eye(m), axis=0), n=m, axis=0)


@functools.lru_cache(maxsize=64)
def eigenbasis(kind: str, m: int, lo: float = 0.0, hi: float = 0.0, spectral_x: bool = False):
    """(lam, Q) of a constant 1-D matrix, A = Q diag(lam) Q^T (NumPy, float64, cached)."""
    if kind == "dirichlet":
        a = dirichlet_matrix(m)
    elif kind == "ghost":
        a = ghost_matrix(m, lo, hi)
    else:
        a = periodic_matrix(m, spectral_x)
    lam, q = np.linalg.eigh(0.5 * (a + a.T))
    return lam, q


def _is_constant(f) -> bool:
    return isinstance(f, (int, float))


def _axes(params, grid):
    """Per field, the two directions: ("eig", lam, Q) for a constant matrix, ("tri", lo, hi) for slip walls."""
    m_vx, m_vz = grid.shapes["vx"], grid.shapes["vz"]
    if grid.periodic:
        px = ("eig",) + eigenbasis("periodic", grid.nx, spectral_x=grid.spectral_x)
        vx_x, vz_x = px, px
    else:
        vx_x = ("eig",) + eigenbasis("dirichlet", m_vx[0])
        s, _ = side_factors(grid, params)
        vz_x = ("eig",) + eigenbasis("ghost", m_vz[0], float(s), float(s)) if _is_constant(s) else ("tri", s, s)
    lo, hi = plate_lid_factors(grid, params)
    if _is_constant(lo) and _is_constant(hi):
        vx_z = ("eig",) + eigenbasis("ghost", m_vx[1], float(lo), float(hi))
    else:
        vx_z = ("tri", lo, hi)
    vz_z = ("eig",) + eigenbasis("dirichlet", m_vz[1])
    return (vx_x, vx_z), (vz_x, vz_z)


# ------------------------------------------------------------------------- applying L


def _d2x(v, grid, factors=None):
    """d^2 v / dx^2 of a field on x-faces (factors None) or cell centres in x (ghost factors)."""
    if grid.periodic:
        if grid.spectral_x:
            return spectral.d2dx2(v, grid.dx)
        return (jnp.roll(v, -1, 0) - 2 * v + jnp.roll(v, 1, 0)) / grid.dx**2
    padded = with_wall_faces(v, 0) if factors is None else with_ghosts(v, 0, factors)
    return second_difference(padded, grid.dx, 0)


def apply(vx, vz, params, grid):
    """(L vx, L vz): the viscous and drag terms of the right-hand side, as `jgran.model.rhs` and
    `jgran.core.upwind.rhs` compute them (before the periodic scheme's dealiasing, which leaves
    a field in its band unchanged)."""
    lvx = params.mu * (_d2x(vx, grid) + second_difference(with_ghosts(vx, 1, plate_lid_factors(grid, params)), grid.dz, 1))
    lvz = params.mu * (_d2x(vz, grid, side_factors(grid, params)) + second_difference(with_wall_faces(vz, 1), grid.dz, 1))
    return lvx, lvz - vz / params.tau


# ------------------------------------------------------------------------- inverting I - c L


def _along(a, axis: int, ndim: int):
    """A 1-D array shaped to broadcast along `axis` of a field with `ndim` axes (x, z, batch...)."""
    shape = [1] * ndim
    shape[axis] = a.shape[0]
    return a.reshape(shape)


def _transform(u, q, axis: int, inverse: bool):
    """u -> Q^T u (or Q u) along `axis` (0 or 1) of an (x, z, batch...) field."""
    if axis == 0:
        return jnp.einsum("kj...,ik->ij...", u, q) if inverse else jnp.einsum("ij...,ik->kj...", u, q)
    return jnp.einsum("ik...,jk->ij...", u, q) if inverse else jnp.einsum("ij...,jk->ik...", u, q)


def _solve_field(r, c, mu, drag, axes, spacings):
    """(I - c (mu (A_x/dx^2 + A_z/dz^2) - drag)) u = r for one field (drag 0 for vx, 1/tau for vz)."""
    dtype, nd = r.dtype, r.ndim
    u, diag, tri = r, 1.0 + c * drag, None
    for axis, (ax, h) in enumerate(zip(axes, spacings)):
        if ax[0] == "eig":
            lam, q = jnp.asarray(ax[1], dtype), jnp.asarray(ax[2], dtype)
            u = _transform(u, q, axis, inverse=False)
            diag = diag - c * mu * _along(lam, axis, nd) / h**2
        else:
            tri = (axis, ax[1], ax[2], h)
    if tri is None:
        u = u / diag
    else:
        axis, lo, hi, h = tri
        m = u.shape[axis]
        first, last = (_along(jnp.asarray(np.eye(m)[i], dtype), axis, nd) for i in (0, -1))
        t_diag = -2.0 + lo * first + hi * last  # the ghost matrix's diagonal, along the slip direction
        off = -c * mu / h**2
        d = jnp.broadcast_to(diag - c * mu * t_diag / h**2, u.shape)
        off = jnp.broadcast_to(off * jnp.ones_like(d), u.shape)
        d, off, b = (jnp.moveaxis(a, axis, -1) for a in (d, off, u))
        dl = off.at[..., 0].set(0.0)
        du = off.at[..., -1].set(0.0)
        u = jnp.moveaxis(tridiagonal_solve(dl, d, du, b[..., None])[..., 0], -1, axis)
    for axis, ax in enumerate(axes):
        if ax[0] == "eig":
            u = _transform(u, jnp.asarray(ax[2], dtype), axis, inverse=True)
    return u


def solve(rx, rz, c, params, grid):
    """(vx, vz) with (I - c L)(vx, vz) = (rx, rz), exact to rounding (module docstring)."""
    (ax_vx, ax_vz), h = _axes(params, grid), (grid.dx, grid.dz)
    vx = _solve_field(rx, c, params.mu, 0.0, ax_vx, h)
    vz = _solve_field(rz, c, params.mu, 1.0 / params.tau, ax_vz, h)
    return vx, vz
