"""Sweeps: equal to a loop of single runs by value, failing members isolated, continuation, onset, CLI.

Every in-process sweep here uses the same 12 x 12 grid, segment length, step
count and chunk of 4 members, so they share one compiled segment; the loops of
single runs share one compiled `simulate`.
"""

import json
import math

import numpy as np
import pytest

from jgran import CutoffLaw, Grid, Params, State, initial_state
from jgran import convection_amplitude, mean_fields, streamfunction
from jgran import simulate
from cli_helpers import assert_picture
from jgran.apps.sweep import FAILED, FINISHED, continuation, member_table, onset_analysis, subset, sweep

GRID = Grid(12, 12)
SPP = 26  # stable for every member below except the deliberately unstable one
DT = 2 * math.pi / SPP
KW = dict(periods=4, average_periods=2, segments=2, steps_per_period=SPP, chunk_size=4, progress=False)
GAMMAS = [0.5, 1.5, 2.5]


def single(params, state0):
    """The same member as one `simulate` run: (amplitude, psi, rho_mean, final rho)."""
    run = simulate(state0, params, GRID, periods=4, average_periods=2, save_every=4, dt=DT, progress=False)
    mean = mean_fields(run, 2)
    psi = streamfunction(mean.jx, GRID)
    return float(convection_amplitude(psi)), np.asarray(psi), np.asarray(mean.rho), np.asarray(run.final_state.rho)


def assert_member(result, k, reference):
    amp, psi, rho_mean, rho_final = reference
    np.testing.assert_allclose(result.amplitude[k], amp, rtol=1e-11)
    np.testing.assert_allclose(result.psi[k], psi, rtol=1e-10, atol=1e-15)
    np.testing.assert_allclose(result.rho_mean[k], rho_mean, rtol=1e-12)
    np.testing.assert_allclose(result.final_state.rho[k], rho_final, rtol=1e-12)


@pytest.fixture(scope="module")
def gamma_sweep():
    return sweep(GRID, Params(), GAMMAS, **KW)


@pytest.fixture(scope="module")
def loop_refs():
    s0 = initial_state(GRID)
    return [single(Params(gamma=g), s0) for g in GAMMAS]


def test_gamma_sweep_equals_loop_of_single_runs(gamma_sweep, loop_refs):
    r = gamma_sweep
    assert r.names == ("gamma",) and r.shape == (3,)
    assert np.all(r.status == FINISHED) and np.all(np.isnan(r.failed_time))
    assert r.config.steps_per_period == SPP and r.config.periods == 2  # two segments of 2 periods
    for k, ref in enumerate(loop_refs):
        assert_member(r, k, ref)
    assert np.all(r.n_rolls >= 1)
    assert r.history.shape == (3, 2) and np.array_equal(r.history[:, -1], r.amplitude)
    # the convection grows with Gamma on this range
    assert np.all(np.diff(r.amplitude) > 0)


def test_law_leaf_product_sweep_equals_loop():
    r = sweep(GRID, Params(), {"gamma": [1.0, 2.0], "rho_c": [0.45, 0.501]}, **KW)
    assert r.shape == (2, 2) and r.names == ("gamma", "rho_c")
    np.testing.assert_array_equal(r.reshape(r.values["gamma"]), [[1.0, 1.0], [2.0, 2.0]])
    np.testing.assert_array_equal(r.reshape(r.values["rho_c"]), [[0.45, 0.501], [0.45, 0.501]])
    s0 = initial_state(GRID)
    for k in range(r.size):
        g, rc = r.values["gamma"][k], r.values["rho_c"][k]
        assert_member(r, k, single(Params(gamma=g, law=CutoffLaw(rho_c=rc)), s0))
    # rho_c changes the answer (the law leaf really is swept)
    assert abs(r.amplitude[0] - r.amplitude[1]) > 1e-3 * r.amplitude[1]


def test_mean_density_zip_sweep_equals_loop():
    r = sweep(GRID, Params(), {"gamma": [1.0, 2.0], "mean_density": [0.3, 0.4]}, product=False, **KW)
    assert r.shape == (2,)
    for k, (g, md) in enumerate([(1.0, 0.3), (2.0, 0.4)]):
        assert_member(r, k, single(Params(gamma=g), initial_state(GRID, md)))
        np.testing.assert_allclose(r.final_state.rho[k].mean(), md, rtol=1e-12)  # mass conserved per member


def test_unstable_member_is_marked_and_spares_the_others(gamma_sweep):
    # T = 40 at the step of T = 2: far beyond the sound-speed limit of rk3
    r = sweep(GRID, Params(), {"gamma": GAMMAS + [2.0], "te": [2.0, 2.0, 2.0, 40.0]}, product=False, **KW)
    np.testing.assert_array_equal(r.status, [FINISHED, FINISHED, FINISHED, FAILED])
    for k in range(3):  # the others are intact: the same numbers as without the bad member
        np.testing.assert_allclose(r.amplitude[k], gamma_sweep.amplitude[k], rtol=1e-13)
        np.testing.assert_allclose(r.psi[k], gamma_sweep.psi[k], rtol=1e-12, atol=1e-16)
        assert np.all(np.isfinite(r.final_state.rho[k]))
    t_end = 4 * 2 * math.pi
    assert 0 < r.failed_after[3] < r.failed_time[3] <= t_end
    np.testing.assert_allclose(r.failed_time[3] - r.failed_after[3], DT, rtol=1e-9)  # located to one step
    i, j = r.failed_cell[3]
    assert 0 <= i < GRID.nx and 0 <= j < GRID.nz
    assert "vacuum" in r.reason[3] or "non-finite" in r.reason[3]
    assert np.isnan(r.amplitude[3]) and r.n_rolls[3] == -1
    (line,) = r.failures()
    assert "te = 40" in line and f"({i}, {j})" in line
    info = r.member(3)
    assert info["status"] == "failed" and info["failed_cell"] == (i, j)


def test_continuation_chains_final_states():
    # periods=2 with one segment: the same compiled segment as the sweeps above
    c = continuation(GRID, Params(), [2.0, 1.0], periods=2, average_periods=2, steps_per_period=SPP, chunk_size=4, progress=False)
    np.testing.assert_array_equal(c.gamma_up, [1.0, 2.0])
    np.testing.assert_array_equal(c.gamma_down, [2.0, 1.0])
    kw = dict(KW, periods=2, segments=1)
    first = sweep(GRID, Params(), [1.0], **kw)
    end = subset(first, [0]).final_state
    second = sweep(GRID, Params(), [2.0], state0=State(end.rho[0], end.vx[0], end.vz[0]), **kw)
    np.testing.assert_allclose(c.amplitude_up, [first.amplitude[0], second.amplitude[0]], rtol=1e-12)
    g, up, down = c.branches()
    np.testing.assert_array_equal(g, [1.0, 2.0])
    assert np.all(np.isfinite(up)) and np.all(np.isfinite(down))
    h = c.hysteresis()
    assert set(h) >= {"max_rel_difference", "gamma_split", "hysteresis"}


def test_onset_analysis_on_synthetic_laws():
    g = np.linspace(0.25, 3.5, 40)
    rng = np.random.default_rng(0)
    smooth = onset_analysis(g, 0.0027 * g**2 * (1 + 0.01 * rng.standard_normal(g.size)), floor=1e-6)
    assert smooth["verdict"] == "smooth"
    assert abs(smooth["exponent"] - 2) < 0.05 and smooth["exponent_err"] < 0.05
    amp = np.where(g > 1.5, 0.01 * np.sqrt(np.clip(g - 1.5, 0, None)), 1e-9)
    sharp = onset_analysis(g, amp, floor=1e-9)
    assert sharp["verdict"] == "sharp"
    assert abs(sharp["gamma_c"] - 1.5) < 3 * sharp["gamma_c_err"] + 1e-6
    assert onset_analysis(g[:2], g[:2])["verdict"] == "unclear"
    # a smooth law whose first member is under 10 x the floor (a coarse grid at small Gamma) is no threshold
    coarse = onset_analysis(np.linspace(0.25, 6, 24), 8.5e-4 * np.linspace(0.25, 6, 24) ** 1.58, floor=8.5e-5)
    assert coarse["verdict"] == "unclear" and "power law" in coarse["summary"]


def test_bad_input_raises_before_compiling():
    with pytest.raises(ValueError, match="cannot sweep 'nope'"):
        sweep(GRID, Params(), {"nope": [1.0]})
    with pytest.raises(ValueError, match="alpha"):
        sweep(GRID, Params(), {"alpha": [1.0]})  # the cutoff law has no alpha
    with pytest.raises(ValueError, match="finite"):
        sweep(GRID, Params(), [1.0, float("nan")])
    with pytest.raises(ValueError, match="at most two"):
        member_table({"gamma": [1.0], "te": [2.0], "mu": [1.0]})
    with pytest.raises(ValueError, match="same length"):
        member_table({"gamma": [1.0, 2.0], "te": [2.0]}, product=False)
    with pytest.raises(ValueError, match="te = "):
        sweep(GRID, Params(), {"te": [2.0, -1.0]})
    with pytest.raises(ValueError, match="unstable"):
        sweep(GRID, Params(), [1.0], dt=2.0)


def test_cli_writes_netcdf_json_and_plot(tmp_path, gamma_sweep):
    import xarray as xr

    from jgran.cli import main

    out, png, js = tmp_path / "s.nc", tmp_path / "b.png", tmp_path / "s.json"
    argv = ["sweep", "--gamma", "0.5:2.5:3", "--nx", "12", "--nz", "12", "--periods", "4", "--average-periods", "2",
            "--segments", "2", "--dt", repr(DT), "--chunk-size", "4", "--no-progress", "--insets", "2",
            "--out", str(out), "--plot", str(png), "--json", str(js)]
    assert main(argv) == 0
    with xr.open_dataset(out) as ds:
        assert dict(ds["amplitude"].sizes) == {"gamma": 3}
        np.testing.assert_allclose(ds["gamma"].values, GAMMAS)
        for v in ("amplitude", "n_rolls", "status", "rho_mean", "jx_mean", "jz_mean", "psi", "failure_reason"):
            assert v in ds
        assert ds["rho_mean"].shape == (3, 12, 12)
        # the CLI runs the same members as the API (plus a Gamma = 0 floor member, dropped from the file)
        np.testing.assert_allclose(ds["amplitude"].values, gamma_sweep.amplitude, rtol=1e-13)
        assert "amplitude_at_gamma_0" in ds.attrs
    numbers = json.loads(js.read_text())
    assert [m["gamma"] for m in numbers["members"]] == GAMMAS
    # the JSON reports the library's analysis of these members (with the file's Gamma = 0 floor)
    with xr.open_dataset(out) as ds:
        floor = float(ds.attrs["amplitude_at_gamma_0"])
    want = onset_analysis(np.asarray(GAMMAS), gamma_sweep.amplitude, gamma_sweep.ok, floor=floor)
    assert numbers["onset"]["verdict"] == want["verdict"]
    assert_picture(png)


@pytest.mark.parametrize("bad", [["--gamma", "1:2"], ["--gamma", "a:b:3"], ["--vary", "nope=1:2:3"]])
def test_cli_rejects_bad_ranges(bad, capsys):
    from jgran.cli import main

    with pytest.raises(SystemExit) as e:
        main(["sweep", *bad])
    assert e.value.code == 2


def test_members_far_apart_in_their_step_run_in_groups_of_their_own():
    """A map over omega: each member runs at its own planned step (the steps a single run of it
    would take), in groups a factor <= 2 apart; the finest group is bitwise the common-step sweep."""
    from jgran import plan
    from jgran.apps.sweep import step_groups

    assert [list(g) for g in step_groups([17, 51, 113, 17, 30])] == [[0, 3, 4], [1], [2]]
    assert [list(g) for g in step_groups([26, 30, 40])] == [[0, 1, 2]]  # within the ratio: one group, in order
    g = Grid(6, 6)
    res = sweep(g, Params(), {"omega": [0.25, 2.0]}, periods=4, average_periods=2, segments=2, progress=False)
    for k, w in enumerate((0.25, 2.0)):
        _, dt_single, _ = plan(initial_state(g, 0.35, 1e-3, 0), Params(omega=w), g, periods=4, average_periods=2)
        assert res.dt[k] == pytest.approx(dt_single, rel=1e-12)
    assert res.steps_per_period[0] > 2 * res.steps_per_period[1]
    common = sweep(g, Params(), {"omega": [0.25, 2.0]}, periods=4, average_periods=2, segments=2, progress=False,
                   steps_per_period=int(res.steps_per_period[0]))
    assert res.amplitude[0] == common.amplitude[0]


# --- issue 34: the lanes layout, shared leaves, roll counts -------------------------------------
def test_shared_leaves_makes_uniform_member_leaves_scalars():
    from jgran.apps.sweep import batched_params
    from jgran.apps.sweep.run import shared_leaves

    s = shared_leaves(batched_params(Params(omega=1.5), {"gamma": np.array([1.0, 2.0])}, 2))
    assert s.gamma.shape == (2,)
    assert isinstance(s.omega, np.ndarray) and s.omega.shape == () and s.omega == 1.5  # an array leaf, not static
    t = shared_leaves({"nan": np.array([np.nan, np.nan]), "zeros": np.array([0.0, -0.0])})
    assert t["nan"].shape == () and np.isnan(t["nan"])  # the same bits
    assert t["zeros"].shape == (2,)  # 0.0 and -0.0 are different bits: kept per member


def test_lanes_layout_equals_vmap_layout(gamma_sweep, monkeypatch):
    """A shared omega can run the members as the fastest array axis (one clock; by default from
    LANES_MIN_MEMBERS members on, so these 3 run in vmap); forced into lanes they give the same numbers."""
    import equinox as eqx
    import jax

    import jgran.integrate.solve as solve_mod

    assert len(GAMMAS) < solve_mod.LANES_MIN_MEMBERS  # gamma_sweep ran in vmap
    layouts, real = [], solve_mod.solve

    def spy(state0, *a, **k):  # the member axis trailing the fields (lanes) or vmapped away
        layouts.append("lanes" if state0.rho.ndim == 3 else "vmap")
        return real(state0, *a, **k)

    monkeypatch.setattr(solve_mod, "solve", spy)
    monkeypatch.setattr(solve_mod, "LANES_MIN_MEMBERS", 1)  # lanes from one member on
    eqx.clear_caches()  # the layout is chosen while tracing: trace the segment again
    jax.clear_caches()
    try:
        v = sweep(GRID, Params(), GAMMAS, **KW)
    finally:
        monkeypatch.undo()
        eqx.clear_caches()
        jax.clear_caches()
    assert layouts and set(layouts) == {"lanes"}, layouts
    for name in ("amplitude", "psi", "rho_mean", "history"):
        np.testing.assert_allclose(getattr(gamma_sweep, name), getattr(v, name), rtol=1e-13, atol=1e-18)
    np.testing.assert_allclose(gamma_sweep.final_state.rho, v.final_state.rho, rtol=1e-13)
    np.testing.assert_array_equal(gamma_sweep.n_rolls, v.n_rolls)


def test_roll_counts_equal_count_rolls_per_fraction():
    from jgran.analysis.diagnostics import count_rolls
    from jgran.apps.sweep.run import roll_counts

    rng = np.random.default_rng(3)
    env = np.outer(np.sin(np.linspace(0, np.pi, 13)), np.sin(np.linspace(0, np.pi, 13)))
    psi = np.array([rng.standard_normal((13, 13)) * env * 10.0 ** -rng.integers(0, 8) for _ in range(12)])
    psi[5] = 0.0  # no flow: no rolls
    ok = np.ones(len(psi), bool)
    ok[2] = False
    periodic = Grid(12, 12, x_boundary="periodic")
    for grid in (GRID, periodic):
        for fractions in ((0.05, 0.5), (0.5, 0.05), (0.3, 0.3)):
            got = roll_counts(psi, ok, grid, fractions)
            for f, counts in zip(fractions, got):
                want = [count_rolls(p, grid, f) if o else -1 for p, o in zip(psi, ok)]
                np.testing.assert_array_equal(counts, want)


def test_batch_size_pairs_leaves_past_a_none_field():
    """A None field (the law's smoothing) before a batched leaf (side_slip) once shifted the pairing of
    leaves with their axes: IndexError on a scalar, in every lanes-layout sweep over a slip length."""
    import jax.numpy as jnp

    from jgran.integrate.batch import batch_size

    p = Params(law=CutoffLaw(smoothing=None), side_slip=jnp.array([0.0, np.inf]))
    assert batch_size(p) == 2
