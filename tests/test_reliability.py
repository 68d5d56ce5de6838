"""Reliability: checkpoint/restart with a real SIGKILL, determinism across processes, blow-up reports.

The subprocess runs start together (module fixture) so that their imports and
compiles overlap; each is a small 8 x 8 box.
"""

import dataclasses
import json
import os
import signal
import subprocess
import sys
import time

import numpy as np
import pytest
import xarray as xr

from jgran import Grid, Params, initial_state
from jgran.integrate import checkpoint as ckm
from cli_helpers import run_cli
from jgran.integrate.solve import BlowUpError, Integrals, SolverConfig, solve_jit, check_blowup, save_schedule

# 300 periods of 8 x 8: a second or two of integration in pieces of 10, after the compile
FLAGS = ["--nx", "8", "--nz", "8", "--periods", "300", "--average-periods", "2", "--save-every", "3",
         "--probe", "3,3", "--gamma", "2.5", "--seed", "7", "--no-plot"]


def _jgran(args, env=None):
    return subprocess.Popen([sys.executable, "-m", "jgran.cli", "run", *args], stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True, env=env)


@pytest.fixture(scope="module")
def runs(tmp_path_factory):
    """Two uninterrupted runs, and one killed with SIGKILL after its first checkpoint and then resumed.

    The second uninterrupted run and the resumed one load the programs the
    first two compiled from a persistent compilation cache (saves CPU time);
    the first uninterrupted run and the one in pieces compile their own,
    different programs, and must still agree bitwise.
    """
    d = tmp_path_factory.mktemp("reliability")
    env = dict(os.environ, JAX_COMPILATION_CACHE_DIR=str(d / "jaxcache"), JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS="0",
               JAX_PERSISTENT_CACHE_MIN_ENTRY_SIZE_BYTES="0")
    a = _jgran([*FLAGS, "--out", str(d / "a.nc")], env=env)
    b = _jgran([*FLAGS, "--out", str(d / "b.nc"), "--checkpoint-every", "10"], env=env)
    ck = d / "b.ckpt.nc"
    deadline = time.time() + 600
    while not ck.exists() and b.poll() is None and time.time() < deadline:
        time.sleep(0.01)
    time.sleep(0.05)  # a few more pieces: the kill lands anywhere in a piece or a checkpoint write
    killed = b.poll() is None
    b.send_signal(signal.SIGKILL)
    b.wait()
    info = {"killed": killed, "ck_exists": ck.exists(), "b_out_exists": (d / "b.nc").exists()}
    info["ck_period"] = ckm.read_checkpoint(ck).period if ck.exists() else None
    r = _jgran(["--resume", str(ck)], env=env)
    out = {"a": a.communicate(timeout=600)}
    a2 = _jgran([*FLAGS, "--out", str(d / "a2.nc")], env=env)
    out["a2"], out["resume"] = a2.communicate(timeout=600), r.communicate(timeout=600)
    out["a"] = (a.returncode, *out["a"])
    out["a2"] = (a2.returncode, *out["a2"])
    out["resume"] = (r.returncode, *out["resume"])
    return d, info, out


def _same(ds1, ds2, skip_attrs=("wall_time_s",)):
    assert set(ds1.variables) == set(ds2.variables)
    for k in ds1.variables:
        assert np.array_equal(ds1[k].values, ds2[k].values), k
    a1 = {k: v for k, v in ds1.attrs.items() if k not in skip_attrs}
    a2 = {k: v for k, v in ds2.attrs.items() if k not in skip_attrs}
    assert a1.keys() == a2.keys()
    for k in a1:
        assert np.array_equal(a1[k], a2[k]), k


def test_sigkill_then_resume_is_bitwise_an_uninterrupted_run(runs):
    d, info, out = runs
    for name, (code, stdout, stderr) in out.items():
        assert code == 0, (name, stderr)
    assert info["killed"], "the run finished before it could be killed: give it more periods"
    assert info["ck_exists"] and not info["b_out_exists"]
    assert 10 <= info["ck_period"] < 300 and info["ck_period"] % 10 == 0
    assert list(d.glob("*.part")) == [] or all(p.name.startswith("b.ckpt.nc.") for p in d.glob("*.part"))
    with xr.open_dataset(d / "a.nc") as a, xr.open_dataset(d / "b.nc") as b:
        _same(a, b)  # every snapshot, the probe series, the means, psi: bitwise
        assert b.sizes["t"] == len(save_schedule(300, 3, 2)) and b.sizes["probe_t"] == 300 * 32
    assert not (d / "b.ckpt.nc").exists()  # removed once the output holds the run
    assert "wrote" in out["resume"][1]


def test_two_processes_give_bitwise_identical_outputs(runs):
    d, _, out = runs
    assert out["a"][0] == 0 and out["a2"][0] == 0
    with xr.open_dataset(d / "a.nc") as a, xr.open_dataset(d / "a2.nc") as a2:
        _same(a, a2)
    summary = [json.loads(o[1].strip().splitlines()[-1]) for o in (out["a"], out["a2"])]
    assert summary[0] == summary[1]


# a small run, saved to {out}: in a subprocess compiled as users compile, and here
_SMALL_RUN = """
import numpy as np
from jgran import Grid, Params, initial_state
from jgran.integrate.solve import simulate
g = Grid(8, 8)
s = simulate(initial_state(g, 0.35, 1e-2, 3), Params(gamma=2.5), g, periods=4, average_periods=2).final_state
np.save({out!r}, np.concatenate([np.asarray(a).ravel() for a in (s.rho, s.vx, s.vz)]))
"""


def test_the_suites_machine_code_gives_a_users_numbers_to_rounding(tmp_path):
    """The suite compiles at LLVM's -O0 (tests/conftest.py), a user's run at XLA's default level: the same HLO
    programs, so the same numbers to rounding (not bitwise: multiply-adds may become FMAs)."""
    assert "xla_backend_optimization_level=0" in os.environ.get("XLA_FLAGS", "") or os.environ.get("JGRAN_TEST_XLA_OPT") == "default"
    flags = " ".join(f for f in os.environ.get("XLA_FLAGS", "").split() if "xla_backend_optimization_level" not in f)
    root = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
    env = dict(os.environ, XLA_FLAGS=flags, JGRAN_CACHE_DIR="off", PYTHONPATH=os.pathsep.join([root, os.environ.get("PYTHONPATH", "")]))
    subprocess.run([sys.executable, "-c", _SMALL_RUN.format(out=str(tmp_path / "user.npy"))], env=env, check=True, timeout=300,
                   capture_output=True)
    exec(_SMALL_RUN.format(out=str(tmp_path / "suite.npy")), {})
    suite, user = np.load(tmp_path / "suite.npy"), np.load(tmp_path / "user.npy")
    np.testing.assert_allclose(suite, user, rtol=0, atol=1e-14 * np.max(np.abs(user)))


# ------------------------------------------------------------------ checkpoint files (no solver)


def _synthetic_checkpoint(grid, config, period, flags=None, method_state=None, seed=0):
    """A checkpoint with the right shapes and finite numbers (not a solution: for file handling only)."""
    rng = np.random.default_rng(seed)
    sh = grid.shapes
    saved_periods = [p for p in config.save_periods if p <= period]
    k = len(saved_periods)

    def field(name, lead=()):
        return rng.uniform(0.1, 0.4, lead + sh[name])

    st = initial_state(grid, 0.3)
    flat = np.zeros(0) if method_state is None else method_state
    return ckm.Checkpoint(
        config=config, dt=0.25, t0=0.0, period=period,
        state=type(st)(rho=field("rho"), vx=field("vx"), vz=field("vz")),
        integrals=Integrals(rho=field("rho"), jx=field("vx"), jz=field("vz")),
        solver_state=flat,
        saved={"t": np.asarray(saved_periods, float) * 6.28, "period": np.asarray(saved_periods, np.int64),
               "rho": field("rho", (k,)), "vx": field("vx", (k,)), "vz": field("vz", (k,)),
               "int_rho": field("rho", (k,)), "int_jx": field("vx", (k,)), "int_jz": field("vz", (k,))},
        probe={} if config.probe is None else {n: rng.normal(size=period * config.probe_per_period) for n in ("t", "rho", "vx", "vz")},
        flags=flags or {}, elapsed=1.5,
    )


def test_checkpoint_round_trip_is_exact_and_leaves_no_temporary_files(tmp_path):
    g = Grid(5, 4)
    cfg = SolverConfig(method="euler", periods=9, steps_per_period=40, save_periods=(0, 3, 5, 6, 9), probe=(1, 2))
    ck = _synthetic_checkpoint(g, cfg, 6, flags={"gamma": 2.0, "out": "x.nc", "plot": None, "no_plot": True})
    path = tmp_path / "r.ckpt.nc"
    ckm.write_checkpoint(path, ck)
    assert os.listdir(tmp_path) == ["r.ckpt.nc"]
    back = ckm.read_checkpoint(path)
    assert back.config == cfg and back.period == 6 and back.flags == ck.flags and back.dt == 0.25
    for a, b in zip(ckm._arrays(ck).values(), ckm._arrays(back).values()):
        assert a[0] == b[0] and a[1].dtype == b[1].dtype and np.array_equal(a[1], b[1])
    ckm.validate_checkpoint(back, g, cfg)
    # the file is ordinary netCDF-4: any tool can look inside
    with xr.open_dataset(path) as ds:
        assert ds.attrs["format"] == ckm.FORMAT and ds["saved_period"].values.tolist() == [0, 3, 5, 6]


def test_failed_write_keeps_the_previous_checkpoint(tmp_path, monkeypatch):
    g = Grid(4, 4)
    cfg = SolverConfig(method="euler", periods=4, steps_per_period=10, save_periods=(0, 1, 2, 3, 4))
    path = tmp_path / "k.ckpt.nc"
    ckm.write_checkpoint(path, _synthetic_checkpoint(g, cfg, 2))
    before = path.read_bytes()

    def boom(*a, **k):
        raise OSError("disk full (simulated)")

    monkeypatch.setattr(os, "fsync", boom)
    with pytest.raises(OSError, match="disk full"):
        ckm.write_checkpoint(path, _synthetic_checkpoint(g, cfg, 4, seed=1))
    monkeypatch.undo()
    assert path.read_bytes() == before and os.listdir(tmp_path) == ["k.ckpt.nc"]
    assert ckm.read_checkpoint(path).period == 2


def test_rk3_integrator_state_survives_the_file(tmp_path):
    """The integrator's state (rk3: its first-same-as-last stage) flattened with ravel_pytree and back, exactly."""
    import math

    import jax
    from jax.flatten_util import ravel_pytree

    g = Grid(4, 3)
    s0 = initial_state(g, 0.3)
    p = Params()
    cfg = SolverConfig(method="rk3", periods=2, steps_per_period=26, save_periods=(0, 1, 2))
    shapes = jax.eval_shape(lambda s: ckm.initial_carry(s, p, g, cfg).solver_state, s0)
    size = sum(math.prod(x.shape) for x in jax.tree_util.tree_leaves(shapes))
    assert size == 2 * sum(math.prod(sh) for sh in g.shapes.values())  # d/dt of (state, integrals)
    flat = np.random.default_rng(3).normal(size=size)
    back = ckm.unflatten_solver_state(flat, s0, p, g, cfg, 0.0)
    assert np.array_equal(np.asarray(ravel_pytree(back)[0]), flat)
    ck = _synthetic_checkpoint(g, dataclasses.replace(cfg, probe=None), 1, method_state=flat)
    ckm.write_checkpoint(tmp_path / "s.ckpt.nc", ck)
    assert np.array_equal(ckm.read_checkpoint(tmp_path / "s.ckpt.nc").solver_state, flat)
    assert ckm.unflatten_solver_state(np.zeros(0), s0, p, g, SolverConfig(method="euler"), 0.0) is None
    with pytest.raises(ValueError, match="integrator's state"):
        ckm.unflatten_solver_state(flat[:-1], s0, p, g, cfg, 0.0)


def test_plan_run_is_what_simulate_plans():
    """The pieces rely on plan_run choosing the very config simulate does (checked without compiling)."""
    from jgran.integrate.solve import choose_steps_per_period, save_schedule

    g = Grid(8, 8)
    s0 = initial_state(g, 0.3)
    for kw in (dict(periods=10, method="rk3", save_every=3, average_periods=2, probe=(3, 3)),
               dict(periods=7, method="euler", dt=0.1, average_periods=7),
               dict(periods=5, method="tsit5", average_periods=1)):
        cfg, dt = ckm.plan_run(s0, Params(gamma=3.0), g, **kw)
        assert cfg.save_periods == save_schedule(kw["periods"], kw.get("save_every", 1), kw["average_periods"])
        if kw["method"] != "tsit5":
            spp, _ = choose_steps_per_period(kw["method"], Params(gamma=3.0), g, s0, kw.get("dt"))
            assert cfg.steps_per_period == spp and dt == pytest.approx(2 * np.pi / spp)
        else:
            assert cfg.steps_per_period == 0 and dt is None


# ------------------------------------------------------------------ blow-ups


_cli = run_cli  # the command line in this process, output captured


def test_blowup_names_time_and_cell_in_one_cli_line(tmp_path, monkeypatch):
    """A step far beyond the stability limit (forced past the planner): the report names time, period and cell."""
    import jgran.integrate.solve as solve_mod

    g = Grid(8, 8)
    s0 = initial_state(g, 0.35)
    cfg = SolverConfig(method="euler", periods=4, steps_per_period=3, save_periods=(0, 1, 2, 3, 4))
    sol = solve_jit(s0, Params(), g, cfg, 0.0)
    with pytest.raises(BlowUpError) as e:
        check_blowup(sol, g)
    msg = str(e.value)
    assert "t = " in msg and "(i, j) = (" in msg and "period" in msg and "\n" not in msg

    # the same through the command line: one line on stderr, exit 1, no output file
    fake = lambda method, params, grid, state0, dt=None: (np.array([3]), np.array([1.0]))  # noqa: E731
    monkeypatch.setattr(solve_mod, "member_steps", fake)  # the one planner's step rule (jgran.integrate.solve.plan)
    out = tmp_path / "u.nc"
    code, _, err = _cli(["run", "--nx", "8", "--nz", "8", "--periods", "4", "--average-periods", "1", "--method", "euler",
                         "--probe", "none", "--no-plot", "--out", str(out)])
    assert code == 1
    lines = err.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("jgran run: error: run blew up before t = "), err
    assert "(i, j) = (" in lines[0] and "Traceback" not in err
    assert not out.exists()


def test_blowup_in_pieces_keeps_the_last_good_checkpoint(tmp_path, monkeypatch):
    """With --checkpoint-every the blow-up message also says which checkpoint is kept."""
    import jgran.integrate.solve as solve_mod

    fake = lambda method, params, grid, state0, dt=None: (np.array([3]), np.array([1.0]))  # noqa: E731
    monkeypatch.setattr(solve_mod, "member_steps", fake)  # the one planner's step rule (jgran.integrate.solve.plan)
    out = tmp_path / "u.nc"
    code, _, err = _cli(["run", "--nx", "8", "--nz", "8", "--periods", "4", "--average-periods", "1", "--method", "euler",
                         "--probe", "none", "--no-plot", "--out", str(out), "--checkpoint-every", "2"])
    assert code == 1 and len(err.strip().splitlines()) == 1, err
    assert "blew up" in err and "(i, j)" in err
    if "is kept in" in err:  # the first period may already be bad
        assert ckm.read_checkpoint(ckm.checkpoint_path(out)).period >= 1
    assert not out.exists()
