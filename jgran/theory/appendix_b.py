"""Appendix B solved: the small-Gamma bouncing response of the non-uniform fixed bed.

The paper (Appendix B) linearises model B about the non-uniform fixed bed
rho0(z) of eq. 7 for a z-only response

    rho = rho0(z) + rho0'(z) s(z) e^{i w t},    v_z = v(z) e^{i w t},

and arrives at (B-5, B-6), with Q(z) = -rho0'/rho0 = V0(rho0)/(tau T):

    -i w Q s + (d/dz - Q) v = 0                                   (B-5)
    -T Q ds/dz + (i w + 1/tau - mu d^2/dz^2) v = T Gamma Q        (B-6)

It leaves them unsolved. Re-derived here from eqs. 1-4 (checked, not assumed):
continuity gives (B-5) exactly; in the z equation the term -V0'(rho0) rho1/tau
and the part T Q' s of the pressure term -T d_z(rho1/rho0) = T (Q s)' cancel
exactly (both equal (V0(rho0))' s / tau), which leaves (B-6). So (B-5, B-6)
are the consistent linearisation, with Q = V0/(tau T) (docs/paper-notes.md item 1:
the paper's Q = -V/(tau c0^2) is the same thing with V = -V0 at Gamma = 0).

Forcing and phase: the forcing of eq. 4 is Gamma V0 sin(w t)/tau = T Gamma Q sin(w t);
the equations are real-linear, so the physical response to it is
v_z(z, t) = Im[v(z) e^{i w t}] with v the solution of (B-5, B-6) as printed
(right-hand side T Gamma Q). Its complex Fourier coefficient in the convention
v_z = Re[c e^{i w t}] is c = -i v.

Boundary conditions. The box has a rigid lid, so v = 0 at the lid z = Lz
(the paper's z -> infinity condition does not apply). At the plate v = 0. With
the cutoff law the bed is locked (rho0 = rho_c, Q = 0) below a height z_L:
there (B-5) reads v' = 0, so v = 0 in the whole locked layer, and (B-1) carries
no density change there (rho0' = 0). The problem is then posed on the
fluidised part [z_L, Lz] with v(z_L) = 0 = v(Lz). z_L is a regular singular
point: Q ~ (z - z_L)^2, Q'/Q ~ 2/(z - z_L), and the local solutions are
v ~ 1 and v ~ (z - z_L)^(1 + c), c = 2T/(T + i w mu), so v(z_L) = 0 selects
one and v' -> 0 at z_L by itself (the viscous stress is continuous into the
locked layer). s itself is singular there (s ~ (z - z_L)^(c - 2)) while the
density change rho1 = rho0' s -> 0, so the unknowns used are w = Q s
(= -rho1/rho0, regular) and v:

    -i w_ w + v' - Q v = 0
    -T w' + T (Q'/Q) w + (i w_ + 1/tau) v - mu v'' = T Gamma Q,    Q'/Q = -V0'(rho0) rho0/(tau T),

(w_ the frequency), Chebyshev collocation on [z_L, Lz] (Gauss-Lobatto points):
the first equation at every point, the second at interior points, v = 0 at
both ends. A second, independent formulation (the single 2nd-order equation
for v after eliminating s) is provided as a check.

Laws without a locking density (long tail, smoothed cutoff): z_L = 0 and the
plate condition v(0) = 0 closes the problem.

`column_response` computes the same thing from the PDE itself: the exact
time-periodic state of a one-column box (nx = 3, free-slip side walls, so the
solution is x-independent) by Newton-shooting on the period map
(`jgran.analysis.floquet`), and the first Fourier harmonic of v_z on the z-faces.
"""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np

from ..theory.fixed_bed import fixed_bed_profile
from ..core.grid import Grid
from ..core.laws import CutoffLaw
from ..core.params import Params
from ..core.state import State


def chebyshev(n: int, a: float, b: float):
    """n + 1 Chebyshev-Gauss-Lobatto points on [a, b] (ascending) and the differentiation matrix."""
    k = np.arange(n + 1)
    x = -np.cos(np.pi * k / n)  # ascending on [-1, 1]
    c = np.where((k == 0) | (k == n), 2.0, 1.0) * (-1.0) ** k
    X = np.tile(x, (n + 1, 1)).T
    dX = X - X.T
    D = np.outer(c, 1.0 / c) / (dX + np.eye(n + 1))
    D = D - np.diag(D.sum(axis=1))
    z = a + (b - a) * (x + 1) / 2
    return z, D * (2.0 / (b - a))


def barycentric_interpolate(z_nodes, f_nodes, z_out):
    """Interpolate Chebyshev-Lobatto nodal values to points z_out (barycentric formula)."""
    n = len(z_nodes) - 1
    w = (-1.0) ** np.arange(n + 1)
    w[0] *= 0.5
    w[-1] *= 0.5
    z_out = np.atleast_1d(np.asarray(z_out, dtype=float))
    diff = z_out[:, None] - z_nodes[None, :]
    exact = np.isclose(diff, 0.0, atol=1e-14)
    diff = np.where(exact, 1.0, diff)
    tmp = w / diff
    out = (tmp @ f_nodes) / tmp.sum(axis=1)
    rows, cols = np.nonzero(exact)
    out[rows] = f_nodes[cols]
    return out


_BEDS: dict = {}


def _law_key(law):
    leaves = [float(np.asarray(x)) for x in jax.tree_util.tree_leaves(law)]
    return (type(law).__name__, tuple(leaves), repr(getattr(law, "voids", None)))


class FixedBed:
    """The fixed bed rho0(z) of `jgran.theory.fixed_bed` (eq. 7 read as d_z ln rho = -V0/(tau T)), densely.

    `jgran.theory.fixed_bed.fixed_bed_profile` fixes the lid density by the mass
    constraint; from it, ln rho0 is integrated down once more with
    scipy's DOP853 (rtol 1e-12) with dense output, so that rho0 and the locked
    edge z_L can be had at any height without repeating the bisection.
    Cached per (law, tau, T, Lz, mean density).
    """

    def __init__(self, law, tau, te, lz, mean_density):
        from scipy.integrate import solve_ivp

        self.law, self.tau, self.te, self.lz = law, float(tau), float(te), float(lz)
        self.mean_density = float(mean_density)
        z, rho = fixed_bed_profile(law, tau, te, lz, mean_density, z=np.linspace(0.0, self.lz, 65))
        self.reference = (z, rho)
        law_np = jax.jit(lambda r: law(r))

        def f(zz, s):
            return [-float(law_np(jnp.exp(s[0]))) / (self.tau * self.te)]

        self.cutoff = isinstance(law, CutoffLaw) and (law.smoothing is None or float(law.smoothing) == 0.0)
        events = None
        if self.cutoff:
            rho_c = float(law.rho_c)

            def near_lock(zz, s):
                return rho_c - np.exp(s[0]) - 1e-8

            near_lock.terminal = False
            events = [near_lock]
        sol = solve_ivp(f, (self.lz, 0.0), [np.log(rho[-1])], method="DOP853", rtol=1e-12, atol=1e-14,
                        dense_output=True, events=events, max_step=self.lz / 64)
        self._sol = sol
        self.z_lock = 0.0
        if self.cutoff and len(sol.t_events[0]):
            z1 = float(sol.t_events[0][0])
            beta = float(law.beta)
            rho1 = float(np.exp(sol.sol(z1)[0]))
            u = (float(law.rho_c) - rho1) ** (1 - beta)
            du = (1 - beta) * rho1 / (self.tau * self.te)  # d/dz (rho_c - rho)^(1 - beta), linear at the edge
            self.z_lock = max(float(z1 - u / du), 0.0)
        elif law.cutoff is not None and not self.cutoff:
            v0 = np.asarray(law(jnp.asarray(rho)))
            if not np.all(v0 > 0):
                raise ValueError("this law has a locked layer but no edge formula; use CutoffLaw or a law without cutoff")
        # agreement with jgran.theory.fixed_bed on its own points (above the edge; below it rho0 = rho_c)
        above = z >= self.z_lock
        self.reference_error = float(np.max(np.abs(self.rho(z[above]) - rho[above]) / rho[above]))

    def rho(self, z):
        z = np.asarray(z, dtype=float)
        out = np.exp(self._sol.sol(np.clip(z, 0.0, self.lz))[0])
        if self.cutoff:
            out = np.where(z <= self.z_lock, float(self.law.rho_c), np.minimum(out, float(self.law.rho_c)))
        return out

    @classmethod
    def cached(cls, law, tau, te, lz, mean_density):
        key = (_law_key(law), float(tau), float(te), float(lz), float(mean_density))
        if key not in _BEDS:
            _BEDS[key] = cls(law, tau, te, lz, mean_density)
        return _BEDS[key]


def locked_edge(law, tau, te, lz, mean_density) -> float:
    """Height z_L of the top of the locked layer of the fixed bed (0 if none).

    For the cutoff law (no smoothing) u = (rho_c - rho0)^(1 - beta) is linear in
    z at the edge (u' = (1 - beta) rho0/(tau T)), so z_L is found by extrapolating
    u to zero from the height where rho_c - rho0 = 1e-8.
    """
    return FixedBed.cached(law, tau, te, lz, mean_density).z_lock


@dataclasses.dataclass
class AppendixBSolution:
    """The solution of (B-5, B-6) on the Chebyshev points of [z_lock, lz]."""

    z: np.ndarray
    rho0: np.ndarray
    q: np.ndarray
    v: np.ndarray  # complex amplitude of v_z (phys. v_z = Im[v e^{iwt}])
    w: np.ndarray  # Q s = -rho1/rho0
    s: np.ndarray  # displacement of (B-1), NaN where Q = 0
    rho1: np.ndarray  # complex amplitude of the density change, rho0' s = -rho0 w
    z_lock: float
    lz: float
    gamma: float
    omega: float
    system_residual: float  # |A x - b| / |b| of the collocation system
    d: np.ndarray  # differentiation matrix (for checks)

    def coefficient(self, z_out):
        """Complex Fourier coefficient c(z) of v_z = Re[c e^{iwt}] at heights z_out (0 in the locked layer)."""
        z_out = np.asarray(z_out, dtype=float)
        out = np.zeros(z_out.shape, complex)
        inside = z_out >= self.z_lock
        out[inside] = -1j * barycentric_interpolate(self.z, self.v, z_out[inside])
        return out

    def b5_b6_residuals(self, te: float, tau: float, mu: float) -> tuple[float, float]:
        """Residuals of the printed (B-5) and (B-6) in (s, v) at the interior points, relative to
        the size of their terms (s' by the Chebyshev derivative of s = w/Q)."""
        D = self.d
        inner = slice(1, -1)
        v, s, q = self.v, self.s, self.q
        dv = D @ v
        r5 = -1j * self.omega * q * s + dv - q * v
        scale5 = np.abs(dv) + np.abs(q * v) + np.abs(self.omega * q * s)
        # s' on interior points: differentiate w/Q with w, Q regular -> (w' Q - w Q')/Q^2
        w = self.w
        dw = D @ w
        dq = D @ q
        with np.errstate(divide="ignore", invalid="ignore"):
            ds = np.where(q > 0, (dw * q - w * dq) / np.where(q > 0, q, 1.0) ** 2, np.nan)
        lhs6 = -te * q * ds + (1j * self.omega + 1 / tau) * v - mu * (D @ (D @ v))
        rhs6 = te * self.gamma * q
        r6 = lhs6 - rhs6
        scale6 = np.abs(te * q * ds) + np.abs(v) * (self.omega + 1 / tau) + np.abs(mu * (D @ (D @ v))) + np.abs(rhs6)
        return float(np.max(np.abs(r5[inner]) / np.max(scale5[inner]))), float(
            np.max(np.abs(r6[inner]) / np.max(scale6[inner]))
        )


def _profile_and_q(law, tau, te, lz, mean_density, z):
    rho0 = FixedBed.cached(law, tau, te, lz, mean_density).rho(z)
    v0 = np.asarray(law(jnp.asarray(rho0)))
    dv0 = np.asarray(jax.vmap(jax.grad(lambda r: law(r)))(jnp.asarray(rho0)))
    q = v0 / (tau * te)
    q_ratio = -dv0 * rho0 / (tau * te)  # Q'/Q
    return rho0, q, q_ratio


def solve_appendix_b(law, *, gamma, tau=1.0, te=2.0, mu=1.0, omega=1.0, lz=32.0, mean_density=0.35,
                     n: int = 96, formulation: str = "system") -> AppendixBSolution:
    """Solve (B-5, B-6) by Chebyshev collocation on [z_L, Lz] with v = 0 at both ends.

    `formulation`: ``"system"`` (w = Q s and v, both equations) or ``"scalar"``
    (the 2nd-order equation for v alone,
    (iT/w - mu) v'' - (iT/w)(Q + Q'/Q) v' + (iw + 1/tau) v = T Gamma Q, then w = (v' - Q v)/(iw)).
    """
    tau, te, mu, omega, gamma, lz = (float(a) for a in (tau, te, mu, omega, gamma, lz))
    z_lock = locked_edge(law, tau, te, lz, mean_density)
    z, D = chebyshev(n, z_lock, lz)
    rho0, q, qr = _profile_and_q(law, tau, te, lz, mean_density, z)
    if z_lock > 0:
        q[0], qr[0] = 0.0, 0.0  # the edge itself (its coefficients are not used except Q = 0 in B-5)
    N = n + 1
    I = np.eye(N)
    D2 = D @ D
    iw = 1j * omega
    if formulation == "system":
        A = np.zeros((2 * N, 2 * N), complex)
        b = np.zeros(2 * N, complex)
        # unknowns x = [w, v]
        A[:N, :N] = -iw * I
        A[:N, N:] = D - np.diag(q)
        A[N:, :N] = -te * D + te * np.diag(qr)
        A[N:, N:] = (iw + 1 / tau) * I - mu * D2
        b[N:] = te * gamma * q
        for row, col in ((N, N), (2 * N - 1, 2 * N - 1)):  # v = 0 at z_L and at the lid
            A[row] = 0.0
            A[row, col] = 1.0
            b[row] = 0.0
        x = np.linalg.solve(A, b)
        res = float(np.linalg.norm(A @ x - b) / np.linalg.norm(b))
        w, v = x[:N], x[N:]
    elif formulation == "scalar":
        a2 = 1j * te / omega - mu
        A = a2 * D2 - np.diag(1j * te / omega * (q + qr)) @ D + (iw + 1 / tau) * I
        b = te * gamma * q.astype(complex)
        for row in (0, N - 1):
            A[row] = 0.0
            A[row, row] = 1.0
            b[row] = 0.0
        v = np.linalg.solve(A, b)
        res = float(np.linalg.norm(A @ v - b) / np.linalg.norm(b))
        w = (D @ v - q * v) / iw
    else:
        raise ValueError("formulation must be 'system' or 'scalar'")
    with np.errstate(divide="ignore", invalid="ignore"):
        s = np.where(q > 0, w / q, np.nan)
    return AppendixBSolution(
        z=z, rho0=rho0, q=q, v=v, w=w, s=s, rho1=-rho0 * w, z_lock=z_lock, lz=lz, gamma=gamma, omega=omega,
        system_residual=res, d=D,
    )


# ----------------------------------------------------------------------------------------------
# the same response from the PDE (exact periodic state of a one-column box)
# ----------------------------------------------------------------------------------------------


@dataclasses.dataclass
class ColumnResponse:
    z_faces: np.ndarray  # interior z-faces (where v_z lives)
    coefficient: np.ndarray  # first harmonic c(z) of v_z = Re[c e^{iwt}] + ...
    mean: np.ndarray  # period mean of v_z
    second: np.ndarray  # |second harmonic|
    newton_residuals: list
    steps_per_period: int
    state: State


def column_state(law, tau, te, lz, mean_density, nz: int) -> tuple[Grid, State]:
    """A one-column box (nx = 3, free-slip side walls) holding the discrete fixed bed of the given mass."""
    grid = Grid(3, nz, dx=lz / nz, x_boundary="free-slip", z_boundary="no-slip")
    zc = grid.z_centres()
    rho = FixedBed.cached(law, tau, te, lz, mean_density).rho(zc)
    rho = rho * (mean_density * nz / rho.sum())  # exact discrete mass
    rho2 = np.tile(rho, (3, 1))
    st = State(rho=jnp.asarray(rho2), vx=jnp.zeros(grid.shapes["vx"]), vz=jnp.zeros(grid.shapes["vz"]))
    return grid, st


def column_response(law, *, gamma, tau=1.0, te=2.0, mu=1.0, omega=1.0, lz=32.0, mean_density=0.35, nz=32,
                    steps_per_period: int | None = None, spinup_periods: int = 60, relax_periods: int = 100,
                    method: str = "rk3", period_map=None) -> ColumnResponse:
    """First Fourier harmonic of v_z(z, t) in the exact periodic state of the PDE in one column.

    The column first relaxes at Gamma = 0 (`relax_periods`), then Newton-shooting
    finds the periodic state at `gamma`; v_z is sampled at every step of one
    period and its harmonics taken by the (spectrally exact) rectangle rule.
    """
    from ..analysis.floquet import PeriodMap, find_periodic_state
    from ..integrate.solve import choose_steps_per_period

    grid, st0 = column_state(law, tau, te, lz, mean_density, nz)
    params = Params(gamma=gamma, omega=omega, tau=tau, mu=mu, te=te, law=law)
    if period_map is not None:
        pm = period_map
        steps_per_period = pm.steps_per_period
    else:
        if steps_per_period is None:
            steps_per_period, _ = choose_steps_per_period(method, params, grid, st0)
        pm = PeriodMap(grid, steps_per_period, method)
    rest = Params(gamma=0.0, omega=omega, tau=tau, mu=mu, te=te, law=law)
    y = pm.iterate(pm.flatten(st0), rest, int(relax_periods)) if relax_periods else pm.flatten(st0)
    ps = find_periodic_state(pm, params, y, spinup_periods=spinup_periods, tol=1e-12)
    traj = pm.trajectory(jnp.asarray(ps.y), params)
    vz = np.asarray(traj.vz)[:-1, 1, :]  # (steps, nz - 1), middle column, t_k = k T / spp, k < spp
    t = np.arange(steps_per_period) * float(params.period) / steps_per_period
    e1 = np.exp(-1j * omega * t)
    c1 = 2.0 * (e1 @ vz) / steps_per_period
    c2 = 2.0 * (np.exp(-2j * omega * t) @ vz) / steps_per_period
    return ColumnResponse(
        z_faces=grid.z_faces()[1:-1], coefficient=c1, mean=vz.mean(axis=0), second=np.abs(c2),
        newton_residuals=ps.residuals, steps_per_period=int(steps_per_period), state=ps.state,
    )


def compare_with_pde(law, *, gammas=(0.05, 0.1), nz=32, n_cheb=96, **kw) -> dict:
    """Appendix B against the PDE column: relative max error of c(z)/Gamma for each Gamma."""
    from ..analysis.floquet import PeriodMap
    from ..integrate.solve import choose_steps_per_period

    phys = {k: kw[k] for k in ("tau", "te", "mu", "omega", "lz", "mean_density") if k in kw}
    args = {k: kw[k] for k in ("tau", "te", "mu", "omega", "lz", "mean_density", "method") if k in kw}
    grid, st0 = column_state(law, kw.get("tau", 1.0), kw.get("te", 2.0), kw.get("lz", 32.0),
                             kw.get("mean_density", 0.35), nz)
    pp = {k: kw[k] for k in ("tau", "te", "mu", "omega") if k in kw}
    spp = kw.get("steps_per_period") or choose_steps_per_period(
        kw.get("method", "rk3"), Params(gamma=max(gammas), law=law, **pp), grid, st0)[0]
    pm = PeriodMap(grid, spp, kw.get("method", "rk3"))
    rest = {k: kw[k] for k in ("spinup_periods", "relax_periods") if k in kw}
    out = []
    for g in gammas:
        sol = solve_appendix_b(law, gamma=g, n=n_cheb, **phys)
        col = column_response(law, gamma=g, nz=nz, period_map=pm, **args, **rest)
        cb = sol.coefficient(col.z_faces)
        err = float(np.max(np.abs(col.coefficient - cb)) / np.max(np.abs(cb)))
        out.append({
            "gamma": float(g),
            "max_rel_error": err,
            "amplitude_b": float(np.max(np.abs(cb))),
            "amplitude_pde": float(np.max(np.abs(col.coefficient))),
            "z_peak_b": float(col.z_faces[np.argmax(np.abs(cb))]),
            "z_peak_pde": float(col.z_faces[np.argmax(np.abs(col.coefficient))]),
            "second_harmonic_ratio": float(np.max(col.second) / np.max(np.abs(col.coefficient))),
            "newton_residuals": [float(r) for r in col.newton_residuals],
        })
    return {"nz": nz, "n_cheb": n_cheb, "z_lock": solve_appendix_b(law, gamma=1.0, n=8, **phys).z_lock, "cases": out}
