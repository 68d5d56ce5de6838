"""Wall conditions, applied in one place.

Normal velocity: zero on every wall, and the wall face is a grid face, so the
full face array is the interior one padded with zeros.

Tangential velocity: the wall sits half a cell beyond the last interior value,
so it is imposed through a ghost value (JAX-Fluids' convention)::

    no-slip   u_ghost = 2 u_wall - u_interior = -u_interior   (u_wall = 0)
    free-slip u_ghost = u_interior                              (du/dn = 0: no stress)
"""

from __future__ import annotations

import jax.numpy as jnp

_SIGN = {"no-slip": -1.0, "free-slip": 1.0}


def with_wall_faces(v, axis: int):
    """Pad an interior-face velocity with its zero normal velocity on both walls of `axis`."""
    pad = [(0, 0)] * v.ndim  # trailing batch axes, if any, are left alone
    pad[axis] = (1, 1)
    return jnp.pad(v, pad)


def with_ghosts(v, axis: int, kind: str):
    """Add one ghost row on both ends of `axis` for a velocity tangential to those walls."""
    s = _SIGN[kind]
    if axis == 0:
        return jnp.concatenate([s * v[:1], v, s * v[-1:]], axis=0)
    return jnp.concatenate([s * v[:, :1], v, s * v[:, -1:]], axis=1)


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
