"""The time integrators of jgran, each a diffrax solver (`SOLVERS`), through which every caller steps
(`jgran.integrate.solve.solve`: runs, sweeps, checkpointed pieces, Floquet's period map): the
explicit Runge-Kutta methods with their stages in a loop (`LoopedBosh3`, `LoopedSSPRK3`) and the
IMEX additive Runge-Kutta methods (`IMEX_TABLEAUX`), which take the model as
`diffrax.MultiTerm(nonlinear, linear)` (`model_terms`).

diffrax's `Bosh3` writes its stages out one after another; XLA on the CPU then
compiles the right-hand side once per stage and fuses the stage combinations
poorly (a step measured here at 7.5 Euler steps, not 3). This solver is the
same Bogacki-Shampine method,

    c = (0, 1/2, 3/4, 1),   k2 = f(y + dt/2 k1),   k3 = f(y + 3dt/4 k2),
    y1 = y + dt (2/9 k1 + 1/3 k2 + 4/9 k3),   k4 = f(t1, y1)  (first same as last),

with the three new stages in a `lax.fori_loop` whose body holds one
right-hand side and writes two running registers (the weighted sum, which
becomes y1, and the next stage's input), both fused into that right-hand
side's output kernels. It runs with fixed steps only (no error estimate is formed);
its dense output is the same cubic Hermite interpolant as `Bosh3`. The
vector field of model B has no jumps, so `made_jump` is not needed.
"""

from __future__ import annotations

import contextlib
from typing import ClassVar, NamedTuple

import diffrax
import equinox._errors as _eqx_errors
import jax
import jax.numpy as jnp
import numpy as np


@contextlib.contextmanager
def _run_time_checks_off():
    """While tracing inside this block, `eqx.error_if` checks that need the run time are left out."""
    before = getattr(_eqx_errors, "EQX_ON_ERROR", None)
    if before is None:  # another equinox: checks stay (the programs are then just not cached on disk)
        yield
        return
    _eqx_errors.EQX_ON_ERROR = "off"
    try:
        yield
    finally:
        _eqx_errors.EQX_ON_ERROR = before


def diffeqsolve(*args, **kwargs):
    """`diffrax.diffeqsolve` without its run-time checks of the step and save times.

    jgran builds its step times (`StepTo`) and save times increasing and inside [t0, t1] by
    construction, but diffrax checks traced times when the program runs, with `eqx.error_if`,
    and such a check is a host callback: JAX never writes a program that holds one to the
    persistent compilation cache, so each jgran invocation compiled its solve again (2-3 s of
    a 32^2 run). Only equinox's default for checks it cannot resolve while tracing is switched
    off, for this call's trace; the caller passes `throw=False` and reads `sol.result`
    itself, so no failure of the solve is hidden.
    """
    if kwargs.get("throw", True) is not False:
        raise ValueError("jgran's diffeqsolve needs throw=False: the caller checks sol.result")
    with _run_time_checks_off():
        return diffrax.diffeqsolve(*args, **kwargs)


def _axpy(y, h, ks, coeffs):
    """y + h sum_j coeffs[j] ks[j] over pytrees, terms with a zero coefficient left out."""
    out = y
    for c, k in zip(coeffs, ks):
        if c != 0.0:
            out = jax.tree_util.tree_map(lambda a, b: a + (h * c) * b, out, k)
    return out


# LoopedBosh3's constants: Bogacki-Shampine's c = (0, 1/2, 3/4), a21 = 1/2, a32 = 3/4 (a31 = 0),
# b = (2/9, 1/3, 4/9), the same floats as diffrax.Bosh3's tableau (tests/test_floquet.py checks them).
_C = np.array([0.5, 0.75, 1.0])  # times of the three new stages (the last: FSAL k4 at t1)
# Two running registers, both written from the stage just computed (so XLA fuses each update
# into the right-hand side's output): acc = y0 + dt sum_j b_j k_j (y1 once complete) and Y,
# the next stage's input. After stage i: acc += dt W[i] k_i; Y = y0 + dt A[i] k_i, or acc
# itself after the last weighted stage (Bosh3's y1 is the input of its FSAL stage k4):
#   Y2 = y0 + dt/2 k1,  Y3 = y0 + 3dt/4 k2,  y1 = y0 + dt (2/9 k1 + 1/3 k2 + 4/9 k3).
# (a31 = 0: Y3 depends on k2 only, which is what lets one register hold it.)
_B1, _A1 = 2.0 / 9.0, 0.5
_W = np.array([1.0 / 3.0, 4.0 / 9.0, 0.0])
_A = np.array([0.75, 0.0, 0.0])
_Y_IS_ACC = 1  # after stage 1 (k3) the next input is y1 = acc


class LoopedBosh3(diffrax.AbstractSolver):
    """Bogacki-Shampine 3(2), fixed steps, stages in a loop (see the module docstring)."""

    term_structure: ClassVar = diffrax.AbstractTerm
    interpolation_cls: ClassVar = diffrax.ThirdOrderHermitePolynomialInterpolation

    def order(self, terms):
        return 3

    def init(self, terms, t0, t1, y0, args):
        return terms.vf(t0, y0, args)  # k1 of the first step

    def func(self, terms, t0, y0, args):
        return terms.vf(t0, y0, args)

    def step(self, terms, t0, t1, y0, args, solver_state, made_jump):
        del made_jump
        dt = t1 - t0
        k1 = solver_state
        dtype = jnp.result_type(dt)
        w, a, c = (jnp.asarray(v, dtype=dtype) for v in (_W, _A, _C))
        tmap = jax.tree_util.tree_map

        def body(i, carry):
            acc, y_in, _ = carry
            k = terms.vf(t0 + c[i] * dt, y_in, args)
            acc = tmap(lambda s, ki: s + (dt * w[i]) * ki, acc, k)
            y_next = tmap(lambda y, s, ki: jnp.where(i == _Y_IS_ACC, s, y + (dt * a[i]) * ki), y0, acc, k)
            return acc, y_next, k

        acc0 = tmap(lambda y, k: y + (dt * _B1) * k, y0, k1)
        y2 = tmap(lambda y, k: y + (dt * _A1) * k, y0, k1)
        y1, _, k4 = jax.lax.fori_loop(0, 3, body, (acc0, y2, k1))
        dense_info = dict(y0=y0, y1=y1, k0=tmap(lambda k: dt * k, k1), k1=tmap(lambda k: dt * k, k4))
        return y1, None, dense_info, k4, diffrax.RESULTS.successful


class _StatelessFixedStep(diffrax.AbstractSolver):
    """What the fixed-step solvers without a carried stage share (`LoopedSSPRK3`, the IMEX solvers):
    no solver state, linear dense output, no strong order; subclasses give `order` and `step`."""

    term_structure: ClassVar = diffrax.AbstractTerm
    interpolation_cls: ClassVar = diffrax.LocalLinearInterpolation

    def strong_order(self, terms):
        return None

    def init(self, terms, t0, t1, y0, args):
        return None

    def func(self, terms, t0, y0, args):
        return terms.vf(t0, y0, args)


class LoopedSSPRK3(_StatelessFixedStep):
    """The strong-stability-preserving 3rd-order Runge-Kutta method of Shu & Osher, fixed steps.

    In Shu-Osher form every stage is a convex combination of the step's start
    and one forward-Euler step of the full dt from the previous stage,

        u1 = y0 + dt f(y0),
        u2 = 3/4 y0 + 1/4 (u1 + dt f(u1)),      (stage time t0 + dt)
        y1 = 1/3 y0 + 2/3 (u2 + dt f(u2)),      (stage time t0 + dt/2)

    so any property that one Euler step of dt keeps (here: rho > 0 under the
    upwind scheme's positivity limiter) the whole step keeps. The stages run in
    a `lax.fori_loop` with one right-hand side in its body (see
    `LoopedBosh3`). Same stability polynomial as every 3-stage 3rd-order
    method. Not first-same-as-last, so no solver state is carried; dense
    output is linear between step ends.
    """


    def order(self, terms):
        return 3

    def step(self, terms, t0, t1, y0, args, solver_state, made_jump):
        del solver_state, made_jump
        dt = t1 - t0
        dtype = jnp.result_type(dt)
        # alpha + beta == 1 exactly in the working precision (alpha = 1 - beta is exact for these beta):
        # weights that sum to 1 only to rounding (fl(1/3) + fl(2/3)) scale the mass by that sum every
        # step, a systematic drift (2.6e-5 over 80 periods in float32, measured); now rounding only.
        beta = jnp.asarray(_SSP_BETA, dtype=dtype)
        alpha = 1 - beta
        c = jnp.asarray(_SSP_C, dtype=dtype)
        tmap = jax.tree_util.tree_map

        def body(i, u):
            k = terms.vf(t0 + c[i] * dt, u, args)
            return tmap(lambda y, ui, ki: alpha[i] * y + beta[i] * (ui + dt * ki), y0, u, k)

        y1 = jax.lax.fori_loop(0, 3, body, y0)
        return y1, None, dict(y0=y0, y1=y1), None, diffrax.RESULTS.successful


# Shu-Osher's SSP RK3 (Butcher form c = (0, 1, 1/2), a = (1; 1/4, 1/4), b = (1/6, 1/6, 2/3),
# which these weights give to rounding; tests/test_floquet.py checks them).
_SSP_BETA = np.array([1.0, 0.25, 2.0 / 3.0])  # weight of the Euler step in each Shu-Osher stage
_SSP_ALPHA = 1 - _SSP_BETA  # weight of y0 (1/3 to one ulp: so that the two sum to 1 exactly)
_SSP_C = np.array([0.0, 1.0, 0.5])  # stage times


# ----------------------------------------------------------------------------------------------
# IMEX additive Runge-Kutta methods: mu lap v - vz/tau implicit (jgran.core.implicit), the rest explicit
# ----------------------------------------------------------------------------------------------


class IMEXTableau(NamedTuple):
    """An additive Runge-Kutta method: explicit rows `a` (strictly lower, row i of length i),
    weights `b`, stage times `c` (the explicit part carries the forcing's time dependence);
    implicit rows `a_hat` (lower triangular, row i of length i + 1, a DIRK) and weights `b_hat`.
    `order`: the order of the coupled method (checked by tests/test_imex.py's order conditions
    and measured slopes); `ssp`: its explicit part is a convex combination of forward-Euler
    steps of at most dt (the robust scheme's positivity argument carries over)."""

    c: tuple
    a: tuple
    b: tuple
    a_hat: tuple
    b_hat: tuple
    order: int
    ssp: bool


# Ascher, Ruuth & Spiteri (1997) ARS(2,3,2): gamma = 1 - 1/sqrt(2) (L-stable SDIRK), delta = -2 sqrt(2)/3,
# which makes the explicit part's stability polynomial rk3's, 1 + z + z^2/2 + z^3/6 (b3 a32 a21 = 1/6).
_ARS_GAMMA, _ARS_DELTA = float(1.0 - 1.0 / np.sqrt(2.0)), float(-2.0 * np.sqrt(2.0) / 3.0)

# Kennedy & Carpenter (2003) ARK3(2)4L[2]SA, their rational coefficients (as SUNDIALS and PETSc tabulate them).
_KC_G = 1767732205903.0 / 4055673282236.0
_KC_B = (1471266399579.0 / 7840856788654.0, -4482444167858.0 / 7529755066697.0,
         11266239266428.0 / 11593286722821.0, _KC_G)

# Pareschi & Russo (2005) SSP3(4,3,3)'s implicit constants (their Table, to 14 digits).
_PR_ALPHA, _PR_BETA, _PR_ETA = 0.24169426078821, 0.06042356519705, 0.12915286960590

#: The IMEX methods of `jgran.integrate.solve`, by name.
#:
#: - "imex-ars443": Ascher, Ruuth & Spiteri (1997) ARS(4,4,3), order 3; the implicit part
#:   L-stable and both parts stiffly accurate (y1 is the last stage); 4 explicit right-hand
#:   sides and 4 solves a step. For the centred scheme.
#: - "imex-ssp3": Pareschi & Russo SSP3(4,3,3), order 3; its explicit part is Shu-Osher's
#:   SSP RK3 (stage 0 is implicit only, so 3 explicit right-hand sides and 4 solves a step);
#:   implicit part L-stable. For the robust scheme: rho has no implicit part, so each rho
#:   stage is ssprk3's convex combination of Euler steps of dt, which the positivity limiter
#:   keeps > 0.
IMEX_TABLEAUX = {
    "imex-ars232": IMEXTableau(
        c=(0.0, _ARS_GAMMA, 1.0),
        a=((), (_ARS_GAMMA,), (_ARS_DELTA, 1.0 - _ARS_DELTA)),
        b=(0.0, 1.0 - _ARS_GAMMA, _ARS_GAMMA),
        a_hat=((0.0,), (0.0, _ARS_GAMMA), (0.0, 1.0 - _ARS_GAMMA, _ARS_GAMMA)),
        b_hat=(0.0, 1.0 - _ARS_GAMMA, _ARS_GAMMA),
        order=2, ssp=False,
    ),
    "imex-ark324": IMEXTableau(
        c=(0.0, 2 * _KC_G, 0.6, 1.0),
        a=((), (1767732205903.0 / 2027836641118.0,),
           (5535828885825.0 / 10492691773637.0, 788022342437.0 / 10882634858940.0),
           (6485989280629.0 / 16251701735622.0, -4246266847089.0 / 9704473918619.0, 10755448449292.0 / 10357097424841.0)),
        b=_KC_B,
        a_hat=((0.0,), (_KC_G, _KC_G), (2746238789719.0 / 10658868560708.0, -640167445237.0 / 6845629431997.0, _KC_G), _KC_B),
        b_hat=_KC_B,
        order=3, ssp=False,
    ),
    "imex-ars443": IMEXTableau(
        c=(0.0, 0.5, 2.0 / 3.0, 0.5, 1.0),
        a=((), (0.5,), (11.0 / 18.0, 1.0 / 18.0), (5.0 / 6.0, -5.0 / 6.0, 0.5), (0.25, 1.75, 0.75, -1.75)),
        b=(0.25, 1.75, 0.75, -1.75, 0.0),
        a_hat=((0.0,), (0.0, 0.5), (0.0, 1.0 / 6.0, 0.5), (0.0, -0.5, 0.5, 0.5), (0.0, 1.5, -1.5, 0.5, 0.5)),
        b_hat=(0.0, 1.5, -1.5, 0.5, 0.5),
        order=3, ssp=False,
    ),
    "imex-ssp3": IMEXTableau(
        c=(0.0, 0.0, 1.0, 0.5),
        a=((), (0.0,), (0.0, 1.0), (0.0, 0.25, 0.25)),
        b=(0.0, 1.0 / 6.0, 1.0 / 6.0, 2.0 / 3.0),
        a_hat=((_PR_ALPHA,), (-_PR_ALPHA, _PR_ALPHA), (0.0, 1.0 - _PR_ALPHA, _PR_ALPHA),
               (_PR_BETA, _PR_ETA, 0.5 - _PR_BETA - _PR_ETA - _PR_ALPHA, _PR_ALPHA)),
        b_hat=(0.0, 1.0 / 6.0, 1.0 / 6.0, 2.0 / 3.0),
        order=3, ssp=True,
    ),
}


def _needed(tab: IMEXTableau):
    """Per stage: is its explicit part used, is its implicit part used (zero columns skipped)."""
    s = len(tab.c)
    expl = [tab.b[j] != 0.0 or any(tab.a[i][j] != 0.0 for i in range(j + 1, s)) for j in range(s)]
    impl = [tab.b_hat[j] != 0.0 or any(tab.a_hat[i][j] != 0.0 for i in range(j + 1, s)) for j in range(s)]
    return expl, impl


def _stiffly_accurate(tab: IMEXTableau) -> bool:
    """y1 is the last stage: both parts' weights are their last rows (no explicit use of that stage)."""
    return tab.b[-1] == 0.0 and tuple(tab.a[-1]) == tuple(tab.b[:-1]) and tuple(tab.a_hat[-1]) == tuple(tab.b_hat)


def _implicit_prefix(tab: IMEXTableau) -> int:
    """How many leading stages see no explicit part and share stage 0's (nonzero) diagonal weight: their
    stages are functions of y alone, solved from one transform (`jgran.core.implicit.solve_chain`)."""
    k = 0
    while (k < len(tab.c) and tab.a_hat[k][k] == tab.a_hat[0][0] != 0.0 and not any(tab.a[k])):
        k += 1
    return k


def _apart(n):
    """The explicit part n(t, y) as an XLA computation of its own: the branch of a conditional whose
    predicate is always true (hidden from the compiler behind an optimization barrier, so it is never
    folded away); the other branch gives zeros shaped like y, as n's tendencies are.

    The stages of `imex_step` are unrolled, and XLA's CPU fusion then merges each explicit right-hand
    side into the stage sums and solves around it, recomputing its stencils in each (the same effect
    as `LoopedBosh3` avoids with a loop); kept apart, each is compiled as on its own. The numbers are
    the same to rounding (each fusion may round differently)."""

    def g(t, y):
        taken = jax.lax.optimization_barrier(jnp.asarray(True))
        return jax.lax.cond(taken, n, lambda t, y: jax.tree_util.tree_map(jnp.zeros_like, y), t, y)

    return g


def imex_step(n, t, y, h, tableau, params, grid):
    """One IMEX step of y' = N(t, y) + L y: N = `n(t, y)` explicit (the nonlinear part of the model,
    `jgran.core.model.nonlinear`, with whatever rides along in y), L the linear part of
    `jgran.core.linear` acting on the velocities of y (a State, or a tuple whose first item is
    the State: the integrals of `jgran.integrate.solve` ride along, explicit), implicit, inverted
    exactly by `jgran.core.implicit.solve`. Each stage evaluates N once where the method uses its
    explicit part and L once (from the solve itself where the stage has one) where it uses its
    implicit part. Stages unrolled at trace time, each N kept a computation of its own (`_apart`);
    plain JAX: vmap, grad, jvp go through.
    """
    from ..core import implicit
    from ..core.linear import linear_velocities

    tab = IMEX_TABLEAUX[tableau] if isinstance(tableau, str) else tableau
    expl, impl = _needed(tab)
    n = _apart(n)
    state_of = (lambda v: v) if not isinstance(y, tuple) else (lambda v: v[0])
    with_state = (lambda v, s: s) if not isinstance(y, tuple) else (lambda v, s: (s,) + tuple(v[1:]))
    tmap = jax.tree_util.tree_map
    es, ls = [], []  # explicit parts (pytrees like y), implicit parts (lvx, lvz)
    y_stage = y
    chain, k = None, _implicit_prefix(tab)
    if k > 1:  # e.g. imex-ssp3's stages 0 and 1: one forward transform for both
        weights = [[tab.a_hat[i][j] / tab.a_hat[i][i] for j in range(i)] for i in range(k)]
        chain = implicit.solve_chain(state_of(y).vx, state_of(y).vz, h * tab.a_hat[0][0], weights, params, grid)
    for i in range(len(tab.c)):
        r = _axpy(y, h, es, tab.a[i][:len(es)])
        st = state_of(r)
        vx, vz = st.vx, st.vz
        for cj, lj in zip(tab.a_hat[i], ls):
            if cj != 0.0 and lj is not None:
                vx, vz = vx + (h * cj) * lj[0], vz + (h * cj) * lj[1]
        lv = None
        if tab.a_hat[i][i] != 0.0:
            cii = h * tab.a_hat[i][i]
            rx, rz = vx, vz
            vx, vz = chain[i] if chain is not None and i < k else implicit.solve(rx, rz, cii, params, grid)
            # L Y from the solve itself, (I - c L) Y = R: no second pass over the stencils. Its rounding,
            # eps |Y| / c, enters the step only times h a_ij, so the step stays exact to rounding.
            lv = ((vx - rx) / cii, (vz - rz) / cii)
        y_stage = with_state(r, type(st)(rho=st.rho, vx=vx, vz=vz))
        if i == len(tab.c) - 1 and _stiffly_accurate(tab):
            return y_stage
        if lv is None and impl[i]:
            lv = linear_velocities(vx, vz, params, grid)
        ls.append(lv if impl[i] else None)
        # never weighted where unused (its coefficients are zero)
        es.append(n(t + tab.c[i] * h, y_stage) if expl[i] else tmap(jnp.zeros_like, y))
    out = _axpy(y, h, es, tab.b)
    st = state_of(out)
    vx, vz = st.vx, st.vz
    for bj, lj in zip(tab.b_hat, ls):
        if bj != 0.0 and lj is not None:
            vx, vz = vx + (h * bj) * lj[0], vz + (h * bj) * lj[1]
    return with_state(out, type(st)(rho=st.rho, vx=vx, vz=vz))


def linear_field(t, y, args):
    """The linear part L of model B as a diffrax vector field on y (a State, or a tuple whose first
    item is the State and whose other items get zero); `args` = (params, grid, ...)."""
    from ..core.linear import linear_velocities

    params, grid = args[0], args[1]
    st = y[0] if isinstance(y, tuple) else y
    lvx, lvz = linear_velocities(st.vx, st.vz, params, grid)
    ly = type(st)(rho=jnp.zeros_like(st.rho), vx=lvx, vz=lvz)
    return (ly,) + jax.tree_util.tree_map(jnp.zeros_like, tuple(y[1:])) if isinstance(y, tuple) else ly


def model_terms(method: str, field, nonlinear_field):
    """The diffrax term of `SOLVERS[method]`: `ODETerm(field)` (the whole right-hand side) for an
    explicit method; `MultiTerm(ODETerm(nonlinear_field), ODETerm(linear_field))` for an IMEX one,
    `nonlinear_field` the same vector field without its linear part (the same signature as `field`)."""
    if method in IMEX_TABLEAUX:
        return diffrax.MultiTerm(diffrax.ODETerm(nonlinear_field), diffrax.ODETerm(linear_field))
    return diffrax.ODETerm(field)


def _state_part(name):
    def field(t, y, args):
        from ..core import model

        return getattr(model, name)(t, y, args[0], args[1], args[2] if len(args) > 2 else None)

    return field


def state_term(method: str):
    """`model_terms` of model B on a bare State y: `jgran.core.model.rhs` and `nonlinear` as vector
    fields, `args` = (params, grid) or (params, grid, dt) (dt: the fixed step, for the upwind limiter)."""
    return model_terms(method, _state_part("rhs"), _state_part("nonlinear"))


class IMEXSolver(_StatelessFixedStep):
    """A fixed-step IMEX method of `IMEX_TABLEAUX` as a diffrax solver (subclasses name the tableau).

    The terms are `MultiTerm(nonlinear, linear)` (`model_terms`), `args` = (params, grid, ...):
    the nonlinear term's vector field is stepped explicitly, the linear one (`linear_field`)
    implicitly, by the operator of (params, grid) (`jgran.core.implicit`). No solver state is
    carried (no first-same-as-last stage); dense output is linear.
    """

    term_structure: ClassVar = diffrax.MultiTerm[tuple[diffrax.AbstractTerm, diffrax.AbstractTerm]]
    method: ClassVar[str] = ""

    def order(self, terms):
        return IMEX_TABLEAUX[self.method].order

    def step(self, terms, t0, t1, y0, args, solver_state, made_jump):
        del solver_state, made_jump
        params, grid = args[0], args[1]
        explicit = terms.terms[0]
        y1 = imex_step(lambda t, y: explicit.vf(t, y, args), t0, y0, t1 - t0, self.method, params, grid)
        return y1, None, dict(y0=y0, y1=y1), None, diffrax.RESULTS.successful


#: One `IMEXSolver` subclass per tableau (`IMEX_SOLVERS["imex-ssp3"]` is the class `IMEXSSP3`, and so on).
IMEX_SOLVERS = {m: type("IMEX" + m[5:].upper(), (IMEXSolver,), {"method": m, "__module__": __name__})
                for m in IMEX_TABLEAUX}


#: The methods of `jgran.integrate.solve`, each name with its diffrax solver (one registry, here below
#: `solve` and `health`, which both step with it). rk3 is Bogacki-Shampine with its stages in a loop:
#: the same method as diffrax.Bosh3 to rounding, about 1.5x faster on the CPU for fixed steps. ssprk3 is
#: Shu-Osher's strong-stability-preserving method (the upwind scheme's default: it keeps rho > 0).
#: imex-*: viscosity and drag implicit, exactly solved (jgran.core.implicit), the rest explicit
#: (`IMEX_TABLEAUX`; docs/schemes.md): steps at the sound/advection limit.
SOLVERS = {"euler": diffrax.Euler, "rk3": LoopedBosh3, "ssprk3": LoopedSSPRK3, "tsit5": diffrax.Tsit5, **IMEX_SOLVERS}
METHODS = tuple(SOLVERS)

