"""`jgran continue` computes only what `jgran run` would: every value of the branch inside the model's
range, a fixed step that is stable at every point of the branch and never below run's floor of 16
steps a period, the methods the scheme supports; failures named as run names them, interrupted
branches marked. Most checks run before any compile; the loop's own stops use the logistic map."""

import io
import sys
import types

import numpy as np
import pytest

import jgran  # noqa: F401  (float64)
from cli_helpers import run_cli
from jgran.analysis.continuation import MapProblem, PeriodicProblem, continue_branch, default_steps_per_period
from jgran.analysis.continuation import follow
from jgran.analysis.continuation.branch import INTERRUPTED, Branch
from jgran.core.grid import Grid
from jgran.core.params import Params, with_number
from jgran.core.state import initial_state
from jgran.files.branch import chosen_states
from jgran.integrate.solve import MIN_STEPS_PER_PERIOD, choose_steps_per_period

BASE = ["continue", "--nx", "8", "--nz", "8", "--periods", "8", "--k", "2"]


@pytest.mark.parametrize("extra, message", [
    (["--param", "tau", "--start", "1", "--stop", "0"], "--stop 0: tau = 0: must be positive"),
    (["--param", "tau", "--start", "0", "--stop", "1"], "--start 0: tau = 0: must be positive"),
    (["--start", "1", "--stop", "-1"], "--stop -1: gamma = -1: must be non-negative"),
    (["--param", "side_slip", "--start", "0", "--stop", "1"], "the side walls are no-slip, so a slip length has no meaning"),
    (["--param", "rho_c", "--start", "0.5", "--stop", "0.3"], "the whole bed is locked"),
    (["--start", "1", "--stop", "2", "--dt", "1.0"], "fewer than the 16 that resolve the forcing"),
    (["--start", "1", "--stop", "2", "--steps-per-period", "3"], "--steps-per-period 3: 3 steps per forcing period"),
    (["--param", "tau", "--start", "1", "--stop", "0.1", "--steps-per-period", "26"],
     "at tau = 0.1 the step 0.2417 (26 per period) is unstable"),
    (["--start", "1", "--stop", "2", "--newton-tol", "0"], "--newton-tol 0: must be positive"),
    (["--start", "1", "--stop", "2", "--at", "1.5,3"], "--at 3: outside the branch's range 1..2"),
    (["--start", "1", "--stop", "2", "--scheme", "robust", "--method", "imex-ars232"], "its positivity holds for SSP steps only"),
    (["--start", "1", "--stop", "2", "--second-param", "tau", "--second-range", "0:1:3"], "tau = 0: must be positive"),
])
def test_values_and_steps_that_run_refuses_are_refused_before_compiling(tmp_path, extra, message):
    code, out, err = run_cli(BASE + extra + ["--out", str(tmp_path / "b.nc")])
    assert code == 2 and message in err, err
    assert "\n" not in err.strip() and not (tmp_path / "b.nc").exists()


@pytest.mark.parametrize("command", [["run"], ["sweep", "--gamma", "1,2"]])
def test_centred_only_imex_methods_are_refused_with_the_robust_scheme(tmp_path, command):
    code, _, err = run_cli(command + ["--nx", "8", "--nz", "8", "--scheme", "robust", "--method", "imex-ark324",
                                      "--out", str(tmp_path / "x.nc")])
    assert code == 2 and "give --method imex-ssp3" in err, err


GRID = Grid(8, 8)


def test_the_planned_step_holds_over_the_whole_branch():
    """tau from 1 to 0.25: the step is the one of the most demanding value (tau = 0.25 needs 34 steps; the
    ends-only estimate at tau = 0 left out the drag and kept tau = 1's 26)."""
    params, st = Params(), initial_state(GRID)
    at_025 = choose_steps_per_period("rk3", with_number(params, "tau", 0.25), GRID, st)[0]
    at_1 = choose_steps_per_period("rk3", params, GRID, st)[0]
    assert at_1 < at_025
    assert default_steps_per_period("rk3", params, GRID, st, "tau", (1.0, 0.25)) == at_025


def test_no_chosen_step_count_is_below_runs_floor():
    """A coarse box (dx = 4) with low viscosity is stable at 4 steps a period, which resolves the forcing
    badly (max|psi| 5 % off); every chosen count is at least MIN_STEPS_PER_PERIOD, as `jgran run` uses."""
    grid = Grid(8, 8, dx=4.0)
    params = Params(mu=0.25)
    spp, limit = choose_steps_per_period("rk3", params, grid, initial_state(grid))
    assert spp == MIN_STEPS_PER_PERIOD and 2 * np.pi / limit < 5
    assert default_steps_per_period("rk3", params, grid, initial_state(grid), "gamma", (1.0, 4.5)) >= MIN_STEPS_PER_PERIOD


def test_the_step_is_checked_at_every_point():
    """PeriodicProblem.step_check: run's stability check of the branch's fixed step at a point (no compile)."""
    pr = PeriodicProblem(GRID, Params(), "tau", steps_per_period=26, k=2)
    y0 = np.asarray(pr.pm.flatten(initial_state(GRID)))
    pr.bind(y0)
    assert pr.step_check(y0, 1.0) is None
    reason = pr.step_check(y0, 0.25)
    assert "fixed step 0.2417 (26 per period) is unstable at tau = 0.25" in reason and "at least 34" in reason, reason
    assert pr.variant(symmetric=False).step_check(y0, 0.25) == reason  # a switched branch keeps the check


def logistic(x, p, args):
    return p * x * (1 - x)


class Stepped(MapProblem):
    """The logistic map, as if it had a fixed step that is unstable above p = 2.5."""

    def step_check(self, x, p):
        return f"unstable step at p = {p:.4g}" if p > 2.5 else None


def test_the_branch_stops_where_its_step_becomes_unstable():
    br = continue_branch(Stepped(logistic, 1), np.array([0.5]), 2.0, 2.9, ds=0.1, detect=False)
    assert br.stop_reason.startswith("unstable step at p = ") and max(br.p) <= 2.5
    br = continue_branch(Stepped(logistic, 1), np.array([0.6]), 2.6, 2.9, ds=0.1, detect=False)
    assert br.stop_reason.startswith("the start is not computable with this step") and len(br.points) == 0


def _last_steps(ds):
    br = continue_branch(MapProblem(logistic, 1), np.array([1 / 3]), 1.5, 2.5, ds=ds, detect=False, max_steps=200)
    assert br.stop_reason == "reached the bound p = 2.5"
    return abs(br.p[-1] - br.p[-2]), abs(br.p[-2] - br.p[-3])


def test_no_sliver_of_a_step_before_the_bound(monkeypatch):
    """A step that ends within NEAR_BOUND of its own length from the bound goes on to it: no last point
    that nearly repeats the bound (tau = 1.39903, then 1.4). Without the rule (NEAR_BOUND = 0) slivers occur."""
    many = np.linspace(0.05, 0.3, 11)
    for ds in many:
        last, before = _last_steps(ds)
        assert last >= follow.NEAR_BOUND * before * 0.99, (ds, last, before)
    monkeypatch.setattr(follow, "NEAR_BOUND", 0.0)
    assert any(last < 0.25 * before for last, before in map(_last_steps, many))


def test_an_interrupted_branch_is_marked():
    """A branch written while it is computed (or left by a killed run) has no stop reason of its own: the
    file says it was interrupted, and its last stored state is 'last', not 'end'."""
    br = Branch(name="gamma")
    br.points = [types.SimpleNamespace(p=1.0 + k, x=np.zeros(3), to_dict=lambda n: {}) for k in range(3)]
    assert br.to_dict()["stop_reason"] == INTERRUPTED
    assert [s["kind"] for s in chosen_states([br], 0)] == ["start", "last"]
    br.stop_reason = "reached the bound gamma = 3"
    assert [s["kind"] for s in chosen_states([br], 0)] == ["start", "end"]


def test_a_spin_up_that_blows_up_is_named_as_run_names_it(tmp_path):
    """Gamma = 10 on the centred scheme blows up in the first period: the message says when, where and why
    (run's health check), not "Newton did not converge (residuals )"."""
    code, _, err = run_cli(BASE + ["--start", "10", "--stop", "11", "--out", str(tmp_path / "b.nc")])
    assert code == 1 and "the spin-up from rest blew up" in err and "first bad cell (i, j) = " in err, err
    assert "residuals )" not in err and "--scheme robust" in err
    assert (tmp_path / "b.json").exists()  # what it knows is written


class _ClosedPipe(io.TextIOBase):
    def write(self, text):
        raise BrokenPipeError(32, "Broken pipe")


def test_a_closed_pipe_is_not_an_error(monkeypatch, capsys):
    """`jgran ... | head -1`: the reader leaving is no error of the command (it had said "[Errno 32]")."""
    from jgran.cli import main

    monkeypatch.setattr(sys, "stdout", _ClosedPipe())
    assert main(["run", "--dry-run"]) == 0
    assert isinstance(sys.stdout, _ClosedPipe)  # put back as it was
    assert "Broken pipe" not in capsys.readouterr().err



def test_negative_values_after_a_flag_are_its_values(tmp_path):
    """`--knots -0.2,0.3` and `--gamma -1e308` reach their flags' checks (argparse alone read them as
    unknown options: 'expected one argument'); jgran's parser does it through argparse's public interface."""
    from jgran.cli.common import join_negative_values

    assert join_negative_values(["run", "--gamma", "-1e308", "--knots", "-0.2,0.3", "--tau", "-inf", "-h"]) == [
        "run", "--gamma=-1e308", "--knots=-0.2,0.3", "--tau=-inf", "-h"]
    code, _, err = run_cli(["run", "--law", "spline", "--knots", "-0.2,0.3,0.6", "--out", str(tmp_path / "x.nc")])
    assert code == 2 and "expected one argument" not in err and "none may be negative" in err and "np.float64" not in err, err
    code, _, err = run_cli(["run", "--gamma", "-1e308", "--out", str(tmp_path / "x.nc")])
    assert code == 2 and "--gamma -1e+308: must be non-negative" in err, err


def test_floquet_scan_values_inside_the_model_range(tmp_path):
    code, _, err = run_cli(["stability", "--floquet", "--floquet-gamma", "-1,2", "--out", str(tmp_path)])
    assert code == 2 and "--floquet-gamma: '-1,2': give positive finite numbers" in err, err
