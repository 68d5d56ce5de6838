"""Regime maps of two-parameter product sweeps: hand-made datasets (no run), and one CLI sweep.

The hand-made case (Gamma x omega, omega log-spaced):

    omega \\ Gamma   1        2     3     4
    2               no flow  2     4     failed (vacuum)
    1               no flow  2     4     failed (non-finite)
    0.5             no flow  2     2     2
"""

import json

import numpy as np
import pytest
import xarray as xr
from PIL import Image

from jgran.plots.regime_map import (
    FAILED_COLOUR,
    NO_FLOW_COLOUR,
    amplitude_floor,
    cell_edges,
    draw_regime_map,
    plot_regime_map,
    regime_summary,
)

GAMMA = np.array([1.0, 2.0, 3.0, 4.0])
OMEGA = np.array([0.5, 1.0, 2.0])
VACUUM = "vacuum: the density reached zero or below"
NONFINITE = "non-finite state (NaN or inf)"
ATTRS = dict(law="CutoffLaw", nx=32, nz=32, scheme="centred", periods=200, average_periods=4)


def dataset(amp, rolls, status, reason, attrs=ATTRS):
    dims = ("gamma", "omega")
    return xr.Dataset(
        {"amplitude": (dims, np.asarray(amp, float)), "n_rolls": (dims, np.asarray(rolls)),
         "status": (dims, np.asarray(status, np.int8)), "failure_reason": (dims, np.asarray(reason, dtype=str))},
        coords={"gamma": GAMMA, "omega": OMEGA}, attrs=dict(attrs),
    )


@pytest.fixture
def case():
    amp = [[1e-14, 0.0, 1e-13], [0.01, 0.02, 0.03], [0.02, 0.04, 0.05], [0.015, np.nan, np.nan]]
    rolls = [[1, 3, 1], [2, 2, 2], [2, 4, 4], [2, -1, -1]]
    status = np.zeros((4, 3), int)
    status[3, 1:] = 1
    reason = np.full((4, 3), "", dtype=object)
    reason[3, 1], reason[3, 2] = NONFINITE, VACUUM
    return dataset(amp, rolls, status, reason)


def png_colours(path):
    """(height, width) and the RGB pixels of a PNG as an (n, 3) int array."""
    with Image.open(path) as im:
        rgb = np.asarray(im.convert("RGB"), dtype=int)
    return rgb.shape[:2], rgb.reshape(-1, 3)


def near(pixels, colour, tol=8):
    return int(np.sum(np.all(np.abs(pixels - np.asarray(colour)) <= tol, axis=1)))


def test_summary_of_the_hand_made_case(case):
    s = regime_summary(case)
    assert s["names"] == ["gamma", "omega"] and s["shape"] == [4, 3] and s["members"] == 12
    assert s["floor"] == 1e-12  # no floor in the attrs: the fixed minimum
    assert [r["n_rolls"] for r in s["rolls"]] == [2, 4]
    two, four = s["rolls"]
    assert two["members"] == 5 and two["ranges"] == {"gamma": [2.0, 4.0], "omega": [0.5, 2.0]}
    assert sorted(map(tuple, two["points"])) == [(2, 0.5), (2, 1), (2, 2), (3, 0.5), (4, 0.5)]
    assert four["members"] == 2 and four["ranges"] == {"gamma": [3.0, 3.0], "omega": [1.0, 2.0]}
    # Gamma = 1 sits at the floor: no flow, whatever noise the roll counter saw
    assert s["no_flow"]["members"] == 3 and s["no_flow"]["ranges"]["gamma"] == [1.0, 1.0]
    assert s["no_flow"]["n_rolls"] == [1, 3]
    f = s["failed"]
    assert f["members"] == 2
    assert {r["reason"]: (r["abbreviation"], r["points"]) for r in f["reasons"]} == {
        NONFINITE: ("NaN", [[4.0, 1.0]]), VACUUM: ("vac", [[4.0, 2.0]])}
    assert s["amplitude_min"] == 0.0 and s["amplitude_max"] == 0.05
    json.dumps(s)  # quotable as it is


def test_floor_from_the_onset_attrs_and_x_choice(case):
    case.attrs["onset_floor"] = 0.012  # raises the floor above two of the Gamma = 2 members
    s = regime_summary(case)
    assert amplitude_floor(case) == 0.012 and s["no_flow"]["members"] == 4
    assert s["rolls"][0]["members"] == 4 and [4.0, 0.5] in s["rolls"][0]["points"]
    assert regime_summary(case, floor=0.0)["no_flow"]["members"] == 3  # an explicit floor wins, never below 1e-12
    assert regime_summary(case, floor=0.01)["no_flow"]["members"] == 4  # "at or below": A = 0.01 is no flow
    t = regime_summary(case, x="omega")
    assert t["names"] == ["omega", "gamma"] and t["shape"] == [3, 4]
    assert t["rolls"][1]["ranges"] == {"omega": [1.0, 2.0], "gamma": [3.0, 3.0]}
    with pytest.raises(ValueError, match="not a swept name"):
        regime_summary(case, x="tau")
    with pytest.raises(ValueError, match="two names"):
        regime_summary(case.isel(omega=0))


def test_edges_linear_log_and_repeated():
    e, log, idx = cell_edges([1, 2, 3, 4])
    np.testing.assert_allclose(e, [0.5, 1.5, 2.5, 3.5, 4.5])
    assert not log and not idx
    e, log, idx = cell_edges([0.5, 1, 2])
    np.testing.assert_allclose(e, [0.5 / 2**0.5, 2**-0.5, 2**0.5, 2 * 2**0.5])
    assert log and not idx
    assert cell_edges([0.5, 1.0])[1] is False  # two values are evenly spaced both ways: linear
    e, log, idx = cell_edges([1, 1, 2])
    assert idx and list(e) == [-0.5, 0.5, 1.5, 2.5]


def test_map_draws_what_it_should(case, tmp_path):
    import matplotlib.pyplot as plt

    fig = draw_regime_map(case)
    try:
        ax = fig.axes[0]
        assert ax.get_xlabel() == "Γ" and ax.get_ylabel() == "ω"
        assert ax.get_xscale() == "linear" and ax.get_yscale() == "log"
        assert "cutoff law, 32×32 grid, centred scheme, 200 periods" in ax.get_title()
        mesh = ax.collections[0]
        assert (mesh.norm.vmin, mesh.norm.vmax) == (0.01, 0.05) and type(mesh.norm).__name__ == "LogNorm"
        np.testing.assert_allclose(mesh.get_coordinates()[0, :, 0], [0.5, 1.5, 2.5, 3.5, 4.5])
        hatched = [p for p in ax.patches if p.get_hatch() == "xx"]
        assert len(hatched) == 2
        marks = sorted(t.get_text() for t in ax.texts)
        assert marks == sorted(["1", "3", "1", "2", "2", "2", "2", "4", "4", "2", "NaN", "vac"])
        notes = [t.get_text() for t in fig.texts]
        assert f"vac = failed: {VACUUM} (1 member)" in notes and f"NaN = failed: {NONFINITE} (1 member)" in notes
        assert fig.axes[1].get_ylabel().startswith("max |ψ|")  # the colour bar
    finally:
        plt.close(fig)
    path = tmp_path / "maps" / "map.png"
    s = plot_regime_map(case, path, dpi=50)
    assert s["failed"]["members"] == 2
    size, px = png_colours(path)
    assert size == (320, 380)  # 7.6 x 6.4 inches (two footnotes) at 50 dpi
    grey = round(float(FAILED_COLOUR) * 255)
    assert near(px, (grey, grey, grey)) > 2000  # the hatched failed cells (~4000 pixels at 50 dpi)
    assert near(px, tuple(int(NO_FLOW_COLOUR[k:k + 2], 16) for k in (1, 3, 5))) > 6000  # the no-flow column (~12000)
    assert near(px, (253, 231, 37), tol=20) > 2000  # viridis' top: the strongest member, 0.05
    assert [p.name for p in path.parent.iterdir()] == ["map.png"]  # no temporary file left


def test_all_failed_and_all_equal_do_not_raise(tmp_path):
    import matplotlib.pyplot as plt

    shape = (4, 3)
    failed = dataset(np.full(shape, np.nan), np.full(shape, -1), np.ones(shape), np.full(shape, VACUUM))
    s = plot_regime_map(failed, tmp_path / "failed.png")
    assert s["failed"]["members"] == 12 and s["rolls"] == [] and s["amplitude_max"] is None
    fig = draw_regime_map(failed)
    assert len(fig.axes) == 1 and not ax_collections(fig)  # no colour bar, no colour mesh
    assert len([p for p in fig.axes[0].patches if p.get_hatch() == "xx"]) == 12
    assert f"vac = failed: {VACUUM} (12 members)" in [t.get_text() for t in fig.texts]
    plt.close(fig)

    equal = dataset(np.full(shape, 0.02), np.full(shape, 2), np.zeros(shape), np.full(shape, ""))
    s = plot_regime_map(equal, tmp_path / "equal.png", x="omega")
    assert s["rolls"] == [{"n_rolls": 2, "members": 12, "ranges": {"omega": [0.5, 2.0], "gamma": [1.0, 4.0]},
                           "points": s["rolls"][0]["points"]}]
    assert s["amplitude_min"] == s["amplitude_max"] == 0.02
    fig = draw_regime_map(equal)
    norm = fig.axes[0].collections[0].norm
    assert norm.vmin < 0.02 < norm.vmax  # a range made around the one value
    plt.close(fig)
    assert (tmp_path / "failed.png").stat().st_size > 5000 and (tmp_path / "equal.png").stat().st_size > 5000


def ax_collections(fig):
    return [c for c in fig.axes[0].collections if type(c).__name__ == "QuadMesh"]


CLI_SWEEP = ["sweep", "--gamma", "1,2.5", "--vary", "te=1.5,2", "--nx", "8", "--nz", "8", "--periods", "4",
             "--average-periods", "2", "--segments", "2", "--no-progress"]


def test_cli_product_sweep_writes_the_map(tmp_path, monkeypatch):
    import jgran.plots.regime_map
    from cli_helpers import run_cli

    out, png, js = tmp_path / "m.nc", tmp_path / "m.png", tmp_path / "m.json"
    code, stdout, stderr = run_cli(CLI_SWEEP + ["--out", str(out), "--plot", str(png), "--json", str(js)])
    assert code == 0, stderr
    assert f"wrote {png} (regime map: gamma x te)" in stdout and "warning" not in stderr
    numbers = json.loads(js.read_text())
    with xr.open_dataset(out) as ds:
        assert dict(ds["amplitude"].sizes) == {"gamma": 2, "te": 2}
        expected = regime_summary(ds.load())
        rolls = ds["n_main_rolls"].values  # the map's digits: main rolls
        amp = ds["amplitude"].values
    s = numbers["regime_summary"]
    assert s == json.loads(json.dumps(expected))  # the JSON holds the summary of the file's data
    assert s["names"] == ["gamma", "te"] and s["members"] == 4 and s["failed"]["members"] == 0
    assert sum(r["members"] for r in s["rolls"]) + s["no_flow"]["members"] == 4
    assert sorted(r["n_rolls"] for r in s["rolls"]) == sorted(set(rolls[amp > s["floor"]].tolist()))
    np.testing.assert_allclose([s["amplitude_min"], s["amplitude_max"]], [amp.min(), amp.max()], rtol=1e-12)
    size, px = png_colours(png)
    assert size == (600, 760)  # 7.6 x 6 inches at 100 dpi: no failure footnotes
    assert near(px, (round(float(FAILED_COLOUR) * 255),) * 3, tol=2) < 2000  # nothing hatched (a hatched quarter would be ~10^4 pixels; text edges give ~10^2)

    # a map that cannot be drawn costs the picture only (same members: the compiled sweep is reused)
    def broken(*a, **k):
        raise RuntimeError("no drawing today")

    monkeypatch.setattr(jgran.plots.regime_map, "plot_regime_map", broken)
    out2, png2 = tmp_path / "n.nc", tmp_path / "n.png"
    code, stdout, stderr = run_cli(CLI_SWEEP + ["--out", str(out2), "--plot", str(png2)])
    assert code == 0 and "regime map" in stderr and "no drawing today" in stderr
    assert out2.exists() and (tmp_path / "n.json").exists() and not png2.exists()
