"""JGRAN_TIMINGS=1 (jgran/cli/timings.py) and the one-subcommand parser of the CLI."""

import builtins
import sys

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jgran.cli import SUBCOMMANDS, build_parser, main, timings


def test_timings_split_a_phase_into_compile_import_and_the_rest(monkeypatch, capsys):
    monkeypatch.setenv("JGRAN_TIMINGS", "1")
    before = builtins.__import__
    timings.start()
    try:
        with timings.phase("solve"):
            sys.modules.pop("json.tool", None)
            import json.tool  # noqa: F401  (a fresh import inside the phase)
            x = jnp.arange(7.0)
            np.asarray(jax.jit(lambda v: jnp.sin(v * 3.25) + 1.0)(x))  # a new function: traced and compiled here
            total = 0.0
            for k in range(200_000):  # plain Python: the phase's own time
                total += k
    finally:
        timings.finish()
    assert builtins.__import__ is before  # the wrapper is gone again
    line = [ln for ln in capsys.readouterr().err.splitlines() if ln.startswith("jgran timings: ")]
    assert len(line) == 1
    t = json.loads(line[0][len("jgran timings: "):])
    assert t["compiles"] >= 1 and t["compile_s"] > 0 and t["import_s"] > 0 and t["solve_s"] > 0
    parts = sum(v for k, v in t.items() if k.endswith("_s") and k != "total_s")
    assert parts == pytest.approx(t["total_s"], abs=0.01)  # other_s is the rest: the parts add up


def test_timings_off_prints_nothing(monkeypatch, capsys):
    monkeypatch.delenv("JGRAN_TIMINGS", raising=False)
    timings.start()
    with timings.phase("solve"):
        pass
    timings.finish()
    assert "jgran timings" not in capsys.readouterr().err


def test_parser_of_one_subcommand_and_of_all():
    sub = next(a for a in build_parser(only="run")._actions if a.dest == "command")
    assert list(sub.choices) == ["run"]
    everyone = next(a for a in build_parser()._actions if a.dest == "command")
    commands = {name.rstrip("_") for name in SUBCOMMANDS}  # module continue_ is the command continue
    assert set(everyone.choices) <= commands and {"run", "sweep", "stability", "continue"} <= set(everyone.choices)


def test_a_misspelt_subcommand_still_lists_them_all(capsys):
    with pytest.raises(SystemExit):
        main(["runn"])
    err = capsys.readouterr().err
    assert "invalid choice: 'runn'" in err and "'sweep'" in err and "'stability'" in err
