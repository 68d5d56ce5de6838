"""Every notebook in notebooks/ runs top to bottom in its fast mode (JGRAN_FAST=1), so none can rot.

The notebooks run concurrently (one kernel process each), which on a multi-core machine takes
about as long as the slowest one.
"""

from __future__ import annotations

import os
import pathlib
from concurrent.futures import ThreadPoolExecutor

import pytest

nbformat = pytest.importorskip("nbformat")
nbclient = pytest.importorskip("nbclient")
pytest.importorskip("ipykernel")

NOTEBOOKS = sorted((pathlib.Path(__file__).resolve().parent.parent / "notebooks").glob("*.ipynb"))


def _execute(path: pathlib.Path, workdir: pathlib.Path):
    nb = nbformat.read(path, as_version=4)
    # "python3" is ipykernel's own spec: the kernel runs on this interpreter (the venv's)
    client = nbclient.NotebookClient(nb, timeout=600, kernel_name="python3", resources={"metadata": {"path": str(workdir)}})
    try:
        client.execute()
    except Exception as e:  # reported by the test of this notebook
        return nb, e
    return nb, None


@pytest.fixture(scope="module")
def executed(tmp_path_factory):
    """Each notebook executed in fast mode: {stem: (notebook with outputs, error or None)}."""
    old = {k: os.environ.get(k) for k in ("JGRAN_FAST", "MPLBACKEND")}
    os.environ["JGRAN_FAST"] = "1"  # the kernels inherit the environment
    os.environ["MPLBACKEND"] = "module://matplotlib_inline.backend_inline"
    try:
        with ThreadPoolExecutor(max_workers=len(NOTEBOOKS) or 1) as pool:
            futures = {p.stem: pool.submit(_execute, p, tmp_path_factory.mktemp(p.stem)) for p in NOTEBOOKS}
            return {k: f.result() for k, f in futures.items()}
    finally:
        for k, v in old.items():
            if v is None:
                os.environ.pop(k, None)
            else:
                os.environ[k] = v


def test_there_are_notebooks():
    assert len(NOTEBOOKS) >= 3


@pytest.mark.parametrize("path", NOTEBOOKS, ids=[p.stem for p in NOTEBOOKS])
def test_notebook_runs_in_fast_mode(path, executed):
    nb, error = executed[path.stem]
    if error is not None:
        raise error
    outputs = [o for c in nb.cells if c.cell_type == "code" for o in c.get("outputs", [])]
    assert "fast mode" in "".join(o.get("text", "") for o in outputs)
    assert not any(o.get("output_type") == "error" for o in outputs)


@pytest.mark.parametrize("path", NOTEBOOKS, ids=[p.stem for p in NOTEBOOKS])
def test_committed_notebook_is_small_and_cleared(path):
    assert os.path.getsize(path) < 200_000
    nb = nbformat.read(path, as_version=4)
    nbformat.validate(nb)
    assert nb.cells[0].cell_type == "markdown"
    assert all(not c.get("outputs") for c in nb.cells if c.cell_type == "code")
