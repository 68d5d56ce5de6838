"""Issue 24's defects of the analysis commands (stability --floquet, reproduce) and of the fixed-bed
reference: bad flags refused before anything runs, results on disk before a late failure, the summary
line and the JSON saying the same, float32 where it used to fail. Cheap: no Floquet solve (a stand-in
`onset` built from the real report helpers) and the analytic part on a coarse grid."""

from __future__ import annotations

import json

import numpy as np
import pytest

import jgran
from cli_helpers import run_cli
from jgran.core.laws import CutoffLaw
from jgran.theory.fixed_bed import discrete_profile, fixed_bed_profile

CHEAP = ["--q", "0:2:21", "--criteria", "eq28", "--gamma-max", "2.3", "--dgamma", "0.1", "--gamma", "2.2",
         "--methods", "printed"]


def _strict(text):
    """json.loads that refuses NaN / Infinity (what allow_nan=False writes)."""
    def bad(c):
        raise ValueError(f"not strict JSON: {c}")

    return json.loads(text, parse_constant=bad)


# ----------------------------------------------------------------------------- the fixed bed in float32


def test_fixed_bed_profile_in_float32_is_the_float64_one():
    """Issue 24 item 1: in float32, Tsit5 at rtol 1e-11 hit max_steps on the 32-high box (every float32
    reproduce died in Fig. 1b). Both references are now solved in float64 in either precision; the law
    made in float32 keeps its float32-rounded rho_c, so they differ from float64 by that rounding only."""
    z = np.linspace(0.0, 32.0, 33)
    _, ref = fixed_bed_profile(CutoffLaw(), 1.0, 2.0, 32.0, 0.35, z=z)
    dref = discrete_profile(CutoffLaw(), 1.0, 2.0, 2.0, 16, 0.35)
    jgran.set_precision("float32")
    try:
        law32 = CutoffLaw()
        _, rho = fixed_bed_profile(law32, 1.0, 2.0, 32.0, 0.35, z=z)
        d32 = discrete_profile(law32, 1.0, 2.0, 2.0, 16, 0.35)
        assert jgran.precision() == "float32"  # the float64 solve leaves the process's precision alone
    finally:
        jgran.set_precision("float64")
    assert rho.dtype == np.float64 and np.all(np.isfinite(rho))
    np.testing.assert_allclose(rho, ref, rtol=0, atol=1e-6)
    np.testing.assert_allclose(d32, dref, rtol=0, atol=1e-6)
    np.testing.assert_allclose(np.trapezoid(rho, z) / 32.0, 0.35, rtol=1e-3)


# ----------------------------------------------------------------------------- stability --floquet flags


@pytest.mark.parametrize("flags, words", [
    (["--floquet-mu", "-1"], "--floquet-mu -1.0: the viscosity must be non-negative"),  # used to hang (item 7)
    (["--floquet-mu", "nan"], "--floquet-mu nan: the viscosity must be a finite number"),
    (["--floquet-nx", "2"], "--floquet-nx 2: the PDE box needs at least 3 cells"),  # used to come after fig10/11 (item 17)
    (["--floquet-nx", "100000"], "would take days"),
    (["--floquet-gamma", "2,1"], "ascending order"),
])
def test_floquet_flags_are_refused_before_anything_runs(tmp_path, flags, words):
    out = tmp_path / "st"
    code, stdout, err = run_cli(["stability", "--out", str(out), "--floquet", *flags])
    assert code == 2 and words in err and err.count("\n") == 1, err
    assert not out.exists() and stdout == ""  # no figure, no JSON: nothing ran


def _fake_onset(tmp_out, seen, fail_after=None, first_modulus=1.02):
    """A stand-in for `jgran.analysis.floquet.onset`: per-Γ entries through `progress` (checking that
    stability.json holds each one as it is reported), then the report of the real helpers."""
    import sys

    onset_mod = sys.modules["jgran.analysis.floquet.onset"]  # the module (the package re-exports the function)

    def fake(grid, params, gammas, progress=None, **kw):
        scan = []
        for k, g in enumerate(gammas):
            if fail_after is not None and k == fail_after:
                raise RuntimeError("Newton blew up (stand-in)")
            if k == 1:
                entry = {"gamma": g, "periodic_state": {"converged": False},
                         "error": "periodic state not found: Newton stopped at |P(y) - y| / |y| = 2e-07 (stand-in)"}
            else:
                entry = {"gamma": g, "periodic_state": {"converged": True}, "max_modulus": first_modulus + 0.01 * k,
                         "max_class": "antisymmetric"}
            scan.append(entry)
            progress(entry)
            on_disk = json.loads((tmp_out / "stability.json").read_text())["floquet"]["scan"]
            seen.append([e["gamma"] for e in on_disk])
        out = onset_mod._report_head(grid, gammas, "rk3", 8, scan)
        onset_mod._no_crossing(None, out, [e for e in scan if "max_modulus" in e], None)
        return out

    return fake


def test_floquet_summary_line_is_the_json_result_and_each_gamma_is_saved(tmp_path, monkeypatch):
    """Item 5: the line said "no multiplier leaves the unit circle" while the JSON said "already unstable
    at the first Γ", and the per-Γ entries (`scan`, with their reasons) were dropped from the JSON."""
    import jgran.analysis.floquet as fq

    out, seen = tmp_path / "st", []
    monkeypatch.setattr(fq, "onset", _fake_onset(out, seen))
    code, stdout, err = run_cli(["stability", "--out", str(out), *CHEAP, "--floquet", "--floquet-nx", "8",
                                 "--floquet-gamma", "1,2,3"])
    assert code == 0, err
    rep = _strict((out / "stability.json").read_text())["floquet"]
    assert rep["unstable_at_start"] is True and rep["result"].startswith("already unstable at the first Gamma = 1")
    summary = [line for line in stdout.splitlines() if line.startswith("floquet (")]
    assert len(summary) == 1 and summary[0].endswith(rep["result"]), (summary, rep["result"])
    assert "no multiplier leaves" not in stdout
    assert [e["gamma"] for e in rep["scan"]] == [1.0, 2.0, 3.0] and "Newton stopped" in rep["scan"][1]["error"]
    assert seen == [[1.0], [1.0, 2.0], [1.0, 2.0, 3.0]]  # on disk as each Γ finished
    assert rep["status"] == "complete"


def test_floquet_failure_keeps_the_analytic_part_and_the_gammas_done(tmp_path, monkeypatch):
    import jgran.analysis.floquet as fq

    out, seen = tmp_path / "st", []
    monkeypatch.setattr(fq, "onset", _fake_onset(out, seen, fail_after=1))
    code, stdout, err = run_cli(["stability", "--out", str(out), *CHEAP, "--floquet", "--floquet-nx", "8",
                                 "--floquet-gamma", "1,2"])
    assert code == 1 and err.count("\n") == 1, err
    assert "after 1 of 2 Γ" in err and "stability.json" in err, err
    rep = _strict((out / "stability.json").read_text())
    assert rep["methods"]["printed"]["gamma_c"] is not None  # the analytic part, written before the scan
    assert [e["gamma"] for e in rep["floquet"]["scan"]] == [1.0] and rep["floquet"]["status"].startswith("failed")
    assert (out / "fig10.png").is_file() and (out / "fig11.png").is_file()


@pytest.mark.slow
def test_floquet_cli_in_float32_finds_the_periodic_state(tmp_path):
    """Item 5: float32 used to find no periodic state (Newton's 1e-11 is below its rounding; largest
    |multiplier| nan). Newton's tolerance is now floored at 100 eps: on 8 x 8 at Γ = 2 the leading
    multiplier is float64's 0.98122365 to 1e-6 (measured 0.981224). About 30 s."""
    out = tmp_path / "st32"
    code, stdout, err = run_cli(["stability", "--out", str(out), *CHEAP, "--floquet", "--floquet-nx", "8",
                                 "--floquet-gamma", "2", "--precision", "float32"])
    jgran.set_precision("float64")
    assert code == 0, err
    rep = _strict((out / "stability.json").read_text())["floquet"]
    assert rep["grid"]["precision"] == "float32"
    (entry,) = rep["scan"]
    assert "error" not in entry and entry["periodic_state"]["converged"], entry
    assert abs(entry["max_modulus"] - 0.98122365) < 1e-5, entry["max_modulus"]
    assert stdout.splitlines()[-2].endswith(rep["result"])


# ----------------------------------------------------------------------------- reproduce


def test_reproduce_argparse_errors_take_one_line():
    """Item 19: argparse printed its usage, then the message: two lines."""
    code, _, err = run_cli(["reproduce", "--fast"])
    assert code == 2 and err.count("\n") == 1 and "--out" in err, err
    code, _, err = run_cli(["reproduce", "--out", "x", "--scheme", "nope"])
    assert code == 2 and err.count("\n") == 1, err
