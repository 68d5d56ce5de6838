"""The spline law V0(rho) (`SplineLaw`): values and derivatives against NumPy, monotone for any
parameters, finite gradients everywhere (also outside the knots), the file round trip, and its fit
(`jgran fit --law spline`): a noise-free recovery on 8 x 8 and the gradient through a solve."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import jgran  # noqa: F401  (float64 on)
from jgran import CutoffLaw, Params, SplineLaw
from jgran.cli import main as cli_main

X = np.linspace(0.0, 0.6, 7)


def _numpy_law(x, v, rho):
    """Reference: linear interpolation, constant outside the knots; its derivative."""
    rho = np.asarray(rho, dtype=float)
    val = np.interp(rho, x, v)
    i = np.clip(np.searchsorted(x, rho, side="right") - 1, 0, len(x) - 2)
    slope = (v[i + 1] - v[i]) / (x[i + 1] - x[i])
    inside = (rho > x[0]) & (rho < x[-1])
    return val, np.where(inside, slope, 0.0)


def test_value_and_derivative_against_numpy():
    v = np.array([0.7, 0.6, 0.45, 0.3, 0.12, 0.05, 0.01])
    law = SplineLaw.from_values(X, v)
    np.testing.assert_allclose(np.asarray(law.values), v, rtol=1e-12, atol=1e-15)
    # off the knots (the derivative jumps there), inside and outside [0, 0.6]
    rho = np.array([-0.3, -1e-3, 0.01, 0.07, 0.19, 0.26, 0.33, 0.41, 0.49, 0.55, 0.61, 2.0])
    ref_v, ref_d = _numpy_law(X, v, rho)
    np.testing.assert_allclose(np.asarray(law(jnp.asarray(rho))), ref_v, rtol=1e-12, atol=1e-15)
    d = jax.vmap(jax.grad(law))(jnp.asarray(rho))
    np.testing.assert_allclose(np.asarray(d), ref_d, rtol=1e-10, atol=1e-13)
    # 2-D fields, as the solver calls it
    field = jnp.asarray(rho[:12].reshape(3, 4))
    np.testing.assert_allclose(np.asarray(law(field)), ref_v.reshape(3, 4), rtol=1e-12)


def test_monotone_and_finite_for_random_parameters():
    rng = np.random.default_rng(3)
    rho = jnp.linspace(-0.5, 1.5, 401)
    values = jax.jit(lambda q: SplineLaw(X, q)(rho))
    jac = jax.jit(jax.jacobian(lambda q: SplineLaw(X, q)(rho)))
    slope = jax.jit(lambda q: jax.vmap(jax.grad(SplineLaw(X, q)))(rho))
    for _ in range(20):
        q = jnp.asarray(rng.normal(0.0, 4.0, len(X)))
        v = np.asarray(values(q))
        assert np.all(np.diff(v) <= 1e-15) and np.all(v > 0)
        # gradient with respect to every parameter, everywhere (also outside the knots): finite, bounded
        g = np.asarray(jac(q))
        assert np.all(np.isfinite(g)) and np.max(np.abs(g)) <= 1.0 + 1e-12
        dv = np.asarray(slope(q))
        assert np.all(np.isfinite(dv)) and np.all(dv <= 0)


def test_bad_values_are_refused():
    with pytest.raises(ValueError, match="non-increasing"):
        SplineLaw.from_values(X, [0.1, 0.2, 0.1, 0.1, 0.1, 0.1, 0.0])
    with pytest.raises(ValueError, match="increasing"):
        SplineLaw([0.0, 0.3, 0.2], [0.0, 0.0, 0.0])
    with pytest.raises(ValueError, match="one per knot"):
        SplineLaw.from_values(X, [0.3, 0.2])


def test_leaves_are_numbers_of_the_model():
    from jgran.core.params import numbers, with_number

    p = Params(law=SplineLaw(X))
    names = [n for n in numbers(p) if n.startswith("knots.")]
    assert names == [f"knots.{i}" for i in range(len(X))]
    p2 = with_number(p, "knots.2", 0.25)
    assert float(p2.law.knots[2]) == 0.25 and float(p2.law.knots[1]) == float(p.law.knots[1])


def test_file_round_trip(tmp_path):
    from jgran.files.io import law_attrs, law_from_attrs

    law = SplineLaw.from_values(X, [0.7, 0.6, 0.45, 0.3, 0.12, 0.05, 0.01])
    back = law_from_attrs(law_attrs(law))
    assert back.rho_knots == law.rho_knots
    np.testing.assert_array_equal(np.asarray(jnp.stack(back.knots)), np.asarray(jnp.stack(law.knots)))
    # through a netCDF file (1-D attributes), as `jgran run` writes them (the fit test below reads such runs)
    import xarray as xr

    out = str(tmp_path / "s.nc")
    xr.Dataset(attrs=law_attrs(law)).to_netcdf(out)
    with xr.open_dataset(out) as ds:
        stored = law_from_attrs(ds.attrs)
    assert stored.rho_knots == law.rho_knots
    np.testing.assert_array_equal(np.asarray(jnp.stack(stored.knots)), np.asarray(jnp.stack(law.knots)))
    # the CLI's initialiser: the cutoff law sampled (drops floored at SPLINE_FLOOR)
    from jgran.cli.common import make_spline
    import argparse

    made = make_spline(argparse.Namespace(knots="0:0.6:7", knot_values="cutoff", beta=0.5, rho_c=0.501))
    ref = np.asarray(CutoffLaw(beta=0.5)(jnp.asarray(X)))
    assert made.rho_knots == tuple(X)
    np.testing.assert_allclose(np.asarray(made.values), ref, atol=1e-5)


def test_cli_refuses_bad_knots(capsys):
    assert cli_main(["run", "--law", "spline", "--knots", "0:0.6:1", "--nx", "4", "--nz", "4", "--periods", "1",
                     "--out", "/tmp/never.nc", "--no-plot"]) == 2
    assert cli_main(["run", "--law", "spline", "--knots", "0:0.6:3", "--knot-values", "0.1,0.3,0", "--nx", "4",
                     "--nz", "4", "--periods", "1", "--out", "/tmp/never.nc", "--no-plot"]) == 2
    err = capsys.readouterr().err
    assert "--knots" in err and "non-increasing" in err


# ----------------------------------------------------------------------------------------------
# The fit of the knots through the solve (one 8 x 8 run, 4 periods; one compiled forward solve
# and one compiled gradient serve every test below)
# ----------------------------------------------------------------------------------------------

FIT_KNOTS = np.linspace(0.0, 0.6, 5)
TRUE_VALUES = np.array([0.62, 0.50, 0.34, 0.12, 0.02])  # a spline truth: the fit can recover it exactly
FIT_GAMMAS = (1.5, 2.5)


@pytest.fixture(scope="module")
def spline_conditions(tmp_path_factory):
    """Two conditions (Gamma = 1.5, 2.5) whose data are the spline truth's model output."""
    import dataclasses

    import equinox as eqx

    from jgran.apps.fit import FitProblem, load_conditions

    out = str(tmp_path_factory.mktemp("spline") / "truth.nc")
    assert cli_main(["run", "--law", "spline", "--knots", "0:0.6:5", "--knot-values", ",".join(map(str, TRUE_VALUES)),
                     "--nx", "8", "--nz", "8", "--periods", "4", "--average-periods", "2", "--out", out, "--no-plot"]) == 0
    (c,) = load_conditions([out], ("rho_mean",))
    conds = [dataclasses.replace(c, name=f"gamma{g}", params=eqx.tree_at(lambda p: p.gamma, c.params, jnp.asarray(g)))
             for g in FIT_GAMMAS]
    truth = FitProblem(conds, [f"knots.{i}" for i in range(len(FIT_KNOTS))])
    _, _, obs = truth.residuals(truth.to_u(truth.initial_values()))
    return [dataclasses.replace(cc, data={"rho_mean": obs[0]["rho_mean"][b]}) for b, cc in enumerate(conds)], out


@pytest.mark.slow
def test_noise_free_recovery_on_8x8(spline_conditions):
    """From a straight line, the knot values inside the densities the flow visits come back to 5e-3
    (1% of V0 there; on 4 periods the knot at 0.15 sees few cells, so 30 LM trials end ~2e-3 from it)
    and the data to 1e-3 of their scale; the weight is GCV's, chosen at least twice."""
    from jgran.apps.fit import fit
    from jgran.apps.fit.spline import visited_densities, visited_range

    conds, path = spline_conditions
    start = SplineLaw.from_values(FIT_KNOTS, 0.62 * (1.0 - FIT_KNOTS / 0.6) + 1e-3)
    res = fit(conds, ["knots"], law=start, adam_steps=0, lm_steps=30)
    post = res.extra["spline"]
    lo, hi = visited_range(visited_densities([path]))
    inside = (FIT_KNOTS >= lo) & (FIT_KNOTS <= hi)
    assert inside.sum() == 3, (lo, hi)
    err = np.abs(np.asarray(post["values"]) - TRUE_VALUES)
    assert np.all(err[inside] < 5e-3), (post["values"], err, lo, hi)
    assert res.misfit < 1e-3, res.message
    assert post["rule"] == "gcv" and post["lambda"] > 0 and len(post["lambda_history"]) >= 2
    assert np.all(np.diff(post["values"]) <= 0) and np.all(np.isfinite(post["sigma"]))


def _tiny_conditions(law):
    """Two conditions (Gamma = 1.5, 2.5) on 8 x 8 over 2 periods, built without a run file (no
    `jgran run` compile); their data are a uniform bed (the gradient does not need real data)."""
    from jgran import Grid, SolverConfig, initial_state
    from jgran.apps.fit import Condition

    grid = Grid(8, 8)
    state0 = initial_state(grid, 0.35, 1e-3, 0)
    config = SolverConfig(method="rk3", periods=2, steps_per_period=28, save_periods=(1, 2))
    data = {"rho_mean": np.full((8, 8), 0.35)}
    return [Condition(f"gamma{g}", grid, Params(gamma=g, law=law), state0, config, data) for g in FIT_GAMMAS]


def test_gradient_wrt_knots_through_the_solve():
    """d loss / d q_k by the reverse pass through diffrax against central differences (prior included);
    the forward-mode Jacobian of the refinement against central differences (issue 32 item 3)."""
    from jgran.apps.fit import FitProblem
    from jgran.apps.fit.spline import SmoothnessPrior

    start = SplineLaw.from_values(FIT_KNOTS, [0.6, 0.45, 0.33, 0.15, 0.05])
    conds = _tiny_conditions(start)
    names = [f"knots.{i}" for i in range(len(FIT_KNOTS))]
    prob = FitProblem(conds, names)
    prob.set_prior(SmoothnessPrior(start, {i: i for i in range(len(names))}, len(names), lam=0.3))
    u = prob.to_u(prob.initial_values())
    loss, g, ok = prob.value_and_grad(u)
    assert ok and np.all(np.isfinite(g)) and np.all(g != 0)
    h = 1e-5
    fd = np.array([(prob.loss(u + h * e) - prob.loss(u - h * e)) / (2 * h) for e in np.eye(len(u))])
    np.testing.assert_allclose(g, fd, rtol=1e-5, atol=1e-9 * np.max(np.abs(fd)))
    # the prior's rows of the refinement's Jacobian are exact: J^T r of the prior part by differences
    r_p, J_p = prob.prior(u)
    fd_p = np.array([(prob.prior(u + h * e)[0] @ prob.prior(u + h * e)[0] - prob.prior(u - h * e)[0] @ prob.prior(u - h * e)[0])
                     / (2 * h) for e in np.eye(len(u))])
    np.testing.assert_allclose(2 * J_p.T @ r_p, fd_p, rtol=1e-6, atol=1e-12)
    # the refinement's Jacobian (forward mode through the solve, the prior's rows in the same JAX
    # function) against central differences to 1e-6, and 2 J^T r against the reverse-mode gradient
    r, J, ok = prob.jacobian(u)
    r_fd, J_fd, _ = prob._jacobian_fd(u, h=2e-6)
    assert ok and J.shape == (prob.n_residuals, len(u))
    assert np.max(np.abs(J - J_fd)) <= 1e-6 * np.max(np.abs(J)), np.max(np.abs(J - J_fd)) / np.max(np.abs(J))
    np.testing.assert_allclose(J[prob.n_data:], J_p, rtol=1e-10, atol=1e-14)
    np.testing.assert_allclose(2 * J.T @ r, g, rtol=1e-9, atol=1e-12 * np.max(np.abs(g)))
