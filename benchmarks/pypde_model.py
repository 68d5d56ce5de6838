"""Model B in py-pde (compiled numba backend): the general-purpose tool a user would pick instead.

The closest py-pde equivalent of jgran's scheme, on the same box, grid, step
and time integrator:

- `ModelBPDE`, a custom `pde.PDEBase` whose `make_evolution_rate` builds the
  right-hand side from py-pde's compiled Cartesian operators (`d_dx`, `d_dy`,
  `laplace`, each with its boundary condition); py-pde compiles it with numba.
  The state is a `FieldCollection` of scalar fields `rho`, `vx`, `vz` (py-pde's
  y axis is jgran's z) and a fourth field `gamma`, constant in space with zero
  rate: py-pde freezes every closure number into the compiled code, so carrying
  Gamma in the state is what lets one compiled stepper run every member of the
  sweep (a PDE object per Gamma would recompile 64 times).
  `fused=True` swaps in the same collocated scheme written as one hand-written
  numba loop over the cells (the best a py-pde user can do by hand; py-pde
  still compiles and runs it, and the two variants agree to rounding).
- `Bosh3Solver`, a fixed-step py-pde solver (subclass of py-pde's explicit
  solver) with the Bogacki-Shampine RK3 stages of `diffrax.Bosh3`: three
  right-hand sides per step, like jgran (py-pde ships Euler and RK4/RKF45).

How it differs from jgran's scheme (it cannot be identical: py-pde grids are
cell-centred, collocated):

- every field sits at cell centres; jgran staggers vx, vz on the faces (MAC);
- the pressure term -(T/rho) grad rho and the mass-flux divergence are centred
  differences over 2 dx (jgran: compact differences over dx across a face), so
  a cell-by-cell checkerboard of rho is invisible to the pressure term here;
- the walls: velocities take py-pde's Dirichlet condition `value: 0` at the wall
  face (ghost = -interior, for the normal component too, where jgran stores
  the normal velocity exactly on the wall); rho takes `derivative: 0`; the mass
  flux rho v takes `value: 0`, so the discrete total mass is still conserved
  exactly (the ghost fluxes telescope away);
- V0 is evaluated at the cell-centre density (jgran: at the face density);
- no time integrals of rho and rho v are carried (jgran carries them for the
  exact period averages), so py-pde does a little less work per step;
- one member per call: the sweep is a Python loop over Gamma of compiled
  steppers, 32 x 32 cells each; numba compiles with py-pde's default fastmath
  flags, and py-pde does not multithread grids this small.
"""

from __future__ import annotations

import math
import time

import numpy as np

import pde
from pde import CartesianGrid, FieldCollection, PDEBase, ScalarField
from pde.solvers.base import SolverBase

# Boundary conditions (py-pde notation; every wall the same).
BC_VELOCITY = {"value": 0}       # no-slip: zero velocity on the wall face
BC_RHO = {"derivative": 0}       # no flux of density by diffusion-like terms
BC_FLUX = {"value": 0}           # zero mass flux through every wall


def make_operator(grid, name, bc, backend, dtype):
    """`grid.make_operator`, bypassing py-pde 0.59's operator cache.

    That cache (on the backend, keyed by `hash_mutable` of the arguments) can
    return an operator built for a *different* boundary condition on the same
    grid: here `d_dx` with `derivative: 0` was handed back for `d_dx` with
    `value: 0`, which silently broke mass conservation. Emptying the cache
    before each call avoids it.
    """
    caches = getattr(backend, "_cache_methods", None)
    if caches is not None:
        caches.pop("make_operator", None)
    return grid.make_operator(name, bc=bc, backend=backend, dtype=dtype)


class ModelBPDE(PDEBase):
    """Model B (eqs. 1-4) on collocated cell centres; state = (rho, vx, vz, gamma)."""

    explicit_time_dependence = True

    def __init__(self, omega=1.0, tau=1.0, mu=1.0, te=2.0, rho_c=0.501, beta=2.0 / 3.0, fused=False):
        super().__init__()
        self.fused = bool(fused)
        self.omega, self.tau, self.mu, self.te = float(omega), float(tau), float(mu), float(te)
        self.rho_c, self.beta = float(rho_c), float(beta)
        self.check_implementation = False

    def get_state(self, grid: CartesianGrid, rho, gamma: float) -> FieldCollection:
        fields = [
            ScalarField(grid, np.asarray(rho, dtype=float), label="rho"),
            ScalarField(grid, 0.0, label="vx"),
            ScalarField(grid, 0.0, label="vz"),
            ScalarField(grid, float(gamma), label="gamma"),
        ]
        return FieldCollection(fields)

    def make_evolution_rate(self, state: FieldCollection, backend):
        if self.fused and backend.name == "numba":
            return self._make_fused_rate(state)
        grid = state.grid
        dt = state.dtype
        # BC_FLUX equals BC_VELOCITY, so the velocity operators also serve the fluxes
        d_dx_rho = make_operator(grid, "d_dx", BC_RHO, backend, dt)
        d_dz_rho = make_operator(grid, "d_dy", BC_RHO, backend, dt)
        d_dx_v = make_operator(grid, "d_dx", BC_VELOCITY, backend, dt)
        d_dz_v = make_operator(grid, "d_dy", BC_VELOCITY, backend, dt)
        lap_v = make_operator(grid, "laplace", BC_VELOCITY, backend, dt)
        assert len({id(f) for f in (d_dx_rho, d_dz_rho, d_dx_v, d_dz_v, lap_v)}) == 5
        omega, tau, mu, te, rho_c, beta = self.omega, self.tau, self.mu, self.te, self.rho_c, self.beta

        def pde_rhs(state_data, t=0.0):
            rho = state_data[0]
            vx = state_data[1]
            vz = state_data[2]
            gamma = state_data[3]
            out = np.empty_like(state_data)
            out[0] = -d_dx_v(rho * vx) - d_dz_v(rho * vz)
            forcing = -1.0 + gamma * math.sin(omega * t)
            u = rho_c - rho
            v0 = np.where(u > 0.0, np.power(np.where(u > 0.0, u, 1.0), beta), 0.0)
            out[1] = -vx * d_dx_v(vx) - vz * d_dz_v(vx) - te / rho * d_dx_rho(rho) + mu * lap_v(vx)
            out[2] = (-vx * d_dx_v(vz) - vz * d_dz_v(vz) - te / rho * d_dz_rho(rho)
                      + (v0 * forcing - vz) / tau + mu * lap_v(vz))
            out[3] = 0.0
            return out

        return pde_rhs

    def _make_fused_rate(self, state: FieldCollection):
        """The same collocated scheme as one hand-written numba loop over the cells (best case)."""
        import numba as nb

        nx, nz = state.grid.shape
        dx, dz = state.grid.discretization
        omega, tau, mu, te, rho_c, beta = self.omega, self.tau, self.mu, self.te, self.rho_c, self.beta

        @nb.njit(fastmath=True)
        def pad(a, sign, p):
            """Ghost cells: sign * the adjacent interior value on all four walls (corners unused)."""
            p[1:-1, 1:-1] = a
            p[0, 1:-1] = sign * a[0]
            p[-1, 1:-1] = sign * a[-1]
            p[1:-1, 0] = sign * a[:, 0]
            p[1:-1, -1] = sign * a[:, -1]

        def pde_rhs(state_data, t=0.0):
            rho = state_data[0]
            vx = state_data[1]
            vz = state_data[2]
            gamma = state_data[3]
            r = np.empty((nx + 2, nz + 2))
            u = np.empty((nx + 2, nz + 2))
            w = np.empty((nx + 2, nz + 2))
            fx = np.empty((nx + 2, nz + 2))
            fz = np.empty((nx + 2, nz + 2))
            pad(rho, 1.0, r)
            pad(vx, -1.0, u)
            pad(vz, -1.0, w)
            pad(rho * vx, -1.0, fx)
            pad(rho * vz, -1.0, fz)
            s = math.sin(omega * t)
            out = np.empty_like(state_data)
            for i in range(1, nx + 1):
                for j in range(1, nz + 1):
                    ro, uu, ww = r[i, j], u[i, j], w[i, j]
                    out[0, i - 1, j - 1] = -(fx[i + 1, j] - fx[i - 1, j]) / (2 * dx) - (fz[i, j + 1] - fz[i, j - 1]) / (2 * dz)
                    lap_u = (u[i + 1, j] - 2 * uu + u[i - 1, j]) / dx**2 + (u[i, j + 1] - 2 * uu + u[i, j - 1]) / dz**2
                    lap_w = (w[i + 1, j] - 2 * ww + w[i - 1, j]) / dx**2 + (w[i, j + 1] - 2 * ww + w[i, j - 1]) / dz**2
                    out[1, i - 1, j - 1] = (-uu * (u[i + 1, j] - u[i - 1, j]) / (2 * dx)
                                            - ww * (u[i, j + 1] - u[i, j - 1]) / (2 * dz)
                                            - te / ro * (r[i + 1, j] - r[i - 1, j]) / (2 * dx) + mu * lap_u)
                    d = rho_c - ro
                    v0 = d**beta if d > 0.0 else 0.0
                    forcing = -1.0 + gamma[i - 1, j - 1] * s
                    out[2, i - 1, j - 1] = (-uu * (w[i + 1, j] - w[i - 1, j]) / (2 * dx)
                                            - ww * (w[i, j + 1] - w[i, j - 1]) / (2 * dz)
                                            - te / ro * (r[i, j + 1] - r[i, j - 1]) / (2 * dz)
                                            + (v0 * forcing - ww) / tau + mu * lap_w)
            out[3] = 0.0
            return out

        return pde_rhs

    def evolution_rate(self, state: FieldCollection, t: float = 0) -> FieldCollection:
        """NumPy path (py-pde requires it): the same function with numpy-backend operators."""
        from pde.backends import get_backend

        f = self.make_evolution_rate(state, get_backend("numba"))
        out = state.copy()
        out.data[...] = f(state.data, t)
        return out


class Bosh3Solver(SolverBase):
    """Fixed-step Bogacki-Shampine RK3 (the stages of diffrax.Bosh3), compiled by py-pde's backend."""

    name = "bosh3"

    def _make_single_step_fixed_dt(self, state, dt: float):
        rhs = self.backend.make_pde_rhs(self.pde, state)

        def single_step(state_data, t):
            k1 = rhs(state_data, t)
            k2 = rhs(state_data + (0.5 * dt) * k1, t + 0.5 * dt)
            k3 = rhs(state_data + (0.75 * dt) * k2, t + 0.75 * dt)
            # in place: py-pde's compiled loop keeps the array it passed in
            state_data += dt * ((2.0 / 9.0) * k1 + (1.0 / 3.0) * k2 + (4.0 / 9.0) * k3)
            return state_data

        return single_step


def make_grid(nx=32, nz=32, dx=1.0):
    return CartesianGrid([[0.0, nx * dx], [0.0, nz * dx]], [nx, nz], periodic=False)


class Sweep:
    """One compiled py-pde stepper, run member by member over a batch of Gamma."""

    def __init__(self, nx=32, nz=32, steps_per_period=26, omega=1.0, fused=False, **params):
        self.grid = make_grid(nx, nz)
        self.eq = ModelBPDE(omega=omega, fused=fused, **params)
        self.dt = 2 * math.pi / omega / steps_per_period
        self.period = 2 * math.pi / omega
        self.spp = steps_per_period
        self.solver = Bosh3Solver(self.eq, backend="numba")
        self._stepper = None

    def compile(self, rho0):
        """Build (and numba-compile) the stepper; returns the seconds it took, first step included."""
        t = time.perf_counter()
        state = self.eq.get_state(self.grid, rho0, 1.0)
        self._stepper = self.solver.make_stepper(state, dt=self.dt)
        self._stepper(state, 0.0, self.dt)  # first call: numba compiles the inner loop
        return time.perf_counter() - t

    def run(self, rho0, gammas, periods):
        """Integrate every member from rho0 (v = 0) for `periods`; returns final (B, 4, nx, nz) data."""
        if self._stepper is None:
            self.compile(rho0)
        out = []
        for g in gammas:
            state = self.eq.get_state(self.grid, rho0, float(g))
            self._stepper(state, 0.0, periods * self.period)
            out.append(state.data.copy())
        return np.stack(out)


def check(periods=3, n=32):
    """Both variants: finite, mass conserved, equal to each other; and how far from jgran's (different) scheme."""
    import jax.numpy as jnp

    import jgran
    from jgran import SolverConfig, solve_batch

    grid = jgran.Grid(n, n)
    state0 = jgran.initial_state(grid, noise=1e-2, seed=1)
    gammas = np.array([0.5, 2.25, 3.5])
    rho0 = np.asarray(state0.rho)
    sol = solve_batch(state0, jgran.Params(gamma=jnp.asarray(gammas)), grid,
                      SolverConfig(method="rk3", periods=periods, steps_per_period=26, save_periods=(0, periods)))
    rho_j = np.asarray(sol.state.rho[:, -1])
    mass0 = rho0.sum()
    ok = True
    results = {}
    for fused in (False, True):
        sw = Sweep(n, n, fused=fused)
        name = "fused loop" if fused else "operators"
        print(f"py-pde {pde.__version__} ({name}): compile {sw.compile(rho0):.2f} s")
        t = time.perf_counter()
        data = sw.run(rho0, gammas, periods)
        print(f"  run of {len(gammas)} members x {periods} periods: {time.perf_counter() - t:.2f} s")
        results[fused] = data
        for b, g in enumerate(gammas):
            rho = data[b, 0]
            drift = abs(rho.sum() - mass0) / mass0
            moved = np.max(np.abs(rho - rho0)) / np.max(rho0)
            diff = np.max(np.abs(rho - rho_j[b])) / np.max(np.abs(rho_j[b]))
            fin = np.all(np.isfinite(data[b]))
            print(f"  Gamma {g}: finite {fin}, mass drift {drift:.1e}, rho moved {moved:.2e}, "
                  f"max|rho_pypde - rho_jgran|/max rho = {diff:.2e} (different spatial scheme)")
            ok &= bool(fin and drift < 1e-10 and moved > 1e-3)
    same = np.max(np.abs(results[True] - results[False])) / np.max(np.abs(results[False]))
    print(f"operators vs fused loop: max relative difference {same:.2e}")
    return ok and same < 1e-9


if __name__ == "__main__":
    raise SystemExit(0 if check() else 1)
