"""Particles (issue 31): exact coarse-graining of discs, the readers, the observation file that
`jgran fit` reads, the refusals of `jgran dem`, and (where LAMMPS is installed) a tiny DEM run."""

import math
import os

import numpy as np
import pytest

from jgran.particles import CellGrid, Frames, Plate, coarse_grain, overlap_areas, read_lammps_dump, read_table, rectangle_overlap
from jgran.particles.dem import INSTALL_HINT, DemConfig, find_engine, run_dem

PI = math.pi
DATA = os.path.join(os.path.dirname(__file__), "..", "docs", "data", "particles")

# four grains of radius 0.5 on 2 x 2 cells of size 2: A inside cell (0, 0), B on the face between (0, 0)
# and (1, 0), C on the corner of all four cells, D sticking out of the left wall in cell (0, 1)
GRAINS = [(1.0, 1.0), (2.0, 1.0), (2.0, 2.0), (-0.2, 3.0)]
V1 = [(1.0, 0.0), (0.0, 2.0), (-1.0, -1.0), (0.0, 0.0)]
V2 = [(1.0, 0.0), (0.0, 2.0), (1.0, 1.0), (0.0, 0.0)]


def dump_text(frames, columns="id type x y vx vy radius"):
    out = []
    for step, vel in frames:
        out += ["ITEM: TIMESTEP", str(step), "ITEM: NUMBER OF ATOMS", str(len(GRAINS)), "ITEM: BOX BOUNDS ff ff pp",
                "0 4", "0 4", "-0.5 0.5", f"ITEM: ATOMS {columns}"]
        for i in reversed(range(len(GRAINS))):  # not in id order: the reader sorts by id
            (x, z), (vx, vz) = GRAINS[i], vel[i]
            row = {"id": i + 1, "type": 1, "x": x, "y": z, "vx": vx, "vy": vz, "radius": 0.5}
            out.append(" ".join(str(row[c]) for c in columns.split()))
    return "\n".join(out) + "\n"


@pytest.fixture
def dump(tmp_path):
    p = tmp_path / "hand.dump"
    p.write_text(dump_text([(0, V1), (10, V2)]))
    return p


def test_hand_made_dump_exact_fields(dump):
    fr = read_lammps_dump(dump, dt=0.5)
    assert fr.n_frames == 2 and list(fr.t) == [0.0, 5.0]
    f = coarse_grain(fr, CellGrid(2, 2, 2.0, 2.0))
    A = 4.0
    phi = np.array([[PI / 4 + PI / 8 + PI / 16, PI / 16 + PI / 4], [PI / 8 + PI / 16, PI / 16]]) / A
    np.testing.assert_allclose(f.phi, phi, rtol=0, atol=1e-15)
    # frame means: C's velocity flips sign between the frames, so only A and B remain in the mean flux
    jx = np.array([[PI / 4 * 1.0, 0.0], [0.0, 0.0]]) / A
    jz = np.array([[PI / 8 * 2.0, 0.0], [PI / 8 * 2.0, 0.0]]) / A
    np.testing.assert_allclose(f.jx, jx, atol=1e-15)
    np.testing.assert_allclose(f.jz, jz, atol=1e-15)
    # cell (1, 1) holds only a quarter of C, with v = -+(1, 1): mean 0, T = |v|^2 / 2 = 1
    assert f.temperature[1, 1] == pytest.approx(1.0, abs=1e-14)
    # cell (0, 1): a quarter of C (T 1 about its mean 0) and all of D at rest: T = (PI/16 * 2) / (2 (PI/16 + PI/4))
    assert f.temperature[0, 1] == pytest.approx((PI / 16 * 2) / (2 * (PI / 16 + PI / 4)), abs=1e-14)
    assert f.grain_area == pytest.approx(4 * PI / 4, abs=1e-14)


def test_overlap_is_exact_against_the_circular_segment():
    r, a = 0.7, 0.3  # the part of a disc at x > a: r^2 acos(a/r) - a sqrt(r^2 - a^2)
    seg = r * r * math.acos(a / r) - a * math.sqrt(r * r - a * a)
    assert rectangle_overlap(a, np.inf, -np.inf, np.inf, 0.0, 0.0, r) == pytest.approx(seg, rel=1e-14)
    assert rectangle_overlap(-np.inf, np.inf, a, np.inf, 0.0, 0.0, r) == pytest.approx(seg, rel=1e-14)
    # a quarter of the segment's symmetric box: the disc in x > a, z > 0 is half the segment
    assert rectangle_overlap(a, 5.0, 0.0, 5.0, 0.0, 0.0, r) == pytest.approx(seg / 2, rel=1e-14)
    assert rectangle_overlap(2.0, 3.0, 0.0, 1.0, 0.0, 0.0, r) == 0.0


def test_mass_accounting_is_exact_also_for_grains_outside_the_cells():
    rng = np.random.default_rng(3)
    n = 400
    x, z = rng.uniform(-1, 11, n), rng.uniform(-1, 14, n)  # some beyond the walls, below the plate, above the top row
    r = rng.uniform(0.3, 1.6, n)  # grains bigger than a cell too
    g = CellGrid(7, 9, 10 / 7, 1.3)
    w, _, _ = overlap_areas(g, x, z, r)
    np.testing.assert_allclose(w.sum(axis=(1, 2)), PI * r * r, rtol=1e-13)
    fr = Frames.from_table(np.repeat([0.0, 1.0], n), np.tile(x, 2), np.tile(z, 2), np.zeros(2 * n), np.zeros(2 * n), np.tile(r, 2))
    f = coarse_grain(fr, g, Plate(0.3, 2.0), phases=4)
    assert f.phi.sum() * g.cell_area == pytest.approx(np.sum(PI * r * r), rel=1e-13)
    total = (f.phi_phase * f.frames_phase[:, None, None]).sum() * g.cell_area / f.n_frames
    assert total == pytest.approx(np.sum(PI * r * r), rel=1e-13)


def test_box_frame_and_phase_bins():
    """One grain resting on a moving plate: in the box frame it sits at z = r with zero velocity, and
    the frames fall in the phase bins of the model's sin(phase) = -cos(omega t)."""
    plate = Plate(amplitude=0.4, omega=2.0)
    t = np.linspace(0, math.pi, 8, endpoint=False)  # one period of omega = 2, eight phases
    fr = Frames.from_table(t, np.full(8, 1.0), 0.5 + plate.position(t), np.zeros(8), plate.velocity(t), np.full(8, 0.5))
    f = coarse_grain(fr, CellGrid(2, 2, 1.0, 1.0), plate, phases=8)
    assert list(f.frames_phase) == [1] * 8
    np.testing.assert_allclose(f.jz, 0.0, atol=1e-15)
    np.testing.assert_allclose(f.phi[:, 1], 0.0, atol=1e-15)  # never above z = 1 in the box frame
    assert plate.phase(0.0) == pytest.approx(1.5 * PI)  # the plate at its lowest: the model's sin = -1


def test_tables_read_as_the_dump(dump, tmp_path):
    fr = read_lammps_dump(dump, dt=0.5)
    cols = {"t": np.repeat(fr.t, 4), "x": fr.x, "z": fr.z, "vx": fr.vx, "vz": fr.vz, "radius": fr.r}
    np.savez(tmp_path / "t.npz", **cols)
    with open(tmp_path / "t.csv", "w") as f:
        f.write("t,x,z,vx,vz,radius\n")
        for row in zip(*cols.values()):
            f.write(",".join(repr(float(v)) for v in row) + "\n")
    g = CellGrid(2, 2, 2.0, 2.0)
    ref = coarse_grain(fr, g)
    for p in ("t.npz", "t.csv"):
        got = coarse_grain(read_table(tmp_path / p), g)
        np.testing.assert_allclose(got.phi, ref.phi, atol=1e-15)
        np.testing.assert_allclose(got.temperature, ref.temperature, atol=1e-14)


@pytest.mark.parametrize("text, message", [
    ("", "empty file"),
    ("hello\n", "not a LAMMPS text dump"),
    (dump_text([(0, V1)], "id type x vx vy radius"), "without column(s) y"),
    (dump_text([(0, V1)], "id type x y vx vy"), "no radius column"),
])
def test_bad_dumps_are_one_line(tmp_path, text, message):
    p = tmp_path / "bad.dump"
    p.write_text(text)
    with pytest.raises(ValueError, match=message.replace("(", r"\(").replace(")", r"\)")):
        read_lammps_dump(p, dt=1.0)


def test_a_cut_short_dump_keeps_its_whole_frames(tmp_path):
    text = dump_text([(0, V1), (10, V2)])
    p = tmp_path / "killed.dump"
    p.write_text(text[: len(text) - 30])  # the last frame lost its last line and a half
    with pytest.warns(UserWarning, match="incomplete"):
        fr = read_lammps_dump(p, dt=0.5)
    assert fr.n_frames == 1


def test_bad_tables_are_one_line(tmp_path):
    np.savez(tmp_path / "a.npz", t=[0.0], x=[1.0], z=[1.0], vx=[0.0])
    with pytest.raises(ValueError, match="missing column"):
        read_table(tmp_path / "a.npz")
    (tmp_path / "b.csv").write_text("t,x,z,vx,vz\n")
    with pytest.raises(ValueError, match="no rows"):
        read_table(tmp_path / "b.csv")
    with pytest.raises(ValueError, match="no such file"):
        read_table(tmp_path / "none.csv")


def test_observation_file_is_a_fit_condition(dump, tmp_path):
    """The file `jgran fit --data` reads: its Condition holds the data, the grid, Gamma, and the mass of the grains."""
    from jgran import open_run
    from jgran.apps.fit.data import condition_from_dataset
    from jgran.particles import observation_dataset, write_observation

    fr = read_lammps_dump(dump, dt=0.5)
    fields = coarse_grain(fr, CellGrid(3, 3, 2.0, 2.0), Plate(0.0, 1.0), phases=2)
    ds = observation_dataset(fields, gamma=2.5, omega_dem=2.0, density_scale=0.6, experiment={"wall_friction": 0.5})
    path = tmp_path / "obs.nc"
    write_observation(ds, path)
    back = open_run(path)
    try:
        c = condition_from_dataset(back, "obs", observables=("rho_mean", "flux", "profile"))
        assert back.attrs["dem_wall_friction"] == 0.5 and back.attrs["cell_diameters"] == 2.0
    finally:
        back.close()
    np.testing.assert_allclose(c.data["rho_mean"], 0.6 * fields.phi, rtol=1e-15)
    # speed unit: cell (2 d) x omega_dem (2) / omega_model (1) = 4
    np.testing.assert_allclose(c.data["flux"][0], 0.6 * fields.jx / 4.0, rtol=1e-15)
    assert float(c.params.gamma) == 2.5 and c.grid.nx == 3 and c.grid.nz == 3
    # the model starts with the grains' mass: sum(rho) = density_scale * grain area / cell area
    assert float(np.sum(c.state0.rho)) == pytest.approx(0.6 * PI / 4.0, rel=1e-12)


def test_observation_file_refuses_non_square_cells(dump):
    from jgran.particles import observation_dataset

    fields = coarse_grain(read_lammps_dump(dump, dt=0.5), CellGrid(3, 3, 2.0, 1.0))
    with pytest.raises(ValueError, match="square cells"):
        observation_dataset(fields, gamma=1.0, omega_dem=1.0)


@pytest.mark.parametrize("kw, message", [
    ({"gamma": -1.0}, "Gamma must be >= 0"),
    ({"restitution": 0.0}, r"\(0, 1\]"),
    ({"restitution": 1.2}, r"\(0, 1\]"),
    ({"layers": 0.0}, "no grains"),
    ({"layers": 60.0}, "fill deeper than the box"),
    ({"wall_friction": -0.1}, "friction coefficient"),
    ({"polydispersity": 0.7}, "polydispersity"),
    ({"dt": 0.01}, "contact time"),
])
def test_bad_experiments_are_refused_before_running(kw, message, tmp_path):
    with pytest.raises(ValueError, match=message):
        run_dem(DemConfig(**kw), str(tmp_path / "run"), engine=("lmp", "/nonexistent/lmp"))
    assert not (tmp_path / "run").exists()  # nothing written


def test_no_lammps_is_one_line(tmp_path):
    with pytest.raises(ValueError, match=r"pip install 'jgran\[dem\]'"):
        run_dem(DemConfig(), str(tmp_path / "run"), engine=(None, None))
    assert "apt-get install lammps" in INSTALL_HINT


def test_cli_refuses_bad_input_in_one_line(capsys, tmp_path):
    from jgran.cli import main

    assert main(["dem", "--gamma", "-2", "--out", str(tmp_path / "r")]) != 0
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "Gamma must be >= 0" in err
    assert main(["dem", "--cell", "3", "--out", str(tmp_path / "r")]) != 0  # 40 d is not a whole number of 3 d cells
    assert "whole number" in capsys.readouterr().err


def test_lammps_input_names_the_engine_conventions():
    from jgran.particles.dem import setup_commands

    text = setup_commands(DemConfig(wall_friction=0.0, plate_friction=0.3), "out")
    assert "dimension       2" in text and "atom_style      sphere" in text
    assert "xplane 0.0 40 wiggle y" in text and "yplane 0.0 NULL wiggle y" in text
    sides = next(ln for ln in text.splitlines() if ln.startswith("fix             sides") and "wiggle" in ln)
    plate = next(ln for ln in text.splitlines() if ln.startswith("fix             plate") and "wiggle" in ln)
    assert sides.split()[9] == "0" and plate.split()[9] == "0.3"  # xmu of each wall
    # restitution e from the normal damping of a Hooke contact: e = exp(-gamma_n pi / (2 omega_d))
    cfg = DemConfig(restitution=0.7)
    gn = cfg.restitution_damping(0.5)
    wd = math.sqrt(cfg.kn / 0.5 - gn**2 / 4)
    assert math.exp(-gn * PI / (2 * wd)) == pytest.approx(0.7, rel=1e-12)


needs_lammps = pytest.mark.skipif(find_engine()[0] is None, reason="LAMMPS not installed (pip install 'jgran[dem]')")


@needs_lammps
def test_a_grain_rides_the_plate(tmp_path):
    """Gamma = 0.5: one grain never leaves the plate, so in the box frame it rests at z = r."""
    from jgran.particles.dem import load_frames

    cfg = DemConfig(gamma=0.5, width=10, height=12, grains=1, periods=1, spinup=1, settle=10, chunk_periods=1, polydispersity=0)
    run_dem(cfg, str(tmp_path / "run"), progress=False)
    fr, plate = load_frames(str(tmp_path / "run"))
    f = coarse_grain(fr, CellGrid(5, 6, 2.0, 2.0), plate, phases=4)
    z = np.array([fr.frame(k)[1][0] - plate.position(fr.t[k]) for k in range(fr.n_frames)])
    np.testing.assert_allclose(z, 0.5, atol=1e-3)
    assert np.abs(f.jz).max() < 1e-4


@needs_lammps
@pytest.mark.slow
def test_tiny_dem_end_to_end_with_resume(tmp_path):
    """jgran dem: run, kill (simulated: the last chunk removed), resume, coarse-grain to a file jgran fit reads."""
    from jgran import open_run
    from jgran.cli import main

    out = str(tmp_path / "run")
    flags = ["--width", "12", "--height", "16", "--layers", "4", "--periods", "3", "--spinup", "1", "--cell", "2"]
    assert main(["dem", *flags, "--out", out]) == 0
    ref = read_lammps_dump(os.path.join(out, "dump.0001.txt"), dt=1e-3)
    os.remove(os.path.join(out, "restart.0001"))  # chunk 1 (the recorded periods) "killed"
    os.remove(os.path.join(out, "dump.0001.txt"))
    assert main(["dem", "--resume", out, "--cell", "2"]) == 0
    again = read_lammps_dump(os.path.join(out, "dump.0001.txt"), dt=1e-3)
    # the resumed chunk starts from the restart: its first frame is the original's (to the dump's 6 digits);
    # later frames drift apart, as chaotic grains do (LAMMPS restarts are not bitwise)
    np.testing.assert_array_equal(again.t, ref.t)
    np.testing.assert_allclose(again.frame(0)[1], ref.frame(0)[1], rtol=1e-5)
    ds = open_run(os.path.join(out, "observation.nc"))
    assert ds.attrs["frames"] == 60 and os.path.exists(os.path.join(out, "observation.png"))
    assert float(ds["rho_mean"].sum()) * 4.0 == pytest.approx(ds.attrs["density_scale"] * ds.attrs["grain_area"], rel=1e-12)
    ds.close()


COMMITTED = sorted(f for f in (os.listdir(DATA) if os.path.isdir(DATA) else []) if f.endswith(".nc"))


@pytest.mark.skipif(not COMMITTED, reason="no committed DEM dataset")
def test_committed_dataset_holds_the_grains_mass_and_reads_as_fit_data():
    """Every committed file: the model's mass is the grains' (exact coarse-graining); one file as a fit Condition."""
    import xarray as xr

    from jgran import open_run
    from jgran.apps.fit.data import condition_from_dataset

    for name in COMMITTED:
        with xr.open_dataset(os.path.join(DATA, name)) as ds:
            a = ds.attrs
            mass = a["density_scale"] * a["grain_area"] / a["cell_diameters"] ** 2  # cells of dx = 1
            assert float(ds["rho_mean"].sum()) == pytest.approx(mass, rel=1e-12), name
            assert a["mean_density"] * a["nx"] * a["nz"] == pytest.approx(mass, rel=1e-12), name
            assert a["x_boundary"] == ("free-slip" if a["dem_wall_friction"] == 0 else "no-slip"), name
    ds = open_run(os.path.join(DATA, "w40_g2.25_cell4.nc"))
    try:
        c = condition_from_dataset(ds, "w40_g2.25_cell4", observables=("profile", "flux"))
    finally:
        ds.close()
    assert c.grid.nx == 10 and float(c.params.gamma) == 2.25 and c.data["flux"].shape == (2, 10, 10)


def _fake_lmp(tmp_path, body):
    exe = tmp_path / "lmp"
    exe.write_text("#!/bin/sh\n" + body)
    exe.chmod(0o755)
    return str(exe)


def test_system_lmp_path_reads_progress_and_reports_failure(tmp_path):
    """The `lmp` command path without LAMMPS: a stand-in that prints what the script's chunks print."""
    fake = _fake_lmp(tmp_path, 'grep -o "JGRAN_CHUNK [0-9]* [0-9]*" "$2"\n')
    cfg = DemConfig(width=10, height=12, layers=2, periods=3, spinup=2, chunk_periods=2)
    info = run_dem(cfg, str(tmp_path / "run"), progress=False, engine=("lmp", fake))
    assert info["chunks"] == 3 and info["engine"].startswith("lmp")
    script = (tmp_path / "run" / "in.lammps").read_text()
    assert script.count("write_restart") == 3 and script.count("dump            grains") == 2  # spin-up chunk not dumped
    bad = _fake_lmp(tmp_path, 'echo "ERROR: Unknown command: wiggle"; exit 1\n')
    with pytest.raises(RuntimeError, match="Unknown command"):
        run_dem(cfg, str(tmp_path / "run2"), progress=False, engine=("lmp", bad))


@pytest.mark.slow
def test_jgran_fit_reads_the_committed_dem_data(tmp_path):
    """`jgran fit --data` on a committed observation file: a few steps of beta, rho_c lower the loss."""
    import json

    from jgran.cli import main

    out = tmp_path / "fit.json"
    rc = main(["fit", "--data", os.path.join(DATA, "w40_g2.25_cell4.nc"), "--params", "beta,rho_c", "--observables", "profile",
               "--adam-steps", "4", "--lm-steps", "0", "--no-plot", "--quiet", "--out", str(out)])
    assert rc == 0
    res = json.loads(out.read_text())
    history = res["loss_history"]
    assert history[-1] < history[0]
