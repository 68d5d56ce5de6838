"""Nothing a sweep computed is lost, for any count: a property over members, periods, segments,
averaging windows, side walls, step groups and --continuation (issue 24).

Every example runs `jgran sweep` in this process on an 8 x 8 box at a few steps per period, with
the members in chunks of 4 (one compiled batch shape), and checks that the file it wrote reads back
with the members, amplitudes, histories and statuses of the in-memory result the CLI held. The
in-memory result is caught by wrapping the CLI's writer (it is still called, unchanged).
"""

import json
import math

import numpy as np
import pytest
import xarray as xr
from hypothesis import HealthCheck, example, given, settings
from hypothesis import strategies as st

import jgran.cli.sweep as cli_sweep
from cli_helpers import run_cli
from jgran.files.io import member_dims

SPP = 64
DT = 2 * math.pi / SPP  # below the step limit of every member drawn here (Γ <= 3, ω = 1, μ <= 1.2, any side walls)


def sweep_argv(tmp, n_gamma, vary, periods, segments, average, walls, continuation, own_steps):
    gammas = "2" if n_gamma == 1 else f"0.5:3:{n_gamma}"
    argv = ["sweep", "--nx", "8", "--nz", "8", "--gamma", gammas, "--periods", str(periods),
            "--average-periods", str(average), "--chunk-size", "4", "--no-progress", "--no-plot",
            "--x-boundary", walls, "--out", str(tmp / "s.nc")]
    if not own_steps:
        argv += ["--dt", repr(DT)]
    if vary is not None:
        argv += ["--vary", vary]
    if segments is not None:
        argv += ["--segments", str(segments)]
    if continuation:
        argv += ["--continuation"]
    return argv


def check_file_matches(tmp, result):
    """The file and the JSON hold exactly the in-memory result's members, amplitudes and statuses."""
    assert result.shape_errors() == []
    with xr.open_dataset(tmp / "s.nc") as ds:
        dims, shape = member_dims(ds)
        assert shape == tuple(result.shape)
        assert dims == (tuple(result.names) if result.product or len(result.names) == 1 else ("member",))
        np.testing.assert_array_equal(ds["amplitude"].values, result.reshape(result.amplitude))
        np.testing.assert_array_equal(ds["status"].values, result.reshape(result.status))
        np.testing.assert_array_equal(ds["amplitude_history"].values, result.reshape(result.history))
        np.testing.assert_array_equal(ds["segment_end_period"].values, result.history_periods)
        assert int(result.history_periods[-1]) == result.periods
        for name in result.names:
            member_values = ds[name].broadcast_like(ds["amplitude"]).transpose(*dims).values
            np.testing.assert_array_equal(member_values, result.reshape(result.values[name]))
        np.testing.assert_array_equal(ds["rho_final"].values, result.reshape(result.final_state.rho))
    numbers = json.loads((tmp / "s.json").read_text())
    assert len(numbers["members"]) == result.size
    for k, m in enumerate(numbers["members"]):
        want = result.member(k)
        assert m["status"] == want["status"]
        amp = want["amplitude"]
        assert (m["amplitude"] is None) if not math.isfinite(amp) else m["amplitude"] == amp


@pytest.fixture
def caught(monkeypatch):
    """The results the CLI hands its writer, in call order."""
    seen = []
    real = cli_sweep._write_files

    def spy(args, grid, result, *rest):
        seen.append(result)
        return real(args, grid, result, *rest)

    monkeypatch.setattr(cli_sweep, "_write_files", spy)
    return seen


sweeps = st.fixed_dictionaries(
    {
        "n_gamma": st.integers(1, 12),
        "vary": st.sampled_from([None, None, "te=1.5,2.5", "mu=0.8,1,1.2"]),
        "periods": st.integers(1, 60),
        "segments": st.one_of(st.none(), st.integers(1, 12)),
        "average": st.integers(1, 4),
        "walls": st.sampled_from(["no-slip", "free-slip", "periodic"]),
        "continuation": st.booleans(),
        "own_steps": st.just(False),
    }
)


SETTINGS = dict(deadline=None, derandomize=True, database=None,
                suppress_health_check=[HealthCheck.too_slow, HealthCheck.function_scoped_fixture])


def check_case(tmp, caught, case):
    average = min(case["average"], case["periods"])
    continuation = case["continuation"] and case["vary"] is None and case["n_gamma"] > 1
    caught.clear()
    code, out, err = run_cli(sweep_argv(tmp, case["n_gamma"], case["vary"], case["periods"], case["segments"],
                                        average, case["walls"], continuation, case["own_steps"]))
    assert code == 0, err
    assert caught, "the CLI wrote nothing"
    check_file_matches(tmp, caught[-1])
    if continuation:
        with xr.open_dataset(tmp / "s.nc") as ds:
            assert "amplitude_up" in ds and ds["amplitude_up"].shape == ds["amplitude_down"].shape


# The default suite: the reported cases and a few drawn ones (each new segment length is a compile,
# ~3 s here); the slow test below draws 60.
@settings(max_examples=2, **SETTINGS)
@example(dict(n_gamma=4, vary=None, periods=20, segments=None, average=4, walls="no-slip", continuation=False,
              own_steps=False))  # the reported case: 4 + 1 floor members over 5 segments
@example(dict(n_gamma=2, vary="omega=0.25,1", periods=6, segments=3, average=2, walls="no-slip", continuation=False,
              own_steps=True))  # members in step groups of their own (a map over ω)
@example(dict(n_gamma=3, vary=None, periods=2, segments=None, average=1, walls="periodic", continuation=True,
              own_steps=False))
@given(case=sweeps)
def test_every_sweep_that_computes_writes_what_it_computed(tmp_path_factory, caught, case):
    check_case(tmp_path_factory.mktemp("sweep"), caught, case)


@pytest.mark.slow
@settings(max_examples=60, **SETTINGS)
@given(case=sweeps)
def test_every_sweep_that_computes_writes_what_it_computed_many(tmp_path_factory, caught, case):
    check_case(tmp_path_factory.mktemp("sweep"), caught, case)
