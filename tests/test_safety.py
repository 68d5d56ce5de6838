"""`jgran sweep`, `stability` and `fit` as safe as `jgran run`: bad input is one line before any
computing (the computing functions are tripwires here), and a finished computation keeps its
data when an analysis or picture fails (the cases of the issue "Every subcommand as safe as
`jgran run`")."""

import os
import stat

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

import jgran.cli.stability as cli_stability
import jgran.theory.stability as stability_mod
import jgran.apps.sweep as sweep_mod
import jgran.apps.sweep.run as sweep_run
import jgran.plots.stability as stability_figures  # where sweep() calls its compiled segment
from cli_helpers import run_cli

FAST = settings(max_examples=25, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])


def one_line_error(code, err, *words):
    lines = err.strip().splitlines()
    assert code not in (0, None), (code, err)
    assert len(lines) == 1 and lines[0].startswith("jgran"), err
    assert "Traceback" not in err and "a bug in jgran" not in err, err
    for w in words:
        assert w in lines[0], (w, err)


@pytest.fixture
def tripwires(monkeypatch):
    def tripwire(*a, **k):
        raise AssertionError("computed before the input was checked")

    monkeypatch.setattr(sweep_run, "_run_segment", tripwire)  # the compiled solve of every sweep and continuation
    monkeypatch.setattr(stability_figures, "plot_fig10", tripwire)
    monkeypatch.setattr(stability_mod, "critical_gamma", tripwire)


# --- sweep: refused before computing -----------------------------------------------------------
SWEEP_BAD = [
    (["--continuation", "--vary", "tau=1,2"], "--gamma alone"),
    (["--continuation", "--continuation-periods", "1"], "shorter than the averaging window"),
    (["--vary", "tau=1,2", "--vary", "mu=1,2"], "--vary given 2 times"),
    (["--gamma", "1,,2"], "empty entry"),
    (["--gamma", "1:inf:3"], "finite"),
    (["--gamma", "1:2:1000000000"], "more than the 100000"),
    (["--mean-density", "0.6"], "locked"),
    (["--te", "1e300"], "too large to compute with"),
    (["--gamma", "1e300"], "too large to compute with"),
    (["--dx", "1e-200"], "too small to compute with"),
    (["--periods", "1000000000000"], "more than the 1e+09"),
    (["--law", "longtail", "--beta", "-4"], "beta >= 0"),
    (["--out", "/proc/nowhere/s.nc"], "cannot write"),
    (["--out", "."], "is a folder"),
    (["--out", ""], "give a file name"),
    (["--json", "/proc/x.json"], "--json"),
    (["--plot", "/proc/x.png"], "--plot"),
    (["--out", "a.nc", "--plot", "a.nc"], "the same file"),
]


@pytest.mark.parametrize("flags,words", SWEEP_BAD, ids=[" ".join(f) for f, _ in SWEEP_BAD])
def test_sweep_refuses_before_computing(flags, words, tripwires, tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    code, _, err = run_cli(["sweep", "--nx", "8", "--nz", "8", "--periods", "4", "--average-periods", "2", *flags])
    one_line_error(code, err, words)
    assert os.listdir(tmp_path) == []  # nothing half-written


@FAST
@given(flag=st.sampled_from(["--gamma", "--te", "--tau", "--omega", "--mu", "--dx", "--mean-density", "--alpha", "--beta"]),
       value=st.one_of(st.floats(allow_nan=True, allow_infinity=True), st.sampled_from(["-1", "0", "1e300", "nan", "x", ""])))
def test_sweep_bad_numbers_are_one_line(flag, value, tmp_path_factory):
    """Whatever number: one line and no computing, or a valid sweep that would have run (not run here)."""
    d = tmp_path_factory.mktemp("fuzz")
    old = sweep_run._run_segment

    def tripwire(*a, **k):
        raise ValueError("tripwire: the input passed every check")

    sweep_run._run_segment = tripwire
    try:
        code, _, err = run_cli(["sweep", "--no-progress", "--nx", "8", "--nz", "8", "--periods", "4", "--average-periods", "2",
                                "--out", str(d / "s.nc"), flag, str(value)])
    finally:
        sweep_run._run_segment = old
    one_line_error(code, err)


# --- sweep: data first, analyses and pictures after ----------------------------------------------
@pytest.mark.parametrize("flags", [
    ["--gamma", "0.25:3.5:4", "--periods", "2", "--average-periods", "1"],  # once: IndexError in onset_analysis
    ["--gamma", "0,1,2", "--periods", "2", "--average-periods", "1"],  # once: the PNG lost (geometric sequence)
    ["--gamma", "0.01:0.05:4", "--periods", "2", "--average-periods", "1"],  # once: "Singular matrix"
], ids=["too-short-for-onset", "gamma-zero", "tiny-gammas"])
def test_sweep_keeps_its_results(flags, tmp_path):
    out = tmp_path / "deep" / "s.nc"  # a missing folder is made
    code, stdout, err = run_cli(["sweep", "--nx", "8", "--nz", "8", "--no-progress", "--out", str(out), *flags])
    assert code == 0, err
    for suffix in (".nc", ".json", ".png"):
        path = out.with_suffix(suffix)
        assert path.exists() and path.stat().st_size > 100, path
    import xarray as xr

    spec = flags[1]
    expected = len(spec.split(",")) if "," in spec else int(spec.split(":")[-1])
    with xr.open_dataset(out) as ds:
        assert ds.sizes["gamma"] == expected
        assert np.isfinite(ds["amplitude"].values).all()


def test_onset_analysis_of_a_flat_sweep_says_so():
    r = sweep_mod.onset_analysis(np.array([1.0, 2.0, 3.0, 4.0]), np.full(4, 1e-13), floor=1e-13)
    assert r["verdict"] == "unclear" and "0 of 4 members rise above the numerical floor" in r["summary"]
    r = sweep_mod.onset_analysis(np.array([0.01, 0.02, 0.03, 0.04]), np.array([1e-8, 4e-8, 9e-8, 1.6e-7]))
    assert r["verdict"] == "smooth" and abs(r["exponent"] - 2.0) < 1e-6  # A = 1e-4 Gamma^2 exactly


def test_files_follow_the_umask(tmp_path):
    from jgran.files.io import write_json

    old = os.umask(0o022)
    try:
        write_json(tmp_path / "a.json", {"x": 1})
    finally:
        os.umask(old)
    assert stat.S_IMODE((tmp_path / "a.json").stat().st_mode) == 0o644


# --- stability: refused before computing ---------------------------------------------------------
STAB_BAD = ["--omega -1", "--tau 0", "--omega 0", "--L 0", "--dgamma 0", "--gamma-max 1", "--dgamma -0.01",
            "--gamma 1e300", "--floquet-gamma 1e300", "--te nan", "--mu -1", "--te -2", "--tau -1", "--rho0 -1",
            "--q-max -1", "--m 0", "--no-such-flag 1"]


@pytest.mark.parametrize("flags", STAB_BAD)
def test_stability_refuses_before_computing(flags, tripwires, tmp_path):
    code, _, err = run_cli(["stability", "--out", str(tmp_path / "st"), *flags.split()])
    one_line_error(code, err)
    assert not (tmp_path / "st").exists()


def test_stability_checks_accept_the_defaults():
    from jgran.cli import build_parser

    args = build_parser().parse_args(["stability"])
    cli_stability.check_args(args)  # no error


# --- fit: refused before computing ---------------------------------------------------------------
@pytest.fixture(scope="module")
def two_laws(tmp_path_factory):
    d = tmp_path_factory.mktemp("fitdata")
    small = ["--nx", "6", "--nz", "6", "--periods", "2", "--average-periods", "1", "--no-plot"]
    for name, law in (("c.nc", ["--law", "cutoff"]), ("l.nc", ["--law", "longtail"])):
        code, _, err = run_cli(["run", *small, *law, "--out", str(d / name)])
        assert code == 0, err
    return d


@pytest.mark.parametrize("extra,words", [
    (["--add-noise", "-1"], "--add-noise"),
    (["--out", "/proc/x.json"], "cannot write"),
    (["--params", "beta", "--data", "{c}"], "given twice"),
    (["--params", "beta", "--data", "{l}"], "different laws"),
], ids=["noise", "out", "twice", "laws"])
def test_fit_refuses_before_computing(extra, words, two_laws, monkeypatch):
    import jgran.apps.fit as fit_mod

    def tripwire(*a, **k):
        raise AssertionError("fitted before the input was checked")

    monkeypatch.setattr(fit_mod, "fit", tripwire)
    extra = [e.format(c=two_laws / "c.nc", l=two_laws / "l.nc") for e in extra]
    base = ["fit", "--data", str(two_laws / "c.nc")] + ([] if "--params" in extra else ["--params", "beta"])
    code, _, err = run_cli(base + extra)
    one_line_error(code, err, words)


def test_fit_takes_every_data_flag(two_laws, monkeypatch):
    import jgran.apps.fit as fit_mod

    seen = {}

    def tripwire(conditions, *a, **k):
        seen["n"] = len(conditions)
        raise ValueError("stop here")

    monkeypatch.setattr(fit_mod, "fit", tripwire)
    run_cli(["fit", "--data", str(two_laws / "c.nc"), "--data", str(two_laws / "l.nc"), "--params", "gamma",
             "--per-file", "gamma"])
    assert seen["n"] == 2


def test_run_warns_beyond_the_packing_bound(tmp_path):
    out = tmp_path / "lt.nc"
    code, _, err = run_cli(["run", "--scheme", "robust", "--law", "longtail", "--alpha", "5.1", "--beta", "0.5",
                            "--gamma", "2", "--periods", "2", "--average-periods", "1", "--nx", "12", "--nz", "12",
                            "--out", str(out), "--no-plot"])
    assert code == 0, err
    assert err.count("\n") == 1 and "times the packing bound 0.501" in err, err
    import xarray as xr

    with xr.open_dataset(out) as ds:
        assert "packing bound" in ds.attrs["rho_bound_warning"]


def test_noise_free_fit_at_the_truth_converges(two_laws, tmp_path):
    """Once: 'iteration limit reached, converged: False' at loss 6e-33 (no step can lower a rounding-level loss)."""
    out = tmp_path / "fit.json"
    code, stdout, err = run_cli(["fit", "--data", str(two_laws / "c.nc"), "--params", "beta", "--adam-steps", "0",
                                 "--out", str(out), "--no-plot", "--quiet"])
    assert code == 0, err
    import json

    res = json.loads(out.read_text())
    assert res["converged"] is True and "to rounding" in res["message"], res["message"]
    assert "0 LM iterations" in stdout


def test_fit_refuses_nan_data(two_laws, tmp_path):
    """Once reported as a bad initial guess."""
    import xarray as xr

    with xr.open_dataset(two_laws / "c.nc") as ds:
        bad = ds.load()
    bad["rho_mean"].values[0, 0] = np.nan
    bad.to_netcdf(tmp_path / "nan.nc")
    code, _, err = run_cli(["fit", "--data", str(tmp_path / "nan.nc"), "--params", "beta", "--out", str(tmp_path / "f.json")])
    one_line_error(code, err, "non-finite values")


def test_float32_is_an_option_recorded_in_the_files(tmp_path):
    """In a subprocess: the precision is one switch for the whole process."""
    import subprocess
    import sys

    out = tmp_path / "f32.nc"
    p = subprocess.run([sys.executable, "-m", "jgran.cli", "run", "--precision", "float32", "--nx", "8", "--nz", "8",
                        "--periods", "2", "--average-periods", "1", "--out", str(out), "--no-plot"],
                       capture_output=True, text=True, timeout=600, env={**os.environ, "JGRAN_CPU_DEVICES": "1"})
    assert p.returncode == 0, p.stderr
    import xarray as xr

    with xr.open_dataset(out) as ds:
        assert ds.attrs["precision"] == "float32" and ds["rho"].dtype == np.float32
    code, _, err = run_cli(["run", "--precision", "float16"])
    one_line_error(code, err, "float16")


def test_dry_run_gives_a_time_estimate_for_long_runs():
    """A legal but long run says how long before it starts (the rate: jgran.integrate.checkpoint,
    from the benchmark records); 400^2 cells at dx = 0.08 take 3476 steps a period, out of
    cache at 16.8e6 / (1 + 65536 / 42600) cell-steps per second: 400*400*3476*200 / 6.61e6 s = 4.7 h."""
    code, out, err = run_cli(["run", "--nx", "400", "--nz", "400", "--dx", "0.08", "--save-every", "50", "--dry-run"])
    assert code == 0, err
    assert "3476 steps/period" in out and "roughly 4.7 h on a 2-core CPU" in out, out
    code, out, _ = run_cli(["run", "--dry-run"])  # a short run: its estimate, and that start-up adds to it
    assert code == 0 and "roughly" in out and "plus a few seconds to start and compile" in out, out
    for method in ("imex-ssp3", "imex-ars232", "imex-ark324"):  # every method gets its estimate (they had none at 128²)
        code, out, err = run_cli(["run", "--nx", "128", "--nz", "128", "--dx", "0.25", "--method", method, "--dry-run"])
        assert code == 0 and "roughly" in out and method in out, (out, err)
