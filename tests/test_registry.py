"""One law registry and one name resolver: a law registered here, in the test file only, is
runnable from the command line, written to and read back from files, sweepable and fittable
by its leaves, with no other change to jgran."""

import equinox as eqx
import jax.numpy as jnp
import numpy as np
import pytest
import xarray as xr

from jgran import Grid, Params
from jgran import fit, load_conditions
from jgran.files.io import law_from_attrs
from jgran import LAWS, register_law
from jgran.core.params import number_path, numbers, with_number
from jgran import sweep
from cli_helpers import run_cli


def _number(x):
    return jnp.asarray(x, dtype=float)


class ToyLaw(eqx.Module):
    """V0 = a (1 - rho / rho_max)^2 below rho_max, 0 above: a smooth cutoff with two numbers."""

    a: jnp.ndarray = eqx.field(converter=_number, default=0.6)
    rho_max: jnp.ndarray = eqx.field(converter=_number, default=0.55)

    @property
    def cutoff(self):
        return self.rho_max

    def __call__(self, rho):
        u = jnp.clip(1.0 - rho / self.rho_max, 0.0, None)
        return self.a * u * u


@pytest.fixture(scope="module", autouse=True)
def toy():
    register_law("toy", ToyLaw)
    yield
    LAWS.pop("toy", None)


def test_registry_refuses_bad_entries():
    with pytest.raises(ValueError, match="taken by CutoffLaw"):
        register_law("cutoff", ToyLaw)
    with pytest.raises(ValueError, match="give an identifier"):
        register_law("no name", ToyLaw)


def test_resolver_names_the_toy_leaves():
    p = Params(law=ToyLaw(a=0.7))
    table = numbers(p)
    assert {"a", "rho_max", "law.a", "gamma", "side_slip"} <= set(table)
    assert float(number_path("law.a", p)(p)) == 0.7
    assert float(with_number(p, "rho_max", 0.6).law.rho_max) == 0.6
    with pytest.raises(ValueError, match="choose one of gamma, omega"):
        number_path("alpha", p)


def test_toy_law_runs_round_trips_sweeps_and_fits(tmp_path):
    out = tmp_path / "toy.nc"
    code, _, err = run_cli(["run", "--law", "toy", "--nx", "6", "--nz", "6", "--periods", "3", "--average-periods", "1",
                            "--mean-density", "0.3", "--out", str(out), "--no-plot", "--probe", "none"])
    assert code == 0, err
    with xr.open_dataset(out) as ds:
        law = law_from_attrs(ds.attrs)
    assert isinstance(law, ToyLaw) and float(law.a) == 0.6 and float(law.rho_max) == 0.55

    res = sweep(Grid(6, 6), Params(law=ToyLaw()), {"a": [0.4, 0.8]}, mean_density=0.3, periods=3, average_periods=1,
                segments=1, progress=False)
    assert res.ok.all()
    np.testing.assert_array_equal(np.asarray(res.params.law.a), [0.4, 0.8])
    assert res.amplitude[1] != res.amplitude[0]

    conditions = load_conditions([str(out)], ("profile",))
    assert isinstance(conditions[0].params.law, ToyLaw)
    result = fit(conditions, ("a",), {"a": 0.5}, observables=("profile",), adam_steps=0, lm_steps=10)  # LM alone: no gradient compile
    assert result.values["a"] == pytest.approx(0.6, rel=1e-6), result.values
