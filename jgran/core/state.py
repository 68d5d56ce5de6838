"""The fields of model B as a pytree, and the states a run starts from."""

from __future__ import annotations

import functools

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

from ..core.grid import Grid


class State(eqx.Module):
    """Density at cell centres, velocities on interior faces (see `jgran.core.grid`)."""

    rho: jnp.ndarray
    vx: jnp.ndarray
    vz: jnp.ndarray

    def total_mass(self, grid: Grid):
        """Integral of rho over the box (conserved to rounding by the scheme)."""
        return jnp.sum(self.rho, axis=(-2, -1)) * grid.dx * grid.dz


def check_state(state: State, grid: Grid) -> None:
    """Raise ValueError if shapes do not fit the grid or the density is unusable."""
    for name, shape in grid.shapes.items():
        got = np.shape(getattr(state, name))
        if got[-2:] != shape:
            raise ValueError(
                f"State.{name} has shape {got}, the grid needs {shape} (for a batch, put the batch axes first and use jax.vmap)"
            )
    rho = np.asarray(state.rho)
    if not np.all(np.isfinite(rho)) or not all(np.all(np.isfinite(np.asarray(v))) for v in (state.vx, state.vz)):
        raise ValueError("the state holds non-finite values (NaN or inf)")
    if np.any(rho <= 0):
        raise ValueError(f"the density must be positive everywhere (min {rho.min():g}); T/rho is singular at rho = 0")


@functools.partial(jax.jit, static_argnums=(1, 2))
def _draw64(seed, nx: int, nz: int):
    # one program (op by op the draw compiled five per process); the seed traced: one per grid
    xi = jax.random.normal(jax.random.PRNGKey(seed), (nx, nz), dtype=jnp.float64)
    return xi - jnp.mean(xi)


@functools.lru_cache(maxsize=64)
def _noise64(nx: int, nz: int, seed: int) -> np.ndarray:
    with jax.enable_x64(True):  # JAX's float64 stream, also in a float32 process
        xi = np.asarray(_draw64(np.int64(seed), nx, nz))
    xi.flags.writeable = False  # shared by every caller of the cache
    return xi


def initial_noise(nx: int, nz: int, seed) -> np.ndarray:
    """The zero-mean N(0, 1) field of `initial_state`, (nx, nz), drawn in float64 from `seed`
    in either precision (a draw in the working dtype would give float32 runs other numbers)."""
    if isinstance(seed, jax.core.Tracer):
        raise ValueError("initial_state: the seed must be a concrete integer (not traced by jit or vmap)")
    if isinstance(seed, bool) or int(seed) != seed:
        raise ValueError(f"seed = {seed!r}: must be an integer")
    return _noise64(int(nx), int(nz), int(seed))


def initial_state(grid: Grid, mean_density=0.35, noise=1e-3, seed=0) -> State:
    """The uniform state rho = mean_density, v = 0, with seeded small noise.

    The noise multiplies rho by (1 + noise * N(0, 1)) cell by cell and is then
    shifted so that the mean density is exactly `mean_density` (total mass is
    what the run conserves, so it is set exactly). Breaking the left-right
    symmetry with noise lets convection choose its own pattern.

    **Arguments:**

    - `grid`: the grid.
    - `mean_density`: the fill, mean of rho over the box (array leaf).
    - `noise`: relative amplitude of the perturbation (0 for none).
    - `seed`: integer seed of the perturbation. The noise is drawn in float64
      whatever the precision (`initial_noise`), so float32 and float64 runs of a
      seed start from the same state to float32 rounding.
    """
    from ..core.params import check_number, concrete

    for name, v in (("mean_density", mean_density), ("noise", noise)):
        v = concrete(v)  # traced (a vmapped sweep): checked by its caller
        if v is not None:
            check_number(name, v)
    v = concrete(noise)
    if v is not None and np.any(v >= 1):
        raise ValueError(f"noise = {np.max(v):g}: must be below 1 (rho = mean_density (1 + noise N(0, 1)) must stay positive)")
    # concrete numbers on the host (the same IEEE operations, without a small device program each); traced
    # ones (a vmapped sweep's fill) in jnp
    xp = np if concrete(mean_density) is not None and v is not None else jnp
    dtype = jax.dtypes.canonicalize_dtype(float)  # the working precision
    xi = initial_noise(grid.nx, grid.nz, seed).astype(dtype)
    rho = xp.asarray(mean_density, dtype=dtype) * (1.0 + xp.asarray(noise, dtype=dtype) * xi)
    fields = (rho, xp.zeros(grid.shapes["vx"], dtype), xp.zeros(grid.shapes["vz"], dtype))
    if xp is np:
        fields = jax.device_put(fields)  # (jnp.asarray of a NumPy array compiles a program per shape)
    return State(*fields)


def uniform_fixed_bed(grid: Grid, rho_c) -> State:
    """SII.A: rho = rho_c everywhere, v = 0, exactly stationary for the cutoff law."""
    rho_c = jnp.asarray(rho_c, dtype=float)
    return State(
        rho=jnp.full(grid.shapes["rho"], rho_c),
        vx=jnp.zeros(grid.shapes["vx"], rho_c.dtype),
        vz=jnp.zeros(grid.shapes["vz"], rho_c.dtype),
    )
