"""Pseudo-arclength continuation (jgran.analysis.continuation) and `jgran continue`.

Analytic problems through the same continuation code (MapProblem): a forced 2-D ODE with a fold
of periodic orbits at p = 0 exactly, one with a symmetry-breaking pitchfork at p = 0, the
logistic map (period doubling at p = 3, period-2 branch known in closed form) and the delayed
logistic map (Neimark-Sacker at p = 2, arg pi/3). The period maps are RK4 with fixed steps, whose
fixed points are the ODE's equilibria exactly, so the answers are exact for the discrete maps too.
Model B on an 8 x 8 box (dx = 4, 16 steps per period): the continued branch against direct
Newton solves (floquet.find_periodic_state), and the command's branch file.
"""

import json
import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest
import xarray as xr

import jgran  # noqa: F401  (float64)
from jgran.analysis.continuation import (MapProblem, PeriodicProblem, Settings, continue_branch, start_periodic,
                                         switch_branch)
from jgran.analysis.floquet import PeriodMap, find_periodic_state
from jgran.core.grid import Grid
from jgran.core.params import Params, with_number
from jgran.core.state import initial_state
from jgran import read_branch

N_RK = 16  # RK4 steps per period 2 pi


def _rk4_period(f):
    def step(x, p, args):
        h = 2 * jnp.pi / N_RK

        def body(k, x):
            t = k * h
            k1 = f(t, x, p)
            k2 = f(t + h / 2, x + h / 2 * k1, p)
            k3 = f(t + h / 2, x + h / 2 * k2, p)
            k4 = f(t + h, x + h * k3, p)
            return x + h / 6 * (k1 + 2 * k2 + 2 * k3 + k4)

        return jax.lax.fori_loop(0, N_RK, body, x)

    return step


# x' = 0.2 (p - x^2) (fold of periodic orbits at p = 0: x = +-sqrt(p)), y' = -y + sin t (the forced part)
fold_step = _rk4_period(lambda t, x, p: jnp.array([0.2 * (p - x[0] ** 2), -x[1] + jnp.sin(t)]))
# x' = p x - x^3 with the mirror x -> -x: the symmetric orbit x = 0 loses stability at p = 0 to x = +-sqrt(p)
pitch_step = _rk4_period(lambda t, x, p: jnp.array([p * x[0] - x[0] ** 3, -x[1] + jnp.sin(t)]))


def logistic(x, p, args):
    return p * x * (1 - x)


def delayed_logistic(x, p, args):
    return jnp.array([p * x[0] * (1 - x[1]), x[0]])


Y_ORBIT = -0.5  # y(0) of the forced orbit y' = -y + sin t: (sin t - cos t)/2 at t = 0


@pytest.fixture(scope="module")
def fold_branch():
    pr = MapProblem(fold_step, 2)
    return pr, continue_branch(pr, np.array([1.0, Y_ORBIT]), 1.0, -1.0, ds=0.2, max_steps=80, locate_tol=1e-4,
                               at=(0.5,))


def test_goes_around_a_fold_and_locates_it(fold_branch):
    pr, br = fold_branch
    x = np.array([pt.x[0] for pt in br.points])
    p = br.p
    assert x[0] == pytest.approx(1.0) and x.min() < -0.9  # from the upper branch round onto the lower one
    np.testing.assert_allclose(x**2, p, atol=1e-9)  # every point is on x^2 = p
    assert br.stop_reason.startswith("reached the bound") and p[-1] == pytest.approx(1.0)
    folds = [sp for sp in br.special if sp["kind"] == "fold"]
    assert len(folds) == 1 and len(br.special) == 1  # the multiplier's +1 is the fold's, not a second point
    f = folds[0]
    assert abs(f["p"]) < 1e-8 and f["p_bracket"][1] < 1e-6  # p ~ s^2 at the fold: the arclength bracket 1e-4
    assert f["multiplier"][0] == pytest.approx(1.0, abs=1e-4)
    assert "confirmed_by" in f
    req = [pt for pt in br.points if pt.requested]  # p = 0.5 asked for: passed twice, once on each side
    assert [pt.p for pt in req] == [0.5, 0.5]
    np.testing.assert_allclose(sorted(pt.x[0] for pt in req), [-math.sqrt(0.5), math.sqrt(0.5)], atol=1e-10)
    assert np.all(np.diff([pt.s for pt in br.points]) > 0) and [pt.index for pt in br.points] == list(range(len(x)))
    # upper branch stable (multiplier exp(-0.8 pi sqrt(p)) in the RK4 map), lower unstable
    assert all(pt.stable for pt in br.points if pt.x[0] > 1e-3) and not any(pt.stable for pt in br.points if pt.x[0] < -1e-3)


def test_failed_corrector_halves_the_step_and_recovers():
    pr = MapProblem(fold_step, 2)
    # a first step of 3 in p from p = 1 lands where there is no root: the corrector must fail, halve, go on
    br = continue_branch(pr, np.array([1.0, Y_ORBIT]), 1.0, -1.0, ds=3.0, ds_max=3.0, max_iter=4, max_steps=80,
                         detect=False)
    assert any("halved" in m and "corrector failed" in m for m in br.log), br.log
    assert br.stop_reason.startswith("reached the bound")
    np.testing.assert_allclose(np.array([pt.x[0] for pt in br.points]) ** 2, br.p, atol=1e-9)


def test_stops_with_reasons():
    class Bounded(MapProblem):
        def check(self, x, p):
            return "x below -0.5" if x[0] < -0.5 else None

    br = continue_branch(Bounded(fold_step, 2), np.array([1.0, Y_ORBIT]), 1.0, -1.0, ds=0.2, detect=False)
    assert "leaves the model's range: x below -0.5" in br.stop_reason
    assert all(pt.x[0] >= -0.5 for pt in br.points)
    br = continue_branch(MapProblem(fold_step, 2), np.array([1.0, Y_ORBIT]), 1.0, -1.0, ds=0.05, max_steps=3)
    assert br.stop_reason == "max_steps = 3 reached" and len(br.points) == 4
    with pytest.raises(ValueError, match="ds"):
        Settings(ds=-1.0)


def test_pitchfork_located_and_asymmetric_branch():
    S = np.diag([-1.0, 1.0])
    pr = MapProblem(pitch_step, 2, mirror=S, symmetric=True)
    br = continue_branch(pr, np.array([0.0, Y_ORBIT]), -0.5, 0.5, ds=0.15, locate_tol=1e-4)
    assert [sp["kind"] for sp in br.special] == ["pitchfork"]
    sp = br.special[0]
    assert sp["symmetry_class"] == "antisymmetric" and abs(sp["p"]) < 1e-6
    assert sp["multiplier"][0] == pytest.approx(1.0, abs=1e-5) and sp["mode"]["mirror_parity"] == pytest.approx(-1.0)
    assert [pt.stable for pt in br.points] == [pt.p < 0 for pt in br.points]
    nb = switch_branch(pr, sp, 0.5, ds=0.05)
    assert nb.stop_reason.startswith("reached the bound") and len(nb.points) > 3
    for pt in nb.points[1:]:
        x = pt.x
        assert x[0] ** 2 == pytest.approx(pt.p, abs=1e-9)  # the branch x = sqrt(p)
        assert np.linalg.norm(S @ x - x) > 1e-3  # P(x) = x with the other symmetry: S x != x
        np.testing.assert_allclose(np.asarray(pitch_step(jnp.asarray(x), pt.p, ())), x, atol=1e-9)
        assert pt.stable  # supercritical: the asymmetric orbits take over the stability


def test_period_doubling_located_and_period_two_branch():
    pr = MapProblem(logistic, 1)
    br = continue_branch(pr, np.array([0.5]), 2.0, 3.5, ds=0.2, locate_tol=1e-5)
    assert [sp["kind"] for sp in br.special] == ["period doubling"]
    sp = br.special[0]
    assert sp["p"] == pytest.approx(3.0, abs=1e-7) and sp["multiplier"][0] == pytest.approx(-1.0, abs=1e-6)
    nb = switch_branch(pr, sp, 3.5, ds=0.05)
    assert len(nb.points) > 3 and nb.stop_reason.startswith("reached the bound")
    for pt in nb.points[1:]:
        p, x = pt.p, float(pt.x[0])
        r = math.sqrt((p + 1) * (p - 3))
        assert min(abs(x - ((p + 1) + r) / (2 * p)), abs(x - ((p + 1) - r) / (2 * p))) < 1e-8  # the period-2 orbit
        assert abs(logistic(x, p, ()) - x) > 1e-3  # not a fixed point of P itself
    # the period-2 orbit is stable for 3 < p < 1 + sqrt(6), where it doubles again (multiplier of P^2: -1)
    assert [pt.stable for pt in nb.points[1:]] == [pt.p < 1 + math.sqrt(6) for pt in nb.points[1:]]
    assert [s["kind"] for s in nb.special] == ["period doubling"]
    assert nb.special[0]["p"] == pytest.approx(1 + math.sqrt(6), abs=1e-6)


def test_neimark_sacker_located():
    pr = MapProblem(delayed_logistic, 2)
    br = continue_branch(pr, np.array([0.4, 0.4]), 1.5, 2.5, ds=0.2, locate_tol=1e-5)
    assert [sp["kind"] for sp in br.special] == ["Neimark-Sacker"]
    sp = br.special[0]
    assert sp["p"] == pytest.approx(2.0, abs=1e-7)  # |mu|^2 = p - 1
    assert sp["modulus"] == pytest.approx(1.0, abs=1e-6) and abs(sp["argument"]) == pytest.approx(math.pi / 3, abs=1e-6)
    assert sp["direction"] == "loses stability"
    assert sp["located"] and "warning" not in sp
    # a bisection stopped before the tolerance (here: one halving allowed) says so, with its bracket
    short = continue_branch(pr, np.array([0.4, 0.4]), 1.5, 2.5, ds=0.2, locate_tol=1e-5, max_locate=1).special[0]
    assert not short["located"] and "not located to locate_tol 1e-05" in short["warning"]
    assert short["p_bracket"][0] <= 2.0 <= short["p_bracket"][1]


# ------------------------------------------------------------------------------------------------ model B, 8 x 8

GRID = Grid(8, 8, dx=4.0)
SPP = 16  # the command's floor: `jgran continue` below then reuses this fixture's compiled programs (36 s -> 5 s)


@pytest.fixture(scope="module")
def pde_branch():
    params = Params(gamma=1.0)
    # GMRES(20): a quarter of the compile of GMRES(40) for the same answer on this box
    pr = PeriodicProblem(GRID, params, "gamma", steps_per_period=SPP, k=3, restart=20, maxiter=8)
    y0 = pr.pm.flatten(initial_state(GRID, noise=0.0))
    ps = start_periodic(pr, y0, 1.0, spinup_periods=100, tol=1e-11)
    assert ps.converged
    br = continue_branch(pr, ps.y, 1.0, 2.0, ds=0.4, tol=1e-11)
    return pr, br


def test_branch_agrees_with_direct_newton(pde_branch):
    pr, br = pde_branch
    assert br.stop_reason == "reached the bound gamma = 2" and len(br.points) >= 3
    pm = PeriodMap(GRID, SPP)
    for pt in br.points[1:]:
        ps = find_periodic_state(pm, with_number(pr.params, "gamma", pt.p), br.points[0].x, spinup_periods=0,
                                 tol=1e-12, symmetrise=True)
        assert ps.converged
        assert np.linalg.norm(ps.y - pt.x) / np.linalg.norm(ps.y) < 1e-9
        np.testing.assert_allclose(pt.x, pr.mirror(pt.x), atol=1e-12)  # on the symmetric branch
        assert np.mean(pt.x[: GRID.nx * GRID.nz]) == pytest.approx(pr.rho_bar, rel=1e-13)  # the mass held
        assert set(pt.multipliers) == {"symmetric", "antisymmetric"} and pt.stable
        assert 0.9 < np.max(pt.moduli["antisymmetric"]) < 1.0  # the sloshing pair (docs/floquet.md: 0.98)
    amp = br.amplitude
    assert np.all(np.diff(amp) > 0)  # the streaming flow grows with Gamma


def test_cli_writes_the_branch_point_by_point(tmp_path, monkeypatch, capsys):
    from jgran.cli import main
    from jgran.files import io

    writes = []
    real = io.write_json

    def spy(path, obj):
        real(path, obj)
        with open(path) as f:
            writes.append(json.load(f))

    monkeypatch.setattr(io, "write_json", spy)
    out = tmp_path / "b.json"
    rc = main(["continue", "--nx", "8", "--nz", "8", "--dx", "4", "--periods", "100", "--noise", "0", "--start", "1",
               "--stop", "2", "--ds", "0.4", "--steps-per-period", "16", "--k", "3", "--gmres-restart", "20",
               "--gmres-maxiter", "8", "--second-param", "tau", "--second-range", "0.9:1.1:2", "--out", str(out)])
    assert rc == 0
    data = json.loads(out.read_text())
    (b,) = data["branches"]
    assert b["stop_reason"] == "reached the bound gamma = 2"
    pts = b["points"]
    assert len(pts) >= 3 and pts[0]["p"] == 1.0 and pts[-1]["p"] == 2.0
    for q in pts:
        assert set(q["multipliers"]) == {"symmetric", "antisymmetric"} and q["stable"] is True
        assert q["amplitude"] > 0 and q["newton_residuals"][-1] < 1e-10
    counts = [len(w["branches"][0]["points"]) if w["branches"] else 0 for w in writes if "branches" in w]
    assert counts[: len(pts)] == list(range(1, len(pts) + 1))  # one write per point, as it goes
    assert (tmp_path / "b.png").stat().st_size > 10_000
    assert data["time_stepping"] == {"method": "rk3", "steps_per_period": 16}  # run's floor: no fewer
    printed = capsys.readouterr().out
    assert "reached the bound" in printed
    # the first point's Newton count includes the start's Newton from the spin-up
    start_newton = len(data["start_state"]["newton_residuals"]) - 1 + len(pts[0]["newton_residuals"]) - 1
    first = next(line for line in printed.splitlines() if line.startswith("  gamma = 1 "))
    assert start_newton >= 1 and first.endswith(f"({start_newton} Newton)"), first
    # no special point, so --second-param has no curve to follow: it says so (and writes the empty file)
    assert "has no special point, so there is no curve to continue in tau" in printed
    assert json.loads((tmp_path / "b_tau.json").read_text())["curves"] == []
    # the netCDF branch file beside it: the same points, and the periodic states of both ends
    ds = read_branch(tmp_path / "b.nc")
    assert ds["p"].values.tolist() == [q["p"] for q in pts]
    assert np.allclose(ds["amplitude"].values, [q["amplitude"] for q in pts], rtol=1e-15)
    assert ds["stable"].values.tolist() == [1] * len(pts) and ds["n_rolls"].values.tolist() == [q["n_rolls"] for q in pts]
    mm = ds["max_modulus"].sel(symmetry_class="antisymmetric").values
    assert np.allclose(mm, [q["max_modulus"]["antisymmetric"] for q in pts], rtol=1e-15)
    assert ds["state_kind"].values.tolist() == ["start", "end"]
    end = read_branch(tmp_path / "b.nc", "end")
    assert end.p == 2.0 and float(end.params.gamma) == 2.0 and end.periods == 1
    with pytest.raises(ValueError, match="no state is of kind 'fold'"):
        read_branch(tmp_path / "b.nc", "fold")
    # the stored state is the periodic state of the branch's map (16 steps a period), to the Newton tolerance
    pm = PeriodMap(end.grid, 16)
    y_end = np.asarray(pm.flatten(end.state))
    assert np.linalg.norm(np.asarray(pm.apply(jnp.asarray(y_end), end.params)) - y_end) / np.linalg.norm(y_end) < 1e-9
    # and `jgran run --initial` starts from it exactly
    rc = main(["run", "--nx", "8", "--nz", "8", "--dx", "4", "--gamma", "2", "--periods", "1", "--average-periods", "1",
               "--probe", "none", "--no-plot", "--initial", f"{tmp_path / 'b.nc'}:end", "--out", str(tmp_path / "r.nc")])
    assert rc == 0
    with jgran.open_run(tmp_path / "r.nc") as run:
        assert run.attrs["initial"].endswith("b.nc:end")
        y0 = np.concatenate([run[v].values[0].ravel() for v in ("rho", "vx_face", "vz_face")])
    assert np.array_equal(y0, y_end)
    # continuation from the stored state: its Gamma, grid and steps, no spin-up, already periodic
    small = ["--max-steps", "1", "--ds", "0.3", "--k", "3", "--gmres-restart", "20", "--gmres-maxiter", "8", "--no-plot"]
    assert main(["continue", "--from", f"{tmp_path / 'b.nc'}:end", "--stop", "2.5", *small, "--out", str(tmp_path / "c.nc")]) == 0
    c = json.loads((tmp_path / "c.json").read_text())
    assert c["start"] == 2.0 and c["spinup_periods"] == 0 and c["time_stepping"]["steps_per_period"] == 16
    assert c["start_state"]["newton_residuals"][0] < 1e-9 and c["branches"][0]["points"][1]["p"] > 2.0
    # and from a sweep member (a sweep file holding two members' final states: the branch's two ends)
    b_nc = read_branch(tmp_path / "b.nc")
    sw = xr.Dataset({"amplitude": (("gamma",), b_nc["amplitude"].values[[0, -1]]), "status": (("gamma",), np.zeros(2, np.int8)),
                     "rho_final": (("gamma", "x", "z"), b_nc["rho"].values),
                     "vx_final": (("gamma", "x_face", "z"), b_nc["vx_face"].values),
                     "vz_final": (("gamma", "x", "z_face"), b_nc["vz_face"].values)}, coords={"gamma": [1.0, 2.0]},
                    attrs={**{k: v for k, v in b_nc.attrs.items() if k != "file_kind"}, "swept": "gamma"})
    sw.to_netcdf(tmp_path / "s.nc")
    assert main(["continue", "--from", f"{tmp_path / 's.nc'}:#5", "--stop", "3", "--out", str(tmp_path / "d.nc")]) == 2
    assert "give a member index #0..#1" in capsys.readouterr().err
    assert main(["continue", "--from", f"{tmp_path / 's.nc'}:1.5", "--stop", "3", "--out", str(tmp_path / "d.nc")]) == 2
    assert "no member has gamma = 1.5 (the sweep has 2 values, 1..2)" in capsys.readouterr().err
    # (the model that start gives, without running it again: the continuation from it is the one above)
    from jgran.cli import build_parser
    from jgran.cli.continue_ import _model

    args = build_parser().parse_args(["continue", "--from", f"{tmp_path / 's.nc'}:2", "--stop", "2.5"])
    grid, params, state0, origin = _model(args)
    assert "member #1 (gamma = 2)" in origin and float(params.gamma) == 2.0 and args.method == "rk3"
    assert np.array_equal(np.asarray(pm.flatten(state0)), y_end)
    # the sweep overlaid on a diagram; a file that is no sweep is refused before any compile
    assert main(["continue", "--from", f"{tmp_path / 'b.nc'}:end", "--stop", "2.5", "--sweep", str(tmp_path / "b.nc"),
                 "--out", str(tmp_path / "e.nc")]) == 2
    assert "not a file written by `jgran sweep`" in capsys.readouterr().err


def test_json_safe_is_the_one_rule_of_jgran_json_files(tmp_path):
    """NaN -> null, +-inf -> "inf"/"-inf", numpy and jax values -> Python, private keys dropped on
    request; write_json writes strict JSON (allow_nan=False) through it."""
    from jgran import json_safe
    from jgran.files.io import write_json

    obj = {"a": np.float64("nan"), "b": [math.inf, -np.inf], 3: np.int32(4), "c": np.array([1.5, np.nan]),
           "d": jnp.asarray(2.0), "e": np.bool_(True), "f": 1 + 2j, "_x": np.zeros(2)}
    assert json_safe(obj, drop_private=True) == {"a": None, "b": ["inf", "-inf"], "3": 4, "c": [1.5, None], "d": 2.0,
                                                 "e": True, "f": [1.0, 2.0]}
    assert json_safe(obj)["_x"] == [0.0, 0.0]
    write_json(tmp_path / "x.json", obj)
    text = (tmp_path / "x.json").read_text()
    assert "NaN" not in text and "Infinity" not in text and json.loads(text)["b"] == ["inf", "-inf"]


def test_cli_refuses_bad_flags_before_compiling(tmp_path, capsys):
    from jgran.cli import main

    base = ["continue", "--nx", "8", "--nz", "8", "--out", str(tmp_path / "b.json")]
    assert main(base + ["--param", "nope", "--start", "1", "--stop", "2"]) == 2
    assert "'nope' is not a scalar number" in capsys.readouterr().err
    assert main(base + ["--start", "1", "--stop", "1"]) == 2
    assert "two different values" in capsys.readouterr().err
    assert main(base + ["--start", "1", "--stop", "2", "--method", "tsit5"]) == 2
    assert "fixed-step" in capsys.readouterr().err
    # no spin-up is for a start from a stored state only
    assert main(base + ["--start", "1", "--stop", "2", "--periods", "0"]) == 2
    assert "--periods 0: Newton from rest" in capsys.readouterr().err
    from jgran.cli import build_parser

    assert build_parser().parse_args(["continue", "--from", "s.nc:#0", "--stop", "2", "--periods", "0"]).periods == 0


@pytest.mark.slow
def test_period_two_problem_of_model_b(pde_branch):
    """The period-2 problem (branch switching at a period doubling) on model B: a periodic state y
    is a root of P^2(y) - y, and the multipliers of P^2 there are the squares of those of P."""
    pr, br = pde_branch
    pt = br.points[1]
    pr2 = pr.variant(periods=2)
    assert pr2.relative_residual(pt.x, pt.p) < 1e-10
    m2 = pr2.multipliers(pt.x, pt.p)
    for cls in ("symmetric", "antisymmetric"):
        np.testing.assert_allclose(np.sort(np.abs(m2[cls].values))[::-1][:2],
                                   (np.sort(np.abs(pt.multipliers[cls].values))[::-1] ** 2)[:2], rtol=1e-6)


@pytest.mark.slow
def test_neimark_sacker_of_model_b_equals_onset():
    """mu = 0.5, smoothed cutoff, 32 x 32, 27 steps: the continuation locates the Neimark-Sacker
    point that `floquet.onset` bisects (docs/floquet.md: 4.306, bracket 4.3057-4.3066), to 1e-3."""
    from jgran.analysis.floquet import onset
    from jgran.core.laws import CutoffLaw

    grid = Grid(32, 32)
    params = Params(gamma=4.0, mu=0.5, law=CutoffLaw(smoothing=0.01))
    pr = PeriodicProblem(grid, params, "gamma", steps_per_period=27, k=4)
    ps = start_periodic(pr, pr.pm.flatten(initial_state(grid, noise=0.0)), 4.0, spinup_periods=200, tol=1e-10)
    br = continue_branch(pr, ps.y, 4.0, 4.6, ds=0.25, locate_tol=1e-3, tol=1e-10)
    (sp,) = br.special
    assert sp["kind"] == "Neimark-Sacker" and sp["symmetry_class"] == "antisymmetric"
    assert sp["p_bracket"][1] - sp["p_bracket"][0] < 1.5e-3
    rep = onset(grid, params, [4.0, 4.5], steps_per_period=27, k=4)
    assert abs(sp["p"] - rep["gamma_c"]) < 1e-3
    assert abs(sp["argument"]) == pytest.approx(abs(rep["critical_mode"]["argument"]), abs=1e-3)
