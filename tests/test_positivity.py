"""The optional flux limiter (Grid(flux_limit=kappa)) that keeps rho > 0 near the lid."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jgran import Grid, Params, initial_state
from jgran.core.model import face_density, rhs
from jgran.integrate.solve import BlowUpError, simulate


def test_face_density_bounds_the_outflow_of_a_nearly_empty_cell():
    left, right, v = jnp.array([1e-12, 0.3, 0.2]), jnp.array([0.4, 0.3, 0.5]), jnp.array([1.0, -1.0, 1.0])
    np.testing.assert_array_equal(face_density(left, right, v, 2.0), [2e-12, 0.3, 0.35])


def test_flux_limit_is_inactive_on_smooth_states():
    s = initial_state(Grid(8, 8), 0.35, noise=0.1)
    a, b = rhs(0.3, s, Params(), Grid(8, 8, flux_limit=2.0)), rhs(0.3, s, Params(), Grid(8, 8))
    assert all(np.array_equal(x, y) for x, y in zip(jax.tree_util.tree_leaves(a), jax.tree_util.tree_leaves(b)))


def test_flux_limit_keeps_a_thin_bed_positive_with_mass_exact():
    s0, p = initial_state(Grid(8, 8), 0.1), Params(gamma=5.0, te=0.5)
    with pytest.raises(BlowUpError, match="vacuum"):
        simulate(s0, p, Grid(8, 8), periods=3, average_periods=1)
    rho = np.asarray(simulate(s0, p, Grid(8, 8, flux_limit=2.0), periods=3, average_periods=1).solution.state.rho)
    assert rho.min() > 0
    m = rho.sum((1, 2))
    np.testing.assert_allclose(m, m[0], rtol=1e-14)


def test_grid_refuses_a_bad_flux_limit():
    for bad in (0.5, float("nan"), "2", True):
        with pytest.raises(ValueError, match="flux_limit"):
            Grid(8, 8, flux_limit=bad)
