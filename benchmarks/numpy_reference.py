"""An independent NumPy implementation of jgran's model-B scheme, batched over Gamma.

This is "what a user writes first": plain vectorised NumPy, no JAX. It
implements exactly the discretisation of `jgran.core.model.rhs` (MAC grid, centred
2nd-order differences, flux-form continuity with zero wall fluxes, ghost
tangential velocities -u (no-slip) or +u (free-slip), face densities as
arithmetic means, V0 at the face density) and the fixed-step Bogacki-Shampine
RK3 of `diffrax.Bosh3` (first same as last: three new right-hand sides per step)::

    k1 = f(t, y)
    k2 = f(t + dt/2,   y + dt/2 k1)
    k3 = f(t + 3dt/4,  y + 3dt/4 k2)
    y1 = y + dt (2/9 k1 + 1/3 k2 + 4/9 k3)
    k4 = f(t + dt, y1)           (the next step's k1)

Like `jgran.integrate.solve.solve` it can also carry the time integrals of rho and of the
face mass fluxes (the integrand of the period averages) as extra state, so both
do the same work per step (`integrals=True`, the default).

Layout: the batch axis is *trailing* -- arrays are (nx, nz, B) -- which measured
faster than a leading batch (B, nx, nz) here (slices along x and z then move
contiguous runs of B values); `layout="leading"` is kept for the comparison.

Only the cutoff law (eq. 6) and the long-tail law (eq. 5) are implemented.
"""

from __future__ import annotations

import math

import numpy as np

_SIGN = {"no-slip": -1.0, "free-slip": 1.0}


class Model:
    """Model B on an nx x nz MAC grid for a batch of Gamma values (other parameters shared).

    **Arguments:**

    - `nx`, `nz`, `dx`, `dz`: the grid.
    - `gamma`: 1-D array of vibration strengths (the batch).
    - `omega`, `tau`, `mu`, `te`: shared scalars.
    - `law`: `("cutoff", rho_c, beta)` or `("longtail", alpha, beta)`.
    - `x_boundary`, `z_boundary`: `"no-slip"` or `"free-slip"`.
    - `layout`: `"trailing"` (arrays (nx, nz, B)) or `"leading"` ((B, nx, nz)).
    """

    def __init__(self, nx, nz, gamma, *, dx=1.0, dz=None, omega=1.0, tau=1.0, mu=1.0, te=2.0,
                 law=("cutoff", 0.501, 2.0 / 3.0), x_boundary="no-slip", z_boundary="no-slip",
                 layout="trailing", dtype=np.float64):
        self.nx, self.nz = int(nx), int(nz)
        self.dx = float(dx)
        self.dz = float(dx if dz is None else dz)
        self.omega, self.tau, self.mu, self.te = float(omega), float(tau), float(mu), float(te)
        self.law = law
        self.sx = _SIGN[x_boundary]  # ghost sign of vz beyond the side walls
        self.sz = _SIGN[z_boundary]  # ghost sign of vx beyond plate and lid
        self.layout = layout
        self.dtype = np.dtype(dtype)
        g = np.asarray(gamma, dtype=self.dtype).ravel()
        self.batch = g.size
        if layout == "trailing":
            self.ax, self.az = 0, 1
            self.gamma = g[None, None, :]
        elif layout == "leading":
            self.ax, self.az = 1, 2
            self.gamma = g[:, None, None]
        else:
            raise ValueError(f"layout = {layout!r}: choose trailing or leading")

    # ---- layout helpers ------------------------------------------------------
    def _sl(self, axis, start, stop):
        idx = [slice(None)] * 3
        idx[axis] = slice(start, stop)
        return tuple(idx)

    def _d(self, a, axis):
        """a[k+1] - a[k] along a spatial axis."""
        return a[self._sl(axis, 1, None)] - a[self._sl(axis, None, -1)]

    def _mean(self, a, axis):
        return 0.5 * (a[self._sl(axis, 1, None)] + a[self._sl(axis, None, -1)])

    def _pad_zero(self, a, axis):
        """Interior-face normal velocity -> all faces, zero on both walls."""
        pad = [(0, 0)] * 3
        pad[axis] = (1, 1)
        return np.pad(a, pad)

    def _ghost(self, a, axis, s):
        """Tangential velocity with one ghost row s*u at both ends of `axis`."""
        first = a[self._sl(axis, None, 1)]
        last = a[self._sl(axis, -1, None)]
        return np.concatenate([s * first, a, s * last], axis=axis)

    def _centred(self, a, axis, h):
        return (a[self._sl(axis, 2, None)] - a[self._sl(axis, None, -2)]) / (2.0 * h)

    def _second(self, a, axis, h):
        return (a[self._sl(axis, 2, None)] - 2.0 * a[self._sl(axis, 1, -1)] + a[self._sl(axis, None, -2)]) / h**2

    def v0(self, rho):
        kind, p1, p2 = self.law
        if kind == "cutoff":
            u = p1 - rho
            pos = u > 0
            return np.where(pos, np.power(np.where(pos, u, 1.0), p2), 0.0)
        if kind == "longtail":
            return p1 / (1.0 + p2 * rho**2)
        raise ValueError(f"law {kind!r} is not implemented here")

    # ---- shapes and states ---------------------------------------------------
    def shape(self, nx, nz):
        return (nx, nz, self.batch) if self.layout == "trailing" else (self.batch, nx, nz)

    def to_layout(self, a):
        """(B, nx, nz) or (nx, nz) array -> this model's layout, as a contiguous copy."""
        a = np.asarray(a, dtype=self.dtype)
        if a.ndim == 2:
            a = np.broadcast_to(a, (self.batch,) + a.shape)
        if self.layout == "trailing":
            a = np.moveaxis(a, 0, -1)
        return np.ascontiguousarray(a)

    def from_layout(self, a):
        """This model's layout -> (B, nx, nz)."""
        return np.moveaxis(a, -1, 0) if self.layout == "trailing" else a

    # ---- right-hand side -------------------------------------------------------
    def rhs(self, t, rho, vx, vz):
        """d(rho, vx, vz)/dt; also returns the face mass fluxes (the integrands of the integrals)."""
        ax, az, dx, dz = self.ax, self.az, self.dx, self.dz
        vx_w = self._pad_zero(vx, ax)            # (nx+1, nz)
        vz_w = self._pad_zero(vz, az)            # (nx, nz+1)
        vx_g = self._ghost(vx, az, self.sz)      # (nx-1, nz+2)
        vz_g = self._ghost(vz, ax, self.sx)      # (nx+2, nz-1)

        rho_x = self._mean(rho, ax)              # density on interior x-faces
        rho_z = self._mean(rho, az)              # density on interior z-faces
        jx = rho_x * vx
        jz = rho_z * vz
        drho = -self._d(self._pad_zero(jx, ax), ax) / dx - self._d(self._pad_zero(jz, az), az) / dz

        vz_on_x = self._mean(self._mean(vz_w, az), ax)
        dvx = (
            -vx * self._centred(vx_w, ax, dx)
            - vz_on_x * self._centred(vx_g, az, dz)
            - self.te / rho_x * self._d(rho, ax) / dx
            + self.mu * (self._second(vx_w, ax, dx) + self._second(vx_g, az, dz))
        )

        forcing = -1.0 + self.gamma * math.sin(self.omega * t)
        vx_on_z = self._mean(self._mean(vx_w, ax), az)
        dvz = (
            -vx_on_z * self._centred(vz_g, ax, dx)
            - vz * self._centred(vz_w, az, dz)
            - self.te / rho_z * self._d(rho, az) / dz
            + (self.v0(rho_z) * forcing - vz) / self.tau
            + self.mu * (self._second(vz_g, ax, dx) + self._second(vz_w, az, dz))
        )
        return drho, dvx, dvz, jx, jz

    # ---- time stepping -----------------------------------------------------------
    def _f(self, t, y, integrals):
        rho, vx, vz = y[:3]
        drho, dvx, dvz, jx, jz = self.rhs(t, rho, vx, vz)
        return (drho, dvx, dvz, rho, jx, jz) if integrals else (drho, dvx, dvz)

    def integrate(self, rho, vx, vz, ts, integrals=True):
        """Bosh3 over the step times `ts` (len n+1).

        **Arguments:** `rho`, `vx`, `vz` in this model's layout (see `to_layout`);
        `ts` the step times (as jgran's `StepTo` grid); `integrals`: also carry
        the time integrals of rho, jx, jz.

        **Returns:** the final `(rho, vx, vz)` and, with `integrals`, `(I_rho, I_jx, I_jz)`.
        """
        y = [rho, vx, vz]
        if integrals:
            y += [np.zeros_like(rho), np.zeros_like(vx), np.zeros_like(vz)]
        ts = np.asarray(ts, dtype=float)
        k1 = self._f(ts[0], y, integrals)
        for n in range(len(ts) - 1):
            t, dt = ts[n], ts[n + 1] - ts[n]
            k2 = self._f(t + 0.5 * dt, [a + (0.5 * dt) * b for a, b in zip(y, k1)], integrals)
            k3 = self._f(t + 0.75 * dt, [a + (0.75 * dt) * b for a, b in zip(y, k2)], integrals)
            y = [a + dt * ((2.0 / 9.0) * b1 + (1.0 / 3.0) * b2 + (4.0 / 9.0) * b3)
                 for a, b1, b2, b3 in zip(y, k1, k2, k3)]
            k1 = self._f(ts[n + 1], y, integrals)  # FSAL: k4 of this step is k1 of the next
        return (tuple(y[:3]), tuple(y[3:])) if integrals else (tuple(y), ())


def step_times(t0, period, periods, steps_per_period):
    """The fixed step grid jgran's solve uses (`diffrax.StepTo`)."""
    n = periods * steps_per_period
    return t0 + period * (np.arange(n + 1) / steps_per_period)


def check_against_jgran(periods=3, nx=32, nz=32, batch=4, layout="trailing", verbose=True):
    """Run the NumPy scheme and jgran's `solve_batch` side by side; return the max relative differences."""
    import jax.numpy as jnp

    import jgran
    from jgran import SolverConfig, choose_steps_per_period, solve_batch

    grid = jgran.Grid(nx, nz)
    state0 = jgran.initial_state(grid, mean_density=0.35, noise=1e-2, seed=1)
    gammas = np.linspace(0.25, 3.5, batch)
    params = jgran.Params(gamma=jnp.asarray(gammas))
    spp = max(choose_steps_per_period("rk3", jgran.Params(gamma=float(g)), grid, state0)[0] for g in gammas)
    config = SolverConfig(method="rk3", periods=periods, steps_per_period=spp, save_periods=(0, periods))
    sol = solve_batch(state0, params, grid, config)

    model = Model(nx, nz, gammas, layout=layout)
    period = 2 * math.pi
    (rho, vx, vz), (irho, ijx, ijz) = model.integrate(
        model.to_layout(state0.rho), model.to_layout(state0.vx), model.to_layout(state0.vz),
        step_times(0.0, period, periods, spp), integrals=True)
    out = {}
    for name, a, b in (
        ("rho", rho, sol.state.rho[:, -1]), ("vx", vx, sol.state.vx[:, -1]), ("vz", vz, sol.state.vz[:, -1]),
        ("int_rho", irho, sol.integrals.rho[:, -1]), ("int_jx", ijx, sol.integrals.jx[:, -1]),
        ("int_jz", ijz, sol.integrals.jz[:, -1]),
    ):
        a = model.from_layout(a)
        b = np.asarray(b)
        out[name] = float(np.max(np.abs(a - b)) / max(np.max(np.abs(b)), 1e-300))
    if verbose:
        print(f"numpy ({layout}) vs jgran solve_batch, {nx}x{nz}, batch {batch}, {periods} periods, "
              f"{spp} steps/period: max relative difference " + ", ".join(f"{k} {v:.2e}" for k, v in out.items()))
    return out


def check_against_loop_reference(seed=0):
    """The vectorised RHS against the loop-by-loop NumPy reference of tests/ (tiny grids, both wall kinds)."""
    import sys
    from pathlib import Path

    sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests"))
    from reference_numpy import cutoff_v0, rhs_numpy

    worst = 0.0
    rng = np.random.default_rng(seed)
    for nx, nz, dx, dz in ((7, 5, 0.9, 1.3), (4, 6, 1.1, 0.7)):
        for xb in ("no-slip", "free-slip"):
            for zb in ("no-slip", "free-slip"):
                rho = rng.uniform(0.05, 0.6, (nx, nz))
                vx = 0.3 * rng.standard_normal((nx - 1, nz))
                vz = 0.3 * rng.standard_normal((nx, nz - 1))
                kw = dict(omega=1.3, tau=0.8, mu=0.7, te=2.0)
                ref = rhs_numpy(0.37, rho, vx, vz, dx=dx, dz=dz, gamma=2.25, v0=cutoff_v0(), x_wall=xb, z_wall=zb, **kw)
                for layout in ("trailing", "leading"):
                    m = Model(nx, nz, [2.25], dx=dx, dz=dz, x_boundary=xb, z_boundary=zb, layout=layout, **kw)
                    got = m.rhs(0.37, m.to_layout(rho), m.to_layout(vx), m.to_layout(vz))[:3]
                    for a, b in zip(got, ref):
                        worst = max(worst, float(np.max(np.abs(m.from_layout(a)[0] - b)) / np.max(np.abs(b))))
    print(f"vectorised RHS vs tests/reference_numpy.py loops (2 grids, 4 wall combinations, 2 layouts): "
          f"max relative difference {worst:.2e}")
    return worst


if __name__ == "__main__":
    import argparse

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--periods", type=int, default=3)
    ap.add_argument("--n", type=int, default=32)
    ap.add_argument("--batch", type=int, default=4)
    args = ap.parse_args()
    worst = check_against_loop_reference()
    for layout in ("trailing", "leading"):
        worst = max(worst, max(check_against_jgran(args.periods, args.n, args.n, args.batch, layout).values()))
    print("PASS" if worst < 1e-10 else "FAIL", f"(worst {worst:.2e}, tolerance 1e-10)")
    raise SystemExit(0 if worst < 1e-10 else 1)
