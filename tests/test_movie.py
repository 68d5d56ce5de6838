"""Movies of a bouncing bed: `jgran.plots.movie`, `jgran run --movie` and `jgran movie` (a sweep member).

One 8 x 8 run and one two-member sweep of the same box and step; every movie shows
2 periods of 4 frames, so that one compiled integration serves them all.
"""

import shutil

import numpy as np
import pytest
import xarray as xr
from cli_helpers import run_cli
from PIL import Image

from jgran import Grid, Params, State
from jgran.cli import build_parser
from jgran.cli.movie import pick_member
from jgran import member_model
from jgran.plots.movie import check_movie, movie_frames, plate_position

BOX = ["--nx", "8", "--nz", "8", "--periods", "4", "--average-periods", "2"]
RUN = [*BOX, "--gamma", "2.0", "--probe", "none", "--no-plot"]
FPP = 4


def n_frames(path):
    with Image.open(path) as im:
        return im.n_frames


def one_line_error(code, err):
    assert code == 2, err
    assert len(err.strip().splitlines()) == 1 and "Traceback" not in err, err


@pytest.fixture(scope="module")
def run_movie(tmp_path_factory):
    d = tmp_path_factory.mktemp("run")
    code, out, err = run_cli(["run", *RUN, "--out", str(d / "r.nc"), "--movie", str(d / "m.gif"), "--frames-per-period", str(FPP)])
    assert code == 0, err
    return d, out


@pytest.fixture(scope="module")
def sweep_file(tmp_path_factory):
    d = tmp_path_factory.mktemp("sweep")
    path = d / "s.nc"
    code, _, err = run_cli(["sweep", "--gamma", "1,2", *BOX, "--segments", "1", "--no-plot", "--no-floor",
                            "--no-progress", "--out", str(path)])
    assert code == 0, err
    return path


def test_movie_flag_defaults():
    run = build_parser().parse_args(["run", "--movie", "m.gif"])
    assert (run.movie_periods, run.frames_per_period) == (2, 24)
    assert build_parser().parse_args(["run", "--movie-fps", "12"]).frames_per_period == 12
    movie = build_parser().parse_args(["movie", "s.nc", "--member", "0"])
    assert (movie.periods, movie.frames_per_period, movie.out) == (2, 24, "movie.gif")


def test_run_movie_has_periods_times_frames_per_period_frames(run_movie):
    d, out = run_movie
    assert n_frames(d / "m.gif") == 2 * FPP  # --movie-periods 2 (the default)
    assert f"m.gif: {2 * FPP} frames, periods 2..4" in out
    assert sorted(p.name for p in d.iterdir()) == ["m.gif", "r.nc"]  # no temporary file left


def test_reintegration_reproduces_the_run(run_movie):
    """The movie's first frame is the snapshot it starts from; its steps are the run's, so the state one and
    two periods later is the run's snapshot there, to rounding."""
    d, _ = run_movie
    with xr.open_dataset(d / "r.nc") as ds:
        period = 2 * np.pi / ds.attrs["omega"]
        spp = int(round(period / ds.attrs["dt"]))
        snap = {int(p): State(rho=ds["rho"].values[k], vx=ds["vx_face"].values[k], vz=ds["vz_face"].values[k])
                for k, p in enumerate(ds["period"].values)}
        t2 = float(ds["t"].values[list(ds["period"].values).index(2)])
        method = ds.attrs["method"]
    fr = movie_frames(snap[2], Params(gamma=2.0), Grid(8, 8), t2, 2, FPP, method=method, steps_per_period=spp)
    assert fr.n_frames == 2 * FPP and fr.start_period == 2
    np.testing.assert_allclose(np.diff(fr.t), period / FPP, rtol=1e-12)
    for f in ("rho", "vx", "vz"):
        np.testing.assert_array_equal(getattr(fr.state, f)[0], getattr(snap[2], f))
        np.testing.assert_allclose(getattr(fr.state, f)[FPP], getattr(snap[3], f), rtol=0, atol=1e-12)  # a frame on a step
        np.testing.assert_allclose(getattr(fr.end, f), getattr(snap[4], f), rtol=0, atol=1e-12)
    assert np.isfinite(fr.jx).all() and fr.jx.shape == (2 * FPP, 8, 8)


def test_resumed_run_makes_its_movie(tmp_path, monkeypatch):
    """A run killed after its first checkpoint, resumed with --movie: the movie comes from the pieces' snapshots."""
    from jgran.integrate import checkpoint as ckm

    monkeypatch.chdir(tmp_path)
    write = ckm.write_checkpoint

    def write_then_stop(path, c):
        write(path, c)
        raise KeyboardInterrupt  # as a kill after the first checkpoint

    monkeypatch.setattr(ckm, "write_checkpoint", write_then_stop)
    code, _, _ = run_cli(["run", *RUN, "--checkpoint-every", "2", "--out", "r.nc"])
    assert code == 130 and sorted(p.name for p in tmp_path.iterdir()) == ["r.ckpt.nc"]
    monkeypatch.setattr(ckm, "write_checkpoint", write)
    code, out, err = run_cli(["run", "--resume", "r.ckpt.nc", "--movie", "m.gif", "--frames-per-period", str(FPP)])
    assert code == 0, err
    assert n_frames(tmp_path / "m.gif") == 2 * FPP and "periods 2..4" in out
    assert sorted(p.name for p in tmp_path.iterdir()) == ["m.gif", "r.nc"]


def test_plate_position_follows_the_forcing():
    """d^2 z_p/dt^2 = -Gamma sin wt (g = 1): in the plate's frame gravity is -1 - z_p'' = -1 + Gamma sin wt."""
    p = Params(gamma=2.0, omega=3.0)
    t = np.linspace(0, 2, 2001)
    zp = plate_position(p, t)
    acc = np.gradient(np.gradient(zp, t), t)[5:-5]
    np.testing.assert_allclose(-1 - acc, np.asarray(p.forcing(t[5:-5])), atol=1e-4)
    assert plate_position(p, np.pi / 6) == pytest.approx(2.0 / 9.0)  # the top, A = Gamma / w^2, at wt = pi/2


def test_sweep_file_holds_the_final_states(sweep_file):
    with xr.open_dataset(sweep_file) as ds:
        assert ds["rho_final"].dims == ("gamma", "x", "z")
        assert ds["vx_final"].dims == ("gamma", "x_face", "z") and ds.sizes["x_face"] == 7
        assert ds["vz_final"].dims == ("gamma", "x", "z_face") and ds.sizes["z_face"] == 7
        mass = ds["rho_final"].sum(("x", "z")).values
        np.testing.assert_allclose(mass, 0.35 * 64, rtol=1e-13)
        assert pick_member(ds, at="gamma=1.9") == 1 and pick_member(ds, at="gamma=1.2") == 0
        assert pick_member(ds, at="gamma=2.000001") == 1  # as a summary prints it (%g): inside
        grid, params, state, method, spp, values = member_model(ds, 1)
        assert float(params.gamma) == 2.0 and values == {"gamma": 2.0} and spp == ds.attrs["steps_per_period"]
        assert grid.nx == 8 and method == "rk3"
        np.testing.assert_array_equal(np.asarray(state.rho), ds["rho_final"].values[1])


def test_movie_of_a_sweep_member(sweep_file, tmp_path):
    out = tmp_path / "sm.gif"
    code, stdout, err = run_cli(["movie", str(sweep_file), "--at", "gamma=1.9", "--frames-per-period", str(FPP),
                                 "--out", str(out)])
    assert code == 0, err
    assert n_frames(out) == 2 * FPP
    assert "member 1 (gamma = 2), periods 4..6" in stdout


def test_movie_of_a_failed_member_is_refused(sweep_file, tmp_path):
    with xr.open_dataset(sweep_file) as ds:
        bad = ds.load()
    bad["status"][0] = 1
    bad["failure_reason"] = ("gamma", np.array(["vacuum: density reached zero", ""], dtype=object))
    bad["failed_time"][0] = 3.5
    for f in ("rho_final", "vx_final", "vz_final"):
        bad[f][0] = np.nan
    path = tmp_path / "bad.nc"
    bad.to_netcdf(path)
    code, _, err = run_cli(["movie", str(path), "--member", "0", "--out", str(tmp_path / "x.gif")])
    one_line_error(code, err)
    assert "member 0 (gamma = 1) failed at t = 3.5 (vacuum: density reached zero)" in err
    assert sorted(p.name for p in tmp_path.iterdir()) == ["bad.nc"]


REFUSED_RUNS = [
    (["--movie", "m.avi"], "name it *.gif or *.mp4"),
    (["--movie", "m.gif", "--frames-per-period", "1"], "at least 2 frames a period"),
    (["--movie", "m.gif", "--movie-periods", "5"], "only 4 periods"),
    (["--movie", "m.gif", "--periods", "10", "--save-every", "3", "--average-periods", "4"], "--save-every"),
    (["--movie", "r.nc"], "name it *.gif"),
]


@pytest.mark.parametrize("flags,message", REFUSED_RUNS, ids=[m for _, m in REFUSED_RUNS])
def test_run_refuses_a_bad_movie_before_running(flags, message, tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    code, out, err = run_cli(["run", *RUN, *flags, "--out", "r.nc"])
    one_line_error(code, err)
    assert message in err
    assert list(tmp_path.iterdir()) == []


def test_save_every_refusal_says_what_to_change(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    _, _, err = run_cli(["run", *RUN, "--periods", "10", "--save-every", "3", "--average-periods", "4", "--out", "r.nc",
                         "--movie", "m.gif"])
    assert "starts the movie at period 8, which --save-every 3 does not save" in err
    assert "--movie-periods 1" in err  # period 9 is saved


def test_mp4_without_ffmpeg_is_refused(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    monkeypatch.setattr("jgran.plots.movie.shutil.which", lambda name: None)
    code, _, err = run_cli(["run", *RUN, "--movie", "m.mp4", "--out", "r.nc"])
    one_line_error(code, err)
    assert "needs ffmpeg on PATH" in err and "use .gif" in err and list(tmp_path.iterdir()) == []


@pytest.mark.skipif(shutil.which("ffmpeg") is None, reason="no ffmpeg on PATH")
def test_mp4_with_ffmpeg(tmp_path):
    from jgran import initial_state
    from jgran import write_movie

    g = Grid(8, 8)
    assert write_movie(tmp_path / "m.mp4", initial_state(g, 0.35), Params(gamma=2.0), g, 0.0, 2, FPP, steps_per_period=26) == 8
    if shutil.which("ffprobe"):
        import subprocess

        probe = subprocess.run(["ffprobe", "-v", "error", "-count_frames", "-select_streams", "v:0", "-show_entries",
                                "stream=nb_read_frames", "-of", "csv=p=0", str(tmp_path / "m.mp4")],
                               capture_output=True, text=True, check=True)
        assert int(probe.stdout.strip()) == 2 * FPP
    assert [p.name for p in tmp_path.iterdir()] == ["m.mp4"]


@pytest.mark.parametrize("flags,message", [
    (["--member", "2"], "the sweep has 2 members (0 .. 1)"),
    (["--member", "-1"], "the sweep has 2 members"),
    (["--member", "0", "--frames-per-period", "1"], "at least 2 frames a period"),
    (["--member", "0", "--out", "m.webm"], "name it *.gif or *.mp4"),
    (["--at", "tau=1"], "not swept in this file (swept: gamma)"),
    (["--at", "gamma"], "give NAME=VALUE pairs"),
    (["--at", "gamma=1,gamma=2"], "gamma is given twice"),
    (["--at", "gamma=1e300"], "--at gamma=1e300: outside the sweep, which has gamma from 1 to 2"),
    (["--at", "gamma=100"], "outside the sweep"),
    (["--at", "gamma=0"], "outside the sweep"),
], ids=["member-range", "member-negative", "frames-per-period", "suffix", "at-unswept", "at-syntax", "at-twice",
        "at-overflow", "at-above", "at-below"])
def test_movie_refusals(sweep_file, flags, message, tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    argv = ["movie", str(sweep_file), *flags]
    if "--out" not in flags:
        argv += ["--out", "m.gif"]
    code, _, err = run_cli(argv)
    one_line_error(code, err)
    assert message in err
    assert list(tmp_path.iterdir()) == []


def test_library_refusals(tmp_path):
    g, p = Grid(8, 8), Params()
    s = State(rho=np.full((8, 8), 0.35), vx=np.zeros((7, 8)), vz=np.zeros((8, 7)))
    with pytest.raises(ValueError, match="whole number of forcing periods"):
        movie_frames(s, p, g, 1.0)
    with pytest.raises(ValueError, match="frames_per_period = 1"):
        movie_frames(s, p, g, 0.0, frames_per_period=1)
    with pytest.raises(ValueError, match="scalar leaves"):
        movie_frames(s, Params(gamma=np.array([1.0, 2.0])), g, 0.0)
    with pytest.raises(ValueError, match=r"\*.gif or \*.mp4"):
        check_movie(tmp_path / "m.png")
    assert check_movie(tmp_path / "M.GIF") == ".gif"


# --- results before analysis: a movie that cannot be drawn keeps what was computed --------------------------


def _fail(*a, **k):
    raise RuntimeError("drawing failed on purpose")


def test_run_movie_that_cannot_be_drawn_keeps_the_run_and_the_frames(tmp_path, monkeypatch):
    import jgran.plots.movie as movie_mod

    monkeypatch.chdir(tmp_path)
    (tmp_path / "m.gif").write_text("an older movie")
    monkeypatch.setattr(movie_mod, "draw_movie", _fail)
    code, out, err = run_cli(["run", *RUN, "--out", "r.nc", "--movie", "m.gif", "--frames-per-period", str(FPP),
                              "--checkpoint-every", "2"])
    assert code == 0, err
    assert err.strip().splitlines() == ["jgran: warning: the movie m.gif could not be drawn (RuntimeError: drawing failed "
                                        "on purpose); its 8 integrated frames are in m.frames.nc; the data are in r.nc"]
    assert sorted(p.name for p in tmp_path.iterdir()) == ["m.frames.nc", "r.nc"]  # no older movie, no checkpoint
    with xr.open_dataset(tmp_path / "m.frames.nc") as fr, xr.open_dataset(tmp_path / "r.nc") as ds:
        assert fr["rho"].shape == (2 * FPP, 8, 8) and fr.attrs["start_period"] == 2
        np.testing.assert_allclose(fr["rho"].values[0], ds["rho"].values[2], rtol=0, atol=0)  # the snapshot it starts at


def test_movie_of_a_member_that_cannot_be_drawn_keeps_the_frames(sweep_file, tmp_path, monkeypatch):
    import jgran.plots.movie as movie_mod

    monkeypatch.chdir(tmp_path)
    monkeypatch.setattr(movie_mod, "draw_movie", _fail)
    code, _, err = run_cli(["movie", str(sweep_file), "--member", "1", "--frames-per-period", str(FPP), "--out", "sm.gif"])
    assert code == 1 and len(err.strip().splitlines()) == 1, err
    assert "the movie sm.gif could not be drawn (RuntimeError: drawing failed on purpose); its 8 integrated frames are in sm.frames.nc" in err
    assert sorted(p.name for p in tmp_path.iterdir()) == ["sm.frames.nc"]


def test_movie_of_a_folder_says_it_is_a_folder(tmp_path):
    code, _, err = run_cli(["movie", str(tmp_path), "--member", "0", "--out", str(tmp_path / "m.gif")])
    one_line_error(code, err)
    assert "is a folder; give a file written by jgran sweep" in err and "no such file" not in err
