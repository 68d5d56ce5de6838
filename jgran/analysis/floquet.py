"""Exact onset of the discretised model: Floquet multipliers of the period map.

docs/paper-notes.md item 7 and "Beyond the paper". The paper finds Gamma_c ~ 1.5 by watching
simulations and Gamma_c = 2.27 from an averaged, approximate analysis. Here the
onset of the *discretised* PDE (the staggered grid of `jgran.model` and the
fixed-step time integrator of `jgran.solve`) is computed exactly:

1. The period map ``P(y)``: the state after one forcing period 2 pi / w from
   the state ``y`` at t = 0 (phase 0 of the forcing), integrated by the same
   fixed-step Runge-Kutta scheme as ``jgran.solve.solve`` with ``method="rk3"``
   (Bogacki-Shampine, diffrax ``Bosh3``) or ``"euler"``, with
   ``steps_per_period`` steps. It is a ``lax.fori_loop`` of RK stages of
   ``jgran.model.rhs``, so ``jax.jvp`` goes through it (forward mode). The
   state is flattened to one vector (rho, vx, vz raveled: ``ravel_pytree``'s order).
2. The time-periodic state: a long integration, then Newton-shooting on
   ``P(y) - y = 0`` with matrix-free GMRES (``jax.scipy.sparse.linalg.gmres``,
   matrix-vector products by ``jax.jvp`` of ``P``).
3. The Floquet multipliers: eigenvalues of the monodromy operator ``dP/dy`` at
   the periodic state, matrix-free by implicitly restarted Arnoldi
   (``scipy.sparse.linalg.eigs`` on a ``LinearOperator`` whose matvec is a
   jitted ``jvp``).

Mass. The scheme conserves the total mass exactly, so ``dP/dy`` has a neutral
direction: changing the mass moves the periodic state along a family, with
multiplier exactly 1 (left eigenvector: the mass functional m = sum rho). The
zero-mass subspace ``m . dy = 0`` is invariant under ``dP/dy`` and carries every
other multiplier, so all computations are restricted to it: the operator whose
eigenvalues are computed is ``Pi M Pi`` with ``Pi`` the orthogonal projection
onto ``m . dy = 0`` (the neutral 1 becomes a 0 there and is never reported), and
Newton solves ``(Pi (M - I) Pi + m m^T / |m|^2) dy = -r`` (non-singular unless
a multiplier of the zero-mass subspace is exactly 1; the mass is held fixed).

Symmetry. The box is mirror symmetric (x -> Lx - x). A periodic state reached
from a symmetric start is symmetric, and the monodromy operator then commutes
with the mirror ``S``: its eigenvectors are either symmetric (``S v = v``) or
antisymmetric (``S v = -v``). The multipliers are computed in each class
separately (projections ``(1 +- S)/2``), which resolves them better and says
at once which symmetry a critical mode has.
"""

from __future__ import annotations

import dataclasses
import time
from typing import Sequence

import jax
import jax.numpy as jnp
import numpy as np
import scipy.sparse.linalg as spla

from ..analysis.diagnostics import convection_amplitude, find_rolls, lid_residual, streamfunction
from ..core.grid import Grid
from ..core.model import face_fluxes, rhs
from ..core.params import Params
from ..integrate.solve import period_times
from ..core.state import State, initial_state

# Bogacki-Shampine 3(2), the 3rd-order solution of diffrax.Bosh3 (what jgran.solve's "rk3" uses).
_TABLEAUX = {
    "rk3": ((0.0, 0.5, 0.75), ((), (0.5,), (0.0, 0.75)), (2.0 / 9.0, 1.0 / 3.0, 4.0 / 9.0)),
    "euler": ((0.0,), ((),), (1.0,)),
    # Shu-Osher's SSP RK3 (jgran.solve's "ssprk3") in Butcher form: the same method, equal to rounding
    "ssprk3": ((0.0, 1.0, 0.5), ((), (1.0,), (0.25, 0.25)), (1.0 / 6.0, 1.0 / 6.0, 2.0 / 3.0)),
}
METHODS = tuple(_TABLEAUX)


# ----------------------------------------------------------------------------------------------
# the period map
# ----------------------------------------------------------------------------------------------


def _axpy(y, h, ks, coeffs):
    out = y
    for c, k in zip(coeffs, ks):
        if c != 0.0:
            out = jax.tree_util.tree_map(lambda a, b: a + (h * c) * b, out, k)
    return out


def _augmented_rhs(t, y, params, grid, h=None):
    """rhs and face fluxes of the grid's scheme; `h`, the step, feeds the upwind scheme's positivity limiter."""
    state, _ = y
    d = rhs(t, state, params, grid, h)
    jx, jz = face_fluxes(state, grid, h)  # the scheme's own face fluxes (walled or periodic box)
    flux = (state.rho, jx, jz)
    return d, flux


def _rk_step(f, t, y, h, method):
    c, a, b = _TABLEAUX[method]
    ks = []
    for stage in range(len(c)):
        ys = _axpy(y, h, ks, a[stage])
        ks.append(f(t + c[stage] * h, ys))
    return _axpy(y, h, ks, b)


def integrate_periods(state: State, params: Params, grid: Grid, steps_per_period: int, periods: int = 1,
                      method: str = "rk3", t0=0.0):
    """Integrate `periods` forcing periods with fixed steps; returns (final state, integrals).

    The integrals are the time integrals over the whole interval of rho and of
    the interior-face mass fluxes (as `jgran.solve.Integrals`), as a tuple
    ``(rho, jx, jz)``. The steps are those of ``jgran.solve.solve`` with
    ``SolverConfig(method, periods, steps_per_period)``: t_k = t0 + k T / spp.
    """
    if method not in _TABLEAUX:
        raise ValueError(f"method = {method!r}: choose one of {', '.join(METHODS)}")
    period = params.period
    h = period / steps_per_period
    n = int(periods) * int(steps_per_period)
    zeros = (jnp.zeros_like(state.rho), jnp.zeros_like(state.vx), jnp.zeros_like(state.vz))

    def f(t, y):
        return _augmented_rhs(t, y, params, grid, h)

    def body(k, y):
        return _rk_step(f, period_times(t0, period, k, steps_per_period), y, h, method)  # jgran.solve's step times

    final, integ = jax.lax.fori_loop(0, n, body, (state, zeros))
    return final, integ


def flatten_state(state: State):
    """A state as one vector: rho, then vx, then vz, each raveled in C order (ravel_pytree's order)."""
    return jnp.concatenate([jnp.ravel(state.rho), jnp.ravel(state.vx), jnp.ravel(state.vz)])


def unflatten_state(y, grid: Grid) -> State:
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
    pseudo-spectral scheme keeps its state (`jgran.spectral.project`); above the band the
    scheme's tendencies are zero, so those components would be frozen, each a spurious
    multiplier exactly 1. Identity in a walled box."""
    if not grid.spectral_x:
        return u
    from ..core import spectral

    return flatten_state(spectral.project(unflatten_state(u, grid)))


def _project(u, grid, ab):
    n_rho = grid.nx * grid.nz
    u = band(u, grid)
    u = u.at[:n_rho].add(-jnp.mean(u[:n_rho]))
    su = flatten_state(mirror(unflatten_state(u, grid), grid))
    return ab[0] * u + ab[1] * su


def _pmap(y, params, grid, spp, method):
    s, _ = integrate_periods(unflatten_state(y, grid), params, grid, spp, 1, method)
    return flatten_state(s)


def _pmap_integrals(y, params, grid, spp, method):
    s, integ = integrate_periods(unflatten_state(y, grid), params, grid, spp, 1, method)
    return flatten_state(s), integ


def _jvp(y, params, grid, v, spp, method):
    return jax.jvp(lambda u: _pmap(u, params, grid, spp, method), (y,), (v,))[1]


def _jvp_integrals(y, params, grid, v, spp, method):
    return jax.jvp(lambda u: _pmap_integrals(u, params, grid, spp, method), (y,), (v,))[1]


def _iterate(y, params, grid, periods, spp, method):
    """`periods` (traced) periods: one compile for every spin-up length."""
    period = params.period
    h = period / spp
    zeros = (jnp.zeros(grid.shapes["rho"]), jnp.zeros(grid.shapes["vx"]), jnp.zeros(grid.shapes["vz"]))

    def f(t, yy):
        return _augmented_rhs(t, yy, params, grid, h)

    def one_period(_, carry):
        def body(k, c):
            return _rk_step(f, period_times(0.0, period, k, spp), c, h, method)

        return jax.lax.fori_loop(0, spp, body, carry)

    s, _ = jax.lax.fori_loop(0, periods, one_period, (unflatten_state(y, grid), zeros))
    return flatten_state(s)


def _monodromy(y, params, grid, u, ab, spp, method):
    pu = _project(u, grid, ab)
    return _project(_jvp(y, params, grid, pu, spp, method), grid, ab)


def _newton_step(y, params, grid, r, tol, spp, method, restart, maxiter):
    """GMRES for (Pi (M - I) Pi + m m^T/|m|^2) d = -r (m: the mass functional)."""
    n_rho = grid.nx * grid.nz
    ab = (1.0, 0.0)

    def op(d):
        pd = _project(d, grid, ab)
        mass = jnp.zeros_like(d).at[:n_rho].set(jnp.mean(d[:n_rho]))
        return _project(_jvp(y, params, grid, pd, spp, method) - pd, grid, ab) + mass

    d, _ = jax.scipy.sparse.linalg.gmres(op, -r, tol=tol, atol=0.0, restart=restart, maxiter=maxiter,
                                         solve_method="batched")
    lin_res = jnp.linalg.norm(op(d) + r) / jnp.maximum(jnp.linalg.norm(r), 1e-300)
    return d, lin_res


def _trajectory(y, params, grid, spp, method):
    period = params.period
    h = period / spp
    state = unflatten_state(y, grid)
    zeros = (jnp.zeros_like(state.rho), jnp.zeros_like(state.vx), jnp.zeros_like(state.vz))

    def f(t, yy):
        return _augmented_rhs(t, yy, params, grid, h)

    def body(carry, k):
        new = _rk_step(f, period_times(0.0, period, k, spp), carry, h, method)
        return new, new[0]

    _, states = jax.lax.scan(body, (state, zeros), jnp.arange(spp))
    return jax.tree_util.tree_map(lambda a, b: jnp.concatenate([a[None], b]), state, states)


_S = ("spp", "method")
_pmap_jit = jax.jit(_pmap, static_argnames=_S)
_pmap_integrals_jit = jax.jit(_pmap_integrals, static_argnames=_S)
_jvp_jit = jax.jit(_jvp, static_argnames=_S)
_jvp_integrals_jit = jax.jit(_jvp_integrals, static_argnames=_S)
_iterate_jit = jax.jit(_iterate, static_argnames=_S)
_monodromy_jit = jax.jit(_monodromy, static_argnames=_S)
_monodromy_many_jit = jax.jit(
    jax.vmap(_monodromy, in_axes=(None, None, None, 0, None, None, None)), static_argnums=(5, 6)
)
_project_jit = jax.jit(_project)
_newton_step_jit = jax.jit(_newton_step, static_argnames=_S + ("restart", "maxiter"))
_trajectory_jit = jax.jit(_trajectory, static_argnames=_S)


class PeriodMap:
    """The period map of model B on a grid, flattened, with its Jacobian-vector products.

    **Arguments:**

    - `grid`: the grid (its shapes and wall kinds are static).
    - `steps_per_period`: fixed steps per forcing period (keep it fixed across a
      Gamma scan so that the discretised map does not jump).
    - `method`: ``"rk3"`` (Bogacki-Shampine, as ``jgran.solve``'s rk3) or ``"euler"``.

    Vectors hold rho, then vx, then vz, each raveled (``ravel_pytree(State)``'s
    order). ``params`` is an argument of every call; the compiled functions are
    module-level and shared by every PeriodMap of the same grid shape, step
    count and method (no recompilation when numbers change).
    """

    def __init__(self, grid: Grid, steps_per_period: int, method: str = "rk3"):
        if method not in _TABLEAUX:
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

    def _newton_solve(self, y, params, r, tol, restart, maxiter):
        return _newton_step_jit(jnp.asarray(y), params, self.grid, r, tol, restart=restart, maxiter=maxiter,
                                **self._kw)


# ----------------------------------------------------------------------------------------------
# periodic state
# ----------------------------------------------------------------------------------------------


@dataclasses.dataclass
class PeriodicState:
    """A time-periodic state y = P(y) and how it was found."""

    y: np.ndarray  # flattened state at phase 0 (t = 0 mod the period)
    state: State
    spinup_periods: int
    spinup_residual: float  # |P(y) - y| / |y| after the spin-up, before Newton
    residuals: list  # |P(y) - y| / |y| at each Newton iterate (first = after spin-up)
    linear_residuals: list  # relative GMRES residual of each Newton step
    converged: bool
    seconds: float

    def to_dict(self) -> dict:
        return {
            "spinup_periods": self.spinup_periods,
            "spinup_residual": self.spinup_residual,
            "newton_residuals": [float(r) for r in self.residuals],
            "gmres_residuals": [float(r) for r in self.linear_residuals],
            "converged": bool(self.converged),
            "seconds": self.seconds,
        }


def find_periodic_state(pm: PeriodMap, params: Params, y0, *, spinup_periods: int = 200, tol: float = 1e-11,
                        max_newton: int = 8, gmres_tol: float = 1e-9, restart: int = 40,
                        maxiter: int = 4, symmetrise: bool = False) -> PeriodicState:
    """Spin up for `spinup_periods` periods from `y0`, then Newton-shooting on P(y) - y = 0.

    Each Newton step solves ``(Pi (M - I) Pi + m m^T/|m|^2) dy = -(P(y) - y)`` by GMRES
    (matrix-free, ``jax.jvp`` of the period map); the mass of `y0` is kept.
    Stops when ``|P(y) - y| / |y| < tol``. Works whether or not the periodic
    state is stable (an unstable one is still a root of P(y) - y).
    With `symmetrise`, the spun-up state is replaced by its mirror-symmetric part before
    Newton (the period map commutes with the mirror, so Newton then stays on the
    symmetric branch: the basic state whose symmetry-breaking modes are wanted).
    """
    t_start = time.perf_counter()
    y = band(jnp.asarray(y0), pm.grid)  # (periodic box: the state lives in the dealiased band)
    if spinup_periods > 0:
        y = pm.iterate(y, params, int(spinup_periods))
    if symmetrise:
        y = 0.5 * (y + pm.mirror_vector(y))
    residuals, lin = [], []
    converged = False
    spin_res = None
    for it in range(max_newton + 1):
        py = pm.apply(y, params)
        r = py - y
        r = pm.project_mass(r)  # removes the rounding drift of the mass (exactly 0 in exact arithmetic)
        rel = float(jnp.linalg.norm(r) / jnp.linalg.norm(y))
        if not np.isfinite(rel):
            break
        residuals.append(rel)
        if spin_res is None:
            spin_res = rel
        if rel < tol:
            converged = True
            break
        if it == max_newton:
            break
        d, lres = pm._newton_solve(y, params, r, gmres_tol, restart=restart, maxiter=maxiter)
        lin.append(float(lres))
        y = y + d
    return PeriodicState(
        y=np.asarray(y), state=pm.unflatten(y), spinup_periods=int(spinup_periods),
        spinup_residual=float(spin_res if spin_res is not None else np.nan), residuals=residuals,
        linear_residuals=lin, converged=converged, seconds=time.perf_counter() - t_start,
    )


# ----------------------------------------------------------------------------------------------
# Floquet multipliers
# ----------------------------------------------------------------------------------------------


@dataclasses.dataclass
class Multipliers:
    """Leading Floquet multipliers of one symmetry class (zero-mass subspace)."""

    symmetry: str  # "symmetric", "antisymmetric" or "all"
    values: np.ndarray  # complex, sorted by decreasing modulus
    vectors: np.ndarray  # (size, k) complex eigenvectors (columns)
    matvecs: int


def floquet_multipliers(pm: PeriodMap, params: Params, y, *, k: int = 8, symmetry: str = "all",
                        ncv: int | None = None, tol: float = 1e-10, seed: int = 0) -> Multipliers:
    """The `k` largest-modulus eigenvalues of the monodromy operator dP/dy at `y`, restricted to
    the zero-mass subspace (and to one mirror-symmetry class if `symmetry` is "symmetric" or
    "antisymmetric"; `y` must then be mirror symmetric).

    ARPACK (``scipy.sparse.linalg.eigs``, which="LM") with a jitted ``jvp`` as matvec.
    """
    if symmetry not in ("all", "symmetric", "antisymmetric"):
        raise ValueError("symmetry must be 'all', 'symmetric' or 'antisymmetric'")
    yj = jnp.asarray(y)
    count = [0]

    def matvec(u):
        count[0] += 1
        u = np.asarray(u).reshape(-1)
        if np.iscomplexobj(u):
            uu = jnp.stack([jnp.asarray(u.real), jnp.asarray(u.imag)])
            out = np.asarray(pm.monodromy_many(yj, params, uu, symmetry))
            return out[0] + 1j * out[1]
        return np.asarray(pm.monodromy(yj, params, jnp.asarray(u), symmetry))

    def project(u):
        return pm.project(jnp.asarray(u), symmetry)

    n = pm.size
    A = spla.LinearOperator((n, n), matvec=matvec, dtype=float)
    rng = np.random.default_rng(seed)
    v0 = np.asarray(project(jnp.asarray(rng.standard_normal(n))))
    ncv = ncv or min(n - 1, max(2 * k + 1, 30))
    vals, vecs = spla.eigs(A, k=k, which="LM", v0=v0, ncv=ncv, tol=tol, maxiter=5000)
    order = np.argsort(-np.abs(vals))
    return Multipliers(symmetry=symmetry, values=vals[order], vectors=vecs[:, order], matvecs=count[0])


def periodic_mean_flow(pm: PeriodMap, params: Params, y) -> dict:
    """Mean flow of a periodic state: the one-period mean mass flux (exactly divergence-free when
    P(y) = y), its streamfunction, amplitude max|psi| and rolls."""
    _, integ = pm.apply_integrals(jnp.asarray(y), params)
    jx = integ[1] / params.period
    psi = np.asarray(streamfunction(jx, pm.grid))
    rolls = find_rolls(psi, pm.grid)
    return {
        "amplitude": float(convection_amplitude(jnp.asarray(psi))),
        "lid_residual": float(lid_residual(jnp.asarray(psi))),
        "n_rolls": len(rolls),
        "psi": psi,
    }


def crossing_kind(mu: complex, tol: float = 1e-6) -> str:
    """How a multiplier would cross the unit circle: "+1" (real positive: steady bifurcation of the
    periodic state, e.g. a pitchfork), "-1" (real negative: period doubling) or "complex pair"."""
    if abs(mu.imag) > tol * max(abs(mu), 1e-300):
        return "complex pair"
    return "+1" if mu.real > 0 else "-1"


def mode_info(pm: PeriodMap, params: Params, y, mu: complex, vec, min_fraction: float = 0.05) -> dict:
    """Describe a Floquet mode: multiplier, how it would cross, mirror symmetry, where its
    amplitude sits, and the streamfunction of its one-period mean mass flux.

    Phase-independent numbers (fractions of |vec|^2 in rho, vx, vz; heights of the peaks of
    |d rho| and |d vx| averaged over x; sign changes of d vx along x at that height) come from
    the complex eigenvector. The flux streamfunction is that of the linearised one-period flux
    integral (``jvp``) along the real part of the phase-fixed eigenvector: it is divergence-free,
    and its rolls meaningful, only for a real multiplier near +1 (``psi_lid_residual`` small);
    for a complex pair it is reported as is, with its lid residual.
    """
    grid = pm.grid
    vec = np.asarray(vec)
    vec = vec / np.linalg.norm(vec)
    if np.iscomplexobj(vec):
        k = int(np.argmax(np.abs(vec)))  # fix the phase: the largest component real
        vec = vec * np.exp(-1j * np.angle(vec[k]))
        real = np.real(vec)
    else:
        real = vec
    real = real / np.linalg.norm(real)
    svec = np.asarray(pm.mirror_vector(jnp.asarray(real)))
    parity = float(np.dot(svec, real))
    s = pm.unflatten(jnp.asarray(real))
    n1 = pm.n_rho
    n2 = n1 + int(np.prod(grid.shapes["vx"]))
    mag = np.abs(vec)
    fr = [float(np.sum(mag[:n1] ** 2)), float(np.sum(mag[n1:n2] ** 2)), float(np.sum(mag[n2:] ** 2))]
    arho = mag[:n1].reshape(grid.shapes["rho"])
    avx = mag[n1:n2].reshape(grid.shapes["vx"])
    zc = grid.z_centres()
    j_vx = int(np.argmax(np.sqrt(np.mean(avx**2, axis=0))))
    j_rho = int(np.argmax(np.sqrt(np.mean(arho**2, axis=0))))
    row = np.asarray(s.vx)[:, j_vx]
    row = row[np.abs(row) > 1e-3 * np.max(np.abs(row))]
    sign_changes = int(np.sum(np.diff(np.sign(row)) != 0))
    _, dinteg = pm.jvp_integrals(jnp.asarray(y), params, jnp.asarray(real))
    period = float(params.period)
    djx = np.asarray(dinteg[1]) / period
    psi = np.asarray(streamfunction(jnp.asarray(djx), grid))
    rolls = find_rolls(psi, grid, min_fraction)
    amp = float(convection_amplitude(jnp.asarray(psi)))
    arg = float(np.angle(mu))
    return {
        "multiplier": [float(np.real(mu)), float(np.imag(mu))],
        "modulus": float(abs(mu)),
        "argument": arg,
        "frequency": abs(arg) * float(params.omega) / (2 * np.pi),  # angular frequency of the mode (box frame)
        "crossing": crossing_kind(mu),
        "mirror_parity": parity,
        "symmetry": "symmetric" if parity > 0.5 else ("antisymmetric" if parity < -0.5 else "mixed"),
        "fractions_rho_vx_vz": fr,
        "z_peak_vx": float(zc[j_vx]),
        "z_peak_rho": float(zc[j_rho]),
        "vx_sign_changes_along_x": sign_changes,
        "n_rolls": len(rolls),
        "rolls": [dataclasses.asdict(r) for r in rolls],
        "psi_amplitude": amp,
        "psi_lid_residual": float(lid_residual(jnp.asarray(psi))),
        "_psi": psi,
        "_state": s,
    }


# ----------------------------------------------------------------------------------------------
# Gamma scan, onset by bisection, and the report for the command line
# ----------------------------------------------------------------------------------------------


def _leading(pm, params, y, k, classes):
    out = {}
    for sym in classes:
        out[sym] = floquet_multipliers(pm, params, y, k=k, symmetry=sym)
    return out


def _max_modulus(mults: dict) -> tuple[float, str]:
    best, which = -1.0, ""
    for sym, M in mults.items():
        a = float(np.abs(M.values[0]))
        if a > best:
            best, which = a, sym
    return best, which


def _pairs(values, n):
    return [[float(np.real(v)), float(np.imag(v))] for v in values[:n]]


def onset(grid: Grid, params: Params, gammas: Sequence[float], *, state0: State | None = None,
          mean_density: float = 0.35, steps_per_period: int | None = None, method: str | None = None, k: int = 6,
          spinup_periods: int = 100, bisect_tol: float = 1e-3, newton_tol: float = 1e-11,
          symmetry_classes: Sequence[str] = ("symmetric", "antisymmetric"), n_report: int = 6,
          progress=None, return_state: bool = False):
    """Exact Floquet onset of the discretised model: scan `gammas` (ascending), then bisect.

    At each Gamma the symmetric time-periodic state is found (spin-up from the
    previous one, then Newton-shooting) and its leading multipliers are computed
    in each mirror-symmetry class, on the zero-mass subspace (the neutral mass
    multiplier 1 is excluded by construction). The onset Gamma_c is where the
    largest |multiplier| first crosses 1; it is refined by bisection to
    `bisect_tol`, continuing the periodic state by Newton from the stable side
    (Newton converges on the unstable branch as well). `steps_per_period` is
    fixed for the whole scan (by default from `jgran.solve.choose_steps_per_period`
    at the largest Gamma), so the discrete map is one smooth family in Gamma.

    **Returns:** a JSON-able dict; ``gamma_c`` is None when no multiplier leaves
    the unit circle in the scanned range (then ``max_modulus`` and where it was
    reached say how close it came, and ``least_stable_mode`` describes that
    mode); ``unstable_at_start`` is True when the first Gamma is already unstable.
    With `return_state`, ``(report, y)`` with y the flattened periodic state at
    the upper end of the final bisection bracket (None without a crossing), for
    `onset_sensitivity`.
    """
    from ..integrate.solve import choose_steps_per_period, default_method

    method = default_method(grid) if method is None else method
    t_start = time.perf_counter()
    gammas = [float(g) for g in gammas]
    if not gammas or any(b <= a for a, b in zip(gammas, gammas[1:])):
        raise ValueError("gammas must be a non-empty ascending list")
    if state0 is None:
        state0 = initial_state(grid, mean_density=mean_density, noise=0.0)
    if steps_per_period is None:
        steps_per_period, _ = choose_steps_per_period(method, dataclasses_replace(params, gamma=max(gammas)), grid,
                                                      state0)
    pm = PeriodMap(grid, int(steps_per_period), method)

    def with_gamma(g):
        return dataclasses_replace(params, gamma=g)

    def analyse(g, y, spin):
        p = with_gamma(g)
        ps = find_periodic_state(pm, p, y, spinup_periods=spin, tol=newton_tol, symmetrise=True)
        if not ps.converged:
            return ps, None, None
        mults = _leading(pm, p, ps.y, k, symmetry_classes)
        return ps, mults, _max_modulus(mults)

    scan = []
    y = pm.flatten(state0)
    prev = None  # (gamma, y, mods) of the last stable point
    bracket = None
    best = None  # (max modulus, gamma, y, mults) over the scan
    for g in gammas:
        ps, mults, mm = analyse(g, y, spinup_periods)
        entry = {"gamma": g, "periodic_state": ps.to_dict()}
        if mults is None:
            entry["error"] = "periodic state not found (spin-up blew up or Newton did not converge)"
            scan.append(entry)
            if progress:
                progress(entry)
            continue
        flow = periodic_mean_flow(pm, with_gamma(g), ps.y)
        entry.update(
            mean_flow_amplitude=flow["amplitude"], mean_flow_n_rolls=flow["n_rolls"],
            mean_flow_lid_residual=flow["lid_residual"],
            max_modulus=mm[0], max_class=mm[1],
            multipliers={s: _pairs(M.values, n_report) for s, M in mults.items()},
            moduli={s: [float(abs(v)) for v in M.values[:n_report]] for s, M in mults.items()},
        )
        scan.append(entry)
        if progress:
            progress(entry)
        if best is None or mm[0] > best[0]:
            best = (mm[0], g, ps.y, mults)
        if mm[0] >= 1.0 and prev is not None and bracket is None:
            bracket = (prev, (g, ps.y, mm))
            break
        if mm[0] < 1.0:
            prev = (g, ps.y, mm)
        y = jnp.asarray(ps.y)

    out = {
        "method": "floquet",
        "gammas": gammas,
        "grid": {"nx": grid.nx, "nz": grid.nz, "dx": float(grid.dx), "dz": float(grid.dz),
                 "x_boundary": grid.x_boundary, "z_boundary": grid.z_boundary, "scheme": grid.scheme,
                 "precision": str(np.asarray(grid.dx).dtype)},
        "time_stepping": {"method": method, "steps_per_period": int(steps_per_period)},
        "mass_mode": "excluded: restricted to the zero-mass-perturbation subspace (neutral multiplier 1)",
        "scan": scan,
    }
    ok = [e for e in scan if "max_modulus" in e]
    if ok:
        top = max(ok, key=lambda e: e["max_modulus"])
        out["max_modulus"] = top["max_modulus"]
        out["max_modulus_gamma"] = top["gamma"]
    if bracket is None:
        out["gamma_c"] = None
        if best is not None:
            _, g_b, y_b, mults_b = best
            _, cls = _max_modulus(mults_b)
            Mb = mults_b[cls]
            info = mode_info(pm, with_gamma(g_b), y_b, complex(Mb.values[0]), Mb.vectors[:, 0])
            psi = info.pop("_psi")
            info.pop("_state")
            info.update(symmetry_class=cls, gamma=g_b, psi=psi.tolist())
            out["least_stable_mode"] = info
        if ok and ok[0]["max_modulus"] >= 1.0:
            out["unstable_at_start"] = True
            out["result"] = (
                f"already unstable at the first Gamma = {ok[0]['gamma']:g} (|multiplier| {ok[0]['max_modulus']:.6f}): "
                f"the crossing, if any, lies below the scanned range; largest |multiplier| {out['max_modulus']:.6f} "
                f"at Gamma = {out['max_modulus_gamma']:g}"
            )
        elif ok:
            out["unstable_at_start"] = False
            out["result"] = (
                f"no multiplier leaves the unit circle for Gamma in [{ok[0]['gamma']:g}, {ok[-1]['gamma']:g}]; "
                f"largest |multiplier| {out['max_modulus']:.6f} at Gamma = {out['max_modulus_gamma']:g}"
            )
        else:
            out["result"] = "no periodic state found"
        out["seconds"] = time.perf_counter() - t_start
        return (out, None) if return_state else out

    (g_lo, y_lo, m_lo), (g_hi, y_hi, m_hi) = bracket
    history = [(g_lo, m_lo[0]), (g_hi, m_hi[0])]
    while g_hi - g_lo > bisect_tol:
        g_mid = 0.5 * (g_lo + g_hi)
        ps, mults, mm = analyse(g_mid, jnp.asarray(y_lo), 0)
        if mults is None:  # Newton failed from the stable side: try from the other side
            ps, mults, mm = analyse(g_mid, jnp.asarray(y_hi), 0)
            if mults is None:
                break
        history.append((g_mid, mm[0]))
        if mm[0] < 1.0:
            g_lo, y_lo, m_lo = g_mid, ps.y, mm
        else:
            g_hi, y_hi, m_hi = g_mid, ps.y, mm
    # linear interpolation of |mu| - 1 inside the final bracket
    gamma_c = g_lo + (1.0 - m_lo[0]) * (g_hi - g_lo) / max(m_hi[0] - m_lo[0], 1e-300)
    p_c = with_gamma(g_hi)
    mults_c = _leading(pm, p_c, y_hi, k, symmetry_classes)
    _, cls = _max_modulus(mults_c)
    M = mults_c[cls]
    info = mode_info(pm, p_c, y_hi, complex(M.values[0]), M.vectors[:, 0])
    psi = info.pop("_psi")
    info.pop("_state")
    info["symmetry_class"] = cls
    info["gamma"] = g_hi
    info["psi"] = psi.tolist()
    out.update(
        unstable_at_start=False,
        gamma_c=float(gamma_c),
        gamma_c_bracket=[float(g_lo), float(g_hi)],
        bisection=[[float(a), float(b)] for a, b in history],
        critical_mode=info,
        leading_multipliers_at_onset={s: _pairs(Mv.values, n_report) for s, Mv in mults_c.items()},
        result=_crossing_sentence(gamma_c, info),
        seconds=time.perf_counter() - t_start,
    )
    return (out, np.asarray(y_hi)) if return_state else out


def _crossing_sentence(gamma_c: float, info: dict) -> str:
    article = "an" if info["symmetry"][0] in "aeiou" else "a"
    head = f"Gamma_c = {gamma_c:.4f}: {article} {info['symmetry']} mode crosses the unit circle "
    if info["crossing"] == "complex pair":
        return head + (f"as a complex pair (Neimark-Sacker), arg {abs(info['argument']):.4f} rad per period "
                       "(a new frequency, generically incommensurate with the forcing)")
    if info["crossing"] == "-1":
        return head + "at -1 (period doubling)"
    return head + f"at +1 ({info['n_rolls']} rolls in the mean flux of the mode)"


def dataclasses_replace(params: Params, **changes) -> Params:
    """A copy of `params` with some numbers changed (Params is an equinox Module)."""
    import equinox as eqx

    names = list(changes)
    return eqx.tree_at(lambda p: [getattr(p, n) for n in names], params,
                       [jnp.asarray(changes[n], dtype=float) for n in names])


def _set_param(params: Params, name: str, value) -> Params:
    """`params` with one number changed (`jgran.params.with_number`)."""
    from ..core.params import with_number

    return with_number(params, name, value)


def onset_sensitivity(grid: Grid, params: Params, gamma_c: float, y_c, names: Sequence[str] = ("tau",), *,
                      steps_per_period: int, method: str = "rk3", symmetry: str = "antisymmetric",
                      rel_step: float = 1e-2, k: int = 4, newton_tol: float = 1e-11) -> dict:
    """dGamma_c/dp by implicit differentiation of |mu_1|(Gamma, p) = 1, the partial derivatives
    taken by central finite differences of the Floquet computation at the onset.

    ``dGamma_c/dp = -(d|mu_1|/dp) / (d|mu_1|/dGamma)``. Each evaluation re-finds the periodic
    state by Newton from `y_c` (the periodic state at Gamma_c) and recomputes the leading
    multiplier of the critical symmetry class. Only meaningful where |mu_1| is smooth in its
    arguments (e.g. a smoothed cutoff law; with the sharp cutoff it is not, see docs/floquet.md).
    """
    pm = PeriodMap(grid, int(steps_per_period), method)
    base = _set_param(params, "gamma", gamma_c)

    def modulus(p):
        ps = find_periodic_state(pm, p, y_c, spinup_periods=0, tol=newton_tol, symmetrise=True)
        if not ps.converged:
            raise RuntimeError("Newton did not converge near the onset")
        return float(np.abs(floquet_multipliers(pm, p, ps.y, k=k, symmetry=symmetry).values[0]))

    def partial(p, name, value):
        h = rel_step * max(abs(value), 1e-3)
        up, down = modulus(_set_param(p, name, value + h)), modulus(_set_param(p, name, value - h))
        return (up - down) / (2 * h), h

    d_gamma, h_gamma = partial(base, "gamma", gamma_c)
    out = {"gamma_c": float(gamma_c), "dmu_dgamma": d_gamma, "gamma_step": h_gamma, "parameters": {}}
    for name in names:
        value = float(np.asarray(getattr(params, name) if hasattr(params, name) else getattr(params.law, name)))
        d_p, h_p = partial(base, name, value)
        out["parameters"][name] = {
            "value": value,
            "step": h_p,
            "dmu_dp": d_p,
            "dgamma_c_dp": -d_p / d_gamma,
        }
    return out
