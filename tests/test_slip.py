"""Navier partial slip on the side walls, the plate and the lid (u_t = b du_t/dn at the wall):
the limits b = 0 and b = inf, a 2nd-order convergence slope against a closed form, gradients with
respect to b against finite differences, a sweep over b, and the refusals of bad slip lengths."""

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jgran import Grid, Params, initial_state
from jgran.core.boundaries import ghost_factor, side_factors, with_ghosts
from jgran.core.model import rhs, second_difference
from jgran.core.params import check_params, negative_slip_limit
from jgran.integrate.solve import SolverConfig, solve_jit
from jgran import State
from jgran import sweep

KINDS = {"x": "x_boundary", "z": "z_boundary", "lid": "lid_boundary"}
LENGTHS = {"x": ("side_slip",), "z": ("plate_slip", "lid_slip"), "lid": ("lid_slip",)}  # z_boundary: plate and lid


def random_state(g, seed=0):
    k1, k2, k3 = jax.random.split(jax.random.PRNGKey(seed), 3)
    rho = 0.35 * (1 + 0.3 * jax.random.uniform(k1, (g.nx, g.nz)))
    return State(rho=rho, vx=0.1 * jax.random.normal(k2, g.shapes["vx"]), vz=0.1 * jax.random.normal(k3, g.shapes["vz"]))


@pytest.mark.parametrize("scheme", ["centred", "upwind"])
@pytest.mark.parametrize("wall", ["x", "z", "lid"])
def test_zero_and_infinite_slip_are_no_slip_and_free_slip_bitwise(scheme, wall):
    """b = 0 gives the ghost factor -1 and b = inf gives +1 exactly, so the tendencies are bitwise
    those of the no-slip and free-slip walls, for both schemes and each wall on its own."""
    s = random_state(Grid(7, 6))
    for b, kind in ((0.0, "no-slip"), (np.inf, "free-slip")):
        ref = Grid(7, 6, scheme=scheme, **{KINDS[wall]: kind})
        slip = Grid(7, 6, scheme=scheme, **{KINDS[wall]: "slip"})
        a = rhs(0.3, s, Params(gamma=2.0), ref, dt=0.05)
        c = rhs(0.3, s, Params(gamma=2.0, **dict.fromkeys(LENGTHS[wall], b)), slip, dt=0.05)
        for x, y in zip(jax.tree_util.tree_leaves(a), jax.tree_util.tree_leaves(c)):
            np.testing.assert_array_equal(np.asarray(x), np.asarray(y))
    # and a finite length is neither
    c = rhs(0.3, s, Params(gamma=2.0, **dict.fromkeys(LENGTHS[wall], 1.5)), Grid(7, 6, scheme=scheme, **{KINDS[wall]: "slip"}), dt=0.05)
    assert not np.array_equal(np.asarray(c.vz if wall == "x" else c.vx), np.asarray(a.vz if wall == "x" else a.vx))


def test_ghost_factor_satisfies_the_navier_condition():
    """The wall value (g + u)/2 equals b times the wall-normal gradient (u - g)/h."""
    h, u = 0.5, 0.8
    for b in (0.0, 0.1, 1.0, 7.0, -2.0):
        g = float(ghost_factor("slip", b, h)) * u
        assert abs(0.5 * (g + u) - b * (u - g) / h) < 1e-15
    assert float(ghost_factor("slip", np.inf, h)) == 1.0 and float(ghost_factor("slip", 0.0, h)) == -1.0


@pytest.mark.parametrize("b", [0.7, -1.5])
def test_viscous_relaxation_with_slip_walls_converges_at_second_order(b):
    """mu w'' - w/tau + f = 0 between side walls with w = b dw/dn (n into the bed): jgran's ghost
    rows and second difference against the closed form w = f tau (1 - A cosh(k (x - L/2))),
    k = 1/sqrt(mu tau), A = 1/(cosh(kL/2) + b k sinh(kL/2)); the error falls as h^2 (local orders
    1.76, 1.89, 1.95 for b = 0.7 on 16 ... 128 cells, as for b = 0: the wall rows' O(1) truncation
    error gives an O(h^2) solution error, reached from below)."""
    mu, tau, f, lx = 1.0, 1.0, 0.3, 6.0
    k = 1 / np.sqrt(mu * tau)
    amp = 1 / (np.cosh(k * lx / 2) + b * k * np.sinh(k * lx / 2))
    errs, hs = [], []
    for n in (16, 32, 64, 128):
        g = Grid(n, 3, dx=lx / n, x_boundary="slip")
        p = Params(mu=mu, tau=tau, side_slip=b)

        def op(w):  # w on the cell centres along x (where vz sits), as one column
            col = w[:, None]
            return (mu * second_difference(with_ghosts(col, 0, side_factors(g, p)), g.dx, 0) - col / tau)[:, 0]

        a = jax.jacfwd(op)(jnp.zeros(n))
        w = np.linalg.solve(np.asarray(a), -f * np.ones(n))
        x = g.x_centres()
        exact = f * tau * (1 - amp * np.cosh(k * (x - lx / 2)))
        errs.append(np.max(np.abs(w - exact)))
        hs.append(lx / n)
    local = np.log2(np.array(errs[:-1]) / np.array(errs[1:]))
    assert np.all(np.diff(local) > 0) and 1.93 <= local[-1] <= 2.05, (errs, local)


G8 = Grid(8, 8, x_boundary="slip", z_boundary="slip")
CFG = SolverConfig(method="rk3", periods=1, steps_per_period=40, save_periods=(0, 1))
S0 = initial_state(G8, 0.35, 1e-2, 3)


def test_gradient_with_respect_to_slip_lengths_matches_finite_differences():
    """d/d(side_slip, plate_slip) of the final kinetic energy through the solve."""

    @eqx.filter_jit
    def energy(side, plate):
        p = Params(gamma=2.5, side_slip=side, plate_slip=plate, lid_slip=0.5)
        st = solve_jit(S0, p, G8, CFG).state
        return jnp.sum(st.rho[-1][:-1] * st.vx[-1] ** 2) + jnp.sum(st.rho[-1][:, :-1] * st.vz[-1] ** 2)

    x0 = (1.3, 0.4)
    grad = jax.grad(energy, argnums=(0, 1))(*x0)
    for k, h in enumerate((1e-5, 1e-5)):
        xp, xm = list(x0), list(x0)
        xp[k] += h
        xm[k] -= h
        fd = (float(energy(*xp)) - float(energy(*xm))) / (2 * h)
        assert abs(float(grad[k])) > 1e-12  # the slip length does act on the flow
        np.testing.assert_allclose(float(grad[k]), fd, rtol=1e-6)


def test_sweep_over_side_slip_weakens_the_rolls():
    """A vmapped sweep over side_slip (b = 0 is bitwise the no-slip wall, test above): the rolls,
    driven by the side walls, weaken as the walls slip, and the sweep records the values."""
    g = Grid(8, 8, x_boundary="slip")
    res = sweep(g, Params(gamma=2.25), {"side_slip": [0.0, 1.0, 100.0]}, periods=8, average_periods=2, segments=2,
                progress=False, noise=1e-3, seed=1)
    assert res.ok.all()
    np.testing.assert_array_equal(res.values["side_slip"], [0.0, 1.0, 100.0])
    amp = res.amplitude
    assert amp[0] > amp[1] > amp[2] > 0, amp


# --- bad input: one line, before any compile -----------------------------------------------------
@pytest.mark.parametrize(
    "grid, params, match",
    [
        (Grid(6, 6), Params(side_slip=2.0), "side walls are no-slip"),
        (Grid(6, 6, z_boundary="free-slip"), Params(plate_slip=1.0), "plate is free-slip"),
        (Grid(6, 6, lid_boundary="slip"), Params(plate_slip=1.0, lid_slip=1.0), "plate is no-slip"),
        (Grid(6, 6, x_boundary="slip"), Params(side_slip=np.nan), "side_slip = nan: give a number"),
        (Grid(6, 6, z_boundary="slip"), Params(plate_slip=-1.0), "negative slip length on the plate is unstable"),
        (Grid(6, 6, lid_boundary="slip"), Params(lid_slip=-3.0), "negative slip length on the lid"),
        (Grid(6, 6, x_boundary="slip"), Params(side_slip=-0.5), r"\|b\| >= .* = 1\.118"),
    ],
)
def test_bad_slip_lengths_are_refused(grid, params, match):
    with pytest.raises(ValueError, match=match):
        check_params(params, grid)


def test_negative_side_slip_limit():
    """The stability bound of a negative side-wall slip length: the continuum one (coth) and the
    grid's sqrt(mu tau + h^2/4), whichever is larger; check_params enforces it."""
    assert negative_slip_limit(1.0, 1.0, 32.0) == pytest.approx(1.0, abs=1e-12)
    assert negative_slip_limit(4.0, 1.0, 4.0) == pytest.approx(2 / np.tanh(1.0))
    assert negative_slip_limit(1.0, 1.0, 32.0, h=1.0) == pytest.approx(np.sqrt(1.25))
    g = Grid(6, 6, x_boundary="slip")  # dx = 1: bound sqrt(1.25) = 1.118
    check_params(Params(side_slip=-1.12), g)
    with pytest.raises(ValueError):
        check_params(Params(side_slip=-1.1), g)


def test_discrete_wall_mode_grows_at_the_predicted_rate():
    """The largest eigenvalue of mu D2 - 1/tau with negative-slip ghosts is mu/(b^2 - h^2/4) - 1/tau
    (the wall mode s^-k) on a long grid: the basis of the bound above."""
    n, h, mu, tau, b = 64, 1.0, 1.0, 1.0, -1.6
    g = Grid(n, 3, dx=h, x_boundary="slip")
    p = Params(mu=mu, tau=tau, side_slip=b)
    op = lambda w: (mu * second_difference(with_ghosts(w[:, None], 0, side_factors(g, p)), h, 0) - w[:, None] / tau)[:, 0]  # noqa: E731
    lam = np.linalg.eigvals(np.asarray(jax.jacfwd(op)(jnp.zeros(n)))).real.max()
    assert lam == pytest.approx(mu / (b**2 - h**2 / 4) - 1 / tau, rel=1e-9)


def test_cli_slip_flags(tmp_path):
    from cli_helpers import run_cli

    bad = [
        ["--x-boundary", "slip=nan"],
        ["--x-boundary", "slip"],
        ["--z-boundary", "slip=-1"],
        ["--x-boundary", "slip=-0.2"],
        ["--lid-boundary", "periodic"],
    ]
    for flags in bad:
        out = tmp_path / "x.nc"
        code, _, err = run_cli(["run", "--nx", "6", "--nz", "6", "--periods", "2", "--average-periods", "1", "--out", str(out),
                                "--no-plot", *flags])
        assert code == 2 and len(err.strip().splitlines()) == 1 and ("slip" in err or "lid-boundary" in err), err
        assert not out.exists()
