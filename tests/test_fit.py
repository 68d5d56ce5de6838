"""Fits through the PDE solve: gradients against finite differences, synthetic recovery, the CLI.

The data are files written by `jgran run` on an 8 x 16 box over 20 periods,
at Gamma = 2.25 and 1.5 (same step, so both are solved in one batched call).
Every cutoff-law test uses the same group shape and observable (rho_mean),
so they share one compiled gradient: compiling it dominates the run time.
"""

from __future__ import annotations

import dataclasses
import json

import jax.numpy as jnp
import numpy as np
import pytest

import jgran  # noqa: F401  (float64 on)
from jgran.cli import main as cli_main
from jgran.apps.fit import FitProblem, add_noise, fit, fittable, load_conditions
from jgran import LongTailLaw
from cli_helpers import assert_picture

TRUTH = {"beta": 2.0 / 3.0, "rho_c": 0.501}
START = {"beta": 0.5, "rho_c": 0.55}
GAMMAS = (2.25, 1.5)
SMALL = ["--nx", "8", "--nz", "16", "--periods", "20", "--probe", "4,4", "--no-plot"]


@pytest.fixture(scope="module")
def run_files(tmp_path_factory):
    d = tmp_path_factory.mktemp("fit")
    paths = []
    for g in GAMMAS:
        p = str(d / f"gamma{g}.nc")
        assert cli_main(["run", *SMALL, "--gamma", str(g), "--out", p]) == 0
        paths.append(p)
    return paths


@pytest.fixture(scope="module")
def conditions(run_files):
    return load_conditions(run_files, ("rho_mean",))


@pytest.fixture(scope="module")
def problem(conditions):
    """beta, rho_c shared; gamma one per file (two slots): four entries of u."""
    return FitProblem(conditions, ("beta", "rho_c", "gamma"), per_condition=("gamma",))


def _fd_grad(loss, u, h=1e-5):
    g = np.zeros(len(u))
    for s in range(len(u)):
        e = np.zeros(len(u))
        e[s] = h
        g[s] = (loss(u + e) - loss(u - e)) / (2 * h)
    return g


def test_files_rebuild_exactly(run_files):
    """At the stored parameters the rebuilt model reproduces every observable of the files."""
    obs = ("profile", "rho_mean", "flux", "probe_rho", "probe_vx", "probe_vz")
    conds = load_conditions(run_files, obs)
    pr = FitProblem(conds, ("beta",))
    assert len(pr.groups) == 1 and pr.groups[0].members == [0, 1]  # one batched solve
    r, ok, _ = pr.residuals(pr.to_u(pr.initial_values()))
    assert ok and r.size == 2 * (16 + 128 + 256 + 3 * 4 * 32)
    assert np.max(np.abs(r)) < 1e-12


def test_gradient_matches_finite_differences(problem):
    """jax reverse-mode gradient of the loss against central differences (beta, rho_c, gamma x 2)."""
    u = problem.to_u({"beta": 0.5, "rho_c": 0.55, "gamma": [2.25, 1.5]})
    loss, g, ok = problem.value_and_grad(u)
    assert ok and loss > 0
    fd = _fd_grad(problem.loss, u)
    rel = np.abs(g - fd) / np.abs(fd)
    assert np.all(rel <= 1e-4), dict(zip(problem.labels, rel))
    # a shared gamma gets the sum of the per-file derivatives
    shared = FitProblem(problem.conditions, ("beta", "rho_c", "gamma"))
    _, gs, _ = shared.value_and_grad(shared.to_u({"beta": 0.5, "rho_c": 0.55, "gamma": 2.25}))
    two = problem.to_u({"beta": 0.5, "rho_c": 0.55, "gamma": [2.25, 2.25]})
    _, g2, _ = problem.value_and_grad(two)
    np.testing.assert_allclose(gs, [g2[0], g2[1], g2[2] + g2[3]], rtol=1e-12)


@pytest.fixture(scope="module")
def longtail_problem(run_files):
    """alpha and beta of the long-tail law (eq. 5): a file's model with the law replaced."""
    conds = load_conditions(run_files[:1], ("rho_mean",), law=LongTailLaw(alpha=0.5, beta=0.5))
    return FitProblem(conds, ("alpha", "beta"))


@pytest.mark.slow  # its own compile of the reverse pass (~15 s); the long-tail law's derivative through a solve is in the default
# suite by tests/test_upwind.py::test_gradient_matches_finite_differences (d/d beta)
def test_longtail_gradient_matches_finite_differences(longtail_problem):
    pr = longtail_problem
    u = pr.to_u({"alpha": 0.3, "beta": 0.8})
    loss, g, ok = pr.value_and_grad(u)
    assert ok and loss > 0
    fd = _fd_grad(lambda v: pr.value_and_grad(v)[0], u)  # no separate forward compile
    assert np.all(np.abs(g - fd) / np.abs(fd) <= 1e-4), (g, fd)


def test_gradients_finite_at_and_above_rho_c(problem):
    """Cells at exactly rho_c (faces at rho_c: V0' infinite for beta < 1) and above it."""
    rho_c = 0.501
    conds = []
    for c in problem.conditions:
        rho = np.array(c.state0.rho)
        rho[:, 0:2] = rho_c  # the face between rows 0 and 1 sits at rho_c exactly
        rho[:, 2] = 0.6  # locked, above rho_c
        conds.append(dataclasses.replace(c, state0=dataclasses.replace(c.state0, rho=jnp.asarray(rho))))
    pr = FitProblem(conds, ("beta", "rho_c", "gamma"), per_condition=("gamma",))
    for values in ({"beta": 2 / 3, "rho_c": rho_c, "gamma": [2.25, 1.5]}, {"beta": 0.5, "rho_c": rho_c, "gamma": [2.25, 1.5]}):
        loss, g, ok = pr.value_and_grad(pr.to_u(values))
        assert ok and np.isfinite(loss)
        assert np.all(np.isfinite(g)) and np.all(g != 0), g


def test_synthetic_recovery(conditions):
    """beta = 2/3, rho_c = 0.501 plus 1% noise, from beta = 0.5, rho_c = 0.55: both Gamma files at once.

    With this seed the result is beta = 0.66156 +- 0.0023 (-2.2 sigma, -0.77%) and rho_c = 0.50067 +-
    0.00044 (-0.76 sigma, -0.07%); over other seeds the errors scatter as sigma says (docs/fit.md,
    `test_uncertainty_is_calibrated`), so asserted: within 3 sigma and within 2%.
    """
    res = fit(conditions, ("beta", "rho_c"), START, noise=0.01, noise_seed=0)
    assert res.converged, res.message
    for k, true in TRUTH.items():
        err = res.values[k] - true
        assert abs(err) <= 3 * res.uncertainties[k], (k, res.values[k], res.uncertainties[k])
        assert abs(err) <= 0.02 * true, (k, res.values[k])
    assert 0.3 < res.correlation[0, 1] < 1  # beta and rho_c trade off
    assert res.loss <= res.loss_at_file_values  # the optimum beats the truth on noisy data
    assert res.loss_history[-1] < 0.05 * res.loss_history[0]


def test_cli_fit(run_files, tmp_path, capsys):
    out = tmp_path / "fit.json"
    png = tmp_path / "fit.png"
    argv = [
        "fit", "--data", *run_files, "--params", "beta,rho_c", "--init", "beta=0.55,rho_c=0.52",
        "--observables", "rho_mean", "--adam-steps", "2", "--lm-steps", "3", "--add-noise", "0.01",
        "--out", str(out), "--plot", str(png), "--quiet",
    ]
    assert cli_main(argv) == 0
    d = json.loads(out.read_text())
    for key in ("values", "uncertainties", "correlation", "loss_history", "iterations", "peak_rss_mb", "wall_time_s"):
        assert key in d
    assert set(d["values"]) == {"beta", "rho_c"} and len(d["correlation"]) == 2
    assert_picture(png)
    assert "beta = " in capsys.readouterr().out


def test_errors(run_files, conditions, capsys):
    with pytest.raises(ValueError, match="not a leaf"):
        FitProblem(conditions, ("alpha",))
    with pytest.raises(ValueError, match="choose from"):
        load_conditions(run_files, ("density",))
    with pytest.raises(ValueError, match="positive"):
        FitProblem(conditions, ("beta",)).to_u({"beta": -1.0})
    assert cli_main(["fit", "--data", *run_files, "--params", "beta", "--init", "beta:0.5", "--no-plot"]) == 2
    assert "name=value" in capsys.readouterr().err
    assert "smoothing" in fittable(conditions[0].params) and "law.rho_c" in fittable(conditions[0].params)


def test_layout_round_trip(conditions):
    pr = FitProblem(conditions, ("beta", "rho_c", "gamma"), per_condition=("gamma",), transforms={"rho_c": "identity"})
    values = {"beta": 0.6, "rho_c": 0.52, "gamma": [2.0, 1.2]}
    u = pr.to_u(values)
    assert pr.labels == ["beta", "rho_c", f"gamma[{conditions[0].name}]", f"gamma[{conditions[1].name}]"]
    np.testing.assert_allclose(u[1], 0.52)  # identity
    out = pr.values(u)
    assert out["gamma"] == pytest.approx([2.0, 1.2]) and out["beta"] == pytest.approx(0.6)
    p = pr._params_b(pr.groups[0], pr.physical(u))
    np.testing.assert_allclose(np.asarray(p.gamma), [2.0, 1.2])
    np.testing.assert_allclose(np.asarray(p.law.beta), [0.6, 0.6])


@pytest.fixture(scope="module")
def small_files(tmp_path_factory):
    """8 x 8, 4 periods (the last 2 averaged), no probe: the cheapest files a fit can take."""
    d = tmp_path_factory.mktemp("fit_small")
    paths = []
    for g in (1.5, 2.5):
        p = str(d / f"fit_{g}.nc")
        assert cli_main(["run", "--nx", "8", "--nz", "8", "--gamma", str(g), "--periods", "4", "--average-periods", "2",
                         "--probe", "none", "--no-plot", "--out", p]) == 0
        paths.append(p)
    return paths


def test_noise_free_fit_stops_converged_at_the_truth(small_files, monkeypatch):
    """Started off the truth without Adam, optimistix's LM reaches it and says so; the iteration
    counts are the logged ones; a run out of trials says so; started at the truth, nothing to do.
    The solve is compiled once, in the refinement's step: the problem's own forward and Jacobian
    programs are never called (each would compile the solve again), and the model at the start,
    the end and the files' values comes from the step's evaluations (start, first step, trials)."""
    import jgran.apps.fit.problem as fp

    def not_here(*_):
        raise AssertionError("a second compiled program of the solve")

    with monkeypatch.context() as m:
        m.setattr(fp, "_forward", not_here)
        m.setattr(fp, "jacobian_forward", not_here)
        res = fit(small_files, ("beta", "rho_c"), {"beta": 0.6, "rho_c": 0.52}, adam_steps=0)
    assert res.to_dict()["evaluations"] == {"gradient": 0, "forward": 1, "jacobian": res.lm_trials + 2}
    for c, start, end in zip(res.problem.conditions, res.model_initial, res.model):  # the end's model is the data's
        np.testing.assert_allclose(end["rho_mean"], c.data["rho_mean"], rtol=1e-10)
        assert not np.allclose(start["rho_mean"], c.data["rho_mean"], rtol=1e-6)
    assert res.converged and "rounding" in res.message, res.message
    for k, true in TRUTH.items():
        assert abs(res.values[k] - true) < 1e-12, (k, res.values[k])
    assert res.phase_history == ["start"] + ["lm"] * res.lm_steps and 0 < res.lm_steps <= res.lm_trials <= 20
    assert res.loss < 1e-25 and res.to_dict()["iterations"]["levenberg_marquardt"] == res.lm_steps
    short = fit(small_files, ("beta", "rho_c"), {"beta": 0.6, "rho_c": 0.52}, adam_steps=0, lm_steps=2)
    assert not short.converged and short.message == "iteration limit reached" and short.lm_trials == 2
    at = fit(small_files, ("beta", "rho_c"), TRUTH, adam_steps=0)
    assert at.converged and at.lm_steps == 0 and at.values == pytest.approx(TRUTH, rel=1e-14)


def test_batched_leaf_after_a_shared_one(small_files):
    """tau per file, gamma shared (a batched Params leaf after a scalar one: the layout the core's
    batched solve once misread): each member's residuals are those of its condition solved alone."""
    c = load_conditions(small_files[:1], ("rho_mean",))[0]
    same = [c, dataclasses.replace(c, name="copy")]
    pr = FitProblem(same, ("tau",), per_condition=("tau",))
    assert np.ndim(pr.groups[0].params_b.gamma) == 0 and np.ndim(pr.groups[0].params_b.tau) == 1
    tau = float(np.asarray(c.params.tau))
    r, ok, _ = pr.residuals(pr.to_u({"tau": [0.9 * tau, 1.1 * tau]}))
    one = FitProblem([c], ("tau",))
    alone = [one.residuals(one.to_u({"tau": t}))[0] for t in (0.9 * tau, 1.1 * tau)]
    assert ok
    np.testing.assert_allclose(r, np.concatenate(alone), rtol=0, atol=1e-14)


def test_noise_is_relative_to_rms(conditions):
    noisy = add_noise(conditions, 0.01, seed=3)
    for c, n in zip(conditions, noisy):
        d = n.data["rho_mean"] - c.data["rho_mean"]
        rms = np.sqrt(np.mean(c.data["rho_mean"] ** 2))
        assert 0.007 * rms < d.std() < 0.013 * rms


@pytest.mark.slow
def test_checkpoint_counts_give_the_same_gradient(conditions):
    """The adjoint's checkpoint count changes cost, not the gradient."""
    u = None
    grads = []
    for k in (None, 16, 20 * 26 + 1):
        conds = [dataclasses.replace(c, config=dataclasses.replace(c.config, checkpoints=k)) for c in conditions]
        pr = FitProblem(conds, ("beta", "rho_c"))
        u = pr.to_u(START)
        grads.append(pr.value_and_grad(u)[1])
    np.testing.assert_allclose(grads[1], grads[0], rtol=1e-12)
    np.testing.assert_allclose(grads[2], grads[0], rtol=1e-12)


@pytest.mark.slow
def test_reverse_jacobian_equals_fd(conditions):
    pr = FitProblem(conditions, ("beta", "rho_c"))
    u = pr.to_u(START)
    _, Jr, _ = pr.jacobian(u, "reverse")
    _, Jf, _ = pr.jacobian(u, "fd")
    np.testing.assert_allclose(Jr, Jf, rtol=1e-4, atol=1e-6 * np.abs(Jr).max())


@pytest.mark.slow
def test_noise_free_recovery_is_exact(conditions):
    res = fit(conditions, ("beta", "rho_c"), START)
    for k, true in TRUTH.items():
        assert abs(res.values[k] - true) < 1e-6 * true


@pytest.mark.slow
def test_uncertainty_is_calibrated(conditions):
    """Spread of the (linearised) estimator over 2000 noise draws against the reported sigma."""
    pr = FitProblem(conditions, ("beta", "rho_c"))
    u0 = pr.to_u(TRUTH)
    _, J, _ = pr.jacobian(u0, "fd")
    fac = np.concatenate([np.repeat(np.asarray(g.fac["rho_mean"]), 128) for g in pr.groups])
    sd = np.concatenate([np.full(128, 0.01 * np.sqrt(np.mean(c.data["rho_mean"] ** 2))) for c in conditions])
    A_inv = np.linalg.inv(J.T @ J)
    rng = np.random.default_rng(1)
    est, sig = [], []
    for _ in range(2000):
        r = -fac * sd * rng.standard_normal(len(sd))
        du = -A_inv @ J.T @ r
        s2 = np.sum((r + J @ du) ** 2) / (len(r) - 2)
        est.append(du)
        sig.append(np.sqrt(np.diag(s2 * A_inv)))
    np.testing.assert_allclose(np.std(est, axis=0), np.mean(sig, axis=0), rtol=0.08)


# ----------------------------------------------------------------------------- issue 24 (items 3, 12; results before analysis)


def _strict_json(text):
    def bad(c):
        raise ValueError(f"not strict JSON: {c}")

    return json.loads(text, parse_constant=bad)


def _slip_inf_copy(path, tmp_path):
    """A copy of a run file whose attributes say free-slip side walls written as slip=inf (only the
    attributes matter here: the fit is refused before any solve)."""
    import shutil

    import netCDF4

    out = tmp_path / "slip_inf.nc"
    shutil.copy(path, out)
    with netCDF4.Dataset(out, "a") as ds:
        ds.setncattr("x_boundary", "slip")
        ds.setncattr("side_slip", np.inf)
    return str(out)


def test_a_slip_length_the_data_cannot_determine_is_refused(small_files, tmp_path):
    """Item 3: no-slip side walls gave 'side_slip = 1 ± 0, converged'; slip=inf gave 'inf ± 0' and
    Infinity/NaN in fit.json. Both are now refused in one line before any solve, writing nothing."""
    from cli_helpers import run_cli

    out = tmp_path / "fit.json"
    for data, words in ((small_files[0], "the side walls of this run are no-slip"),
                        (_slip_inf_copy(small_files[0], tmp_path), "side_slip = inf in")):
        code, stdout, err = run_cli(["fit", "--data", data, "--params", "side_slip", "--out", str(out), "--no-plot"])
        assert code == 2 and words in err and err.count("\n") == 1, err
        assert not out.exists() and not (tmp_path / "fit.iterations.jsonl").exists() and stdout == ""
    from jgran.apps.fit import FitProblem as Problem, load_conditions as load

    with pytest.raises(ValueError, match="cannot determine"):
        Problem(load(small_files[:1], ("rho_mean",)), ("lid_slip",))


def test_an_undetermined_parameter_has_no_uncertainty_and_strict_json():
    """A zero column of J (the loss does not change with the parameter): no '± 0', null in the JSON."""
    from types import SimpleNamespace

    from jgran.apps.fit.optimise import _gauss_newton
    from jgran.files.io import json_safe

    J = np.stack([np.linspace(1.0, 2.0, 10), np.zeros(10)], axis=1)
    r = np.linspace(-1e-3, 1e-3, 10)
    stub = SimpleNamespace(labels=["beta", "side_slip"], dtheta_du=lambda u: np.ones(2))
    gn = _gauss_newton(stub, np.zeros(2), r, J, [])
    assert gn["undetermined"] == ["side_slip"] and gn["uncertainties"]["side_slip"] is None
    assert gn["uncertainties"]["beta"] > 0
    _strict_json(json.dumps(json_safe({"corr": gn["correlation"], "cond": gn["condition"]}), allow_nan=False))


def test_converged_needs_the_model_to_explain_the_data(small_files):
    """Item 12: a step test alone said 'converged' at -80 ± 190 with a loss 1e28 times the truth's.
    Data the model cannot fit (every density 3% too high: more mass than the model holds) stop LM's
    step test, and are now reported not converged, with the misfit; stated noise of 3% makes it a fit."""
    conds = load_conditions(small_files, ("rho_mean",))
    off = [dataclasses.replace(c, data={"rho_mean": 1.03 * c.data["rho_mean"]}) for c in conds]
    res = fit(off, ("beta",), {"beta": 0.6}, adam_steps=0, lm_steps=10)
    assert not res.converged and "misses the data by" in res.message, res.message
    assert 0.01 < res.misfit < 0.1 and res.misfit_limit == pytest.approx(1e-3) and res.precision == "float64"
    ok = fit(off, ("beta",), {"beta": 0.6}, adam_steps=0, lm_steps=10, data_noise=0.03)
    assert ok.converged, ok.message


def test_fit_logs_every_iteration_as_it_goes_and_a_failure_names_the_log(small_files, tmp_path, monkeypatch):
    """Results before analysis: each iteration is a line of OUT.iterations.jsonl as it is taken; a
    failure after them (here the covariance step) says where they are; fit.json is strict JSON with
    the precision."""
    from cli_helpers import run_cli

    out = tmp_path / "fit.json"
    argv = ["fit", "--data", *small_files, "--params", "beta", "--init", "beta=0.6", "--adam-steps", "0",
            "--lm-steps", "3", "--out", str(out), "--no-plot", "--quiet"]
    code, stdout, err = run_cli(argv)
    assert code == 0, err
    d = _strict_json(out.read_text())
    log = [json.loads(line) for line in (tmp_path / "fit.iterations.jsonl").read_text().splitlines()]
    assert log[0]["jgran_fit"] == "iterations" and log[0]["precision"] == "float64" == d["precision"]
    assert [e["values"]["beta"] for e in log[1:]] == [v["beta"] for v in d["value_history"]]
    assert len(log) >= 3 and d["iterations_file"].endswith("fit.iterations.jsonl")

    import jgran.apps.fit.optimise as opt

    def broken(*a, **k):
        raise RuntimeError("the covariance failed (stand-in for a kill)")

    monkeypatch.setattr(opt, "_gauss_newton", broken)
    out.unlink()
    code, stdout, err = run_cli(argv)
    assert code == 1 and err.count("\n") == 1 and "iterations taken are in" in err, err
    log2 = (tmp_path / "fit.iterations.jsonl").read_text().splitlines()
    assert len(log2) == len(log) and not out.exists()


@pytest.mark.slow
def test_float32_fit_converges(small_files):
    """Item 12: in float32 the rounding tests used float64's eps, so no fit ever converged. ~30 s."""
    jgran.set_precision("float32")
    try:
        res = fit(small_files, ("beta",), {"beta": 0.6}, adam_steps=0)
    finally:
        jgran.set_precision("float64")
    assert res.precision == "float32"
    assert res.converged, res.message
    assert abs(res.values["beta"] - TRUTH["beta"]) < 1e-4, res.values


# ----------------------------------------------------------------------------- issue 32 item 3, issue 35 items 4, 5, 9


def test_forward_jacobian_equals_central_differences(problem):
    """The exact Jacobian (forward mode through diffrax's ForwardMode: p tangents in one program) against
    central differences (h = 2e-6), the test reference: equal to 1e-6 of the largest entry, and each
    column to 1e-6 of its own size (beta, rho_c and one Gamma per file: four columns)."""
    u = problem.to_u({"beta": 0.6, "rho_c": 0.52, "gamma": [2.25, 1.5]})
    r, J, ok = problem.jacobian(u)
    r_fd, J_fd, ok_fd = problem._jacobian_fd(u, h=2e-6)  # h^2 truncation: 1.6e-6 of J at the default 1e-5
    assert ok and ok_fd and J.shape == (problem.n_residuals, 4)
    np.testing.assert_allclose(r, r_fd, rtol=0, atol=1e-14)
    assert np.max(np.abs(J - J_fd)) <= 1e-6 * np.max(np.abs(J))
    col = np.max(np.abs(J), axis=0)
    assert np.all(np.max(np.abs(J - J_fd), axis=0) <= 1e-6 * col), np.max(np.abs(J - J_fd), axis=0) / col
    # and 2 J^T r is the reverse-mode gradient of r.r
    _, g, _ = problem.value_and_grad(u)
    np.testing.assert_allclose(2 * J.T @ r, g, rtol=1e-10)


class _Toy(__import__("equinox").Module):
    """r(u) = (u - 3, (u - 3) / 10) whose 'solve' fails (ok False: infinite residuals) above u = 1.5."""

    def __call__(self, u):
        import jax.numpy as jnp

        r = jnp.stack([u[0] - 3.0, 0.1 * (u[0] - 3.0)])
        ok = u[0] < 1.5
        return jnp.where(ok, r, jnp.inf), (ok, [])


class _ToyProblem:
    n_jacobian = 0

    def model(self, adjoint="forward"):
        return _Toy()

    def jacobian(self, u, method="forward"):
        from jgran.apps.fit.problem import jacobian_forward

        r, J, ok, _ = jacobian_forward(_Toy(), jnp.asarray(u, dtype=float))
        return np.array(r), np.array(J), bool(ok)

    def values(self, u):
        return {"x": float(u[0])}


def test_a_failed_solve_rejects_the_step():
    """optimistix's trust region rejects a trial whose solve fails (infinite residuals): the Gauss-Newton
    step to u = 3 lands where the model fails, is rejected, and the refinement goes on from the last good
    point with shorter steps; the failure is never accepted."""
    from jgran.apps.fit.lm import levenberg_marquardt, linearise

    out = levenberg_marquardt(_ToyProblem(), np.array([0.0]), max_trials=12)
    assert 0 < out.accepted < out.trials, (out.accepted, out.trials)
    assert 0.0 < out.u[0] < 1.5 and np.isfinite(out.loss) and out.loss < 1.01 * 9.0
    # and in the model: the failure is infinite residuals, not NaN (a rejected step, not a NaN Jacobian),
    # also where the step's program evaluates a start that fails (`linearise`: refused, not an error there)
    r, J, ok = _ToyProblem().jacobian(np.array([2.0]))
    assert not ok and np.all(np.isinf(r)) and np.all(J == 0)
    r, J, ok, _ = linearise(_ToyProblem(), np.array([2.0]))
    assert not ok and np.all(np.isinf(r)) and np.all(J == 0)
    with pytest.raises(ValueError, match="the model fails at"):
        levenberg_marquardt(_ToyProblem(), np.array([2.0]))


def test_a_spline_fit_moves_and_the_loss_at_the_files_values_is_the_files_law(small_files, tmp_path):
    """Issue 35 items 4 and 5. From the straight line (V0(0) of the files' law falling to 0 at the last
    knot: that drop at its floor 1e-6, softplus saturated), LM made 0 accepted steps in 10 trials and
    printed the start as the learned law: Marquardt's scaling divided the steps by a column norm of
    1e-6 (now floored at 1e-2 of the largest). And `loss_at_file_values` was the loss at that start, not
    the files' own law's: noise-free files, so the files' law fits them to rounding."""
    from jgran import SplineLaw

    x = np.linspace(0.0, 0.6, 5)
    v0 = float(np.asarray(load_conditions(small_files[:1], ("rho_mean",))[0].params.law(jnp.asarray(0.0))))
    start = SplineLaw.from_values(x, v0 * (1.0 - x / 0.6))
    res = fit(small_files, ["knots"], law=start, adam_steps=0, lm_steps=10)
    assert res.moved and res.lm_steps > 0, res.message
    assert res.loss < 0.5 * res.loss_history[0]
    assert res.loss_at_file_values < 1e-20 < res.loss_history[0]
    d = res.to_dict()
    assert d["moved_from_start"] is True and d["evaluations"]["jacobian"] >= res.lm_trials


def test_a_fit_that_does_not_move_says_so(small_files, monkeypatch):
    """A result that equals its start is not printed as a fit: one warning line, moved_from_start false."""
    import jgran.apps.fit.optimise as opt
    from jgran.apps.fit.lm import LMOutcome

    real = opt.levenberg_marquardt

    def stuck(problem, u, **kw):
        out = real(problem, u, **{**kw, "max_trials": 0})
        return LMOutcome(out.u, out.r, out.J, out.obs, out.loss, 0, 10, False, "iteration limit reached")

    monkeypatch.setattr(opt, "levenberg_marquardt", stuck)
    res = fit(small_files, ("beta",), {"beta": 0.6}, adam_steps=0)
    assert not res.moved and not res.converged and res.message.startswith("not moved"), res.message
    assert res.to_dict()["moved_from_start"] is False
    assert sum("did not move from its start" in w for w in res.warnings) == 1


def test_cli_refuses_a_negative_knot(small_files, tmp_path, capsys):
    """Issue 35 item 9: --knots=-0.2,0.3,0.6 was accepted (densities are >= 0); refused in one line."""
    out = tmp_path / "f.json"
    code = cli_main(["fit", "--data", small_files[0], "--law", "spline", "--knots=-0.2,0.3,0.6", "--params", "knots",
                     "--out", str(out), "--no-plot"])
    err = capsys.readouterr().err
    assert code == 2 and "none may be negative" in err and err.count("\n") == 1 and not out.exists(), err
