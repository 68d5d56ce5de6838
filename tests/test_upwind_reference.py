"""The robust (upwind) scheme's right-hand side against saved outputs of the scheme as it was
before issue 22's stencil rewrite (tests/data/upwind_rhs_reference.npz, 9 x 7 cells): every wall
kind it supports, the positivity limiter off and on. A rewrite for speed must keep the numbers."""

from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jgran import Grid, Params, State
from jgran.core.upwind import rhs

DATA = Path(__file__).parent / "data" / "upwind_rhs_reference.npz"
CONFIGS = {
    "noslip": (dict(), dict()),
    "freeslip": (dict(x_boundary="free-slip", z_boundary="free-slip"), dict()),
    "slip": (dict(x_boundary="slip", z_boundary="slip"), dict(side_slip=0.3, plate_slip=0.1, lid_slip=2.0)),
    "plate_noslip_lid_free": (dict(z_boundary="no-slip", lid_boundary="free-slip"), dict()),
    "side_slip_only": (dict(x_boundary="slip"), dict(side_slip=0.7)),
    "periodic": (dict(x_boundary="periodic"), dict()),
    "periodic_slip": (dict(x_boundary="periodic", z_boundary="slip"), dict(plate_slip=0.2, lid_slip=0.5)),
}


def cases(data=None):
    """(name, grid, params, state) per configuration; the state from `data` when given (the saved inputs),
    else drawn: densities over 3.5 decades, velocities ~ 3 (fronts, so the limiters act)."""
    for name, (gk, pk) in CONFIGS.items():
        g, p = Grid(9, 7, scheme="upwind", **gk), Params(gamma=2.5, **pk)
        if data is not None:
            s = State(*(jnp.asarray(data[f"{name}/in/{k}"]) for k in ("rho", "vx", "vz")))
        else:
            k1, k2, k3 = jax.random.split(jax.random.PRNGKey(1), 3)
            s = State(rho=jnp.exp(jax.random.uniform(k1, (g.nx, g.nz), minval=-8.0, maxval=0.0)),
                      vx=3.0 * jax.random.normal(k2, g.shapes["vx"]), vz=3.0 * jax.random.normal(k3, g.shapes["vz"]))
        yield name, g, p, s


@pytest.fixture(scope="module")
def data():
    return np.load(DATA)


def test_rhs_equals_the_saved_reference(data):
    for name, g, p, s in cases(data):
        # one compile per grid: the rhs without the limiter, and with it at a step that makes it act
        both = jax.jit(lambda s, p, g=g: (rhs(0.4, s, p, g, None), rhs(0.4, s, p, g, 0.5)))(s, p)
        for tag, d in zip(("nolim", "lim"), both):
            for k in ("rho", "vx", "vz"):
                ref = data[f"{name}/{tag}/{k}"]
                # to rounding: XLA may fuse (and so round) the same expressions differently
                np.testing.assert_allclose(np.asarray(getattr(d, k)), ref, rtol=0, atol=1e-14 * np.max(np.abs(ref)),
                                           err_msg=f"{name} {tag} {k}")
    assert not np.array_equal(data["noslip/lim/rho"], data["noslip/nolim/rho"])  # the limiter acted: it is checked


def test_wall_faces_carry_no_flux_when_the_limiter_acts():
    """The limited fluxes on every face (what the continuity equation reads): exactly zero on the walls, the
    stored faces' fluxes (`face_fluxes`) inside, and the same divergence as `continuity` of those."""
    from jgran.core.upwind import continuity, face_fluxes, wall_continuity, wall_face_fluxes

    for name, g, p, s in cases():
        fx_all, fz_all, fx, fz = jax.jit(lambda s, g=g: (*wall_face_fluxes(s, g, 0.5), *face_fluxes(s, g, 0.5)))(s)
        assert np.all(np.asarray(fz_all)[:, [0, -1]] == 0), name
        inner_x = fx_all if g.periodic else fx_all[1:-1]
        if not g.periodic:
            assert np.all(np.asarray(fx_all)[[0, -1]] == 0), name
        np.testing.assert_array_equal(np.asarray(inner_x), np.asarray(fx), err_msg=name)
        np.testing.assert_array_equal(np.asarray(fz_all[:, 1:-1]), np.asarray(fz), err_msg=name)
        np.testing.assert_array_equal(np.asarray(wall_continuity(fx_all, fz_all, g)), np.asarray(continuity(fx, fz, g)),
                                      err_msg=name)
