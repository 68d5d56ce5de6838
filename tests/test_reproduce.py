"""`jgran reproduce`: the fast run end to end (every figure, the report, the numbers), and its measuring helpers."""

from __future__ import annotations

import json
import pathlib
import re
from types import SimpleNamespace

import numpy as np
import pytest

import jgran  # noqa: F401  (float64)
from jgran import diagnostics
from jgran.apps import reproduce as R
from jgran import Grid

ROOT = pathlib.Path(__file__).resolve().parent.parent
FIGURES = (
    "fig01_mean_speed_fixed_bed.png",
    "fig02_bouncing.png",
    "fig02_onset.png",
    "fig03_mean_flow.png",
    "fig03_density.png",
    "fig04_aspect_0.5.png",
    "fig05_aspect_2_4.png",
    "fig06_longtail_alpha_0.1.png",
    "fig07_longtail_alpha_0.5.png",
    "fig08_longtail_alpha_5.1.png",
    "fig09_high_frequency.png",
)
VERDICTS = {"agree", "differ", "partly", "not reproduced"}


# ----------------------------------------------------------------------------- helpers (no solves)


def two_rolls(nx=16, nz=16):
    """psi of two rolls: clockwise (psi < 0) on the left, counter-clockwise on the right; zero on walls."""
    x = np.linspace(0, 1, nx + 1)[:, None]
    z = np.linspace(0, 1, nz + 1)[None, :]
    return -np.sin(2 * np.pi * x) * np.sin(np.pi * z)


def test_wall_flow_reads_up_at_the_walls_for_two_rolls_that_rise_there():
    grid = Grid(16, 16, dx=2.0)
    w = R.wall_flow(two_rolls(), grid)
    # clockwise on the left: up along the left wall; counter-clockwise on the right: up along the right wall
    assert (w["left"], w["right"], w["centre"]) == ("up", "up", "down")
    w = R.wall_flow(-two_rolls(), grid)
    assert (w["left"], w["right"], w["centre"]) == ("down", "down", "up")


def test_roll_table_positions_and_senses():
    grid = Grid(16, 16, dx=2.0)
    rolls = R.roll_table(two_rolls(), grid)
    assert [r["sense"] for r in rolls] == ["cw", "ccw"]
    assert rolls[0]["x"] == pytest.approx(0.25) and rolls[1]["x"] == pytest.approx(0.75)
    assert all(r["z"] == pytest.approx(0.5) and r["strength"] == pytest.approx(1.0) for r in rolls)
    assert R.describe_rolls(rolls, True) == "cw (0.25, 0.50), ccw (0.75, 0.50)"


def test_rolls_of_one_sense_joined_by_a_band_are_counted_apart():
    """Two positive peaks in one connected positive region: two rolls (sign regions would give one),
    by the one definition of jgran.analysis.diagnostics.find_rolls that roll_table lists."""
    grid = Grid(32, 16, dx=1.0)
    x = np.linspace(0, 1, 33)[:, None]
    z = np.linspace(0, 1, 17)[None, :]
    bump = lambda x0, z0, w: np.exp(-((x - x0) ** 2 + (z - z0) ** 2) / w**2)  # noqa: E731
    psi = (bump(0.25, 0.5, 0.15) + 0.3 * bump(0.8, 0.8, 0.08)) * np.sin(np.pi * x) * np.sin(np.pi * z)
    found = diagnostics.find_rolls(psi, grid)
    assert len(found) == 2 and found[0].cells == found[1].cells  # two extrema in one sign region
    rolls = R.roll_table(psi, grid)
    assert [r["sense"] for r in rolls] == ["ccw", "ccw"]
    assert 0.05 < rolls[1]["strength"] < 0.5 and rolls[1]["x"] > 0.7 and rolls[0]["strength"] == 1.0


def test_corner_rolls_counts_small_counter_rotating_rolls_in_the_top_corners():
    main = [{"sense": "cw", "x": 0.2, "z": 0.5, "strength": 1.0}, {"sense": "ccw", "x": 0.8, "z": 0.5, "strength": 1.0}]
    small = [{"sense": "ccw", "x": 0.05, "z": 0.85, "strength": 0.1}, {"sense": "cw", "x": 0.95, "z": 0.85, "strength": 0.1},
             {"sense": "cw", "x": 0.5, "z": 0.9, "strength": 0.1}]  # the last is not in a corner
    c = R.corner_rolls(main + small)
    assert (c["n"], c["counter_rotating"]) == (2, 2)


def test_interval_amplitudes_equal_the_library_period_amplitudes():
    """reproduce keeps no copies of the diagnostics: its all-intervals-at-once call gives period_amplitudes' numbers."""
    rng = np.random.default_rng(0)
    grid = Grid(7, 5, dx=0.5)
    assert not hasattr(R, "np_streamfunction") and not hasattr(R, "_centred")
    # on made-up integrals
    k = 5
    t = np.cumsum(rng.uniform(1, 2, size=k))
    integ = SimpleNamespace(rho=rng.normal(size=(k, *grid.shapes["rho"])), jx=rng.normal(size=(k, *grid.shapes["vx"])),
                            jz=rng.normal(size=(k, *grid.shapes["vz"])))
    run = SimpleNamespace(solution=SimpleNamespace(t=t, integrals=integ), grid=grid, config=SimpleNamespace(save_periods=tuple(range(k))))
    t1, a1 = R.interval_amplitudes(run)
    t2, a2 = diagnostics.period_amplitudes(run)
    np.testing.assert_allclose(t1, t2)
    np.testing.assert_allclose(a1, a2, rtol=1e-13)


def test_harmonic_numbers_find_omega_and_its_harmonics():
    ppp, periods = 32, 8
    t = np.arange(1, ppp * periods + 1) / ppp * 2 * np.pi
    sig = 0.3 + np.sin(t) + 0.1 * np.cos(2 * t) + 0.01 * np.sin(3 * t + 0.4)
    h = R.harmonic_numbers(sig, ppp, periods)
    np.testing.assert_allclose(h["relative"][:3], [1.0, 0.1, 0.01], rtol=1e-10)
    assert h["all_harmonics_power"] == pytest.approx(1.0, abs=1e-12)


def test_save_periods_holds_the_average_window_and_the_end():
    sp = R.save_periods(300, 40, 4, tail=0, average=4)
    assert sp[0] == 0 and sp[-1] == 300 and 296 in sp and all(p in sp for p in range(41))
    assert diagnostics.window_indices(sp, 4) == (sp.index(296), sp.index(300))


def test_mach_number_of_the_paper_cases():
    from jgran import LongTailLaw, Params

    assert R.mach_number(Params(gamma=2.0, law=LongTailLaw(5.1, 0.5)), 0.35) > 5
    assert R.mach_number(Params(gamma=2.0, law=LongTailLaw(0.5, 0.5)), 0.35) < 1
    assert R.mach_number(Params(gamma=2.25), 0.35) < 1


# ----------------------------------------------------------------------------- the fast run, end to end


_RESULTS: dict = {}  # the fast run's simulated cases, kept for the tests that rerun only the analysis


@pytest.fixture(scope="module")
def fast_run(tmp_path_factory):
    import jgran.apps.reproduce as app
    from jgran.cli import main

    out = tmp_path_factory.mktemp("reproduce")
    real = app.run_all

    def keep(*a, **k):
        _RESULTS["results"] = real(*a, **k)
        return _RESULTS["results"]

    with pytest.MonkeyPatch.context() as mp:
        mp.setattr(app, "run_all", keep)
        rc = main(["reproduce", "--out", str(out), "--fast", "--quiet"])
    assert rc == 0
    return out


def test_numbers_json_says_it_is_complete_and_how_each_case_ran(fast_run):
    num = json.loads((fast_run / "numbers.json").read_text())
    assert num["complete"] is True and num["status"] == "complete"
    assert num["scheme"] == "centred" and num["precision"] == "float64"
    assert [c["label"] for c in num["runs"]["sweep"]] == [f"cutoff Gamma={g:g}" for g in R.FAST.gammas]


def test_a_late_failure_keeps_the_numbers_computed_and_says_so(fast_run, tmp_path, monkeypatch):
    """Issue 24 item 1 (the class of failure): the analysis failing after every simulation left nothing
    on disk behind a 50-line traceback. Now numbers.json holds how each case ran and the numbers of each
    figure done so far, and the error is one line naming both."""
    import jgran.apps.reproduce as app
    import jgran.apps.reproduce.numbers as numbers
    from cli_helpers import run_cli

    results = _RESULTS["results"]
    monkeypatch.setattr(app, "run_all", lambda settings, log=print, done=None: (done(results), results)[1])

    def broken(*a, **k):
        raise ValueError("the long-tail numbers failed (stand-in)")

    monkeypatch.setattr(numbers, "_longtail", broken)
    code, _, err = run_cli(["reproduce", "--out", str(tmp_path), "--fast", "--quiet"])
    assert code == 2 and err.count("\n") == 1, err
    assert "the numbers failed (ValueError: the long-tail numbers failed (stand-in))" in err, err
    assert "numbers.json holds how its" in err and "the numbers of Fig. 1, the uniform bed" in err, err
    num = json.loads((tmp_path / "numbers.json").read_text())
    assert num["complete"] is False and num["status"].startswith("failed in the numbers")
    assert num["fig1b"]["max_diff"] < 0.02 and "aspect" in num and "longtail" not in num
    assert set(num["runs"]) >= {"sweep", "longtail_w1"}


def test_report_and_figures_name_the_scheme(fast_run, monkeypatch):
    """Item 13: with --scheme robust neither report.md nor the figures said which scheme ran."""
    import dataclasses

    import jgran.plots.plot as plot
    from jgran.apps.reproduce.figures import _fig01, footer

    text = (fast_run / "report.md").read_text()
    assert "the paper's centred scheme" in text.split("## Claims")[0]
    settings = dataclasses.replace(R.FAST, scheme="upwind")
    assert "upwind scheme (robust)" in footer(settings) and "float64" in footer(settings)
    from jgran.apps.reproduce.report import _header

    lines = []
    _header(lines, None, {}, [], settings, 1.0)
    assert "`jgran reproduce --fast --scheme upwind`" in lines[1] and "the upwind (robust) scheme" in lines[1]
    seen = []
    monkeypatch.setattr(plot, "save_png", lambda fig, path, *a, **k: seen.append([t.get_text() for t in fig.texts]))
    num = json.loads((fast_run / "numbers.json").read_text())
    num["fig1b"]["_ode"] = ([0.0, 32.0], [0.5, 0.0])
    num["fig1b"]["_pde"], num["fig1b"]["_z"] = np.zeros((16, 16)), np.arange(16.0)
    num["fig1a"]["rho"], num["fig1a"]["v0"] = np.linspace(0, 0.6, 7), np.zeros(7)
    import matplotlib.pyplot as plt

    _fig01(plt, {}, num, settings, "unused", None)
    assert seen and footer(settings) in seen[0]


def test_fast_run_writes_every_figure_small(fast_run):
    for name in FIGURES:
        p = fast_run / name
        assert p.is_file(), name
        assert 5_000 < p.stat().st_size < 200_000, (name, p.stat().st_size)


def test_fast_report_has_a_verdict_for_every_claim_and_a_section_per_figure(fast_run):
    text = (fast_run / "report.md").read_text()
    for heading in ("## Claims", "## Fig. 1", "## Fig. 2", "## Fig. 3", "## Fig. 4", "## Fig. 5", "## Figs. 6–9",
                    "## Printed inconsistencies"):
        assert heading in text, heading
    claims_part = text.split("## Claims", 1)[1].split("Tally:", 1)[0]
    rows = [line for line in claims_part.splitlines() if re.match(r"\| \d+ \|", line)]
    numbers = json.loads((fast_run / "numbers.json").read_text())
    assert len(rows) == len(numbers["claims"]) >= 20
    assert {c["verdict"] for c in numbers["claims"]} <= VERDICTS
    items = {c["item"] for c in numbers["claims"]}
    for item in ("Fig. 1b, eq. 7", "Fig. 2", "§II.B(a) onset", "Fig. 3a rolls", "Fig. 4a", "Fig. 5a", "Fig. 5b", "Fig. 6a",
                 "Fig. 7a", "Fig. 8a", "Fig. 9b"):
        assert item in items, item
    for name in FIGURES:
        assert f"]({name})" in text, name
    for k in range(1, 8):  # the paper's printed inconsistencies (docs/paper-notes.md), each with how it is handled
        assert re.search(rf"^\| {k} \|", text, re.M), k


def test_fast_run_numbers_that_hold_at_any_resolution(fast_run):
    num = json.loads((fast_run / "numbers.json").read_text())
    assert num["fig1b"]["max_diff"] < 0.02  # the PDE at rest relaxes onto eq. 7
    assert max(num["uniform_bed"].values()) == 0.0  # rho = rho_c, v = 0 is exactly stationary
    assert num["fig2"]["vz"]["all_harmonics_power"] > 0.99  # locked to the forcing
    assert num["fig3"]["rk3_n"]["mass_drift"] < 1e-12
    # alpha = 5.1 blows up; that is recorded, not fatal
    f = num["longtail"]["5.1_1"]
    assert f["ok"] is False and f["blowup"]["t_bad"] > 0 and f["mach"] > 1


def test_reproduce_refuses_a_file_as_out(tmp_path, capsys):
    from jgran.cli import main

    f = tmp_path / "x.txt"
    f.write_text("")
    assert main(["reproduce", "--out", str(f)]) == 2
    assert "not a folder" in capsys.readouterr().err


def test_committed_figures_are_small_and_linked():
    folder = ROOT / "docs" / "figures" / "reproduce"
    if not folder.is_dir():
        pytest.skip("no committed full-run figures in this checkout")
    pngs = sorted(folder.glob("*.png"))
    assert {p.name for p in pngs} >= set(FIGURES)
    assert all(p.stat().st_size < 200_000 for p in pngs)
    doc = (ROOT / "REPRODUCTION.md").read_text()
    for name in FIGURES:
        assert f"docs/figures/reproduce/{name}" in doc, name
