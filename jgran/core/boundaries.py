"""Wall conditions, applied in one place.

Normal velocity: zero on every wall, and the wall face is a grid face, so the
full face array is the interior one padded with zeros.

Tangential velocity: the wall sits half a cell beyond the last interior value,
so it is imposed through a ghost value (JAX-Fluids' convention)::

    no-slip   u_ghost = 2 u_wall - u_interior = -u_interior   (u_wall = 0)
    free-slip u_ghost = u_interior                              (du/dn = 0: no stress)
    slip      u_ghost = s u_interior, s = (2b - h)/(2b + h)      (Navier: u_wall = b du/dn)

The Navier condition u_wall = b du/dn (n into the bed, b the slip length) with
the wall halfway between ghost g and interior u reads (g + u)/2 = b (u - g)/h,
hence s above: b = 0 gives s = -1 (no-slip) and b = inf gives s = 1
(free-slip), both exactly. Each wall's factor s is a number (array leaf of
Params for "slip"), so a slip length can be swept, differentiated and fitted.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp

_SIGN = {"no-slip": -1.0, "free-slip": 1.0}


def ghost_factor(kind: str, b=None, h=None):
    """u_ghost / u_interior of a velocity tangential to a wall of this kind (slip length b, spacing h)."""
    if kind != "slip":
        return _SIGN[kind]
    b = jnp.asarray(b)
    finite = jnp.isfinite(b)
    b_safe = jnp.where(finite, b, 1.0)  # keeps inf/inf (and its NaN cotangent) out of the untaken branch
    # |b| near the largest float: 2b would overflow to inf/inf = NaN; there s = 1 to every digit (free-slip)
    lim = float(jnp.finfo(b_safe.dtype).max) / 4 if jnp.issubdtype(b_safe.dtype, jnp.floating) else None
    if lim is not None:
        b_safe = jnp.clip(b_safe, -lim, lim)
    return jnp.where(finite, (2 * b_safe - h) / (2 * b_safe + h), 1.0)


def side_factors(grid, params):
    """(left, right) ghost factors of vz at the side walls."""
    s = ghost_factor(grid.x_boundary, params.side_slip, grid.dx) if grid.x_boundary != "periodic" else None
    return s, s


def plate_lid_factors(grid, params):
    """(plate, lid) ghost factors of vx."""
    return (ghost_factor(grid.z_boundary, params.plate_slip, grid.dz),
            ghost_factor(grid.lid_boundary, params.lid_slip, grid.dz))


def with_wall_faces(v, axis: int):
    """An interior-face velocity with its zero normal velocity on both walls of `axis` added.

    A concatenate, not a pad: XLA's CPU backend fuses it into each of the centred stencils that
    read it, where a pad is a separate full copy (the centred step 1.08-1.15x faster at 32^2-64^2,
    the same numbers bitwise). The upwind scheme's wider stencils read a pad (`jgran.core.upwind`)."""
    wall = jnp.zeros_like(jax.lax.slice_in_dim(v, 0, 1, axis=axis))  # trailing batch axes are carried along
    return jnp.concatenate([wall, v, wall], axis=axis)


def with_ghosts(v, axis: int, factors):
    """Add one ghost row on both ends of `axis` for a velocity tangential to those walls.

    `factors`: (first, last) ghost factors of the two walls (`side_factors`, `plate_lid_factors`).
    """
    lo, hi = factors
    if axis == 0:
        return jnp.concatenate([lo * v[:1], v, hi * v[-1:]], axis=0)
    return jnp.concatenate([lo * v[:, :1], v, hi * v[:, -1:]], axis=1)


def all_x_faces(a, grid):
    """A vx-face array on all nx + 1 vertical faces, x = 0 ... Lx (axis -2).

    Walls: zeros on both walls. Periodic: the face at x = 0 is the one at Lx.
    """
    if grid.periodic:
        return jnp.concatenate([a[..., -1:, :], a], axis=-2)
    pad = [(0, 0)] * (a.ndim - 2) + [(1, 1), (0, 0)]
    return jnp.pad(a, pad)


def all_z_faces(a):
    """A vz-face array on all nz + 1 horizontal faces, plate and lid (zeros) included (axis -1)."""
    pad = [(0, 0)] * (a.ndim - 1) + [(1, 1)]
    return jnp.pad(a, pad)


def centre_vx(vx, grid):
    """vx averaged from the two faces of each cell to its centre."""
    v = all_x_faces(vx, grid)
    return 0.5 * (v[..., 1:, :] + v[..., :-1, :])


def centre_vz(vz):
    """vz averaged from the two faces of each cell to its centre."""
    v = all_z_faces(vz)
    return 0.5 * (v[..., 1:] + v[..., :-1])
