"""What the continuation continues: a residual F(x, p) = 0 whose roots are fixed points of a map
(the period map of model B, or a small test map), its bordered Newton systems, and the stability
(multipliers by mirror-symmetry class) of a root.

Two kinds share one interface (`Problem`), so that the predictor-corrector, the step control, the
detection and the location of bifurcations (`branch.py`, `bifurcations.py`) are the same code for
both:

- `PeriodicProblem`: the time-periodic state of model B, y = P(y; p) with P the period map of
  `jgran.analysis.floquet` (the fixed-step scheme of `jgran.integrate.solve`), its mass held fixed and, on
  the symmetric branch, its mirror symmetry imposed, as `find_periodic_state` does. The bordered
  systems are solved matrix-free by GMRES (products by one `jax.jvp` in (y, p) together).
- `MapProblem`: a small map x -> P(x, p) given as a JAX function (a forced ODE's period map, the
  logistic map, ...), with dense Jacobians; the analytic test problems of the tests use it.
"""

from __future__ import annotations

import dataclasses
from functools import partial
from typing import Callable

import jax
import jax.numpy as jnp
import numpy as np

from ...core.params import Params, number_path, with_number
from ..floquet import Multipliers, PeriodMap, crossing_kind, floquet_multipliers, mode_info, periodic_mean_flow
from ..floquet.multipliers import leading_eigenvalues
from ..floquet.period_map import flatten_state, integrate_periods, project_class, unflatten_state

# ---------------------------------------------------------------------------------------------------------------
# jitted bordered systems, shared by every problem with the same residual function (static, hashable)
# ---------------------------------------------------------------------------------------------------------------


@partial(jax.jit, static_argnames=("fun",))
def _residual(fun, x, p, args):
    return fun(x, p, args)


def _bordered_op(fun, x, p, args, tx, tp, w):
    """z = (dx, dp) -> (dF/dx dx + dF/dp dp, w tx.dx + tp dp): one jvp in (x, p) together."""

    def op(z):
        dx, dp = z[:-1], z[-1]
        _, jz = jax.jvp(lambda xx, pp: fun(xx, pp, args), (x, p), (dx, dp))
        return jnp.concatenate([jz, (w * jnp.dot(tx, dx) + tp * dp)[None]])

    return op


@partial(jax.jit, static_argnames=("fun", "restart", "maxiter"))
def _bordered_gmres(fun, x, p, args, tx, tp, w, rhs, tol, restart, maxiter):
    op = _bordered_op(fun, x, p, args, tx, tp, w)
    z, _ = jax.scipy.sparse.linalg.gmres(op, rhs, tol=tol, atol=0.0, restart=restart, maxiter=maxiter,
                                         solve_method="batched")
    res = jnp.linalg.norm(op(z) - rhs) / jnp.maximum(jnp.linalg.norm(rhs), 1e-300)
    return z, res


@partial(jax.jit, static_argnames=("fun",))
def _bordered_matrix(fun, x, p, args, tx, tp, w):
    jx = jax.jacfwd(fun, argnums=0)(x, p, args)
    jp = jax.jacfwd(fun, argnums=1)(x, p, args)
    top = jnp.concatenate([jx, jp[:, None]], axis=1)
    return jnp.concatenate([top, jnp.concatenate([w * tx, jnp.atleast_1d(tp)])[None]], axis=0)


@partial(jax.jit, static_argnames=("fun",))
def _jacobian_x(fun, x, p, args):
    return jax.jacfwd(fun, argnums=0)(x, p, args)


class Problem:
    """The interface of a continuation problem (subclasses fill it).

    - `fun(x, p, args)`: the residual, a pure JAX function (hashable: it is a static argument of
      the compiled bordered solves); `args` its pytree of fixed data.
    - `classes`: the symmetry classes whose multipliers are computed ("all", or "symmetric" and
      "antisymmetric"); `symmetric`: whether x is kept mirror-symmetric (projected after each
      Newton update).
    - `weight`: the weight of the state in the arclength, theta / size (the parameter has 1).
    """

    fun: Callable
    args: object
    size: int
    classes: tuple
    symmetric: bool = False
    theta: float = 1.0
    periods: int = 1

    @property
    def weight(self) -> float:
        return float(self.theta) / self.size

    def residual(self, x, p):
        return _residual(self.fun, jnp.asarray(x), jnp.asarray(p, dtype=float), self.args)

    def relative_residual(self, x, p) -> float:
        return self.relative(self.residual(x, p), x)

    def relative(self, r, x) -> float:
        """The convergence measure of a residual r at x: |r| / max(|x|, 1)."""
        return float(np.linalg.norm(np.asarray(r)) / max(np.linalg.norm(np.asarray(x)), 1.0))

    def solve_bordered(self, x, p, tx, tp, rhs_x, rhs_p):
        """Solve [[F_x, F_p], [w tx^T, tp]] (dx, dp) = (rhs_x, rhs_p); returns (dx, dp, relative residual)."""
        raise NotImplementedError

    def symmetrise(self, x):
        return x

    def multipliers(self, x, p) -> dict:
        """{class: Multipliers} at a root (values sorted by decreasing modulus)."""
        raise NotImplementedError

    def describe(self, x, p) -> dict:
        """Numbers recorded at each branch point (the amplitude first)."""
        return {"amplitude": float(np.max(np.abs(np.asarray(x))))}

    def check(self, x, p) -> str | None:
        """Why (x, p) lies outside the model's range, or None."""
        if not np.all(np.isfinite(np.asarray(x))) or not np.isfinite(p):
            return "the state holds non-finite values"
        return None

    def step_check(self, x, p) -> str | None:
        """Why the problem's fixed time step is unstable at (x, p), or None (maps without a step: None)."""
        return None

    def mode(self, x, p, mu, vec, cls) -> dict:
        """A description of a critical mode (symmetry class, where its norm sits)."""
        return {"symmetry_class": cls}

    def mirror(self, x):
        raise ValueError("this problem has no mirror symmetry")

    def variant(self, *, symmetric: bool | None = None, periods: int | None = None) -> "Problem":
        """The same problem without (or with) the symmetry, or over `periods` periods (branch switching)."""
        raise NotImplementedError

    # a second number q (two-parameter continuation, gradients of special points: two_param.py, gradients.py)

    def second_setter(self, name: str) -> Callable:
        """A hashable `(args, q) -> args` that sets the second number `name` in `args`."""
        raise NotImplementedError

    def second_value(self, name: str) -> float:
        """The value of the second number `name` in this problem."""
        raise NotImplementedError

    def with_second(self, name: str, q: float) -> "Problem":
        """The same problem with the second number `name` set to q (mass and settings kept)."""
        raise NotImplementedError


# ---------------------------------------------------------------------------------------------------------------
# small maps with dense Jacobians
# ---------------------------------------------------------------------------------------------------------------


@dataclasses.dataclass(frozen=True)
class _Iterated:
    """x -> P^k(x, p) - x (hashable, so a static argument)."""

    step: Callable
    k: int

    def __call__(self, x, p, args):
        y = x
        for _ in range(self.k):
            y = self.step(y, p, args)
        return y - x


@dataclasses.dataclass(frozen=True)
class SetKey:
    """(args, q) -> args with args[name] = q: a MapProblem's second number (args a dict of numbers)."""

    name: str

    def __call__(self, args, q):
        return {**args, self.name: q}


@dataclasses.dataclass(frozen=True)
class SetNumber:
    """(args, q) -> args with the Params number `name` = q: a PeriodicProblem's second number."""

    name: str

    def __call__(self, args, q):
        params, grid, rho_bar = args
        return (with_number(params, self.name, q), grid, rho_bar)


def _class_basis(S: np.ndarray, cls: str) -> np.ndarray:
    n = S.shape[0]
    if cls == "all":
        return np.eye(n)
    P = 0.5 * (np.eye(n) + (S if cls == "symmetric" else -S))
    u, s, _ = np.linalg.svd(P)
    return u[:, s > 0.5]


class MapProblem(Problem):
    """Fixed points x = P^periods(x, p) of a small map `step(x, p, args)` (a pure JAX function of a
    1-D array x and a scalar p; a module-level function, so that compiles are shared).

    `mirror`: an optional (n, n) matrix S of a symmetry (P(S x) = S P(x)); with `symmetric`, x is
    kept in S x = x and the multipliers are split into the symmetric and antisymmetric classes.
    Dense Jacobians (jax.jacfwd): for problems of a few dozen unknowns.
    """

    def __init__(self, step: Callable, size: int, args=(), *, mirror=None, symmetric: bool = False, periods: int = 1,
                 theta: float = 1.0, amplitude: Callable | None = None):
        if symmetric and mirror is None:
            raise ValueError("symmetric=True needs the mirror matrix")
        self.step, self.size, self.args = step, int(size), args
        self.S = None if mirror is None else np.asarray(mirror, dtype=float)
        self.symmetric, self.periods, self.theta = bool(symmetric), int(periods), float(theta)
        self.fun = _Iterated(step, self.periods)
        self.classes = ("symmetric", "antisymmetric") if self.symmetric else ("all",)
        self._amplitude = amplitude

    def solve_bordered(self, x, p, tx, tp, rhs_x, rhs_p):
        A = np.asarray(_bordered_matrix(self.fun, jnp.asarray(x), jnp.asarray(p, dtype=float), self.args,
                                        jnp.asarray(tx), jnp.asarray(tp, dtype=float), self.weight))
        rhs = np.concatenate([np.asarray(rhs_x), [float(rhs_p)]])
        # on the symmetric branch (symmetric x, border and right-hand side) solve in the symmetric
        # subspace: there F_x stays regular at a pitchfork, where the full one is singular
        B = np.eye(self.size + 1)
        if self.symmetric:
            Q = _class_basis(self.S, "symmetric")
            B = np.block([[Q, np.zeros((self.size, 1))], [np.zeros((1, Q.shape[1])), np.ones((1, 1))]])
        try:
            z = B @ np.linalg.solve(B.T @ A @ B, B.T @ rhs)
        except np.linalg.LinAlgError:
            z = np.full_like(rhs, np.nan)
        res = float(np.linalg.norm(A @ z - rhs) / max(np.linalg.norm(rhs), 1e-300))
        return z[:-1], float(z[-1]), res

    def symmetrise(self, x):
        return 0.5 * (np.asarray(x) + self.S @ np.asarray(x)) if self.symmetric else x

    def mirror(self, x):
        if self.S is None:
            raise ValueError("this problem has no mirror symmetry")
        return self.S @ np.asarray(x)

    def multipliers(self, x, p) -> dict:
        M = np.asarray(_jacobian_x(self.fun, jnp.asarray(x), jnp.asarray(p, dtype=float), self.args)) + np.eye(self.size)
        out = {}
        for cls in self.classes:
            Q = _class_basis(self.S if self.S is not None else np.eye(self.size), cls)
            vals, w = np.linalg.eig(Q.T @ M @ Q)
            order = np.argsort(-np.abs(vals))
            out[cls] = Multipliers(symmetry=cls, values=vals[order], vectors=Q @ w[:, order], matvecs=0)
        return out

    def describe(self, x, p) -> dict:
        x = np.asarray(x)
        amp = float(self._amplitude(x)) if self._amplitude is not None else float(np.max(np.abs(x)))
        return {"amplitude": amp}

    def mode(self, x, p, mu, vec, cls) -> dict:
        v = np.real(np.asarray(vec))
        out = {"symmetry_class": cls, "crossing": crossing_kind(complex(mu))}
        if self.S is not None and np.linalg.norm(v) > 0:
            v = v / np.linalg.norm(v)
            out["mirror_parity"] = float(v @ self.S @ v)
        return out

    def _check_second(self, name):
        if not isinstance(self.args, dict) or name not in self.args:
            keys = sorted(self.args) if isinstance(self.args, dict) else []
            raise ValueError(f"second number {name!r}: give the map's args as a dict of named numbers that holds it "
                             f"(args = {{{name!r}: value, ...}}; this map's args have {keys or 'no names'})")

    def second_setter(self, name):
        self._check_second(name)
        return SetKey(name)

    def second_value(self, name):
        self._check_second(name)
        return float(self.args[name])

    def with_second(self, name, q):
        self._check_second(name)
        new = self.variant()
        new.args = {**self.args, name: jnp.asarray(q, dtype=float)}
        return new

    def variant(self, *, symmetric=None, periods=None):
        return MapProblem(self.step, self.size, self.args, mirror=self.S,
                          symmetric=self.symmetric if symmetric is None else symmetric,
                          periods=self.periods if periods is None else periods, theta=self.theta,
                          amplitude=self._amplitude)


# ---------------------------------------------------------------------------------------------------------------
# the periodic state of model B
# ---------------------------------------------------------------------------------------------------------------


@dataclasses.dataclass(frozen=True)
class PeriodResidual:
    """F(y, p) = Pi (P^periods(y; params with `name` = p) - y) + (mean rho - rho_bar) on the rho entries.

    Pi is the floquet package's projection onto the zero-mass subspace (and, in a laterally
    periodic box, onto the dealiased band). Its Jacobian is (Pi (M - I)) plus the mass row, which
    is non-singular unless a multiplier of the zero-mass subspace is exactly 1, as the Newton
    operator of `find_periodic_state` (there with Pi on both sides; the two agree on that subspace)."""

    name: str
    steps_per_period: int
    method: str
    periods: int = 1

    def __call__(self, y, p, args):
        params, grid, rho_bar = args
        state, _ = integrate_periods(unflatten_state(y, grid), with_number(params, self.name, p), grid,
                                     self.steps_per_period, self.periods, self.method)
        r = project_class(flatten_state(state) - y, grid, (1.0, 0.0))
        n_rho = grid.nx * grid.nz
        return r.at[:n_rho].add(jnp.mean(y[:n_rho]) - rho_bar)


@partial(jax.jit, static_argnames=("fun", "cls"))
def _monodromy_class(fun, y, p, args, u, cls):
    """Pi M Pi u on a class, M the monodromy of P^periods: dF u + u on the zero-mass subspace."""
    grid = args[1]
    ab = {"all": (1.0, 0.0), "symmetric": (0.5, 0.5), "antisymmetric": (0.5, -0.5)}[cls]
    pu = project_class(u, grid, ab)
    _, ju = jax.jvp(lambda yy: fun(yy, p, args), (y,), (pu,))
    return project_class(ju + pu, grid, ab)


def unstable_step(method: str, params, grid, state, steps_per_period: int):
    """`steps_per_period` fixed steps a period against the stability estimate of `jgran run` at these
    numbers and state: None where stable, else (dt, the stable limit, the count a run would choose)."""
    from ...integrate.solve import member_steps

    need, limits = member_steps(method, params, grid, state)
    dt = float(params.period) / int(steps_per_period)
    limit = float(np.min(limits))
    return None if dt <= limit else (dt, limit, int(np.max(need)))


class PeriodicProblem(Problem):
    """The time-periodic state of model B in one Params number `name` (any scalar number: gamma,
    tau, mu, a law's beta, ...), on `grid`, with `steps_per_period` fixed steps of `method`.

    The mass is that of the first state given (`bind`); with `symmetric` (the basic state) the
    state is kept mirror-symmetric and the multipliers are computed in the symmetric and the
    antisymmetric class (`floquet_multipliers`); without, in the whole zero-mass space.
    `k`: multipliers per class. GMRES settings as `find_periodic_state`'s.
    """

    def __init__(self, grid, params: Params, name: str = "gamma", *, steps_per_period: int, method: str = "rk3",
                 symmetric: bool = True, periods: int = 1, k: int = 6, theta: float = 1.0, gmres_tol: float = 1e-9,
                 restart: int = 40, maxiter: int = 4, rho_bar: float | None = None, arpack_tol: float = 1e-10):
        from ...integrate.solve import check_method_scheme

        number_path(name, params)  # an unknown name: a ValueError listing the numbers there are
        check_method_scheme(method, grid)
        self.grid, self.params, self.name = grid, params, name.replace("-", "_")
        self.pm = PeriodMap(grid, int(steps_per_period), method)  # validates the method and steps
        self.steps_per_period, self.method = int(steps_per_period), method
        self.symmetric, self.periods, self.k, self.theta = bool(symmetric), int(periods), int(k), float(theta)
        self.gmres_tol, self.restart, self.maxiter, self.arpack_tol = gmres_tol, int(restart), int(maxiter), arpack_tol
        self.size = self.pm.size
        self.fun = PeriodResidual(self.name, self.steps_per_period, method, self.periods)
        self.classes = ("symmetric", "antisymmetric") if self.symmetric else ("all",)
        self.rho_bar = rho_bar
        self.args = None if rho_bar is None else (params, grid, jnp.asarray(rho_bar, dtype=float))
        self.limit_state = None  # the state the fixed step's stability is estimated from (`bind`)

    def bind(self, y0) -> "PeriodicProblem":
        """Hold the mass at that of `y0` (mean rho)."""
        rho_bar = float(np.mean(np.asarray(y0)[: self.pm.n_rho]))
        self.rho_bar = rho_bar
        self.args = (self.params, self.grid, jnp.asarray(rho_bar, dtype=float))
        self.limit_state = self.pm.unflatten(jnp.asarray(y0))
        return self

    def params_at(self, p) -> Params:
        return with_number(self.params, self.name, float(p))

    def residual(self, x, p):
        # the floquet package's compiled period map and projection (shared with find_periodic_state);
        # the same numbers as PeriodResidual, whose jvp the bordered solves take
        if self.periods != 1:
            return super().residual(x, p)
        y = jnp.asarray(x)
        r = self.pm.project_mass(self.pm.apply(y, self.params_at(p)) - y)
        return r.at[: self.pm.n_rho].add(jnp.mean(y[: self.pm.n_rho]) - self.rho_bar)

    def relative(self, r, x) -> float:
        # as find_periodic_state: |Pi (P(y) - y)| / |y|, and the mass error relative to the fill
        r, x = np.array(r), np.asarray(x)
        mass = abs(float(np.mean(x[: self.pm.n_rho])) - self.rho_bar) / abs(self.rho_bar)
        r[: self.pm.n_rho] -= np.mean(x[: self.pm.n_rho]) - self.rho_bar
        return max(float(np.linalg.norm(r) / max(np.linalg.norm(x), 1e-300)), mass)

    def solve_bordered(self, x, p, tx, tp, rhs_x, rhs_p):
        rhs = jnp.concatenate([jnp.asarray(rhs_x), jnp.asarray([float(rhs_p)])])
        z, res = _bordered_gmres(self.fun, jnp.asarray(x), jnp.asarray(p, dtype=float), self.args, jnp.asarray(tx),
                                 jnp.asarray(tp, dtype=float), self.weight, rhs, self.gmres_tol,
                                 restart=self.restart, maxiter=self.maxiter)
        z = np.asarray(z)
        return z[:-1], float(z[-1]), float(res)

    def mirror(self, x):
        return np.asarray(self.pm.mirror_vector(jnp.asarray(x)))

    def symmetrise(self, x):
        return 0.5 * (np.asarray(x) + self.mirror(x)) if self.symmetric else x

    def multipliers(self, x, p) -> dict:
        if self.periods == 1:  # the floquet package's Arnoldi, by class
            return {cls: floquet_multipliers(self.pm, self.params_at(p), x, k=self.k, symmetry=cls, tol=self.arpack_tol)
                    for cls in self.classes}
        return {cls: self._multipliers_iterated(x, p, cls) for cls in self.classes}

    def _multipliers_iterated(self, x, p, cls) -> Multipliers:
        """ARPACK on the monodromy of P^periods (a period-2 branch), as `floquet_multipliers` does for P."""
        y, pj = jnp.asarray(x), jnp.asarray(p, dtype=float)

        def matvec(u):
            if np.iscomplexobj(u):
                re = np.asarray(_monodromy_class(self.fun, y, pj, self.args, jnp.asarray(u.real), cls))
                im = np.asarray(_monodromy_class(self.fun, y, pj, self.args, jnp.asarray(u.imag), cls))
                return re + 1j * im
            return np.asarray(_monodromy_class(self.fun, y, pj, self.args, jnp.asarray(u), cls))

        v0 = np.asarray(self.pm.project(jnp.asarray(np.random.default_rng(0).standard_normal(self.size)), cls))
        return leading_eigenvalues(matvec, v0, self.k, cls, tol=self.arpack_tol)

    def _rho_range(self, x, params) -> tuple[float, float]:
        """min and max of rho over the whole orbit (every step of each of its `periods` periods)."""
        y, lo, hi = jnp.asarray(x), np.inf, -np.inf
        for k in range(self.periods):
            traj = self.pm.trajectory(y, params)
            lo, hi = min(lo, float(jnp.min(traj.rho))), max(hi, float(jnp.max(traj.rho)))
            if k + 1 < self.periods:
                y = self.pm.apply(y, params)
        return lo, hi

    def describe(self, x, p) -> dict:
        """The mean flow of the first period (for a period-2 orbit, of its first half: its lid
        residual then says how far from divergence-free it is), and rho's range over the orbit."""
        params = self.params_at(p)
        flow = periodic_mean_flow(self.pm, params, x)
        lo, hi = self._rho_range(x, params)
        return {"amplitude": flow["amplitude"], "n_rolls": flow["n_rolls"], "lid_residual": flow["lid_residual"],
                "rho_min": lo, "rho_max": hi}

    def check(self, x, p) -> str | None:
        reason = super().check(x, p)
        if reason:
            return reason
        rho_min, _ = self._rho_range(x, self.params_at(p))
        if not np.isfinite(rho_min) or rho_min <= 0:
            return (f"the density reaches {rho_min:.3g} <= 0 during the period at {self.name} = {p:.6g}: the periodic "
                    "state leaves the model's range (T/rho is singular at rho = 0)")
        return None

    def step_check(self, x, p) -> str | None:
        """`jgran run`'s stability check of the branch's fixed step at p, from the state the step was
        planned from (`bind`): why the step is unstable there, with what to do, or None."""
        state = self.limit_state if self.limit_state is not None else self.pm.unflatten(jnp.asarray(x))
        bad = unstable_step(self.method, self.params_at(p), self.grid, state, self.steps_per_period)
        if bad is None:
            return None
        dt, limit, need = bad
        return (f"the branch's fixed step {dt:.4g} ({self.steps_per_period} per period) is unstable at "
                f"{self.name} = {p:.6g}: the stable limit there is dt <= {limit:.4g}. To go on, continue from the "
                f"last point with at least {need} steps per period (jgran continue --from BRANCH.nc:end "
                "--steps-per-period N)")

    def mode(self, x, p, mu, vec, cls) -> dict:
        info = mode_info(self.pm, self.params_at(p), x, complex(mu), vec)
        info.pop("_state", None)
        psi = info.pop("_psi")
        info.pop("rolls", None)
        info.update(symmetry_class=cls, psi_shape=list(np.shape(psi)))
        return info

    def _check_second(self, name):
        key = name.replace("-", "_")
        number_path(key, self.params)  # an unknown name: a ValueError listing the numbers there are
        if key == self.name:
            raise ValueError(f"the second number {name!r} is the continued one: choose another (tau, mu, omega, ...)")
        if self.rho_bar is None:
            raise ValueError("the problem has no mass yet: bind it to a state first (start_periodic or bind)")
        return key

    def second_setter(self, name):
        return SetNumber(self._check_second(name))

    def second_value(self, name):
        key = self._check_second(name)
        return float(number_path(key, self.params)(self.params))

    def with_second(self, name, q):
        key = self._check_second(name)
        new = self.variant()
        new.params = with_number(self.params, key, float(q))
        new.args = (new.params, self.grid, jnp.asarray(self.rho_bar, dtype=float))
        return new

    def variant(self, *, symmetric=None, periods=None):
        new = PeriodicProblem(self.grid, self.params, self.name, steps_per_period=self.steps_per_period,
                              method=self.method, symmetric=self.symmetric if symmetric is None else symmetric,
                              periods=self.periods if periods is None else periods, k=self.k, theta=self.theta,
                              gmres_tol=self.gmres_tol, restart=self.restart, maxiter=self.maxiter,
                              rho_bar=self.rho_bar, arpack_tol=self.arpack_tol)
        new.limit_state = self.limit_state  # the step stays checked against the estimate it was planned with
        return new
