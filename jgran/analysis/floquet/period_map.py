"""The period map of model B: `jgran.integrate.solve.solve` over one forcing period (fixed steps,
`adjoint="direct"`: `jax.jvp`, `jax.vjp` and the transpose of a jvp that GMRES traces all go
through it), on the flattened state, with its forward-mode Jacobian-vector products, the mirror
and the projections."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np

from ...core.grid import Grid
from ...core.params import Params
from ...core.state import State
from ...integrate.solve import Carry, Integrals, SolverConfig, solve, step_states
from ...integrate.stepper import METHODS as _SOLVE_METHODS

METHODS = tuple(m for m in _SOLVE_METHODS if m != "tsit5")
"""The fixed-step methods of `jgran.integrate.solve` that the period map can use (explicit and IMEX)."""


def _config(method: str, steps_per_period: int, periods: int = 1) -> SolverConfig:
    return SolverConfig(method=method, periods=int(periods), steps_per_period=int(steps_per_period),
                        save_periods=(int(periods),), probe=None, adjoint="direct")


def integrate_periods(state: State, params: Params, grid: Grid, steps_per_period: int, periods: int = 1,
                      method: str = "rk3", t0=0.0):
    """Integrate `periods` forcing periods with fixed steps; returns (final state, integrals).

    `jgran.integrate.solve.solve` with ``SolverConfig(method, periods, steps_per_period,
    adjoint="direct")`` from `state` as given (a periodic box's state is not projected onto
    its band first: `band` does that where wanted). The integrals are the time integrals over
    the whole interval of rho and of the interior-face mass fluxes, as a tuple ``(rho, jx, jz)``.
    """
    if method not in METHODS:
        raise ValueError(f"method = {method!r}: choose one of {', '.join(METHODS)}")
    zeros = Integrals(*(jnp.zeros_like(a) for a in (state.rho, state.vx, state.vz)))
    sol = solve(state, params, grid, _config(method, steps_per_period, periods), t0,
                carry=Carry(integrals=zeros, solver_state=None))  # a carry: starts from `state` unprojected
    last = lambda a: a[-1]  # noqa: E731
    final = jax.tree_util.tree_map(last, sol.state)
    return final, (last(sol.integrals.rho), last(sol.integrals.jx), last(sol.integrals.jz))


def flatten_state(state: State):
    """A state as one vector: rho, then vx, then vz, each raveled in C order (ravel_pytree's order)."""
    return jnp.concatenate([jnp.ravel(state.rho), jnp.ravel(state.vx), jnp.ravel(state.vz)])


def unflatten_state(y, grid: Grid) -> State:
    """The inverse of `flatten_state`: the State of `grid` whose raveled fields are the vector `y`."""
    sh = grid.shapes
    n1 = sh["rho"][0] * sh["rho"][1]
    n2 = n1 + sh["vx"][0] * sh["vx"][1]
    return State(rho=y[:n1].reshape(sh["rho"]), vx=y[n1:n2].reshape(sh["vx"]), vz=y[n2:].reshape(sh["vz"]))


def mirror(state: State, grid: Grid | None = None) -> State:
    """The mirror image x -> Lx - x of a state (vx changes sign).

    In a walled box the nx - 1 interior x-faces map onto each other in reverse;
    in a laterally periodic box (nx faces, the last at x = Lx = 0) face i maps
    to face nx - 2 - i (mod nx)."""
    vx = state.vx[::-1, :]
    if grid is not None and getattr(grid, "periodic", False):
        vx = jnp.roll(vx, -1, axis=0)
    return State(rho=state.rho[::-1, :], vx=-vx, vz=state.vz[::-1, :])


# Symmetry classes as numbers (a, b): u -> a u + b S u after removing the mass component, so
# that one compiled function serves all three.
_CLASSES = {"all": (1.0, 0.0), "symmetric": (0.5, 0.5), "antisymmetric": (0.5, -0.5)}


def band(u, grid: Grid):
    """In a laterally periodic box, the projection onto the 2/3-rule Fourier band in which the
    pseudo-spectral scheme keeps its state (`jgran.core.spectral.project`); above the band only
    the linear part (viscosity, drag) acts, so those components are not the scheme's and are
    left out. Identity in a walled box."""
    if not grid.spectral_x:
        return u
    from ...core import spectral

    return flatten_state(spectral.project(unflatten_state(u, grid)))


def project_class(u, grid, ab):
    n_rho = grid.nx * grid.nz
    u = band(u, grid)
    u = u.at[:n_rho].add(-jnp.mean(u[:n_rho]))
    su = flatten_state(mirror(unflatten_state(u, grid), grid))
    return ab[0] * u + ab[1] * su


def _pmap_integrals(y, params, grid, spp, method):
    s, integ = integrate_periods(unflatten_state(y, grid), params, grid, spp, 1, method)
    return flatten_state(s), integ


def _pmap(y, params, grid, spp, method):
    return _pmap_integrals(y, params, grid, spp, method)[0]  # the solve carries the integrals anyway


def _jvp_integrals(y, params, grid, v, spp, method):
    return jax.jvp(lambda u: _pmap_integrals(u, params, grid, spp, method), (y,), (v,))[1]


def period_map_jvp(y, params, grid, v, spp, method):
    return _jvp_integrals(y, params, grid, v, spp, method)[0]


def _iterate(y, params, grid, periods, spp, method):
    """`periods` (traced) periods, each the period map: one compile for every spin-up length."""
    return jax.lax.fori_loop(0, periods, lambda _, u: _pmap(u, params, grid, spp, method), y)


def _monodromy(y, params, grid, u, ab, spp, method):
    pu = project_class(u, grid, ab)
    return project_class(period_map_jvp(y, params, grid, pu, spp, method), grid, ab)


def _trajectory(y, params, grid, spp, method):
    return step_states(unflatten_state(y, grid), params, grid, _config(method, spp))


STATIC_ARGS = ("spp", "method")
_pmap_jit = jax.jit(_pmap, static_argnames=STATIC_ARGS)
_pmap_integrals_jit = jax.jit(_pmap_integrals, static_argnames=STATIC_ARGS)
_jvp_jit = jax.jit(period_map_jvp, static_argnames=STATIC_ARGS)
_jvp_integrals_jit = jax.jit(_jvp_integrals, static_argnames=STATIC_ARGS)
_iterate_jit = jax.jit(_iterate, static_argnames=STATIC_ARGS)
_monodromy_jit = jax.jit(_monodromy, static_argnames=STATIC_ARGS)
_monodromy_many_jit = jax.jit(
    jax.vmap(_monodromy, in_axes=(None, None, None, 0, None, None, None)), static_argnums=(5, 6)
)
_project_jit = jax.jit(project_class)
_trajectory_jit = jax.jit(_trajectory, static_argnames=STATIC_ARGS)


class PeriodMap:
    """The period map of model B on a grid, flattened, with its Jacobian-vector products.

    **Arguments:**

    - `grid`: the grid (its shapes and wall kinds are static).
    - `steps_per_period`: fixed steps per forcing period (keep it fixed across a
      Gamma scan so that the discretised map does not jump).
    - `method`: a name in `METHODS`, a fixed-step method of ``jgran.integrate.solve`` (``"rk3"``,
      ``"ssprk3"``, ``"euler"`` or an IMEX method such as ``"imex-ssp3"``): the map is that
      solve over one period, so it takes the very steps of a run.

    Vectors hold rho, then vx, then vz, each raveled (``ravel_pytree(State)``'s
    order). ``params`` is an argument of every call; the compiled functions are
    module-level and shared by every PeriodMap of the same grid shape, step
    count and method (no recompilation when numbers change).
    """

    def __init__(self, grid: Grid, steps_per_period: int, method: str = "rk3"):
        if method not in METHODS:
            raise ValueError(f"method = {method!r}: choose one of {', '.join(METHODS)}")
        if isinstance(steps_per_period, bool) or int(steps_per_period) != steps_per_period or steps_per_period < 1:
            raise ValueError("steps_per_period must be a positive integer")
        self.grid = grid
        self.steps_per_period = int(steps_per_period)
        self.method = method
        sh = grid.shapes
        self.n_rho = grid.nx * grid.nz
        self.size = int(sum(a * b for a, b in sh.values()))
        m = np.zeros(self.size)
        m[: self.n_rho] = 1.0
        self.mass_vector = m  # the mass functional (left eigenvector of the neutral multiplier 1)
        self._kw = {"spp": self.steps_per_period, "method": method}

    # -- the map and its derivatives -----------------------------------------------------------
    def apply(self, y, params):
        """P(y)."""
        return _pmap_jit(jnp.asarray(y), params, self.grid, **self._kw)

    def apply_integrals(self, y, params):
        """P(y) and the one-period integrals (rho, jx, jz) of rho and of the mass fluxes."""
        return _pmap_integrals_jit(jnp.asarray(y), params, self.grid, **self._kw)

    def jvp(self, y, params, v):
        """dP/dy v (forward mode)."""
        return _jvp_jit(jnp.asarray(y), params, self.grid, jnp.asarray(v), **self._kw)

    def jvp_integrals(self, y, params, v):
        """The tangents of (P(y), one-period integrals) along v."""
        return _jvp_integrals_jit(jnp.asarray(y), params, self.grid, jnp.asarray(v), **self._kw)

    def iterate(self, y, params, periods: int):
        """P applied `periods` times."""
        return _iterate_jit(jnp.asarray(y), params, self.grid, jnp.asarray(int(periods)), **self._kw)

    def trajectory(self, y, params) -> State:
        """The states at every step t_k = k T / spp, k = 0..spp, of one period from `y` (leading axis k)."""
        return _trajectory_jit(jnp.asarray(y), params, self.grid, **self._kw)

    def monodromy(self, y, params, u, symmetry: str = "all"):
        """Pi M Pi u, with Pi the projection onto the zero-mass subspace (and a symmetry class)."""
        return _monodromy_jit(jnp.asarray(y), params, self.grid, jnp.asarray(u), _CLASSES[symmetry], **self._kw)

    def monodromy_many(self, y, params, us, symmetry: str = "all"):
        return _monodromy_many_jit(jnp.asarray(y), params, self.grid, jnp.asarray(us), _CLASSES[symmetry],
                                   self.steps_per_period, self.method)

    def project(self, u, symmetry: str = "all"):
        """Projection onto the zero-mass subspace sum(d rho) = 0 (orthogonal), then onto a mirror class."""
        return _project_jit(jnp.asarray(u), self.grid, _CLASSES[symmetry])

    # -- vectors <-> states --------------------------------------------------------------------
    def flatten(self, state: State):
        return flatten_state(State(rho=jnp.asarray(state.rho), vx=jnp.asarray(state.vx), vz=jnp.asarray(state.vz)))

    def unflatten(self, y) -> State:
        return unflatten_state(jnp.asarray(y), self.grid)

    def project_mass(self, u):
        """Orthogonal projection onto the zero-mass-perturbation subspace sum(d rho) = 0."""
        return self.project(u, "all")

    def mirror_vector(self, u):
        return self.flatten(mirror(self.unflatten(u), self.grid))
