"""The 3rd-order Runge-Kutta method of the paper, as a diffrax solver whose stages run in a loop.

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

from typing import ClassVar

import diffrax
import jax
import jax.numpy as jnp
import numpy as np

_C = np.array([0.5, 0.75, 1.0])  # times of the three new stages
# Two running registers, both written from the stage just computed (so XLA fuses each update
# into the right-hand side's output): acc = y0 + dt sum_j b_j k_j (y1 once complete) and Y,
# the next stage's input. After stage i: acc += dt W[i] k_i; Y = y0 + dt A[i] k_i, or acc
# itself after the last weighted stage (Bosh3's y1 is the input of its FSAL stage k4):
#   Y2 = y0 + dt/2 k1,  Y3 = y0 + 3dt/4 k2,  y1 = y0 + dt (2/9 k1 + 1/3 k2 + 4/9 k3).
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


class LoopedSSPRK3(diffrax.AbstractSolver):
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

    term_structure: ClassVar = diffrax.AbstractTerm
    interpolation_cls: ClassVar = diffrax.LocalLinearInterpolation

    def order(self, terms):
        return 3

    def strong_order(self, terms):
        return None

    def init(self, terms, t0, t1, y0, args):
        return None

    def func(self, terms, t0, y0, args):
        return terms.vf(t0, y0, args)

    def step(self, terms, t0, t1, y0, args, solver_state, made_jump):
        del solver_state, made_jump
        dt = t1 - t0
        dtype = jnp.result_type(dt)
        alpha = jnp.asarray(_SSP_ALPHA, dtype=dtype)
        c = jnp.asarray(_SSP_C, dtype=dtype)
        tmap = jax.tree_util.tree_map

        def body(i, u):
            k = terms.vf(t0 + c[i] * dt, u, args)
            return tmap(lambda y, ui, ki: alpha[i] * y + (1 - alpha[i]) * (ui + dt * ki), y0, u, k)

        y1 = jax.lax.fori_loop(0, 3, body, y0)
        return y1, None, dict(y0=y0, y1=y1), None, diffrax.RESULTS.successful


_SSP_ALPHA = np.array([0.0, 0.75, 1.0 / 3.0])  # weight of y0 in each Shu-Osher stage
_SSP_C = np.array([0.0, 1.0, 0.5])  # stage times
