"""The speed-ups of issue 7 change no physics: each fast path against the plain one.

- `LoopedBosh3` (two running registers) is diffrax's `Bosh3`, step for step, to rounding;
- `CutoffLaw` with smoothing off (None, no smooth branch compiled) is the law with a
  smoothing leaf of 0, bitwise, in values and in gradients;
- its power exp(beta log u) is u**beta to a few ulp, and its gradient matches finite differences;
- `jgran.core.elementary.log` (float64 polynomial) is within 1 ulp of log, with log's special values
  and derivative;
- an optional number that is off can still be swept, fitted and varied.
"""

import diffrax
import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

from jgran import CutoffLaw, Grid, Params, initial_state
from jgran.core.laws import optional_numbers, with_optional_leaves
from jgran.core.model import rhs
from jgran.integrate.stepper import LoopedBosh3
from jgran.apps.sweep import batched_params, parameter_path

GRID = Grid(8, 8)


def test_looped_bosh3_is_diffrax_bosh3():
    state = initial_state(GRID, noise=2e-2, seed=4)
    params = Params(gamma=2.5)
    term = diffrax.ODETerm(lambda t, y, args: rhs(t, y, params, GRID))
    ends = []
    for solver in (diffrax.Bosh3(), LoopedBosh3()):
        sol = diffrax.diffeqsolve(term, solver, 0.0, 3.0, 0.05, state, stepsize_controller=diffrax.ConstantStepSize(),
                                  saveat=diffrax.SaveAt(ts=jnp.linspace(0.0, 3.0, 7)))
        ends.append(sol.ys)
    for a, b in zip(jax.tree_util.tree_leaves(ends[0]), jax.tree_util.tree_leaves(ends[1])):
        scale = float(jnp.max(jnp.abs(a)))
        assert float(jnp.max(jnp.abs(a - b))) <= 1e-13 * scale  # same method; the sums are ordered differently


def test_sharp_cutoff_is_the_smoothing_zero_law_bitwise():
    sharp = CutoffLaw()
    assert sharp.smoothing is None and CutoffLaw(smoothing=0.0).smoothing is None
    leafy = with_optional_leaves(sharp)
    assert eqx.is_array(leafy.smoothing) and float(leafy.smoothing) == 0.0
    rho = jnp.linspace(0.0, 0.6, 601)
    np.testing.assert_array_equal(np.asarray(sharp(rho)), np.asarray(leafy(rho)))

    def total(law, rho):
        return jnp.sum(law(rho) ** 2)

    g_sharp = jax.grad(total)(sharp, rho)
    g_leafy = jax.grad(total)(leafy, rho)
    np.testing.assert_array_equal(np.asarray(g_sharp.beta), np.asarray(g_leafy.beta))
    np.testing.assert_array_equal(np.asarray(g_sharp.rho_c), np.asarray(g_leafy.rho_c))
    np.testing.assert_array_equal(np.asarray(jax.grad(total, argnums=1)(sharp, rho)),
                                  np.asarray(jax.grad(total, argnums=1)(leafy, rho)))
    assert float(g_leafy.smoothing) == 0.0  # at s = 0 the smooth branch is not taken


def test_power_as_exp_log_matches_pow_and_finite_differences():
    law = CutoffLaw(rho_c=0.501, beta=2.0 / 3.0)
    rho = np.concatenate([np.linspace(0.0, 0.5, 5001), 0.501 - np.geomspace(1e-15, 1e-3, 200)])
    v = np.asarray(law(jnp.asarray(rho)))
    ref = np.power(0.501 - rho, 2.0 / 3.0)
    ulps = np.abs(v - ref) / np.spacing(ref)
    assert ulps.max() <= 32  # exp(beta log u): error ~ |beta log u| ulp, 20 seen here
    assert np.all(np.asarray(law(jnp.asarray([0.501, 0.6]))) == 0.0)

    def v_at(beta, rho_c, r):
        return CutoffLaw(rho_c=rho_c, beta=beta)(r)

    r = 0.3
    dbeta, drhoc, dr = jax.grad(v_at, argnums=(0, 1, 2))(2.0 / 3.0, 0.501, r)
    h = 1e-6
    fd = [(v_at(2 / 3 + h, 0.501, r) - v_at(2 / 3 - h, 0.501, r)) / (2 * h),
          (v_at(2 / 3, 0.501 + h, r) - v_at(2 / 3, 0.501 - h, r)) / (2 * h),
          (v_at(2 / 3, 0.501, r + h) - v_at(2 / 3, 0.501, r - h)) / (2 * h)]
    np.testing.assert_allclose([float(dbeta), float(drhoc), float(dr)], [float(x) for x in fd], rtol=1e-7)
    assert np.isfinite(float(jax.grad(v_at, argnums=2)(2.0 / 3.0, 0.501, 0.501)))  # at the cutoff


def test_vectorisable_log_is_log_to_one_ulp():
    from jgran.core import elementary

    rng = np.random.default_rng(3)
    x = np.concatenate([np.exp(rng.uniform(np.log(1e-307), np.log(1e307), 100_000)),  # every exponent
                        rng.uniform(0.5, 2.0, 50_000), 1.0 + rng.uniform(-1e-6, 1e-6, 10_000),  # near log = 0
                        rng.uniform(1e-6, 0.7, 50_000)])  # the law's u and the densities
    log = jax.jit(elementary.log)
    ref = np.log(x)
    ulps = np.abs(np.asarray(log(x)) - ref) / np.spacing(np.abs(ref))
    assert ulps.max() <= 1.0
    special = np.array([0.0, -0.0, 1e-310, -1.0, np.inf, -np.inf, np.nan, 1.0])
    with np.errstate(divide="ignore", invalid="ignore"):
        np.testing.assert_array_equal(np.asarray(log(special)), [-np.inf, -np.inf, -np.inf, np.nan, np.inf, np.nan,
                                                                 np.nan, 0.0])
    np.testing.assert_allclose(np.asarray(jax.vmap(jax.grad(elementary.log))(jnp.array([0.25, 3.0]))), [4.0, 1 / 3],
                               rtol=1e-15)
    np.testing.assert_allclose(float(jax.jacfwd(elementary.log)(0.25)), 4.0, rtol=1e-15)
    assert elementary.log(jnp.float32(2.0)).dtype == jnp.float32


def test_an_optional_number_that_is_off_can_be_swept():
    params = Params()
    assert "smoothing" in optional_numbers(params.law)
    parameter_path("smoothing", params)  # accepted although the law stores None
    b = batched_params(params, {"smoothing": np.array([0.0, 0.01])}, 2)
    np.testing.assert_array_equal(np.asarray(b.law.smoothing), [0.0, 0.01])
    rho = jnp.array([0.2, 0.5, 0.55])
    v0 = jax.vmap(lambda law: law(rho))(b.law)
    np.testing.assert_array_equal(np.asarray(v0[0]), np.asarray(CutoffLaw()(rho)))
    np.testing.assert_allclose(np.asarray(v0[1]), np.asarray(CutoffLaw(smoothing=0.01)(rho)), rtol=1e-15)


def test_segments_are_bitwise_one_long_step_saving_solve():
    """Fixed steps run as a scan of segments give what one diffeqsolve saving every K steps gives
    (the integrator's own states, to rounding), and the progress-bar path (period by period) gives
    bitwise the same as the default."""
    import dataclasses

    from jgran.integrate.solve import Integrals, SolverConfig, solve_jit, vector_field, period_times

    state = initial_state(GRID, noise=2e-2, seed=5)
    params = Params(gamma=2.25)
    spp, periods, saves = 26, 6, (0, 2, 4, 6)
    cfg = SolverConfig(method="rk3", periods=periods, steps_per_period=spp, save_periods=saves, probe=(2, 3),
                       probe_per_period=8)
    a = solve_jit(state, params, GRID, cfg, 0.0)
    b = solve_jit(state, params, GRID, dataclasses.replace(cfg, progress=True), 0.0)
    for x, y in zip(jax.tree_util.tree_leaves(a), jax.tree_util.tree_leaves(b)):
        np.testing.assert_array_equal(np.asarray(x), np.asarray(y))

    # the reference: one diffeqsolve over the whole run, saving every 2 periods' worth of steps
    y0 = (state, jax.tree_util.tree_map(jnp.zeros_like, Integrals(state.rho, state.vx, state.vz)))
    ts = period_times(jnp.asarray(0.0), params.period, jnp.arange(periods * spp + 1), spp)
    # (params and grid as arguments, as in jgran's compiled solve: constants would be folded differently)
    ref = eqx.filter_jit(lambda y0, args, ts: diffrax.diffeqsolve(
        diffrax.ODETerm(vector_field), LoopedBosh3(), ts[0], ts[-1], None, y0, args=args,
        saveat=diffrax.SaveAt(subs=[diffrax.SubSaveAt(t0=True, steps=2 * spp),
                                    diffrax.SubSaveAt(ts=ts[1::13], fn=lambda t, y, a: y[0].rho[2, 3]),
                                    diffrax.SubSaveAt(t1=True, fn=lambda t, y, a: y[1])], solver_state=True),
        stepsize_controller=diffrax.StepTo(ts=ts), max_steps=periods * spp))(y0, (params, GRID), ts)
    ref_states, ref_integrals = jax.tree_util.tree_map(lambda v: v[: len(saves)], ref.ys[0])
    # The same steps: equal to the last bit or two. (jgran's step-saving solve gave bitwise these
    # numbers; a program built differently lets XLA fuse, and so round, the right-hand side differently.)
    for x, y in zip(jax.tree_util.tree_leaves((a.state, a.integrals)), jax.tree_util.tree_leaves((ref_states, ref_integrals))):
        np.testing.assert_allclose(np.asarray(x), np.asarray(y), rtol=0, atol=1e-13 * float(jnp.max(jnp.abs(y))))
    for x, y in zip(jax.tree_util.tree_leaves(a.carry.solver_state), jax.tree_util.tree_leaves(ref.solver_state)):
        np.testing.assert_allclose(np.asarray(x), np.asarray(y), rtol=0, atol=1e-13 * float(jnp.max(jnp.abs(y))))
    np.testing.assert_array_equal(np.asarray(a.t), np.asarray(ts[np.asarray(saves) * spp]))
