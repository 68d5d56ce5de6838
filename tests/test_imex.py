"""IMEX time stepping (docs/schemes.md): the implicit operator mu lap v - vz/tau is the right-hand
side's linear part and is inverted exactly for every wall kind; the methods have their order;
mass is exact; vmap, grad and jvp go through; the planner steps at the explicit part's limit;
the robust scheme keeps rho > 0 with imex-ssp3."""

import itertools

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import pytest
from jax.flatten_util import ravel_pytree

from jgran.core import implicit
from jgran.core.grid import Grid
from jgran.core.linear import linear_velocities
from jgran.core.laws import LongTailLaw
from jgran.core.model import nonlinear, rhs, z_mean
from jgran.core.params import Params
from jgran.core.state import State, initial_state
from jgran.integrate.batch import batch_axes
from jgran.integrate.solve import (Integrals, SolverConfig, model_term, planned_steps, simulate, solve_batch, solve_jit)
from jgran.integrate.stepper import IMEX_SOLVERS, IMEX_TABLEAUX, imex_step
from jgran.integrate.timestep import stability_limit
from step_helpers import final_state

# every wall kind: (grid keywords, slip lengths)
WALLS = {
    "no-slip": (dict(), dict()),
    "free-slip": (dict(x_boundary="free-slip", z_boundary="free-slip"), dict()),
    "mixed": (dict(x_boundary="free-slip", z_boundary="no-slip", lid_boundary="free-slip"), dict()),
    "slip-each": (dict(x_boundary="slip", z_boundary="slip", lid_boundary="slip"),
                  dict(side_slip=0.4, plate_slip=0.7, lid_slip=2.5)),
    "periodic": (dict(x_boundary="periodic"), dict()),
    "periodic-upwind": (dict(x_boundary="periodic", scheme="upwind"), dict()),
    "periodic-slip-lid": (dict(x_boundary="periodic", lid_boundary="slip"), dict(lid_slip=1.5)),
    "upwind-slip": (dict(x_boundary="slip", z_boundary="free-slip", scheme="upwind"), dict(side_slip=0.3)),
}


def _setup(name, nx=7, nz=6):
    kw, slips = WALLS[name]
    g = Grid(nx, nz, dx=0.7, dz=0.9, **kw)
    return g, Params(mu=1.3, tau=0.8, **slips)


def _random_velocities(g, seed=0):
    rng = np.random.default_rng(seed)
    return jnp.asarray(rng.normal(size=g.shapes["vx"])), jnp.asarray(rng.normal(size=g.shapes["vz"]))


# --- the operator ----------------------------------------------------------------------------------
@pytest.mark.parametrize("name", list(WALLS))
def test_solve_is_the_dense_solve_of_the_same_matrix(name):
    """(I - c L)^-1 by transforms / line solves equals NumPy's dense solve of L's matrix (to 1e-12),
    and the dense-eigenbasis variant agrees too."""
    g, p = _setup(name)
    rx, rz = _random_velocities(g)
    flat, unravel = ravel_pytree((rx, rz))
    L = np.asarray(jax.jit(jax.jacfwd(lambda f: ravel_pytree(linear_velocities(*unravel(f), p, g))[0]))(flat))
    c = 0.37
    ref = np.linalg.solve(np.eye(L.shape[0]) - c * L, np.asarray(flat))
    for dense in (False, True):
        got = np.asarray(ravel_pytree(jax.jit(lambda a, b: implicit.solve(a, b, c, p, g, dense=dense))(rx, rz))[0])
        np.testing.assert_allclose(got, ref, rtol=0, atol=1e-12 * np.max(np.abs(ref)))


@pytest.mark.parametrize("name", ["no-slip", "periodic", "slip-each"])
def test_solve_chain_is_the_stages_solved_one_after_another(name):
    """`implicit.solve_chain` (one forward transform for every stage; line solves with slip walls) gives
    the stages Y_i = (I - c L)^-1 (r + sum_j w_ij c L Y_j) that `solve` gives one after another (to 1e-12)."""
    g, p = _setup(name)
    rx, rz = _random_velocities(g, seed=3)
    c, weights = 0.37, [[], [-1.0], [0.4, -0.7]]
    got = jax.jit(lambda a, b: implicit.solve_chain(a, b, c, weights, p, g))(rx, rz)
    ref, cly = [], []
    for w in weights:
        r = [rx + sum(wj * l[0] for wj, l in zip(w, cly)), rz + sum(wj * l[1] for wj, l in zip(w, cly))]
        y = implicit.solve(*r, c, p, g)
        ref.append(y)
        cly.append((y[0] - r[0], y[1] - r[1]))
    np.testing.assert_allclose(ravel_pytree(got)[0], ravel_pytree(ref)[0], rtol=0,
                               atol=1e-12 * float(np.max(np.abs(ravel_pytree(ref)[0]))))


@pytest.mark.parametrize("name", ["slip-each", "periodic", "upwind-slip"])
def test_the_right_hand_side_is_nonlinear_plus_linear(name):
    """rhs = nonlinear + L (L = `jgran.core.linear`, the operator `implicit.solve` inverts); the
    nonlinear part holds no mu at all, and its vz part changes with tau only by V(rho, t) / tau."""
    g, p = _setup(name, 8, 8)
    s = initial_state(g, 0.35, 0.05, 1)
    rx, rz = _random_velocities(g, 3)
    s = State(rho=s.rho, vx=0.1 * rx, vz=0.1 * rz)
    if g.spectral_x:  # the periodic spectral scheme's state lives in its band
        from jgran.core import spectral

        s = spectral.project(s)

    @jax.jit
    def split(q):
        d = nonlinear(0.7, s, q, g)
        return d.vx, d.vz

    def explicit(mu, tau):
        q = Params(mu=mu, tau=tau, side_slip=p.side_slip, plate_slip=p.plate_slip, lid_slip=p.lid_slip)
        return split(q) + (q,)

    ex1, ez1, q = explicit(1.3, 0.8)
    d, n = rhs(0.7, s, q, g), nonlinear(0.7, s, q, g)
    lx, lz = linear_velocities(s.vx, s.vz, q, g)
    np.testing.assert_array_equal(d.rho, n.rho)
    np.testing.assert_array_equal(d.vx, n.vx + lx)
    np.testing.assert_array_equal(d.vz, n.vz + lz)
    ex0, ez0, _ = explicit(0.0, 0.8)
    np.testing.assert_allclose(ex1, ex0, atol=1e-12)
    np.testing.assert_allclose(ez1, ez0, atol=1e-12)
    _, ez2, _ = explicit(1.3, 1.6)
    face = jnp.exp(z_mean(jnp.log(s.rho))) if g.scheme == "upwind" else z_mean(s.rho)
    v = q.law(face) * q.forcing(0.7)
    if g.spectral_x:
        from jgran.core import spectral

        v = spectral.dealias(v)
    np.testing.assert_allclose(ez1 - ez2, v * (1 / 0.8 - 1 / 1.6), atol=1e-12)


# --- the methods -----------------------------------------------------------------------------------
def _order_conditions(tab):
    """Residuals of the additive RK order conditions up to the tableau's order (every mix of parts)."""
    s = len(tab.c)
    A, Ah = np.zeros((s, s)), np.zeros((s, s))
    for i in range(s):
        A[i, :i] = tab.a[i]
        Ah[i, :i + 1] = tab.a_hat[i]
    parts = [(np.asarray(tab.b), A), (np.asarray(tab.b_hat), Ah)]
    one = np.ones(s)
    res = []
    for b, _ in parts:
        res.append(b @ one - 1)
        for _, M in parts:
            res.append(b @ (M @ one) - 1 / 2)
    if tab.order >= 3:
        for (b, _), (_, M1), (_, M2) in itertools.product(parts, parts, parts):
            res.append(b @ ((M1 @ one) * (M2 @ one)) - 1 / 3)
            res.append(b @ (M1 @ (M2 @ one)) - 1 / 6)
    return np.abs(res)


@pytest.mark.parametrize("method", list(IMEX_TABLEAUX))
def test_tableaux_satisfy_their_order_conditions(method):
    tab = IMEX_TABLEAUX[method]
    assert np.max(_order_conditions(tab)) < 1e-12
    np.testing.assert_allclose([sum(row) for row in tab.a], tab.c, atol=1e-15)  # explicit stage times


@pytest.fixture(scope="module")
def order_runs():
    """Every IMEX method over 2 time units on an 8 x 8 box, 16..128 steps (one compile per method:
    the step is an argument), against rk3 at 2048 steps."""
    g, p = Grid(8, 8), Params()
    s0 = initial_state(g, 0.35, 0.05)
    span = 2.0
    ref = final_state("rk3", s0, p, g, span, jnp.asarray(span / 2048), 2048)
    out = {m: [final_state(m, s0, p, g, span, jnp.asarray(span / n), 128) for n in (16, 32, 64, 128)] for m in IMEX_TABLEAUX}
    return s0, ref, out


@pytest.mark.parametrize("method", list(IMEX_TABLEAUX))
def test_temporal_order_slopes(order_runs, method):
    """Error against a fine reference falls 2^order per halving of dt, from 32 steps on (measured,
    16/32/64/128 steps: ssp3 3.01, 3.00, 3.00; ars443 2.86, 2.86, 2.91; ars232 2.11, 2.03, 1.94;
    ark324 2.78, 2.88, 2.93; its first halving is still pre-asymptotic, so it is not checked)."""
    _, ref, out = order_runs
    errs = [max(float(jnp.max(jnp.abs(a - b))) for a, b in zip(jax.tree_util.tree_leaves(s), jax.tree_util.tree_leaves(ref)))
            for s in out[method]]
    slopes = np.log2(np.asarray(errs[:-1]) / np.asarray(errs[1:]))
    assert np.all(slopes[1:] > IMEX_TABLEAUX[method].order - 0.2), (errs, slopes)
    assert slopes[0] > IMEX_TABLEAUX[method].order - 0.5, (errs, slopes)


def test_mass_is_exact(order_runs):
    s0, _, out = order_runs
    m0 = float(jnp.sum(s0.rho))
    for states in out.values():
        for s in states:
            assert abs(float(jnp.sum(s.rho)) - m0) <= 1e-13 * m0


# --- vmap, lanes, grad, jvp -----------------------------------------------------------------------
def test_solve_vmaps_and_runs_in_lanes():
    """Members differing in mu, tau, dt and every slip length (so in every matrix): vmap, and the batch
    as a trailing axis ("lanes", parameters broadcasting from the right), equal a loop."""
    g, _ = _setup("slip-each")
    mus, taus, cs = jnp.array([1.0, 0.5, 2.0]), jnp.array([1.0, 2.0, 0.5]), jnp.array([0.3, 0.1, 0.7])
    sides, plates, lids = jnp.array([0.0, 2.0, 0.3]), jnp.array([0.5, jnp.inf, 0.0]), jnp.array([1.0, 0.1, 4.0])
    rng = np.random.default_rng(1)
    rx, rz = (jnp.asarray(rng.normal(size=(3,) + g.shapes[k])) for k in ("vx", "vz"))
    one = jax.jit(lambda a, b, c, p: implicit.solve(a, b, c, p, g))
    loop = [one(rx[k], rz[k], cs[k], Params(mu=mus[k], tau=taus[k], side_slip=sides[k], plate_slip=plates[k],
                                                 lid_slip=lids[k])) for k in range(3)]
    batched = Params(mu=mus, tau=taus, side_slip=sides, plate_slip=plates, lid_slip=lids)
    vm = eqx.filter_jit(eqx.filter_vmap(lambda a, b, c, p: implicit.solve(a, b, c, p, g),
                                        in_axes=(0, 0, 0, batch_axes(batched))))(rx, rz, cs, batched)
    lanes_g = Grid(7, 6, dx=0.7, dz=0.9, x_boundary="slip", z_boundary="slip", lid_boundary="slip")
    ln = jax.jit(lambda a, b, c, p: implicit.solve(a, b, c, p, lanes_g))(jnp.moveaxis(rx, 0, -1), jnp.moveaxis(rz, 0, -1), cs, batched)
    for k in range(3):
        for f in range(2):
            np.testing.assert_allclose(vm[f][k], loop[k][f], rtol=1e-13, atol=1e-14)
            np.testing.assert_allclose(jnp.moveaxis(ln[f], -1, 0)[k], loop[k][f], rtol=1e-13, atol=1e-14)


def test_grad_of_the_solve_matches_finite_differences():
    """jax.grad of the implicit solve in mu, tau, the stage weight c and each slip length."""
    g, _ = _setup("slip-each")
    rx, rz = _random_velocities(g, 4)

    @jax.jit
    def f(x):
        p = Params(mu=x[0], tau=x[1], side_slip=x[3], plate_slip=x[4], lid_slip=x[5])
        vx, vz = implicit.solve(rx, rz, x[2], p, g)
        return jnp.sum(jnp.sin(vx)) + jnp.sum(jnp.sin(vz) ** 2)

    x0 = jnp.array([1.3, 0.8, 0.37, 0.4, 0.7, 2.5])
    grad = jax.grad(f)(x0)
    for k in range(6):
        e = 1e-6 * jnp.eye(6)[k]
        np.testing.assert_allclose(float(grad[k]), float((f(x0 + e) - f(x0 - e)) / 2e-6), rtol=1e-6)


@pytest.mark.slow
def test_grad_and_jvp_of_imex_steps_match_finite_differences():
    """jax.grad in (mu, tau, slip lengths) and jax.jvp in the state (Floquet's period map) of 4
    imex-ssp3 steps on a slip-walled box, against central differences."""
    g = Grid(6, 6, x_boundary="slip", z_boundary="slip")
    s0 = initial_state(g, 0.35, 5e-2, 2)

    @jax.jit
    def steps(s, x):
        p = Params(mu=x[0], tau=x[1], side_slip=x[2], plate_slip=x[3], lid_slip=x[3])
        f = lambda t, y: nonlinear(t, y, p, g)  # noqa: E731
        return jax.lax.fori_loop(0, 4, lambda k, y: imex_step(f, k * 0.4, y, 0.4, "imex-ssp3", p, g), s)

    def energy(x):
        st = steps(s0, x)
        return jnp.sum(st.vx**2) + jnp.sum(st.vz**2)

    x0 = jnp.array([1.0, 1.0, 0.7, 0.5])
    grad = jax.grad(energy)(x0)
    for k in range(4):
        e = 1e-5 * jnp.eye(4)[k]
        np.testing.assert_allclose(float(grad[k]), float((energy(x0 + e) - energy(x0 - e)) / 2e-5), rtol=1e-6)
    ds = jax.tree_util.tree_map(lambda a: jnp.asarray(np.random.default_rng(5).normal(size=a.shape)), s0)
    _, tangent = jax.jvp(lambda s: steps(s, x0), (s0,), (ds,))
    e = 1e-6
    plus = steps(jax.tree_util.tree_map(lambda a, d: a + e * d, s0, ds), x0)
    minus = steps(jax.tree_util.tree_map(lambda a, d: a - e * d, s0, ds), x0)
    for t, a, b in zip(jax.tree_util.tree_leaves(tangent), jax.tree_util.tree_leaves(plus), jax.tree_util.tree_leaves(minus)):
        np.testing.assert_allclose(np.asarray(t), np.asarray((a - b) / (2 * e)), atol=1e-7 * float(jnp.max(jnp.abs(t))))


CFG = SolverConfig(method="imex-ssp3", periods=1, steps_per_period=16, save_periods=(0, 1))
G_SLIP = Grid(8, 8, x_boundary="slip", z_boundary="slip")


@pytest.mark.slow
def test_solve_batch_equals_loop():
    """Through `solve_batch` (lanes): members differing in mu, tau and the slip lengths."""
    s0 = initial_state(G_SLIP, 0.35, 1e-2, 2)
    mus, taus = jnp.array([1.0, 0.5]), jnp.array([1.0, 2.0])
    sides, plates = jnp.array([0.0, 2.0]), jnp.array([0.5, jnp.inf])
    batched = Params(mu=mus, tau=taus, side_slip=sides, plate_slip=plates, lid_slip=plates)
    lanes = solve_batch(s0, batched, G_SLIP, CFG)
    for k in range(2):
        one = solve_jit(s0, Params(mu=mus[k], tau=taus[k], side_slip=sides[k], plate_slip=plates[k], lid_slip=plates[k]),
                        G_SLIP, CFG)
        for a, b in zip(jax.tree_util.tree_leaves(one.state), jax.tree_util.tree_leaves(lanes.state)):
            np.testing.assert_allclose(np.asarray(b[k]), np.asarray(a), rtol=1e-12, atol=1e-14)


@pytest.mark.slow
def test_grad_through_an_imex_solve_matches_finite_differences():
    """d/d(mu, tau, plate slip length) of the final kinetic energy through `solve` (diffrax's adjoint)."""
    s0 = initial_state(G_SLIP, 0.35, 1e-2, 2)

    def energy(mu, tau, b):
        st = solve_jit(s0, Params(mu=mu, tau=tau, plate_slip=b, lid_slip=b), G_SLIP, CFG).state
        return jnp.sum(st.vx[-1] ** 2) + jnp.sum(st.vz[-1] ** 2)

    x0 = (1.0, 1.0, 0.5)
    g = jax.grad(energy, argnums=(0, 1, 2))(*x0)
    for k in range(3):
        h = 1e-5
        xp, xm = list(x0), list(x0)
        xp[k] += h
        xm[k] -= h
        fd = (energy(*xp) - energy(*xm)) / (2 * h)
        np.testing.assert_allclose(float(g[k]), float(fd), rtol=1e-6)


# --- the planner, positivity -----------------------------------------------------------------------
def test_planner_steps_at_the_explicit_limit():
    """No viscous limit: at 128^2 (dx = 1/4) the IMEX step is >= 5x rk3's, and >= 16 steps a period."""
    g = Grid(128, 128, dx=0.25)
    s0, p = initial_state(g, 0.35), Params()
    rk3, _ = planned_steps("rk3", p, g, s0, None, 10)
    spp, limit = planned_steps("imex-ssp3", p, g, s0, None, 10)
    assert 16 <= spp <= rk3 / 5, (spp, rk3)
    assert stability_limit("imex-ssp3", 0.25, 0.25, 1.0, 1.0, 2.0, 1.0)["viscous"] == np.inf
    g32 = Grid(32, 32)
    assert planned_steps("imex-ssp3", p, g32, initial_state(g32, 0.35), None, 10)[0] == 16  # the forcing's floor


def test_planner_refuses_an_unstable_imex_dt():
    g = Grid(16, 16)
    with pytest.raises(ValueError, match="unstable.*imex-ssp3"):
        simulate(initial_state(g, 0.35), Params(), g, periods=1, average_periods=1, method="imex-ssp3", dt=1.5)


def test_imex_ssp3_keeps_rho_positive_for_any_state():
    """The robust scheme's positivity proof carries over (rho is stepped by ssprk3's convex Euler
    stages of dt): any state, any step, rho > 0 and mass exact."""
    g = Grid(9, 7, scheme="upwind")
    p = Params(gamma=5.0, te=0.5, law=LongTailLaw(alpha=5.1, beta=0.5))
    solver = IMEX_SOLVERS["imex-ssp3"]()
    step = jax.jit(lambda y0, h: solver.step(model_term("imex-ssp3"), 0.3, 0.3 + h, y0, (p, g, h), None, False)[0])
    for seed, dt in itertools.product(range(3), (0.1, 2.0)):
        k1, k2, k3 = jax.random.split(jax.random.PRNGKey(seed), 3)
        rho = jnp.exp(jax.random.uniform(k1, (g.nx, g.nz), minval=-70.0, maxval=1.0))
        s = State(rho=rho, vx=50.0 * jax.random.normal(k2, g.shapes["vx"]), vz=50.0 * jax.random.normal(k3, g.shapes["vz"]))
        y0 = (s, Integrals(s.rho, s.vx, s.vz))
        s1, _ = step(y0, jnp.asarray(dt))
        rho1 = np.asarray(s1.rho)
        assert np.all(np.isfinite(rho1)) and np.all(rho1 > 0), rho1.min()
        np.testing.assert_allclose(rho1.sum(), float(s.rho.sum()), rtol=1e-13)


@pytest.mark.slow
def test_imex_amplitude_agrees_with_rk3():
    """The default case on a 16 x 16 box (dx = 1: the viscous limit sets rk3's step) for 60 periods:
    max|psi| of every IMEX method within 1 % of rk3's."""
    from jgran.analysis.diagnostics import summary

    g = Grid(16, 16)
    s0 = initial_state(g, 0.35)
    amps = {m: summary(simulate(s0, Params(), g, periods=60, method=m, save_every=60))["amplitude"]
            for m in ("rk3", *IMEX_TABLEAUX)}
    for m in IMEX_TABLEAUX:
        assert abs(amps[m] - amps["rk3"]) <= 0.01 * amps["rk3"], amps
