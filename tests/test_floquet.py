"""The exact Floquet onset machinery (jgran.analysis.floquet) and Appendix B (jgran.theory.appendix_b).

Fast tests use tiny boxes (8 x 8 cells of size 4 in the paper's 32 x 32 box;
one 3 x 32 column); the long checks are marked slow.
"""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import jgran  # noqa: F401  (float64)
from jgran import Grid, Params, initial_state
from jgran.theory.appendix_b import compare_with_pde, solve_appendix_b
from jgran.analysis.floquet import PeriodMap, find_periodic_state, floquet_multipliers, mirror, mode_info, onset
from jgran import CutoffLaw
from jgran import SolverConfig, solve

GRID = Grid(8, 8, dx=4.0)
SPP = 8


@pytest.fixture(scope="module")
def pm():
    return PeriodMap(GRID, SPP)


@pytest.fixture(scope="module")
def periodic(pm):
    params = Params(gamma=1.5)
    y0 = pm.flatten(initial_state(GRID, noise=0.0))
    ps = find_periodic_state(pm, params, y0, spinup_periods=100, symmetrise=True)
    return params, ps


@pytest.fixture(scope="module")
def direct(periodic, pm):
    """A direct simulation (jgran.integrate.solve, diffrax Bosh3) from the periodic state plus a small
    zero-mass perturbation, every period saved: shared by two tests (one compile)."""
    params, ps = periodic
    v = jax.random.normal(jax.random.PRNGKey(7), ps.y.shape)
    v = pm.project(v, "all")  # zero mass
    y0 = jnp.asarray(ps.y) + 1e-7 * v / jnp.linalg.norm(v) * jnp.linalg.norm(ps.y)
    periods = 140
    sol = solve(pm.unflatten(y0), params, GRID,
                SolverConfig(method="rk3", periods=periods, steps_per_period=SPP, save_periods=tuple(range(periods + 1))))
    return y0, np.asarray(jax.vmap(pm.flatten)(sol.state))


def test_flattening_is_ravel_pytree(pm):
    from jax.flatten_util import ravel_pytree

    s = initial_state(GRID, noise=1e-2)
    s = jgran.State(rho=s.rho, vx=jnp.arange(s.vx.size, dtype=float).reshape(s.vx.shape), vz=-s.vz - 1.0)
    np.testing.assert_array_equal(np.asarray(pm.flatten(s)), np.asarray(ravel_pytree(s)[0]))
    back = pm.unflatten(pm.flatten(s))
    for a, b in zip((back.rho, back.vx, back.vz), (s.rho, s.vx, s.vz)):
        np.testing.assert_array_equal(np.asarray(a), np.asarray(b))


@pytest.mark.parametrize("method", ["rk3", "ssprk3", "imex-ssp3"])
def test_period_map_is_jgran_solve(method, pm, periodic, request):
    """The period map is jgran.integrate.solve over one period: P applied k times is a run of k periods
    (to rounding: the programs differ), and `iterate` is P applied k times."""
    params, _ = periodic
    if method == "rk3":
        y0, ys = request.getfixturevalue("direct")
        pmm = pm
    else:
        y0 = jnp.asarray(periodic[1].y)
        y0 = y0.at[0].add(1e-3)  # off the periodic state, so that the steps differ
        pmm = PeriodMap(GRID, SPP, method)
        sol = solve(pmm.unflatten(y0), params, GRID,
                    SolverConfig(method=method, periods=3, steps_per_period=SPP, save_periods=(0, 1, 2, 3)))
        ys = np.asarray(jax.vmap(pmm.flatten)(sol.state))
    y = y0
    for k in (1, 2, 3):
        y = pmm.apply(y, params)
        np.testing.assert_allclose(np.asarray(y), ys[k], rtol=0, atol=1e-13)
    np.testing.assert_allclose(np.asarray(pmm.iterate(y0, params, 3)), ys[3], rtol=0, atol=1e-13)


def test_looped_solvers_constants():
    """LoopedBosh3's registers are diffrax.Bosh3's tableau, bitwise; LoopedSSPRK3's Shu-Osher weights give
    SSP RK3's Butcher form (to rounding); one step of each on y' = lam y is its stability polynomial."""
    import diffrax

    from jgran.integrate import stepper

    bt = diffrax.Bosh3.tableau
    np.testing.assert_array_equal(stepper._C, np.append(bt.c[:2], 1.0))
    assert (stepper._A1, stepper._B1) == (bt.a_lower[0][0], bt.b_sol[0])
    assert bt.a_lower[1][0] == 0.0 and stepper._A[0] == bt.a_lower[1][1]
    np.testing.assert_array_equal(stepper._W, np.append(bt.b_sol[1:3], 0.0))
    assert bt.b_sol[3] == 0.0
    al = stepper._SSP_ALPHA
    np.testing.assert_array_equal(stepper._SSP_C, [0.0, 1.0, 0.5])
    a2 = (1 - al[1]) * np.ones(2)
    np.testing.assert_allclose(a2, [0.25, 0.25], rtol=1e-15, atol=0)
    np.testing.assert_allclose((1 - al[2]) * np.array([a2[0], a2[1], 1.0]), [1 / 6, 1 / 6, 2 / 3], rtol=1e-15, atol=0)
    assert al[0] == 0.0
    z = -0.3
    term = diffrax.ODETerm(lambda t, y, args: -0.6 * y)
    for name, poly in (("euler", 1 + z), ("rk3", 1 + z + z**2 / 2 + z**3 / 6), ("ssprk3", 1 + z + z**2 / 2 + z**3 / 6)):
        solver = stepper.SOLVERS[name]()
        y0 = jnp.asarray(1.0)
        y1 = solver.step(term, 0.0, 0.5, y0, None, solver.init(term, 0.0, 0.5, y0, None), False)[0]
        assert abs(float(y1) - poly) < 1e-15, name


def test_flat_name_is_the_package():
    import jgran.analysis.floquet as pkg
    import jgran.analysis.floquet as flat

    assert flat is pkg
    for name in pkg.__all__:
        assert getattr(flat, name) is getattr(pkg, name)


@pytest.mark.parametrize("method", ["rk3", "imex-ssp3"])
def test_jvp_matches_finite_differences(method, pm):
    """dP/dy v by jax.jvp against a central difference (the state is below rho_c, where V0 is smooth);
    the IMEX map's jvp goes through the exact implicit solves."""
    pm = pm if method == "rk3" else PeriodMap(GRID, SPP, method)
    params = Params(gamma=2.0)
    s0 = initial_state(GRID, noise=2e-2, seed=3)
    s0 = jgran.State(rho=s0.rho, vx=0.01 * jnp.ones_like(s0.vx), vz=-0.02 * jnp.ones_like(s0.vz))
    y = pm.flatten(s0)
    v = jax.random.normal(jax.random.PRNGKey(1), y.shape)
    v = v * (1e-2 * jnp.linalg.norm(y) / jnp.linalg.norm(v))
    jv = np.asarray(pm.jvp(y, params, v))
    eps = 1e-4
    fd = (np.asarray(pm.apply(y + eps * v, params)) - np.asarray(pm.apply(y - eps * v, params))) / (2 * eps)
    assert np.linalg.norm(jv - fd) / np.linalg.norm(jv) < 1e-7


def test_newton_shooting_converges(periodic, pm):
    params, ps = periodic
    assert ps.converged
    assert ps.residuals[-1] < 1e-11
    # quadratic convergence: the last step gains many digits
    assert len(ps.residuals) >= 2 and ps.residuals[-1] < 1e-3 * ps.residuals[-2]
    # the periodic state keeps the mirror symmetry and the mass
    s = ps.state
    np.testing.assert_allclose(np.asarray(pm.flatten(mirror(s))), ps.y, atol=1e-12)
    np.testing.assert_allclose(float(jnp.sum(s.rho)), 0.35 * GRID.nx * GRID.nz, rtol=1e-12)


def test_multipliers_match_decay_in_direct_simulation(periodic, pm, direct):
    """A small zero-mass perturbation of the periodic state, simulated with jgran.integrate.solve (diffrax),
    decays as the leading Floquet multiplier says.

    The leading multipliers here are a complex pair (a weakly damped lateral sound mode), so the
    perturbation norm oscillates; the multiplier is measured from the simulation by Prony's
    method: after the faster modes have died, the perturbations d_n obey
    d_{n+2} = 2 Re(mu) d_{n+1} - |mu|^2 d_n, fitted by least squares.
    """
    params, ps = periodic
    M = floquet_multipliers(pm, params, ps.y, k=4, symmetry="all")
    mu = complex(M.values[0])
    lead = abs(mu)
    second = next(abs(v) for v in M.values if abs(v) < lead - 1e-9)
    assert lead < 1.0  # a stable case
    # the neutral mass direction is excluded: no multiplier at exactly 1
    assert np.all(np.abs(M.values - 1.0) > 1e-6)
    _, ys = direct
    periods = ys.shape[0] - 1
    d = ys - ps.y[None]
    k0 = 70
    assert (second / lead) ** k0 < 1e-2  # the faster modes are gone by k0
    if abs(mu.imag) > 1e-9 * lead:
        X = np.stack([d[k0 + 1:-1].ravel(), d[k0:-2].ravel()], axis=1)
        a, b = np.linalg.lstsq(X, d[k0 + 2:].ravel(), rcond=None)[0]
        est = complex(a / 2, np.sqrt(max(-b - a * a / 4, 0.0)))
        assert abs(abs(est) - lead) < 2e-3, (est, mu)
        assert abs(abs(np.angle(est)) - abs(np.angle(mu))) < 2e-2, (est, mu)
    else:
        rate = float(np.sum(d[k0 + 1:] * d[k0:-1]) / np.sum(d[k0:-1] ** 2))
        assert abs(rate - mu.real) < 2e-3, (rate, mu)
    # and the norm decays at |mu| per period on average
    n = np.linalg.norm(d, axis=1)
    assert n[-1] < 1.5 * n[k0] * lead ** (periods - k0)


def test_mode_info_and_symmetry_classes(periodic, pm):
    params, ps = periodic
    S = floquet_multipliers(pm, params, ps.y, k=3, symmetry="symmetric")
    A = floquet_multipliers(pm, params, ps.y, k=3, symmetry="antisymmetric")
    allm = floquet_multipliers(pm, params, ps.y, k=4, symmetry="all")
    both = np.concatenate([S.values, A.values])
    # the leading multiplier of the whole zero-mass space is the leading one of one of the classes
    assert np.min(np.abs(both - allm.values[0])) < 1e-8
    info = mode_info(pm, params, ps.y, complex(A.values[0]), A.vectors[:, 0])
    assert info["symmetry"] == "antisymmetric" and info["mirror_parity"] < -0.99
    info = mode_info(pm, params, ps.y, complex(S.values[0]), S.vectors[:, 0])
    assert info["symmetry"] == "symmetric" and info["mirror_parity"] > 0.99
    assert info["crossing"] in ("+1", "-1", "complex pair")


def test_onset_report_is_json_able():
    import json

    rep = onset(GRID, Params(), [0.5, 1.0], steps_per_period=SPP, k=3, spinup_periods=30)
    json.dumps(rep)
    assert rep["gamma_c"] is None and rep["max_modulus"] < 1
    assert "no multiplier leaves the unit circle" in rep["result"]
    assert rep["least_stable_mode"]["symmetry"] in ("symmetric", "antisymmetric")
    assert [e["gamma"] for e in rep["scan"]] == [0.5, 1.0]


# ------------------------------------------------------------------------------------------------
# Appendix B
# ------------------------------------------------------------------------------------------------


def test_appendix_b_solves_its_discretised_equations():
    law = CutoffLaw()
    a = solve_appendix_b(law, gamma=0.1, n=64)
    b = solve_appendix_b(law, gamma=0.1, n=64, formulation="scalar")
    assert a.system_residual < 1e-12 and b.system_residual < 1e-12
    z = np.linspace(a.z_lock, a.lz, 41)
    ca, cb = a.coefficient(z), b.coefficient(z)
    # two independent formulations (w = Qs with v, and the single equation for v) agree
    assert np.max(np.abs(ca - cb)) < 1e-8 * np.max(np.abs(ca))
    # the printed (B-5) and (B-6) in (s, v) hold at the interior points (s' from the collocated s)
    r5, r6 = a.b5_b6_residuals(te=2.0, tau=1.0, mu=1.0)
    assert r5 < 1e-12 and r6 < 1e-5
    # boundary conditions, linearity in Gamma, and convergence in n
    assert abs(a.v[0]) < 1e-14 * np.max(np.abs(a.v)) and abs(a.v[-1]) < 1e-14 * np.max(np.abs(a.v))
    c2 = solve_appendix_b(law, gamma=0.2, n=64).coefficient(z)
    np.testing.assert_allclose(c2, 2 * ca, rtol=1e-10, atol=1e-14)
    fine = solve_appendix_b(law, gamma=0.1, n=128).coefficient(z)
    assert np.max(np.abs(fine - ca)) < 1e-6 * np.max(np.abs(ca))
    # the locked layer edge of the fixed bed (rho0 = rho_c below it)
    assert 12.5 < a.z_lock < 13.5


def test_appendix_b_matches_pde_column_at_small_gamma():
    """Linear regime of the PDE: first harmonic of v_z in the exact periodic state of a one-column
    box (dz = 1, the paper's spacing) against Appendix B.

    Tolerance 3%: the PDE is 2nd order in dz and rho0 falls by e over 1/Q = 2.5-4 cells near the
    top, so an O((Q dz)^2/12) ~ 1-2% difference is expected at dz = 1 (it halves at dz = 0.5: see
    the slow test); the rest is the non-smooth cutoff at the edge of the locked layer.
    """
    r = compare_with_pde(CutoffLaw(), gammas=(0.05,), nz=32, relax_periods=0, spinup_periods=30)
    case = r["cases"][0]
    assert case["newton_residuals"][-1] < 1e-11
    assert case["max_rel_error"] < 0.03, case
    assert case["second_harmonic_ratio"] < 0.01  # linear regime: harmonics are small
    assert case["z_peak_pde"] == case["z_peak_b"]


# ------------------------------------------------------------------------------------------------
# long checks
# ------------------------------------------------------------------------------------------------


@pytest.mark.slow
def test_appendix_b_pde_converges_with_dz():
    e32 = compare_with_pde(CutoffLaw(), gammas=(0.05,), nz=32)["cases"][0]["max_rel_error"]
    e64 = compare_with_pde(CutoffLaw(), gammas=(0.05,), nz=64)["cases"][0]["max_rel_error"]
    assert e64 < 0.6 * e32


@pytest.mark.slow
def test_default_32x32_has_no_crossing_up_to_gamma_5():
    rep = onset(Grid(32, 32), Params(), [0.5, 1.5, 2.25, 3.0, 4.0, 5.0], k=4, spinup_periods=100)
    assert rep["gamma_c"] is None
    assert 0.95 < rep["max_modulus"] < 1.0


@pytest.mark.slow
def test_low_viscosity_smoothed_law_crosses_as_complex_pair():
    """mu = 0.5 with the smoothed cutoff (s = 0.01): the antisymmetric sloshing pair crosses at
    Gamma_c = 4.306 on 32 x 32 with 27 steps per period (docs/floquet.md)."""
    rep = onset(Grid(32, 32), Params(mu=0.5, law=CutoffLaw(smoothing=0.01)), [4.0, 4.5], steps_per_period=27,
                k=4, spinup_periods=100)
    # Regression pin (the code's own number, no independent value exists): produced by this call,
    # `pytest -m slow tests/test_floquet.py -k low_viscosity` (docs/floquet.md).
    assert rep["gamma_c"] == pytest.approx(4.306, abs=0.01)
    mode = rep["critical_mode"]
    assert mode["crossing"] == "complex pair" and mode["symmetry"] == "antisymmetric"
    assert mode["argument"] == pytest.approx(0.868, abs=0.01)
