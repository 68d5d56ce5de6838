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
    pad = [(0, 0), (0, 0)]
    pad[axis] = (1, 1)
    return jnp.pad(v, pad)


def with_ghosts(v, axis: int, kind: str):
    """Add one ghost row on both ends of `axis` for a velocity tangential to those walls."""
    s = _SIGN[kind]
    if axis == 0:
        return jnp.concatenate([s * v[:1], v, s * v[-1:]], axis=0)
    return jnp.concatenate([s * v[:, :1], v, s * v[:, -1:]], axis=1)
