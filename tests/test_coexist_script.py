"""The seeded-roll starts of docs/scripts/coexist.py (docs/continuation.md, "Coexisting states").

The section's finding rests on their mirror parity: m = 2 and 4 rolls are mirror-symmetric starts,
so the period map (which commutes with the mirror) keeps them on the symmetric subspace; m = 1 and
3 are antisymmetric flows, which break that symmetry from the start. No solver runs here.
"""

import importlib.util
import pathlib

import numpy as np
import pytest

import jgran  # noqa: F401  (float64)
from jgran import Grid
from jgran.analysis.floquet import PeriodMap

SCRIPT = pathlib.Path(__file__).resolve().parents[1] / "docs" / "scripts" / "coexist.py"


@pytest.fixture(scope="module")
def coexist():
    spec = importlib.util.spec_from_file_location("coexist_script", SCRIPT)
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


@pytest.mark.parametrize("m", [1, 2, 3, 4])
def test_seeded_rolls_have_the_mirror_parity_of_m(coexist, m):
    grid = Grid(16, 16, dx=2.0)
    pm = PeriodMap(grid, 16)
    st = coexist.seeded_rolls(grid, m, 0.5, 0.35)
    y = np.asarray(pm.flatten(st))
    sy = np.asarray(pm.mirror_vector(y))
    n = pm.n_rho
    assert np.allclose(y[:n], 0.35) and np.array_equal(sy[:n], y[:n])  # the uniform fill
    vel, svel = y[n:], sy[n:]
    assert np.max(np.abs(vel)) > 1e-2  # a flow of order amp * pi / L = 0.05, not zero
    # even m: the flow is its own mirror image; odd m: the mirror reverses it
    assert np.allclose(svel, vel if m % 2 == 0 else -vel, atol=1e-14)
    # and the other parity's part is not there at all
    assert np.max(np.abs(svel + vel if m % 2 == 0 else svel - vel)) > 1e-2
