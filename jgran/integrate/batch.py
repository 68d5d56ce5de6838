"""The one batch runner: many members of one model solved in one compiled call, split over devices.

A *member* is one set of parameter values (and its own initial state, if the state is
batched). Members sit on a leading axis of every batched leaf (`batch_axes` says which).
`jgran.integrate.solve.solve_members` integrates them all in one of two layouts (vmap, or
the batch as the fastest array axis, "lanes"); `split_over` runs any such function with the
members split over a one-axis device `Mesh` (`members_mesh`), each device integrating its
own members with no collectives, so the numbers are bitwise those of one device.
`solve_batch` (a plain batched solve), sweeps (a solve plus per-member diagnostics per
segment), fits and `reproduce` all run through these. `place` and `to_host` move member
arrays between host and a (possibly multi-process) mesh.
"""

from __future__ import annotations

import math
from typing import Sequence

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
from jax.sharding import Mesh, NamedSharding, PartitionSpec

from ..core.state import State

AXIS = "batch"  # name of the mesh axis the members are split over
_NONE_LEAF = {"is_leaf": lambda v: v is None}


def batch_axes(tree):
    """vmap axes of a pytree: 0 for array leaves with a leading batch axis, None for shared ones.

    Params leaves are scalars, so any leaf with ndim > 0 is batched; State
    fields are 2-D, so a 3-D field is batched.
    """

    def axis(x, base):
        return 0 if eqx.is_array(x) and jnp.ndim(x) > base else None

    if isinstance(tree, State):
        return State(rho=axis(tree.rho, 2), vx=axis(tree.vx, 2), vz=axis(tree.vz, 2))
    return jax.tree_util.tree_map(lambda x: axis(x, 0), tree)


def batch_size(*trees) -> int:
    """The one member count of the batched leaves of `trees` (ValueError if they differ)."""
    sizes = set()
    for tree in trees:
        # None kept as a leaf on both sides: a None field (e.g. a law's smoothing=None) and a shared
        # leaf's None axis then pair up, instead of shifting the batched leaves after them
        for x, ax in zip(jax.tree_util.tree_leaves(tree, **_NONE_LEAF), jax.tree_util.tree_leaves(batch_axes(tree), **_NONE_LEAF)):
            if ax == 0:
                sizes.add(int(np.shape(x)[0]))
    if len(sizes) != 1:
        raise ValueError(f"batched leaves have different sizes {sorted(sizes)}: broadcast them to one batch size")
    return sizes.pop()


def members_mesh(devices: Sequence | None = None, n: int | None = None) -> Mesh | None:
    """A one-axis mesh over `devices` (None: every device of every process); with `n` members, over
    as many of them as divide `n` (no padding). None when that is a single device."""
    devs = list(jax.devices() if devices is None else devices)
    k = len(devs) if n is None else math.gcd(int(n), len(devs))
    if k <= 1:
        return None
    return Mesh(np.asarray(devs[:k]), (AXIS,))


def split_over(mesh: Mesh | None, fn, args: tuple, axes: tuple):
    """`fn(*args)` with the members split over `mesh` (None: called as is, on one device).

    `axes[i]` says how `args[i]` is split: a pytree of 0 (members along the leading axis) /
    None (shared) matching the arg's array leaves (as `batch_axes` gives), or one 0 / None for
    the whole arg. The outputs are split along their leading (member) axis. No collectives:
    each device runs its own members (its own while loops), hence `check_vma=False`.
    """
    if mesh is None:
        return fn(*args)

    def spec(ax):
        return PartitionSpec(AXIS) if ax == 0 else PartitionSpec()

    in_specs = tuple(jax.tree_util.tree_map(spec, ax, **_NONE_LEAF) if ax is not None else PartitionSpec() for ax in axes)
    return jax.shard_map(fn, mesh=mesh, in_specs=in_specs, out_specs=PartitionSpec(AXIS), check_vma=False)(*args)


def place(tree, mesh: Mesh | None, spec: PartitionSpec, device=None):
    """Host arrays -> device arrays: split along the member axis over `mesh` (or replicated), multi-host safe;
    without a mesh, on `device` (None: the default device)."""
    if mesh is None:
        put = (lambda a: jax.device_put(a, device)) if device is not None else jnp.asarray
        return jax.tree_util.tree_map(lambda a: put(a) if eqx.is_array(a) else a, tree)
    sharding = NamedSharding(mesh, spec)

    def put_split(a):
        if not eqx.is_array(a):
            return a
        a = np.asarray(a)
        return jax.make_array_from_callback(a.shape, sharding, lambda idx: a[idx])

    return jax.tree_util.tree_map(put_split, tree)


def to_host(x) -> np.ndarray:
    """A (possibly sharded over several processes) array, whole, on this host."""
    if isinstance(x, jax.Array) and not x.is_fully_addressable:
        from jax.experimental import multihost_utils

        return np.asarray(multihost_utils.process_allgather(x, tiled=True))
    return np.asarray(x)
