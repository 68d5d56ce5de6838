"""Convergence in space and time, conservation, stationarity, the fixed bed, vmap = loop."""

import functools

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jgran import CutoffLaw, Grid, LongTailLaw, Params, State, initial_state, uniform_fixed_bed
from jgran import fixed_bed_profile
from jgran.core.model import rhs
from jgran.integrate.solve import SolverConfig, solve_jit, simulate, solve_batch
from step_helpers import final_state


def slope(h, err):
    return np.polyfit(np.log(h), np.log(err), 1)[0]


# --- space: the discrete right-hand side against the exact one of a manufactured solution -----------
L = 4.0
LAW = LongTailLaw(alpha=0.5, beta=0.5)
PAR = Params(gamma=2.0, omega=1.3, tau=0.8, mu=0.7, te=2.0, law=LAW)


def fields(kind):
    """Smooth fields that meet the wall conditions (odd about walls for no-slip, even for free-slip)."""
    k = jnp.pi / L
    t_fn = jnp.sin if kind == "no-slip" else jnp.cos

    def rho(x, z):
        return 0.3 + 0.08 * jnp.cos(k * x) * jnp.cos(2 * k * z) + 0.05 * jnp.sin(0.7 * k * x + 0.3)

    def vx(x, z):  # normal to the side walls: zero there; tangential at plate/lid
        return 0.2 * jnp.sin(k * x) * t_fn(k * z) * (1 + 0.3 * jnp.cos(k * z))

    def vz(x, z):
        return -0.15 * jnp.sin(k * z) * t_fn(k * x) * (1 + 0.4 * jnp.cos(k * x))

    return rho, vx, vz


def exact_rhs(t, kind, xc, zc, xf, zf):
    """The continuous right-hand side at the points where each field lives (derivatives by forward mode)."""
    rho, vx, vz = fields(kind)
    P = PAR

    def dx(f):
        return lambda x, z: jax.jvp(lambda a: f(a, z), (x,), (jnp.ones_like(x),))[1]

    def dz(f):
        return lambda x, z: jax.jvp(lambda b: f(x, b), (z,), (jnp.ones_like(z),))[1]

    def lap(f, x, z):
        return dx(dx(f))(x, z) + dz(dz(f))(x, z)

    def at(X, Z):
        return jnp.broadcast_arrays(X[:, None], Z[None, :])

    x, z = at(xc, zc)
    drho = -(dx(lambda a, b: rho(a, b) * vx(a, b))(x, z) + dz(lambda a, b: rho(a, b) * vz(a, b))(x, z))
    x, z = at(xf, zc)
    dvx = -vx(x, z) * dx(vx)(x, z) - vz(x, z) * dz(vx)(x, z) - P.te / rho(x, z) * dx(rho)(x, z) + P.mu * lap(vx, x, z)
    x, z = at(xc, zf)
    dvz = (
        -vx(x, z) * dx(vz)(x, z)
        - vz(x, z) * dz(vz)(x, z)
        - P.te / rho(x, z) * dz(rho)(x, z)
        + (P.law(rho(x, z)) * P.forcing(t) - vz(x, z)) / P.tau
        + P.mu * lap(vz, x, z)
    )
    return drho, dvx, dvz


_exact_rhs = jax.jit(exact_rhs, static_argnums=1)  # one compile per grid beats thousands of eager jvp ops


@functools.lru_cache(maxsize=None)
def manufactured(kind, n, t=0.7):
    """The manufactured fields on an n x n grid of the box L and their exact tendencies (shared
    with tests/test_upwind.py, so they are derived once)."""
    g = Grid(n, n, dx=L / n, x_boundary=kind, z_boundary=kind)
    xc, zc = jnp.asarray(g.x_centres()), jnp.asarray(g.z_centres())
    xf, zf = jnp.asarray(g.x_faces()[1:-1]), jnp.asarray(g.z_faces()[1:-1])
    rho, vx, vz = fields(kind)
    grid2 = lambda f, X, Z: f(X[:, None], Z[None, :])  # noqa: E731
    s = State(rho=grid2(rho, xc, zc), vx=grid2(vx, xf, zc), vz=grid2(vz, xc, zf))
    return s, _exact_rhs(t, kind, xc, zc, xf, zf)


@pytest.mark.parametrize("kind", ["no-slip", "free-slip"])
def test_spatial_convergence_slope(kind):
    t = 0.7
    errs, hs = [], []
    for n in (8, 16, 32, 64):
        g = Grid(n, n, dx=L / n, x_boundary=kind, z_boundary=kind)
        s, ex = manufactured(kind, n, t)
        num = eqx.filter_jit(rhs)(t, s, PAR, g)  # one compile per grid beats op-by-op dispatch
        errs.append(max(float(jnp.max(jnp.abs(a - b))) for a, b in zip((num.rho, num.vx, num.vz), ex)))
        hs.append(L / n)
    p = slope(hs, errs)
    assert p >= 1.8, (p, errs)


# --- time: the order of each method at a fixed grid --------------------------------------------------
GT = Grid(8, 8, dx=1.5)


def smooth_start(g):
    x, z = g.x_centres()[:, None], g.z_centres()[None, :]
    rho = 0.3 + 0.05 * np.cos(np.pi * x / g.lx) * np.cos(np.pi * z / g.lz)
    return State(rho=jnp.asarray(rho), vx=jnp.zeros(g.shapes["vx"]), vz=jnp.zeros(g.shapes["vz"]))


def final(method, spp):
    """The state after one period of `method` at spp steps (`step_helpers.final_state`: the step an argument)."""
    s = final_state(method, smooth_start(GT), PAR, GT, float(PAR.period), jnp.asarray(float(PAR.period) / spp), max(spp, 160))
    return jnp.concatenate([s.rho.ravel(), s.vx.ravel(), s.vz.ravel()])


@pytest.mark.parametrize("method,order,spps", [("euler", 1, (40, 80, 160)), ("rk3", 3, (20, 40, 80))])
def test_temporal_convergence_slope(method, order, spps):
    ref = final("rk3", 1280)
    P = float(PAR.period)
    errs = [float(jnp.max(jnp.abs(final(method, n) - ref))) for n in spps]
    p = slope([P / n for n in spps], errs)
    assert abs(p - order) < 0.25, (p, errs)


# --- conservation and exact stationarity -------------------------------------------------------------
def test_mass_conserved_to_rounding_long_run():
    g = Grid(12, 12)
    run = simulate(initial_state(g, 0.3, 1e-2, 1), Params(gamma=3.0), g, periods=400, save_every=20)
    mass = np.asarray(run.solution.state.rho).sum(axis=(1, 2))
    assert run.config.periods * run.config.steps_per_period >= 10000
    assert np.max(np.abs(mass - mass[0])) / mass[0] < 1e-12


def test_uniform_locked_bed_is_exactly_stationary():
    g = Grid(10, 8)
    s0 = uniform_fixed_bed(g, 0.501)
    # simulate() refuses a bed at rho_c (nothing can move), so call the solver itself
    cfg = SolverConfig(method="rk3", periods=20, steps_per_period=26, save_periods=(0, 10, 20))
    st = solve_jit(s0, Params(gamma=2.25, law=CutoffLaw(0.501)), g, cfg).state
    assert np.all(np.asarray(st.rho) == 0.501)
    assert np.all(np.asarray(st.vx) == 0) and np.all(np.asarray(st.vz) == 0)


# --- the fixed bed: PDE relaxed at Gamma = 0 against the ODE of eq. 7 --------------------------------
def relaxed_column(nz, lz=16.0, te=1.0, mean=0.3, periods=60):
    g = Grid(3, nz, dx=lz / nz, x_boundary="free-slip")
    p = Params(gamma=0.0, te=te, law=CutoffLaw())
    run = simulate(initial_state(g, mean, 0.0), p, g, periods=periods, save_every=periods)
    rho = np.asarray(run.final_state.rho)
    _, ode = fixed_bed_profile(p.law, 1.0, te, lz, mean, z=g.z_centres())
    vmax = max(float(np.abs(run.final_state.vx).max()), float(np.abs(run.final_state.vz).max()))
    return rho, ode, vmax


def test_fixed_bed_matches_ode_and_converges():
    errs = []
    for nz in (16, 32, 64):
        rho, ode, vmax = relaxed_column(nz)
        assert np.ptp(rho, axis=0).max() < 1e-10  # columns identical: no lateral structure
        assert vmax < 1e-7  # relaxed to rest
        # no checkerboard: the profile is monotone in z
        assert np.all(np.diff(rho[1]) <= 1e-12)
        errs.append(np.max(np.abs(rho[1] - ode)))
    assert errs[0] > errs[1] > errs[2], errs
    assert errs[2] < 5e-3, errs
    assert slope([1, 0.5, 0.25], errs) > 1.0, errs


# --- vmap over Gamma equals a Python loop by value ---------------------------------------------------
def test_vmap_equals_loop_by_value():
    g = Grid(10, 10)
    s0 = initial_state(g, 0.35, 1e-2, 3)
    gammas = jnp.array([0.5, 1.5, 2.5])
    cfg = SolverConfig(method="rk3", periods=3, steps_per_period=26, save_periods=(0, 2, 3))
    batch = solve_batch(s0, Params(gamma=gammas), g, cfg)
    for k, gam in enumerate(gammas):
        one = solve_jit(s0, Params(gamma=gam), g, cfg)
        for a, b in zip(jax.tree_util.tree_leaves(one.state), jax.tree_util.tree_leaves(batch.state)):
            np.testing.assert_array_equal(np.asarray(a), np.asarray(b[k]))
    # and the members genuinely differ
    assert float(jnp.max(jnp.abs(batch.state.vz[0] - batch.state.vz[2]))) > 1e-3


def test_probe_times_end_on_the_last_step_for_any_steps_per_period():
    g = Grid(8, 8)
    run = simulate(initial_state(g, 0.35), Params(gamma=2.0), g, periods=10, method="euler", save_every=3, average_periods=2, probe=(3, 3))
    assert run.config.steps_per_period == 42
    assert float(run.solution.probe_t[-1]) == float(run.solution.t[-1])


def test_batch_with_a_later_leaf_batched():
    g = Grid(6, 6)
    cfg = SolverConfig(method="rk3", periods=1, steps_per_period=26, save_periods=(0, 1))
    sol = solve_batch(initial_state(g, 0.3), Params(te=jnp.array([1.0, 2.0])), g, cfg)
    assert sol.state.rho.shape == (2, 2, 6, 6)
