"""`jgran run` end to end on a small box, and every bad input ending in one clear error."""

import subprocess
import sys

import jax.numpy as jnp
import numpy as np
import pytest
import xarray as xr

from jgran import CutoffLaw, Grid, Params, State, initial_state
from jgran.cli import main
from jgran import simulate

SMALL = ["--nx", "8", "--nz", "8", "--periods", "6", "--average-periods", "2", "--probe", "3,3"]


@pytest.fixture(scope="module")
def small_run(tmp_path_factory):
    out = tmp_path_factory.mktemp("run") / "r.nc"
    assert main(["run", *SMALL, "--gamma", "2.0", "--out", str(out)]) == 0
    return out


def test_run_writes_netcdf_with_fields_means_and_attributes(small_run):
    ds = xr.open_dataset(small_run)
    for v in ("rho", "vx", "vz", "rho_mean", "jx_mean", "jz_mean", "psi", "vx_face", "vz_face", "probe_vz"):
        assert v in ds, v
    assert ds["rho"].dims == ("t", "x", "z") and ds.sizes["t"] == 7  # period ends 0..6
    assert ds.attrs["gamma"] == 2.0 and ds.attrs["law"] == "CutoffLaw" and ds.attrs["nx"] == 8
    assert ds.attrs["law_beta"] == pytest.approx(2 / 3)
    mass = ds["rho"].sum(("x", "z")).values
    np.testing.assert_allclose(mass, mass[0], rtol=1e-13)
    assert np.isfinite(ds["psi"]).all() and float(abs(ds["psi"]).max()) == pytest.approx(ds.attrs["amplitude"])
    assert small_run.with_suffix(".png").exists()


def test_config_file_and_flags_override(tmp_path):
    cfg = tmp_path / "c.toml"
    cfg.write_text('gamma = 1.5\nmethod = "euler"\nnx = 8\nnz = 8\nperiods = 3\naverage-periods = 1\nprobe = "none"\n')
    out = tmp_path / "c.nc"
    assert main(["run", "--config", str(cfg), "--gamma", "1.25", "--out", str(out), "--no-plot"]) == 0
    ds = xr.open_dataset(out)
    assert ds.attrs["gamma"] == 1.25 and ds.attrs["method"] == "euler" and ds.attrs["periods"] == 3


BAD = [
    (["--nx", "2"], "at least 3 cells"),
    (["--mean-density", "-0.1"], "must be positive"),
    (["--mean-density", "0.6"], "rho_c"),
    (["--dt", "5.0"], "unstable"),
    (["--mu", "-1"], "mu"),
    (["--tau", "0"], "tau"),
    (["--te", "-2"], "te"),
    (["--gamma", "nan"], "not a finite number"),
    (["--probe", "99,1"], "outside"),
]


@pytest.mark.parametrize("flags,message", BAD, ids=[m for _, m in BAD])
def test_bad_input_is_one_clear_error(flags, message, capsys, tmp_path):
    try:
        code = main(["run", *SMALL, *flags, "--out", str(tmp_path / "x.nc")])
    except SystemExit as e:  # argparse errors
        code = e.code
    err = capsys.readouterr().err
    assert code != 0
    assert message in err
    assert "Traceback" not in err


def test_unknown_config_key(tmp_path, capsys):
    cfg = tmp_path / "c.toml"
    cfg.write_text("gama = 2.0\n")
    with pytest.raises(SystemExit):
        main(["run", "--config", str(cfg)])
    assert "unknown key 'gama'" in capsys.readouterr().err


def test_library_errors_before_compile():
    g = Grid(8, 8)
    s0 = initial_state(g, 0.3)
    with pytest.raises(ValueError, match="at least 3"):
        Grid(2, 8)
    with pytest.raises(ValueError, match="positive everywhere"):
        simulate(State(rho=s0.rho.at[2, 2].set(0.0), vx=s0.vx, vz=s0.vz), Params(), g, periods=2, average_periods=1)
    with pytest.raises(ValueError, match="non-finite"):
        simulate(State(rho=s0.rho.at[2, 2].set(jnp.nan), vx=s0.vx, vz=s0.vz), Params(), g, periods=2, average_periods=1)
    with pytest.raises(ValueError, match="shape"):
        simulate(State(rho=s0.rho[:, :-1], vx=s0.vx, vz=s0.vz), Params(), g, periods=2, average_periods=1)
    with pytest.raises(ValueError, match="rho_c"):
        simulate(initial_state(g, 0.55), Params(law=CutoffLaw(0.501)), g, periods=2, average_periods=1)
    with pytest.raises(ValueError, match="stability limit"):
        simulate(s0, Params(), g, periods=2, average_periods=1, dt=1.0)
    with pytest.raises(ValueError, match="method"):
        simulate(s0, Params(), g, periods=2, average_periods=1, method="rk4")


def test_help_lists_defaults():
    out = subprocess.run([sys.executable, "-m", "jgran.cli", "run", "--help"], capture_output=True, text=True, check=True).stdout
    for flag in ("--gamma", "--omega", "--tau", "--mu", "--te", "--law", "--rho-c", "--beta", "--alpha", "--nx", "--nz", "--dx",
                 "--mean-density", "--noise", "--seed", "--periods", "--average-periods", "--method", "--dt", "--save-every",
                 "--out", "--plot", "--config"):
        assert flag in out, flag
    assert "default 2.25" in out


# --- results before analysis: a failure after the computation keeps the data and says where -----------------


def _fail(*a, **k):
    raise RuntimeError("drawing failed on purpose")


def test_a_failed_picture_keeps_the_data_and_removes_an_older_picture(tmp_path, monkeypatch):
    import jgran.plots.plot as plot_mod
    from cli_helpers import run_cli

    out = tmp_path / "r.nc"
    (tmp_path / "r.png").write_text("an older run's picture")
    monkeypatch.setattr(plot_mod, "plot_run", _fail)
    code, stdout, err = run_cli(["run", *SMALL, "--gamma", "2.0", "--out", str(out)])
    assert code == 0, err
    assert err.strip().splitlines() == [f"jgran: warning: the picture {tmp_path / 'r.png'} could not be drawn (RuntimeError: drawing failed "
                                        f"on purpose); the older picture of that name was removed; the data are in {out}"]
    assert sorted(p.name for p in tmp_path.iterdir()) == ["r.nc"]
    assert xr.open_dataset(out).sizes["t"] == 7 and '"amplitude"' in stdout  # the summary still comes


def test_a_failed_summary_keeps_the_data_and_says_so(tmp_path, monkeypatch):
    import jgran.analysis.diagnostics as diag
    from cli_helpers import run_cli

    out = tmp_path / "r.nc"
    monkeypatch.setattr(diag, "summary", _fail)
    code, _, err = run_cli(["run", *SMALL, "--gamma", "2.0", "--out", str(out), "--no-plot"])
    assert code == 1 and len(err.strip().splitlines()) == 1, err
    assert f"the run's summary failed after its data were written (RuntimeError: drawing failed on purpose); the data are in {out}" in err
    assert xr.open_dataset(out).sizes["t"] == 7


def test_a_fixed_bed_that_cannot_be_computed_leaves_the_picture_without_it(tmp_path, monkeypatch):
    """Issue 24 item 2: in float32 the fixed-bed profile (Tsit5 at rtol 1e-11) reaches its step limit on a
    32-high box; that reference curve failing made `jgran run` fail after writing the file (no picture, no summary)."""
    import jgran.theory.fixed_bed as fb
    from cli_helpers import run_cli

    def step_limit(*a, **k):
        raise RuntimeError("The maximum number of solver steps was reached. Try increasing `max_steps`.")

    monkeypatch.setattr(fb, "fixed_bed_profile", step_limit)
    out = tmp_path / "r.nc"
    code, stdout, err = run_cli(["run", *SMALL, "--gamma", "2.0", "--out", str(out)])
    assert code == 0, err
    assert err.strip().splitlines() == [f"jgran: warning: the fixed-bed curve (eq. 7) is left out of {tmp_path / 'r.png'}: it "
                                        "could not be computed in float64 (The maximum number of solver steps was reached. "
                                        "Try increasing `max_steps`.)"]
    assert (tmp_path / "r.png").exists() and '"amplitude"' in stdout


@pytest.mark.parametrize("flags", [["--movie-periods", "3"], ["--frames-per-period", "8"], ["--movie-fps", "8", "--movie-periods", "1"]])
def test_movie_flags_without_a_movie_are_refused(flags, tmp_path):
    from cli_helpers import run_cli

    code, _, err = run_cli(["run", *SMALL, *flags, "--out", str(tmp_path / "r.nc"), "--dry-run"])
    assert code == 2 and len(err.strip().splitlines()) == 1, err
    assert ("only shape a movie: give --movie FILE.gif with them" if len(flags) > 2 else
            "only shapes a movie: give --movie FILE.gif with it") in err
    assert list(tmp_path.iterdir()) == []


def test_float32_and_float64_start_from_the_same_noise():
    """Issue 24 item 6: the noise was drawn in the working dtype (jax.random.normal's float32 stream is
    another sequence), so the two precisions started 1.8e-3 apart in rho on the 32 x 32 default. Now it is
    drawn once in float64: float32 is its rounding, float64 is bitwise what it was (values from before the change)."""
    import jax

    from jgran.core.grid import Grid
    from jgran.core.state import initial_state

    r64 = np.asarray(initial_state(Grid(8, 8), 0.35, 1e-3, 0).rho)
    assert r64.dtype == np.float64
    assert (r64[0, 0], r64[3, 5], r64[7, 7]) == (0.34996523531576573, 0.350142756610316, 0.35029818267353885)
    assert float(np.sum(r64 * np.arange(64).reshape(8, 8))) == 705.5501937259978
    r = np.asarray(initial_state(Grid(8, 8), 0.2, 0.3, 7).rho)  # (one shape: each new one compiles the draw, ~3 s)
    with jax.enable_x64(False):
        r32 = np.asarray(initial_state(Grid(8, 8), 0.35, 1e-3, 0).rho)
        r32b = np.asarray(initial_state(Grid(8, 8), 0.2, 0.3, 7).rho)
    assert r32.dtype == np.float32
    np.testing.assert_allclose(r32, r64, rtol=4 * np.finfo(np.float32).eps, atol=0)
    np.testing.assert_allclose(r32b, r, rtol=4 * np.finfo(np.float32).eps, atol=0)
    with pytest.raises(ValueError, match="concrete integer"):
        jax.jit(lambda s: initial_state(Grid(8, 8), 0.35, 1e-3, s).rho)(0)


def test_a_failed_analysis_keeps_the_snapshots(tmp_path, monkeypatch):
    import jgran.files.io as io_mod
    from cli_helpers import run_cli

    out = tmp_path / "r.nc"
    monkeypatch.setattr(io_mod, "find_rolls", _fail)
    code, _, err = run_cli(["run", *SMALL, "--gamma", "2.0", "--out", str(out)])
    assert code == 1 and len(err.strip().splitlines()) == 1, err
    assert f"the analysis of the run failed (RuntimeError: drawing failed on purpose); its snapshots are in {out}" in err
    with xr.open_dataset(out) as ds:
        assert ds.sizes["t"] == 7 and ds.attrs["analysis"] == "failed: snapshots only" and ds.attrs["gamma"] == 2.0
        np.testing.assert_allclose(ds["rho"].sum(("x", "z")).values, 0.35 * 64, rtol=1e-13)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["r.nc"]


@pytest.mark.slow
def test_float32_run_of_a_tall_box_draws_its_picture(tmp_path):
    """Issue 24 item 2 as the user met it (a real float32 process, 8 x 32 cells): the fixed-bed curve cannot be
    computed in float32 (Tsit5 at rtol 1e-11), so the picture comes without it, with one warning; before, rc 1
    after the .nc, no picture, no summary."""
    import os

    (tmp_path / "a.png").write_text("an older picture")
    p = subprocess.run([sys.executable, "-m", "jgran.cli", "run", "--precision", "float32", "--nx", "8", "--nz", "32",
                        "--periods", "2", "--average-periods", "1", "--out", str(tmp_path / "a.nc")],
                       capture_output=True, text=True, timeout=600, env={**os.environ, "JGRAN_CPU_DEVICES": "1"})
    assert p.returncode == 0, p.stderr
    # (once jgran.theory.fixed_bed meets float32 tolerances, the curve is drawn and there is no warning)
    assert p.stderr.strip().splitlines() in ([], [f"jgran: warning: the fixed-bed curve (eq. 7) is left out of "
                                                  f"{tmp_path / 'a.png'}: it could not be computed in float32 (The maximum "
                                                  "number of solver steps was reached. Try increasing `max_steps`.)"]), p.stderr
    assert '"amplitude"' in p.stdout and f"wrote {tmp_path / 'a.png'}" in p.stdout
    assert (tmp_path / "a.png").read_bytes()[:4] == b"\x89PNG"


def test_smoothing_flag_reaches_the_law_of_run_sweep_and_continue(small_run, tmp_path, monkeypatch):
    """--smoothing S of run, sweep and continue (one flag of the model flags) builds CutoffLaw(smoothing=S);
    a run with it is recorded as such and differs from the sharp law's run; another law refuses it."""
    from cli_helpers import forbid_solver, run_cli

    from jgran.cli import build_parser
    from jgran.cli.common import make_model

    for cmd, extra in (("run", []), ("sweep", []), ("continue", ["--stop", "3"])):
        args = build_parser(cmd).parse_args([cmd, "--smoothing", "0.01", *extra])
        assert float(make_model(args)[1].law.smoothing) == 0.01, cmd
        assert make_model(build_parser(cmd).parse_args([cmd, *extra]))[1].law.smoothing is None, cmd
    out = tmp_path / "s.nc"
    assert main(["run", *SMALL, "--gamma", "2.0", "--smoothing", "0.2", "--out", str(out), "--no-plot"]) == 0
    smooth, sharp = xr.open_dataset(out), xr.open_dataset(small_run)
    assert smooth.attrs["law_smoothing"] == 0.2 and "law_smoothing" not in sharp.attrs  # off: not recorded
    # s = 0.2 changes V0(0.35) by half (softplus_s(0.151) = 0.226): the run must see it
    assert float(abs(smooth["rho"][-1] - sharp["rho"][-1]).max()) > 1e-4
    forbid_solver(monkeypatch, "--smoothing with another law")
    for cmd in ("run", "sweep", "continue"):
        extra = ["--start", "2", "--stop", "3"] if cmd == "continue" else []
        code, _, err = run_cli([cmd, "--law", "longtail", "--smoothing", "0.01", *extra, "--out", str(tmp_path / f"{cmd}.nc")])
        assert code != 0 and "--smoothing 0.01: a positive smoothing of the cutoff law" in err, (cmd, err)
        assert "Traceback" not in err and len(err.strip().splitlines()) == 1, err
