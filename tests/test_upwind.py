"""The upwind (robust) scheme: well-balanced, positivity-preserving, conservative, 2nd order,
differentiable and vmappable (docs/schemes.md and docs/validation/numerics.md)."""

import diffrax
import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jgran import CutoffLaw, Grid, LongTailLaw, Params, State, initial_state
from jgran.theory.fixed_bed import discrete_profile, fixed_bed_profile
from jgran.core.model import face_fluxes, rhs
from jgran.integrate.solve import Carry, Integrals, SolverConfig, solve_jit, vector_field, simulate, solve_batch
from jgran.integrate.stepper import LoopedSSPRK3
from test_numerics import L, PAR, manufactured, slope

LONG_TAIL = LongTailLaw(alpha=5.1, beta=0.5)  # Fig. 8: the profile falls by a factor ~13 per cell


# --- choosing the scheme ---------------------------------------------------------------------------
def test_scheme_names_and_aliases():
    assert Grid(4, 4).scheme == "centred"
    assert Grid(4, 4, scheme="robust").scheme == "upwind"
    with pytest.raises(ValueError, match="choose one of centred, upwind, robust"):
        Grid(4, 4, scheme="weno")
    with pytest.raises(ValueError, match="only for the centred scheme"):
        Grid(4, 4, scheme="upwind", flux_limit=2.0)


def test_default_method_is_ssp():
    g = Grid(6, 6, scheme="upwind")
    run = simulate(initial_state(g, 0.35), Params(), g, periods=1, average_periods=1)
    assert run.config.method == "ssprk3"


# --- space: 2nd order on the manufactured solution of tests/test_numerics.py -----------------------
@pytest.mark.parametrize("kind", ["no-slip", "free-slip"])
def test_spatial_convergence_slope(kind):
    """Mean error of every field's tendency falls as dx^2 (the limiters clip smooth extrema, so the
    maximum error there is 1st order, as for every TVD scheme: docs/schemes.md and docs/validation/numerics.md)."""
    errs, hs = [], []
    for n in (8, 16, 32, 64):
        g = Grid(n, n, dx=L / n, x_boundary=kind, z_boundary=kind, scheme="upwind")
        s, ex = manufactured(kind, n, 0.7)
        num = eqx.filter_jit(rhs)(0.7, s, PAR, g)  # one compile per grid beats op-by-op dispatch here
        errs.append(max(float(jnp.mean(jnp.abs(a - b))) for a, b in zip((num.rho, num.vx, num.vz), ex)))
        hs.append(L / n)
    assert slope(hs, errs) >= 1.9, errs


# --- positivity for any state ----------------------------------------------------------------------
def hostile_state(g, seed):
    """Densities over 30 decades (vacuum next to a dense bed) and velocities up to +-50."""
    k1, k2, k3 = jax.random.split(jax.random.PRNGKey(seed), 3)
    rho = jnp.exp(jax.random.uniform(k1, (g.nx, g.nz), minval=-70.0, maxval=1.0))
    vx = 50.0 * jax.random.normal(k2, g.shapes["vx"])
    vz = 50.0 * jax.random.normal(k3, g.shapes["vz"])
    return State(rho=rho, vx=vx, vz=vz)


@pytest.mark.parametrize("xb", ["no-slip", "periodic"])
@pytest.mark.parametrize("dt", [0.1, 2.0])
def test_one_ssprk3_step_keeps_rho_positive_for_any_state(xb, dt):
    """Any state, any step: the positivity limiter (given the step) keeps rho > 0, mass exact."""
    g = Grid(9, 7, x_boundary=xb, scheme="upwind")
    p = Params(gamma=5.0, te=0.5, law=LONG_TAIL)
    term, solver = diffrax.ODETerm(vector_field), LoopedSSPRK3()
    for seed in range(3):
        s = hostile_state(g, seed)
        y0 = (s, Integrals(s.rho, s.vx, s.vz))
        (s1, _), *_ = solver.step(term, 0.3, 0.3 + dt, y0, (p, g, dt), None, False)
        rho1 = np.asarray(s1.rho)
        assert np.all(np.isfinite(rho1)) and np.all(rho1 > 0), rho1.min()
        np.testing.assert_allclose(rho1.sum(), float(s.rho.sum()), rtol=1e-13)
        assert np.all(np.isfinite(np.asarray(s1.vx))) and np.all(np.isfinite(np.asarray(s1.vz)))


def test_without_the_limiter_a_large_step_empties_cells():
    """The check above can fail: the same step without the step-aware limiter drives rho negative."""
    g = Grid(9, 7, scheme="upwind")
    p = Params(gamma=5.0, te=0.5, law=LONG_TAIL)
    s = hostile_state(g, 0)
    y0 = (s, Integrals(s.rho, s.vx, s.vz))
    (s1, _), *_ = LoopedSSPRK3().step(diffrax.ODETerm(vector_field), 0.3, 0.4, y0, (p, g), None, False)
    assert float(jnp.min(s1.rho)) < 0


def test_limiter_idle_under_the_planned_step():
    """At the planner's step the limited fluxes are the plain upwind ones (the limiter only guards)."""
    g = Grid(12, 12, scheme="upwind")
    p = Params(gamma=3.0)
    run = simulate(initial_state(g, 0.35, 1e-2), p, g, periods=3, average_periods=1)
    dt = float(p.period) / run.config.steps_per_period
    for k in range(run.solution.t.shape[0]):
        s = jax.tree_util.tree_map(lambda a: a[k], run.solution.state)
        for a, b in zip(face_fluxes(s, g, dt), face_fluxes(s, g)):
            np.testing.assert_array_equal(np.asarray(a), np.asarray(b))


# --- well-balanced: the discrete rest state is kept to rounding ------------------------------------
@pytest.mark.parametrize("law,te", [(CutoffLaw(), 2.0), (CutoffLaw(), 0.5), (LONG_TAIL, 2.0)], ids=["cutoff", "cutoff-T0.5", "longtail-5.1"])
def test_rest_state_kept_to_rounding(law, te):
    nz = 24
    rho = discrete_profile(law, 1.0, te, 1.0, nz, 0.35)
    g = Grid(4, nz, scheme="upwind")
    s0 = State(rho=jnp.asarray(np.tile(rho, (4, 1))), vx=jnp.zeros(g.shapes["vx"]), vz=jnp.zeros(g.shapes["vz"]))
    d = eqx.filter_jit(rhs)(0.0, s0, Params(gamma=0.0, te=te, law=law), g)  # compiled, as a run evaluates it
    assert float(jnp.max(jnp.abs(d.rho))) == 0.0
    assert float(jnp.max(jnp.abs(d.vz))) < 1e-13 and float(jnp.max(jnp.abs(d.vx))) < 1e-13
    run = simulate(s0, Params(gamma=0.0, te=te, law=law), g, periods=10, save_every=10, average_periods=1)
    st = run.final_state
    assert float(jnp.max(jnp.abs(st.vz))) < 1e-12 and float(jnp.max(jnp.abs(st.vx))) < 1e-12
    assert float(jnp.max(jnp.abs(st.rho - s0.rho) / s0.rho)) < 1e-12
    if law is LONG_TAIL:
        assert rho[0] / rho[1] > 1.2 and rho[-2] / rho[-1] > 12  # steep: 13x per cell near the lid


def test_discrete_rest_state_converges_to_eq7():
    errs = []
    for nz in (16, 32, 64):
        rho = discrete_profile(CutoffLaw(), 1.0, 1.0, 16.0 / nz, nz, 0.3)
        _, ode = fixed_bed_profile(CutoffLaw(), 1.0, 1.0, 16.0, 0.3, z=(np.arange(nz) + 0.5) * 16.0 / nz)
        errs.append(np.max(np.abs(rho - ode)))
    assert errs[0] > errs[1] > errs[2] and errs[2] < 2e-3, errs
    assert slope([1, 0.5, 0.25], errs) > 1.5, errs


def test_relaxed_bed_matches_ode_as_well_as_centred():
    """From a uniform bed at Gamma = 0 both schemes relax to rest; the upwind profile is as close
    to the ODE of eq. 7 as the centred one (and to its own discrete rest state to 1e-7)."""
    nz, lz, te, mean = 32, 16.0, 1.0, 0.3
    _, ode = fixed_bed_profile(CutoffLaw(), 1.0, te, lz, mean, z=(np.arange(nz) + 0.5) * lz / nz)
    err = {}
    for scheme in ("centred", "upwind"):
        g = Grid(3, nz, dx=lz / nz, x_boundary="free-slip", scheme=scheme)
        run = simulate(initial_state(g, mean, 0.0), Params(gamma=0.0, te=te), g, periods=60, save_every=60)
        rho = np.asarray(run.final_state.rho)[1]
        err[scheme] = np.max(np.abs(rho - ode))
        if scheme == "upwind":
            assert np.max(np.abs(rho - discrete_profile(CutoffLaw(), 1.0, te, lz / nz, nz, mean))) < 1e-7
    assert err["upwind"] < 1.5 * err["centred"], err


# --- conservative, vmappable, resumable, differentiable --------------------------------------------
G8 = Grid(8, 8, scheme="upwind")
CFG = SolverConfig(method="ssprk3", periods=2, steps_per_period=60, save_periods=(0, 1, 2))


def test_vmap_equals_loop_and_mass_exact():
    s0 = initial_state(G8, 0.3, 1e-2, 2)
    gammas = jnp.array([1.0, 4.0, 8.0])
    batch = solve_batch(s0, Params(gamma=gammas), G8, CFG)
    assert np.all(np.isfinite(np.asarray(batch.state.vz)))
    for k, gam in enumerate(gammas):
        one = solve_jit(s0, Params(gamma=gam), G8, CFG)
        for a, b in zip(jax.tree_util.tree_leaves(one.state), jax.tree_util.tree_leaves(batch.state)):
            np.testing.assert_allclose(np.asarray(b[k]), np.asarray(a), rtol=1e-13, atol=1e-15)
    mass = np.asarray(batch.state.rho).sum(axis=(-2, -1))
    np.testing.assert_allclose(mass, np.broadcast_to(mass[:, :1], mass.shape), rtol=1e-13)
    assert np.all(np.asarray(batch.state.rho) > 0)


def test_pieces_equal_one_run_bitwise():
    s0 = initial_state(G8, 0.3, 1e-2, 2)
    p = Params(gamma=3.0)
    whole = solve_jit(s0, p, G8, CFG)
    half = SolverConfig(method="ssprk3", periods=1, steps_per_period=60, save_periods=(0, 1))
    a = solve_jit(s0, p, G8, half)
    mid = jax.tree_util.tree_map(lambda x: x[-1], a.state)
    b = solve_jit(mid, p, G8, half, 0.0, 1, a.carry)
    assert isinstance(b.carry, Carry)
    for x, y in zip(jax.tree_util.tree_leaves(whole.state), jax.tree_util.tree_leaves(b.state)):
        np.testing.assert_array_equal(np.asarray(x[-1]), np.asarray(y[-1]))


def test_gradient_matches_finite_differences():
    """d/d(gamma, beta) of the final kinetic energy through the solve, limiters included."""
    s0 = initial_state(G8, 0.3, 1e-2, 2)
    cfg = SolverConfig(method="ssprk3", periods=1, steps_per_period=60, save_periods=(0, 1))

    def energy(gamma, beta):
        p = Params(gamma=gamma, law=LongTailLaw(alpha=1.5, beta=beta))
        st = solve_jit(s0, p, G8, cfg).state
        return jnp.sum(st.rho[-1][:-1] * st.vx[-1] ** 2) + jnp.sum(st.rho[-1][:, :-1] * st.vz[-1] ** 2)

    g = jax.grad(energy, argnums=(0, 1))(3.0, 0.5)
    for k, (x, h) in enumerate(((3.0, 1e-5), (0.5, 1e-5))):
        args_p = [3.0, 0.5]
        args_m = [3.0, 0.5]
        args_p[k] += h
        args_m[k] -= h
        fd = (energy(*args_p) - energy(*args_m)) / (2 * h)
        assert np.isfinite(float(g[k]))
        np.testing.assert_allclose(float(g[k]), float(fd), rtol=1e-5)


# --- the applications run it -----------------------------------------------------------------------
def test_floquet_period_map_is_the_solve():
    """Floquet's period map with the upwind scheme and ssprk3 is jgran.integrate.solve's run, step for step."""
    from jgran.analysis.floquet import PeriodMap

    pm = PeriodMap(G8, 24, "ssprk3")
    p = Params(gamma=2.0)
    s0 = initial_state(G8, 0.35, 1e-2, 1)
    sol = solve_jit(s0, p, G8, SolverConfig(method="ssprk3", periods=2, steps_per_period=24, save_periods=(0, 1, 2)))
    y = pm.apply(pm.flatten(s0), p)
    np.testing.assert_allclose(np.asarray(y), np.asarray(pm.flatten(jax.tree_util.tree_map(lambda a: a[1], sol.state))),
                               rtol=0, atol=1e-13)
    jv = pm.jvp(pm.flatten(s0), p, jnp.ones_like(y))
    assert np.all(np.isfinite(np.asarray(jv)))


def test_sweep_and_file_record_the_scheme(tmp_path):
    from cli_helpers import run_cli

    from jgran import sweep

    res = sweep(Grid(8, 8, scheme="robust"), Params(), {"gamma": np.array([1.0, 9.0])}, periods=4, average_periods=2,
                segments=1)
    assert res.config.method == "ssprk3" and np.all(res.ok)
    out = tmp_path / "r.nc"
    code, _, err = run_cli(["run", "--scheme", "robust", "--nx", "8", "--nz", "8", "--periods", "2",
                            "--average-periods", "1", "--out", str(out), "--no-plot"])
    assert code == 0, err
    import xarray as xr

    with xr.open_dataset(out) as ds:
        assert ds.attrs["scheme"] == "upwind" and ds.attrs["method"] == "ssprk3"
    code, _, err = run_cli(["fit", "--data", str(out), "--params", "beta", "--scheme", "centred"])
    assert code != 0 and "written with the upwind scheme" in err and len(err.strip().splitlines()) == 1
    code, _, err = run_cli(["run", "--scheme", "weno", "--nx", "8"])
    assert code == 2 and "choose one of centred, upwind, robust" in err


def test_planner_resolves_the_forcing():
    g = Grid(8, 8, scheme="upwind")
    p = Params(gamma=2.0, omega=15.0, law=LongTailLaw(alpha=0.5, beta=0.5))
    run = simulate(initial_state(g, 0.35), p, g, periods=2, average_periods=1)
    assert run.config.steps_per_period >= 16
    with pytest.raises(ValueError, match="fewer than the 16"):
        simulate(initial_state(g, 0.35), p, g, periods=2, average_periods=1, dt=0.1)


# --- the long checks of docs/schemes.md and docs/validation/numerics.md (run with -m slow) -----------------------------------
@pytest.mark.slow
def test_the_18_stress_cases_run_200_periods():
    """Gamma x T x mean density of the positivity study (the centred scheme loses 9 of them)."""
    g = Grid(32, 32, scheme="upwind")
    G, T, M = (a.ravel() for a in np.meshgrid((2.25, 3.5, 5.0), (0.5, 2.0), (0.1, 0.35, 0.49), indexing="ij"))
    params = Params(gamma=jnp.asarray(G), te=jnp.asarray(T))
    states = jax.vmap(lambda m: initial_state(g, m))(jnp.asarray(M))
    from jgran import plan

    config, _, _ = plan(jax.tree_util.tree_map(lambda a: a[0], states), params, g, periods=200)
    rho = np.asarray(solve_batch(states, params, g, config).state.rho)
    assert np.all(np.isfinite(rho)) and np.all(rho > 0)
    mass = rho.sum(axis=(-2, -1))
    assert np.max(np.abs(mass - mass[:, :1]) / mass[:, :1]) < 1e-11


@pytest.mark.slow
@pytest.mark.parametrize("params", [Params(gamma=2.0, law=LONG_TAIL), Params(gamma=10.0)], ids=["fig8-alpha5.1", "gamma10"])
def test_hard_cases_run_300_periods(params):
    g = Grid(32, 32, scheme="robust")
    run = simulate(initial_state(g, 0.35), params, g, periods=300, save_every=50)
    rho = np.asarray(run.solution.state.rho)
    assert np.all(rho > 0) and np.all(np.isfinite(np.asarray(run.solution.state.vz)))
    mass = rho.sum(axis=(-2, -1))
    assert np.max(np.abs(mass - mass[0])) / mass[0] < 1e-11


def test_ssprk3_weights_sum_to_one_exactly_so_mass_does_not_drift():
    """Shu-Osher stages alpha y0 + beta z with alpha = 1 - beta exact in float32 and float64: weights
    summing to 1 only to rounding (fl(1/3) + fl(2/3)) scaled the mass every step (float32 upwind, 16^2,
    80 periods: drift 6.8e-5 before, 1.7e-5 after; float64 1.3e-13 -> 3.2e-14)."""
    from jgran.integrate import stepper

    for dt in (np.float32, np.float64):
        beta = stepper._SSP_BETA.astype(dt)
        alpha = dt(1) - beta
        assert np.all(alpha + beta == dt(1)) and np.all(alpha.astype(np.float64) + beta.astype(np.float64) == 1.0)
    code = (
        "import numpy as np, jgran\njgran.set_precision('float32')\n"
        "from jgran import Grid, Params, initial_state\nfrom jgran.integrate.solve import simulate\n"
        "g = Grid(16, 16, scheme='upwind')\n"
        "run = simulate(initial_state(g, 0.35, noise=1e-3), Params(), g, periods=20, average_periods=1, save_every=20)\n"
        "m = np.asarray(run.solution.state.rho, dtype=np.float64).sum(axis=(-2, -1))\n"
        "print(abs(m[-1] - m[0]) / m[0])\n"
    )
    import os
    import subprocess
    import sys

    env = dict(os.environ, PYTHONPATH=os.pathsep.join([os.path.dirname(os.path.dirname(os.path.abspath(__file__))),
                                                       os.environ.get("PYTHONPATH", "")]))
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=300, env=env, check=True)
    drift = float(out.stdout.strip().splitlines()[-1])
    assert drift < 8e-6, drift  # 4.2e-6 measured (rounding of a periodic state, repeated each period); 1.7e-5 before
