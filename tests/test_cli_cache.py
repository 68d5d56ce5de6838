"""The CLI's version and its persistent compilation cache (issue 25): on by default, movable,
never breaking a run."""

import json
import os
import subprocess
import sys

import pytest

import jgran
from cli_helpers import run_cli
from jgran.cli import compilation_cache


def test_version_is_one_and_recorded(tmp_path):
    import importlib.metadata

    assert jgran.__version__ == importlib.metadata.version("jgran")
    code, out, err = run_cli(["--version"])
    assert code == 0 and out.strip() == f"jgran {jgran.__version__}"
    from jgran.files.io import write_json

    write_json(tmp_path / "a.json", {"x": 1})
    assert json.loads((tmp_path / "a.json").read_text()) == {"x": 1, "jgran_version": jgran.__version__}


@pytest.fixture
def no_cache_set():
    """This process's JAX with no compilation cache set (the test run's own, tests/conftest.py, put back after)."""
    import jax

    before = jax.config.jax_compilation_cache_dir
    jax.config.update("jax_compilation_cache_dir", None)
    yield
    jax.config.update("jax_compilation_cache_dir", before)


def test_an_unwritable_cache_folder_is_one_note_and_no_cache(tmp_path, monkeypatch, capsys, no_cache_set):
    blocker = tmp_path / "file"
    blocker.write_text("not a folder")
    monkeypatch.setenv("JGRAN_CACHE_DIR", str(blocker / "jax"))
    assert compilation_cache() is None
    assert "no compilation cache" in capsys.readouterr().err
    monkeypatch.setenv("JGRAN_CACHE_DIR", "off")
    assert compilation_cache() is None


def test_the_cache_is_written_where_asked_and_read_by_the_next_process(tmp_path):
    code = ("import jgran.cli as c, jax, jax.numpy as jnp, jax.monitoring as m; hits = []; "
            "m.register_event_listener(lambda e, **k: hits.append(e) if e.endswith('cache_hits') else None); "
            "p = c.compilation_cache(); jax.jit(lambda x: jnp.sin(x) * 2)(jnp.ones(3)).block_until_ready(); "
            "print(p, len(hits))")
    env = {**os.environ, "JGRAN_CACHE_DIR": str(tmp_path / "cache")}
    first = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True, timeout=120)
    assert first.returncode == 0, first.stderr
    assert first.stdout.split() == [str(tmp_path / "cache"), "0"]
    entries = sorted(os.listdir(tmp_path / "cache"))
    assert entries, "nothing cached"
    second = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True, timeout=120)
    assert second.returncode == 0, second.stderr
    assert int(second.stdout.split()[1]) >= 1  # the same program: read from the cache, not compiled anew


def _primitives(jaxpr):
    """Every primitive's name in a jaxpr, its sub-jaxprs (scan, while, cond, pjit) included."""
    for eqn in jaxpr.eqns:
        yield eqn.primitive.name
        for value in eqn.params.values():
            for sub in value if isinstance(value, (tuple, list)) else (value,):
                inner = getattr(sub, "jaxpr", sub)  # a ClosedJaxpr, or a Jaxpr
                if hasattr(inner, "eqns"):
                    yield from _primitives(inner)


def test_the_big_programs_hold_no_host_callback_so_the_disk_cache_keeps_them():
    """JAX does not write a program with a host callback to the persistent cache: diffrax's run-time
    checks of traced step and save times were such callbacks, so every invocation compiled `solve`
    (probe on, as `jgran run` does; adaptive steps too) and the fixed-bed ODE again (2-4 s)."""
    import jax
    import jax.numpy as jnp

    from jgran import Grid, Params, initial_state
    from jgran.integrate.solve import SolverConfig, solve
    from jgran.theory.fixed_bed import _descend

    grid, params = Grid(8, 8, dx=1.0), Params()
    state0 = initial_state(grid)
    for config in (SolverConfig(periods=2, steps_per_period=16, save_periods=(0, 1, 2), probe=(3, 3)),
                   SolverConfig(method="tsit5", periods=1, save_periods=(0, 1), probe=(3, 3))):
        names = set(_primitives(jax.make_jaxpr(lambda s, p: solve(s, p, grid, config))(state0, params).jaxpr))
        assert not {n for n in names if "callback" in n}, (config.method, sorted(names))
    z = jnp.linspace(8.0, 0.0, 9)
    jaxpr = jax.make_jaxpr(lambda s: _descend(s, params.law, params.tau, params.te, 8.0, z))(jnp.asarray(-3.0))
    assert not {n for n in _primitives(jaxpr.jaxpr) if "callback" in n}
