"""Choice of a stable fixed time step, from the linearised scheme (host side, before any compile).

About a state of density rho0 and speed |v| <= v_max, a Fourier mode of the
staggered scheme with discrete wavenumber k (k^2 = 4 sin^2(th_x/2)/dx^2 +
4 sin^2(th_z/2)/dz^2; staggered gradient times divergence and the 5-point
Laplacian share this symbol) obeys, for (rho_k, v_k),

    lambda^2 + B lambda + T k^2 = 0,    B = mu k^2 + 1/tau,

the shear (divergence-free) modes decay at lambda = -B, and centred advection
by a speed up to v_max shifts each by i v_max (sin th_x/dx + sin th_z/dz). The step is
stable when |R(dt lambda)| <= 1 for every such lambda, R being the method's
stability polynomial (Euler 1 + z, any 3-stage 3rd-order RK 1 + z + z^2/2 + z^3/6).

IMEX methods (`jgran.integrate.stepper.IMEX_TABLEAUX`) treat B (viscosity and drag)
implicitly and the sound coupling and advection explicitly, so no polynomial describes
them: each mode's 2x2 system (rho scaled by sqrt(T)/rho0, and v along k)

    d/dt (r, v) = i [[a, c], [c, a]] (r, v) + diag(0, -B) (r, v),    c = sqrt(T) |k|, a the advection,

(the shear mode: the same with c = 0 and both diagonals -B) is stepped through the additive
method's stages exactly, and the step is stable when the 2x2 amplification matrix has
spectral radius <= 1 for every mode (`_imex_stable`). The viscous limit is gone; what is left
is the explicit part's (sound, advection).
"""

from __future__ import annotations

import functools
import math

import numpy as np

STABILITY_POLYNOMIALS = {
    "euler": lambda z: 1 + z,
    "rk3": lambda z: 1 + z + z**2 / 2 + z**3 / 6,
    "ssprk3": lambda z: 1 + z + z**2 / 2 + z**3 / 6,  # every 3-stage 3rd-order method has this polynomial
    # tsit5 is adaptive; this is only used for its first step and as a guard
    "tsit5": lambda z: 1 + z + z**2 / 2 + z**3 / 6 + z**4 / 24 + z**5 / 120,
}


def _eigenvalues(dx, dz, mu, tau, te, v_max, n=48, spectral_x=False):
    th = np.linspace(0.0, np.pi, n)
    tx, tz = np.meshgrid(th, th, indexing="ij")
    if spectral_x:  # Fourier in x: the exact symbols k = th / dx up to Nyquist
        k2x, advx = (tx / dx) ** 2, tx / dx
    else:
        k2x, advx = 4 * np.sin(tx / 2) ** 2 / dx**2, np.sin(tx) / dx
    k2 = k2x + 4 * np.sin(tz / 2) ** 2 / dz**2
    adv = v_max * (advx + np.sin(tz) / dz)
    b = mu * k2 + (1.0 / tau if tau > 0 else 0.0)
    disc = np.sqrt((b**2 / 4 - te * k2).astype(complex))
    # compressional pair, and the shear (divergence-free) mode damped by viscosity and drag
    lam = np.concatenate([(-b / 2 + disc).ravel(), (-b / 2 - disc).ravel(), -b.ravel()])
    adv = np.concatenate([adv.ravel(), adv.ravel(), adv.ravel()])
    # the spectrum is the set S = lam + i adv and its mirror conj(S) = lam - i adv (lam holds each
    # complex pair whole); a stability polynomial has real coefficients, |R(conj z)| = |R(z)|
    # exactly, so S alone decides
    return lam + 1j * adv


def _largest_stable(poly, lam, stable=None, scale=None, iterations=60) -> float:
    """The largest dt with stable(dt), by bisection from 10 / scale down (to the last bit)."""
    if stable is None:
        watch = np.zeros(lam.size, bool)

        def stable(dt):
            # The modes that failed at the smallest unstable step so far are tried first: one of
            # them nearly always fails again, so an unstable answer costs a few modes, not all.
            # A stable answer is always checked on every mode: the answers, and so the limit,
            # are exactly those of checking every mode every time.
            nonlocal watch
            if watch.any():
                failed = np.abs(poly(dt * lam[watch])) > 1 + 1e-12
                if failed.any():
                    watch[np.flatnonzero(watch)[~failed]] = False
                    return False
            ok = np.abs(poly(dt * lam)) <= 1 + 1e-12
            if not ok.all():
                watch = ~ok
                return False
            return True

        scale = np.max(np.abs(lam))
    if scale == 0:
        return math.inf
    hi = 10.0 / scale
    if stable(hi):  # purely decaying far beyond the spectrum: not expected, guard anyway
        return hi
    lo = 0.0
    for _ in range(iterations):
        mid = 0.5 * (lo + hi)
        if mid == lo or mid == hi:  # adjacent floats: every further step would give the same lo
            break
        lo, hi = (mid, hi) if stable(mid) else (lo, mid)
    return lo


def stability_limit(method, dx, dz, mu, tau, te, v_max, spectral_x=False) -> dict:
    """See `_stability_limit`; cached, since the members of a sweep share most of their numbers."""
    return dict(_stability_limit(method, float(dx), float(dz), float(mu), float(tau), float(te), float(v_max),
                                 bool(spectral_x)))


def _imex_modes(dx, dz, mu, tau, te, v_max, n=24, spectral_x=False):
    """(c, a, B, B_r) of every mode of the IMEX stability analysis (module docstring)."""
    th = np.linspace(0.0, np.pi, n)
    tx, tz = np.meshgrid(th, th, indexing="ij")
    if spectral_x:
        k2x, advx = (tx / dx) ** 2, tx / dx
    else:
        k2x, advx = 4 * np.sin(tx / 2) ** 2 / dx**2, np.sin(tx) / dx
    k2 = (k2x + 4 * np.sin(tz / 2) ** 2 / dz**2).ravel()
    adv = (v_max * (advx + np.sin(tz) / dz)).ravel()
    b = mu * k2 + (1.0 / tau if tau > 0 else 0.0)
    c = np.sqrt(te * k2)
    zero = np.zeros_like(c)
    # compressional (r undamped, coupled) and shear (uncoupled, damped) modes, advected both ways
    c_all = np.concatenate([c, c, zero, zero])
    a_all = np.concatenate([adv, -adv, adv, -adv])
    b_all = np.concatenate([b, b, b, b])
    br_all = np.concatenate([zero, zero, b, b])
    return c_all, a_all, b_all, br_all


def _imex_radius(tab, h, c, a, b, br):
    """Spectral radius of the 2x2 amplification matrix of one IMEX step h, per mode.

    The stages are lower triangular, so they are solved in order (the implicit part is
    diagonal); each stage is a 2x2 matrix (its response to the two unit y0), kept as its
    four entries (elementwise arithmetic: fast for thousands of modes)."""
    ia, ic = 1j * a, 1j * c
    one, zero = np.ones_like(ia), np.zeros_like(ia)
    es, ims = [], []
    for i in range(len(tab.c)):
        r = [one, zero, zero, one]  # entries 00, 01, 10, 11
        for j in range(i):
            wa, wh = h * tab.a[i][j], h * tab.a_hat[i][j]
            r = [r[k] + wa * es[j][k] + wh * ims[j][k] for k in range(4)]
        d0, d1 = 1 + h * tab.a_hat[i][i] * br, 1 + h * tab.a_hat[i][i] * b
        y = [r[0] / d0, r[1] / d0, r[2] / d1, r[3] / d1]
        es.append([ia * y[0] + ic * y[2], ia * y[1] + ic * y[3], ic * y[0] + ia * y[2], ic * y[1] + ia * y[3]])
        ims.append([-br * y[0], -br * y[1], -b * y[2], -b * y[3]])
    g = [one, zero, zero, one]
    for j in range(len(tab.c)):
        wb, wh = h * tab.b[j], h * tab.b_hat[j]
        g = [g[k] + wb * es[j][k] + wh * ims[j][k] for k in range(4)]
    tr, det = g[0] + g[3], g[0] * g[3] - g[1] * g[2]
    disc = np.sqrt(tr**2 / 4 - det)
    return np.maximum(np.abs(tr / 2 + disc), np.abs(tr / 2 - disc))


def _imex_limit(method, dx, dz, mu, tau, te, v_max, spectral_x) -> float:
    from .stepper import IMEX_TABLEAUX

    tab = IMEX_TABLEAUX[method]
    modes = _imex_modes(dx, dz, mu, tau, te, v_max, spectral_x=spectral_x)
    scale = float(np.max(modes[0] + np.abs(modes[1])))  # the explicit part's largest rate

    def stable(dt):
        return np.all(_imex_radius(tab, dt, *modes) <= 1 + 1e-10)

    return _largest_stable(None, None, stable=stable, scale=scale, iterations=32)  # to 1e-9 of 10 / scale


def is_imex(method) -> bool:
    return isinstance(method, str) and method.startswith("imex-")


@functools.lru_cache(maxsize=4096)
def _mechanism_limit(method, dx, dz, mu, tau, te, v_max, spectral_x) -> float:
    if is_imex(method):
        return _imex_limit(method, dx, dz, mu, tau, te, v_max, spectral_x)
    return _largest_stable(STABILITY_POLYNOMIALS[method], _eigenvalues(dx, dz, mu, tau, te, v_max, spectral_x=spectral_x))


@functools.lru_cache(maxsize=4096)
def _stability_limit(method, dx, dz, mu, tau, te, v_max, spectral_x=False) -> dict:
    """Largest stable step of `method`, overall and for each mechanism alone.

    **Returns:** a dict with `dt_max` and the limits of `viscous` (mu alone),
    `sound` (T with the drag 1/tau) and `advection` (v_max with the drag).
    An infinite entry means that mechanism alone never limits the step.
    """
    args = (method, dx, dz)
    limits = {
        "dt_max": _mechanism_limit(*args, mu, tau, te, v_max, spectral_x),
        "viscous": _mechanism_limit(*args, mu, 0.0, 0.0, 0.0, spectral_x),
        "sound": _mechanism_limit(*args, 0.0, tau, te, 0.0, spectral_x),
        "advection": _mechanism_limit(*args, 0.0, tau, 0.0, v_max, spectral_x),
    }
    return limits


def describe_limit(method: str, limits: dict) -> str:
    parts = ", ".join(f"{k} {v:.4g}" for k, v in limits.items() if k != "dt_max" and np.isfinite(v))
    return f"the stability limit of {method} here is dt <= {limits['dt_max']:.4g} (each mechanism alone: {parts})"


# Courant number of the upwind scheme's planner. Its MUSCL advection and upwind mass flux are
# provably monotone (a convex average in each Euler stage) for dt (|vx|/dx + |vz|/dz) <= 1/2;
# linear stability of ssprk3 with these stencils reaches past 1, and rho > 0 is guaranteed at
# any step by the positivity limiter. Measured (docs/validation/numerics.md): at 1 every hard case
# runs, and the results differ from those at 1/2 by 0.02-0.4 % (3 % in the chaotic alpha = 5.1
# case), far below the 32^2 grid's ~10 % discretisation error, for half the steps.
UPWIND_COURANT = 1.0


def advective_limit(dx, dz, v_max) -> float:
    """The upwind scheme's CFL step dt <= C / (v_max (1/dx + 1/dz)), C = `UPWIND_COURANT`.

    v_max is the planner's a-priori speed bound (`jgran.integrate.solve.speed_bound`). At C = 1/2
    its advection is total-variation diminishing and its mass flux never needs the
    positivity limiter; at the default C = 1 it is linearly stable (the limiter keeps
    rho > 0 at any step).
    """
    rate = v_max * (1.0 / dx + 1.0 / dz)
    return math.inf if rate == 0 else UPWIND_COURANT / rate
