"""Free-slip walls and the laterally periodic box (Fourier pseudo-spectral in x)."""

import equinox as eqx
import jax.numpy as jnp
import numpy as np
import pytest

from jgran import CutoffLaw, Grid, LongTailLaw, Params, State, initial_state
from jgran import fixed_bed_profile
from jgran.core.model import rhs
from jgran import simulate
from jgran.core import spectral

L = 6.0
PAR = Params(gamma=2.0, omega=1.3, tau=0.8, mu=0.7, te=2.0, law=LongTailLaw(0.5, 0.5))


def test_spectral_operators_exact_on_a_band_limited_field():
    n, dx = 16, L / 16
    x = (np.arange(n) + 0.5) * dx
    k = 2 * np.pi / L
    f = jnp.asarray(np.cos(k * x) + 0.3 * np.sin(3 * k * x))[:, None]
    xf = x + dx / 2
    np.testing.assert_allclose(spectral.shift(f, 0.5, dx)[:, 0], np.cos(k * xf) + 0.3 * np.sin(3 * k * xf), atol=1e-13)
    np.testing.assert_allclose(spectral.ddx(f, dx, 0.5)[:, 0], -k * np.sin(k * xf) + 0.9 * k * np.cos(3 * k * xf), atol=1e-12)
    np.testing.assert_allclose(spectral.d2dx2(f, dx)[:, 0], -(k**2) * np.cos(k * x) - 2.7 * k**2 * np.sin(3 * k * x), atol=1e-11)


def fields_x(x):
    """Smooth periodic fields with no z dependence (z walls free-slip, vz = 0): a pure x problem."""
    k = 2 * np.pi / L
    rho = 0.3 * np.exp(0.4 * np.sin(k * x + 0.2))
    vx = 0.2 * np.exp(0.5 * np.cos(k * x)) - 0.2
    return rho, vx


def exact_x(x, t):
    k = 2 * np.pi / L
    rho = 0.3 * np.exp(0.4 * np.sin(k * x + 0.2))
    drho_dx = rho * 0.4 * k * np.cos(k * x + 0.2)
    e = np.exp(0.5 * np.cos(k * x))
    vx = 0.2 * e - 0.2
    dvx = 0.2 * e * (-0.5 * k * np.sin(k * x))
    d2vx = 0.2 * e * ((0.5 * k * np.sin(k * x)) ** 2 - 0.5 * k**2 * np.cos(k * x))
    return drho_dx, vx, dvx, d2vx, rho


def test_spectral_convergence_in_x():
    t, errs = 0.4, []
    for n in (8, 12, 16, 24):
        g = Grid(n, 4, dx=L / n, dz=1.0, x_boundary="periodic", z_boundary="free-slip")
        xc, xf = g.x_centres(), g.x_vx()
        rho_c, _ = fields_x(xc)
        _, vx_f = fields_x(xf)
        s = State(rho=jnp.asarray(np.repeat(rho_c[:, None], 4, 1)), vx=jnp.asarray(np.repeat(vx_f[:, None], 4, 1)), vz=jnp.zeros((n, 3)))
        d = eqx.filter_jit(rhs)(t, s, PAR, g)  # one program per grid: op by op it was 239 small compiles
        # exact: d rho/dt = -(rho vx)' at centres; d vx/dt = -vx vx' - T rho'/rho + mu vx'' at faces
        drx, vx, dvx, d2vx, rho = exact_x(xc, t)
        _, vxc, dvxc, _, _ = exact_x(xc, t)
        drho_exact = -(drx * vxc + rho * dvxc)
        drx, vx, dvx, d2vx, rho = exact_x(xf, t)
        dvx_exact = -vx * dvx - PAR.te * drx / rho + PAR.mu * d2vx
        err = max(np.max(np.abs(np.asarray(d.rho[:, 1]) - drho_exact)), np.max(np.abs(np.asarray(d.vx[:, 1]) - dvx_exact)))
        errs.append(err)
    errs = np.asarray(errs)
    # spectral: an apparent order far above the 2 of finite differences, and still rising
    overall = np.log(errs[0] / errs[-1]) / np.log(24 / 8)
    last = np.log(errs[-2] / errs[-1]) / np.log(24 / 16)
    assert np.all(np.diff(errs) < 0), errs
    assert overall > 10 and last > overall and errs[-1] < 1e-8, (errs, overall, last)


@pytest.fixture(scope="module")
def periodic_run():
    g = Grid(16, 12, x_boundary="periodic")
    return simulate(initial_state(g, 0.3, 1e-2, 2), Params(gamma=2.5), g, periods=40, save_every=10)


def test_periodic_box_conserves_mass(periodic_run):
    mass = np.asarray(periodic_run.solution.state.rho).sum(axis=(1, 2))
    assert np.max(np.abs(mass - mass[0])) / mass[0] < 1e-13
    assert np.all(np.isfinite(np.asarray(periodic_run.solution.state.vx)))


def test_periodic_box_relaxes_to_the_walled_fixed_bed():
    lz, mean, te = 16.0, 0.3, 1.0
    profiles = {}
    for xb in ("periodic", "no-slip"):
        g = Grid(8, 32, dx=lz / 32, x_boundary=xb)
        run = simulate(initial_state(g, mean, 1e-3, 0), Params(gamma=0.0, te=te), g, periods=60, save_every=60)
        profiles[xb] = np.asarray(run.final_state.rho).mean(axis=0)
    _, ode = fixed_bed_profile(CutoffLaw(), 1.0, te, lz, mean, z=Grid(8, 32, dx=0.5).z_centres())
    np.testing.assert_allclose(profiles["periodic"], profiles["no-slip"], atol=1e-6)
    assert np.max(np.abs(profiles["periodic"] - ode)) < 5e-3


def test_free_slip_and_periodic_options_are_validated():
    with pytest.raises(ValueError, match="z_boundary"):
        Grid(8, 8, z_boundary="periodic")
    with pytest.raises(ValueError, match="x_boundary"):
        Grid(8, 8, x_boundary="sticky")
    assert Grid(8, 8, x_boundary="periodic").shapes["vx"] == (8, 8)
