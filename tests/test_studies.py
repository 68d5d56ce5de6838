"""jgran.apps.studies: Richardson extrapolation on sequences with known limits, roll centres to better
than a cell on a closed-form streamfunction, the bed height of a known profile, the lid study."""

import numpy as np
import pytest

from jgran import Grid
from jgran.apps.studies import bed_height, lid_study, main_rolls, richardson


def test_richardson_recovers_order_and_limit():
    hs = np.array([1.0, 0.5, 0.25])
    for p in (1.0, 2.0, 3.0):
        order, limit = richardson(0.0123 + 0.004 * hs**p)
        assert order == pytest.approx(p, rel=1e-10)
        assert limit == pytest.approx(0.0123, rel=1e-10)
    assert richardson([1.0, 2.0]) == (None, None)  # too few grids
    assert richardson([1.0, 1.1, 1.05]) == (None, None)  # oscillating: not asymptotic


def test_main_rolls_refine_the_centre_below_a_cell():
    """psi = A sin(pi x / L) sin(pi z / H) shifted so that its peak sits between corners."""
    g = Grid(16, 12, dx=1.0)
    x, z = np.meshgrid(g.x_faces(), g.z_faces(), indexing="ij")
    x0, z0 = 5.3, 7.8  # peak of the ccw roll (psi > 0)
    psi = 0.01 * np.exp(-((x - x0) ** 2 + (z - z0) ** 2) / 8.0) - 0.004 * np.exp(-((x - 12.6) ** 2 + (z - 3.2) ** 2) / 8.0)
    rolls = main_rolls(psi, g)
    ccw, cw = rolls["ccw"], rolls["cw"]
    assert abs(ccw[0] - x0) < 0.05 and abs(ccw[1] - z0) < 0.05, ccw
    assert abs(cw[0] - 12.6) < 0.05 and abs(cw[1] - 3.2) < 0.05, cw
    assert ccw[2] > 0 > cw[2]


def test_bed_height_of_a_known_profile():
    """Uniform density in the lower half of the box, empty above: 99 % of the grains below 0.99 * Lz/2."""
    g = Grid(4, 20, dx=0.5)
    rho = np.zeros((4, 20))
    rho[:, :10] = 0.4
    assert bed_height(rho, g) == pytest.approx(0.99 * 5.0)


def test_lid_study_free_slip_lid_gives_stronger_flow():
    """One box, both lids in one vmapped sweep: the rows carry the fill of the fixed mass, and the
    free-slip lid (no stress at the top) gives a stronger mean flow than the no-slip one."""
    rows = lid_study([10], nx=8, mass=0.35 * 8 * 8, periods=6, average_periods=2)
    assert [r["lid"] for r in rows] == ["no-slip", "free-slip"]
    assert all(r["fill"] == pytest.approx(0.35 * 64 / 80) for r in rows)
    assert all(r["status"] == "finished" for r in rows)
    assert rows[1]["amplitude"] > rows[0]["amplitude"] > 0
    with pytest.raises(ValueError, match="choose no-slip and/or free-slip"):
        lid_study([10], nx=8, lids=("periodic",))


def test_grid_study_takes_one_method_per_grid():
    """Explicit on the coarse grid, IMEX on the fine one: each row records the method it ran with."""
    from jgran.apps.studies import grid_study

    with pytest.raises(ValueError, match="one per grid"):
        grid_study(cells=(8, 16), lx=8.0, lz=8.0, method=("rk3",))
    done = []
    st = grid_study(cells=(8, 16), lx=8.0, lz=8.0, periods=1, average_periods=1, method=(None, "imex-ssp3"),
                    on_row=done.append)
    assert [r["method"] for r in st.rows] == ["rk3", "imex-ssp3"]
    assert done == st.rows  # each row handed over as its grid finished
    assert st.case["method"] == ["default", "imex-ssp3"]
    assert all(np.isfinite(r["amplitude"]) and r["amplitude"] > 0 for r in st.rows)
    assert "| imex-ssp3 |" in st.to_markdown()
