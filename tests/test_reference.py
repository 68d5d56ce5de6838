"""Compare jgran.core.model.rhs with the independent loop-based NumPy reference.

``tests/reference_numpy.py`` implements the MAC-grid discretisation with explicit
loops over cells (scalar arithmetic, explicit wall / ghost handling); here it is
checked against itself (conservation, rest state, mirror symmetry) and then against
the vectorised JAX right-hand side to 1e-12 relative.
"""

from __future__ import annotations

import itertools

import numpy as np
import pytest

try:  # tests/ on sys.path (rootdir-relative "prepend" import mode)
    from reference_numpy import cutoff_v0, longtail_v0, rhs_numpy
except ImportError:  # tests/ made a package
    from tests.reference_numpy import cutoff_v0, longtail_v0, rhs_numpy

BCS = ("no-slip", "free-slip")
# (nx, nz, dx, dz): non-square grids, non-square cells, and the smallest grid jgran allows (3 x 3).
GRIDS = [(7, 5, 0.9, 1.3), (4, 6, 1.1, 0.7), (3, 3, 0.6, 0.8)]
PARAMS = dict(gamma=2.25, omega=1.3, tau=0.8, mu=0.7, te=2.0)
LAWS = {
    "cutoff": dict(rho_c=0.501, beta=2.0 / 3.0),
    "longtail": dict(alpha=0.5, beta=0.5),
}
SEEDS = (0, 1, 2)
TIMES = (0.37, 2.9)


def _np_law(name):
    kw = LAWS[name]
    return cutoff_v0(**kw) if name == "cutoff" else longtail_v0(**kw)


def _random_state(seed, nx, nz):
    rng = np.random.default_rng(seed)
    rho = rng.uniform(0.05, 0.6, size=(nx, nz))
    vx = 0.3 * rng.standard_normal((nx - 1, nz))
    vz = 0.3 * rng.standard_normal((nx, nz - 1))
    return rho, vx, vz


def _ref(t, rho, vx, vz, grid, law, xb, zb):
    nx, nz, dx, dz = grid
    return rhs_numpy(t, rho, vx, vz, dx=dx, dz=dz, v0=_np_law(law),
                     x_wall=xb, z_wall=zb, **PARAMS)


# --------------------------------------------------------------------------
# self-checks of the reference
# --------------------------------------------------------------------------

@pytest.mark.parametrize("xb,zb", list(itertools.product(BCS, BCS)))
def test_reference_conserves_mass(xb, zb):
    grid = GRIDS[0]
    rho, vx, vz = _random_state(3, grid[0], grid[1])
    drho, _, _ = _ref(0.4, rho, vx, vz, grid, "cutoff", xb, zb)
    assert abs(drho.sum()) < 1e-13 * np.abs(drho).sum()


def test_reference_rest_state():
    nx, nz, dx, dz = grid = GRIDS[0]
    rho = np.full((nx, nz), 0.3)
    vx = np.zeros((nx - 1, nz))
    vz = np.zeros((nx, nz - 1))
    t = 0.9
    drho, dvx, dvz = _ref(t, rho, vx, vz, grid, "cutoff", "no-slip", "no-slip")
    assert np.all(drho == 0.0) and np.all(dvx == 0.0)
    forcing = -1.0 + PARAMS["gamma"] * np.sin(PARAMS["omega"] * t)
    np.testing.assert_allclose(dvz, (0.501 - 0.3) ** (2 / 3) * forcing / PARAMS["tau"],
                               rtol=1e-14)


@pytest.mark.parametrize("xb,zb", list(itertools.product(BCS, BCS)))
def test_reference_mirror_symmetry(xb, zb):
    """x -> Lx - x maps rho[i] -> rho[nx-1-i], vx[i] -> -vx[nx-2-i], vz[i] -> vz[nx-1-i]."""
    grid = GRIDS[1]
    rho, vx, vz = _random_state(4, grid[0], grid[1])
    a = _ref(1.1, rho, vx, vz, grid, "longtail", xb, zb)
    b = _ref(1.1, rho[::-1], -vx[::-1], vz[::-1], grid, "longtail", xb, zb)
    np.testing.assert_allclose(b[0], a[0][::-1], rtol=1e-13, atol=1e-14)
    np.testing.assert_allclose(b[1], -a[1][::-1], rtol=1e-13, atol=1e-14)
    np.testing.assert_allclose(b[2], a[2][::-1], rtol=1e-13, atol=1e-14)


def test_reference_laws():
    v = cutoff_v0(0.501, 2 / 3)
    assert v(0.6) == 0.0 and v(0.501) == 0.0
    assert np.isclose(v(0.1), 0.401 ** (2 / 3))
    assert np.isclose(longtail_v0(0.5, 0.5)(2.0), 0.5 / 3.0)


# --------------------------------------------------------------------------
# comparison with jgran.core.model.rhs
# --------------------------------------------------------------------------

@pytest.mark.parametrize("law", sorted(LAWS))
@pytest.mark.parametrize("xb,zb", list(itertools.product(BCS, BCS)))
@pytest.mark.parametrize("grid", GRIDS, ids=lambda g: f"{g[0]}x{g[1]}")
def test_rhs_matches_reference(grid, xb, zb, law):
    import jax

    jax.config.update("jax_enable_x64", True)
    import jax.numpy as jnp

    from jgran import CutoffLaw, Grid, LongTailLaw, Params, State
    from jgran.core.model import rhs

    nx, nz, dx, dz = grid
    jgrid = Grid(nx=nx, nz=nz, dx=dx, dz=dz, x_boundary=xb, z_boundary=zb)
    jlaw = (CutoffLaw if law == "cutoff" else LongTailLaw)(**LAWS[law])
    params = Params(law=jlaw, **PARAMS)

    n_above = 0
    for seed, t in itertools.product(SEEDS, TIMES):
        rho, vx, vz = _random_state(seed, nx, nz)
        n_above += int((rho > 0.501).sum())
        state = State(rho=jnp.asarray(rho), vx=jnp.asarray(vx), vz=jnp.asarray(vz))
        d = rhs(t, state, params, jgrid)
        ref = _ref(t, rho, vx, vz, grid, law, xb, zb)
        for name, got, want in zip(("rho", "vx", "vz"), (d.rho, d.vx, d.vz), ref):
            got = np.asarray(got)
            assert got.dtype == np.float64, (name, got.dtype)
            assert got.shape == want.shape, (name, got.shape, want.shape)
            np.testing.assert_allclose(
                got, want, rtol=1e-12, atol=1e-13,
                err_msg=f"d{name}/dt, seed={seed}, t={t}, {xb}/{zb}, {law}")
    assert n_above > 0  # the cutoff's locked branch is exercised
