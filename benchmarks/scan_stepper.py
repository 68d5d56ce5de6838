"""A hand-written fixed-step Bosh3 stepper over `jgran.core.model.rhs`, to measure diffrax's overhead.

Same scheme, same step grid and same carried work as `jgran.integrate.solve.solve` with
`method="rk3"` and a fixed `steps_per_period`: Bogacki-Shampine RK3 with first
same as last (three right-hand sides per step), the state plus the time
integrals of rho and of the face mass fluxes (`integrals=True`), stage times
t + c dt on the `StepTo` grid t0 + period * k / steps_per_period.

Two ways to write the step (both `lax.scan` over steps):

- `"stages"`: the three stages written out in the scan body
  (`y2 = y + dt/2 k1; k2 = f(y2); ...`), what one writes first;
- `"stages_barrier"`: the same with every stage input behind
  `lax.optimization_barrier` (materialised before the stencils read it);
- `"stage_loop"`: a `lax.fori_loop` over the three stages with one right-hand
  side call in its body, stages kept in a stacked (4, ...) buffer; this is how
  diffrax's explicit Runge-Kutta solvers run their stages;
- `"registers"`: a `lax.fori_loop` over the stages writing two running
  registers (the structure of `jgran.integrate.stepper.LoopedBosh3`).

The batch: `jax.vmap` over whole solves (batch axis outermost), or with
`lanes=True` the batch as the innermost array axis, as `solve_batch` does.
"""

from __future__ import annotations

import numpy as np

import jax
import jax.numpy as jnp

from jgran.core.model import rhs, x_mean, z_mean
from jgran import State

try:  # the flux integrand exactly as jgran.integrate.solve computes it (periodic boxes included)
    from jgran.core.model import face_fluxes
except ImportError:  # older jgran: walls only
    def face_fluxes(state, grid):
        return x_mean(state.rho) * state.vx, z_mean(state.rho) * state.vz

# Bosh3 (diffrax) tableau: stage i (1..3) input y + dt * sum_j A[i-1, j] k_j; c the stage times.
A = np.array([[0.5, 0.0, 0.0], [0.0, 0.75, 0.0], [2.0 / 9.0, 1.0 / 3.0, 4.0 / 9.0]])
C = np.array([0.5, 0.75, 1.0])


def vector_field(t, y, params, grid, integrals=True):
    """d/dt of (state, integrals) -- the same vector field as jgran.integrate.solve's."""
    state = y[0]
    d = rhs(t, state, params, grid)
    if not integrals:
        return (d,)
    jx, jz = face_fluxes(state, grid)
    return (d, (state.rho, jx, jz))


def _axpy(y, dt, coeffs, ks):
    """y + dt * sum_j coeffs[j] * ks[j] (python-unrolled over the nonzero coefficients)."""
    def comb(a, *bs):
        acc = None
        for c, b in zip(coeffs, bs):
            if c == 0.0:
                continue
            term = c * b
            acc = term if acc is None else acc + term
        return a + dt * acc
    return jax.tree_util.tree_map(comb, y, *ks)


def make_solve(grid, periods, steps_per_period, variant="stage_loop", integrals=True):
    """A function solve(state0, params) -> final (state, integrals) for one member (vmap it)."""

    def solve(state0: State, params):
        period = params.period
        n = periods * steps_per_period
        k = jnp.arange(n + 1, dtype=state0.rho.dtype)
        ts = period * (k / steps_per_period)  # same expression as jgran's StepTo grid (t0 = 0)
        t_n, dt_n = ts[:-1], ts[1:] - ts[:-1]
        y0 = (state0,)
        if integrals:
            y0 = (state0, (jnp.zeros_like(state0.rho), jnp.zeros_like(state0.vx), jnp.zeros_like(state0.vz)))
        k1 = vector_field(ts[0], y0, params, grid, integrals)

        if variant in ("stages", "stages_barrier"):
            # "stages_barrier": each stage input is materialised (lax.optimization_barrier), so XLA
            # cannot fuse the stage combination into the stencils that read it (values unchanged)
            bar = jax.lax.optimization_barrier if variant == "stages_barrier" else (lambda v: v)

            def step(carry, x):
                y, k1 = carry
                t, dt = x
                k2 = vector_field(t + C[0] * dt, bar(_axpy(y, dt, A[0], [k1])), params, grid, integrals)
                k3 = vector_field(t + C[1] * dt, bar(_axpy(y, dt, A[1], [k1, k2])), params, grid, integrals)
                y1 = bar(_axpy(y, dt, A[2], [k1, k2, k3]))
                k4 = vector_field(t + dt, y1, params, grid, integrals)
                return (y1, k4), None
        elif variant == "stage_loop":
            a = jnp.asarray(A, dtype=state0.rho.dtype)
            c = jnp.asarray(C, dtype=state0.rho.dtype)

            def step(carry, x):
                y, k1 = carry
                t, dt = x
                ks = jax.tree_util.tree_map(lambda v: jnp.zeros((4,) + v.shape, v.dtype).at[0].set(v), k1)

                def stage(i, val):
                    ks, _ = val
                    row = a[i]  # coefficients of k_0..k_2 for stage i+1
                    yi = jax.tree_util.tree_map(
                        lambda y_, K: y_ + dt * jnp.tensordot(row, K[:3], axes=1), y, ks)
                    ki = vector_field(t + c[i] * dt, yi, params, grid, integrals)
                    ks = jax.tree_util.tree_map(lambda K, v: K.at[i + 1].set(v), ks, ki)
                    return ks, yi

                ks, y1 = jax.lax.fori_loop(0, 3, stage, (ks, y))
                k4 = jax.tree_util.tree_map(lambda K: K[3], ks)
                return (y1, k4), None
        elif variant == "registers":
            # jgran.integrate.stepper.LoopedBosh3's structure: two running registers written by each stage
            w = jnp.asarray([1.0 / 3.0, 4.0 / 9.0, 0.0], dtype=state0.rho.dtype)
            a_next = jnp.asarray([0.75, 0.0, 0.0], dtype=state0.rho.dtype)
            c = jnp.asarray(C, dtype=state0.rho.dtype)
            tmap = jax.tree_util.tree_map

            def step(carry, x):
                y, k1 = carry
                t, dt = x

                def stage(i, val):
                    acc, y_in, _ = val
                    k = vector_field(t + c[i] * dt, y_in, params, grid, integrals)
                    acc = tmap(lambda s_, k_: s_ + (dt * w[i]) * k_, acc, k)
                    y_next = tmap(lambda y_, s_, k_: jnp.where(i == 1, s_, y_ + (dt * a_next[i]) * k_), y, acc, k)
                    return acc, y_next, k

                acc0 = tmap(lambda y_, k_: y_ + (dt * (2.0 / 9.0)) * k_, y, k1)
                y2 = tmap(lambda y_, k_: y_ + (dt * 0.5) * k_, y, k1)
                y1, _, k4 = jax.lax.fori_loop(0, 3, stage, (acc0, y2, k1))
                return (y1, k4), None
        else:
            raise ValueError(f"variant = {variant!r}: choose stages, stages_barrier, stage_loop or registers")

        (y, _), _ = jax.lax.scan(step, (y0, k1), (t_n, dt_n))
        return y

    return solve


def make_solve_batch(grid, periods, steps_per_period, variant="stage_loop", integrals=True, params_axes=None,
                     lanes=False):
    """jit(vmap(solve)) over the batched leaves of params; state0 shared.

    `lanes=True`: the batch as the innermost array axis instead (as `solve_batch`
    does when omega is shared), final state returned batch first.
    """
    from jgran.integrate.solve import batch_axes

    fn = make_solve(grid, periods, steps_per_period, variant, integrals)

    @jax.jit
    def run(state0, params):
        if not lanes:
            return jax.vmap(fn, in_axes=(None, batch_axes(params)))(state0, params)
        n = max(jnp.size(x) for x in jax.tree_util.tree_leaves(params))
        s_in = jax.tree_util.tree_map(lambda a: jnp.broadcast_to(a[..., None], a.shape + (n,)), state0)
        y = fn(s_in, params)
        return jax.tree_util.tree_map(lambda a: jnp.moveaxis(a, -1, 0), y)

    return run


def check_against_jgran(periods=2, n=32, batch=4):
    """Final states of both variants against `solve_batch` (max relative difference)."""
    import jgran
    from jgran import SolverConfig, solve_batch

    grid = jgran.Grid(n, n)
    state0 = jgran.initial_state(grid, noise=1e-2, seed=1)
    params = jgran.Params(gamma=jnp.linspace(0.25, 3.5, batch))
    spp = 26
    sol = solve_batch(state0, params, grid, SolverConfig(method="rk3", periods=periods, steps_per_period=spp,
                                                         save_periods=(0, periods)))
    worst = 0.0
    for variant, lanes in (("stages", False), ("stages_barrier", False), ("stage_loop", False), ("registers", False),
                           ("registers", True)):
        y = make_solve_batch(grid, periods, spp, variant, lanes=lanes)(state0, params)
        for a, b in zip(jax.tree_util.tree_leaves(y), jax.tree_util.tree_leaves((sol.state, sol.integrals))):
            b = b[:, -1]
            worst = max(worst, float(jnp.max(jnp.abs(a - b)) / jnp.max(jnp.abs(b))))
        print(f"scan stepper ({variant}{', lanes' if lanes else ''}) vs solve_batch after {periods} periods: max relative difference {worst:.2e}")
    return worst


if __name__ == "__main__":
    w = check_against_jgran()
    print("PASS" if w < 1e-10 else "FAIL")
    raise SystemExit(0 if w < 1e-10 else 1)
