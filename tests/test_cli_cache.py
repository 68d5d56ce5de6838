"""The CLI's version and its persistent compilation cache (issue 25): on by default, movable,
never breaking a run."""

import json
import os
import subprocess
import sys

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


def test_an_unwritable_cache_folder_is_one_note_and_no_cache(tmp_path, monkeypatch, capsys):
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
