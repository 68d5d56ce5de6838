"""Analytic linear stability of the uniform bed (Hong & Yue, section III, eqs. 8-28).

Everything here is plain NumPy/SciPy (no JAX): closed-form dispersion relations,
the bouncing-block kinematics and the flight-time-averaged growth rate of the
bouncing state, in two versions:

* ``method="printed"``   - eqs. 20-21 exactly as printed, with the reading of
  docs/paper-notes.md item 3 (``Vhat = V0/(1+omega^2 tau^2)`` inside 21c, 21e, 21f) and the
  time-shifted N_q of the text after eq. 21 (``/tau``, not the ``/2`` of 21g);
* ``method="rederived"`` - the complete linearisation of eqs. 15-18 for the
  plane wave ``rho_L = rho_q(t) sin(pi m x/L) e^{i q z}`` in the box frame,
  re-derived with sympy in :mod:`jgran.theory.derivations.linearisation`;
* ``method="comoving"``  - the same linearisation for a plane wave in the
  frame of the block (``e^{i q xi}``, xi = z - int w0); exact growth rates are
  identical in both frames, but the averaging approximation is not.

All three go through the same flight-time averaging (text after eq. 21), the
same root formula (eq. 26) and the same effective criterion (eq. 28), so that
they are comparable. See docs/stability.md for every choice made.

Names follow the paper: gamma (vibration strength), omega (frequency), tau
(relaxation time), mu (viscosity), te (T_e, squared sound speed), rho0 (density
of the block), v0 = V0(rho0), dv0 = V0'(rho0), L (box size), m (lateral mode
number), q (vertical wavenumber).
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass, replace

import numpy as np
from scipy.optimize import brentq, minimize_scalar

__all__ = [
    "Fig11Params",
    "FIG11",
    "PAPER_BLOCK",
    "fixed_bed_coefficients",
    "fixed_bed_growth_rates",
    "fixed_bed_is_stable",
    "fixed_bed_eigenvalues",
    "v_hat",
    "bouncing_velocity",
    "launch_threshold",
    "launch_exists",
    "launch_time",
    "launch_epsilon",
    "gap",
    "landing_time",
    "flight_time",
    "BouncingBlock",
    "bouncing_block",
    "fig10_data",
    "bouncing_block_table",
    "coefficients",
    "averaged_coefficients",
    "instantaneous_coefficients",
    "growth_rate_eq26",
    "growth_rates_eq25",
    "sigma_eff",
    "max_sigma_eff",
    "critical_gamma",
    "bouncing_existence",
]

METHODS = ("printed", "rederived", "comoving")
CRITERIA = ("eq28", "exact", "growth")


# --------------------------------------------------------------------------- #
# parameters
# --------------------------------------------------------------------------- #
@dataclass(frozen=True)
class Fig11Params:
    """Parameters of the averaged analysis; defaults are those of Fig. 11.

    tau = omega = mu = 1, rho0 = 0.53, V0(rho0) = 0.5, V0'(rho0) = -10, L = 32,
    T_e = 2, m = 1 (docs/paper-notes.md item 6: V0 and V0' are free numbers, not cutoff-law
    values). epsilon = 0: launch where the block velocity first crosses zero
    upwards (eq. 12).
    """

    omega: float = 1.0
    tau: float = 1.0
    mu: float = 1.0
    te: float = 2.0
    rho0: float = 0.53
    v0: float = 0.5
    dv0: float = -10.0
    L: float = 32.0
    m: int = 1
    epsilon: float = 0.0

    def replace(self, **kw) -> "Fig11Params":
        return replace(self, **kw)

    def asdict(self) -> dict:
        return asdict(self)


FIG11 = Fig11Params()

#: (gamma, t0, t1, T_f) quoted in the text after eq. 14 (mu = omega = tau = 1, V0 = 0.5).
PAPER_BLOCK = ((2.0, 2.356, 4.867, 2.51), (5.0, 1.197, 5.0368, 3.84))


# --------------------------------------------------------------------------- #
# (a) fixed bed, eqs. 8-10
# --------------------------------------------------------------------------- #
def fixed_bed_coefficients(k2, mu, tau, te):
    """Coefficients of the fixed-bed mode equation (eq. 10).

        B0 = 1/tau + mu k^2,   D0 = T_e k^2,   k^2 = pihat^2 m^2 + q^2

    Arguments: k2 (squared wavenumber, array-like), mu, tau, te.
    Returns: (B0, D0) as float arrays.
    """
    k2 = np.asarray(k2, dtype=float)
    return 1.0 / tau + mu * k2, te * k2


def fixed_bed_growth_rates(kx2_plus_kz2, mu, tau, te):
    """Both roots sigma of the fixed-bed dispersion relation (eqs. 8-10).

        sigma^2 + B0 sigma + D0 = 0,  B0 = 1/tau + mu k^2,  D0 = T_e k^2

    D0 already contains T_e (docs/paper-notes.md item 2): eq. 9's extra factor T_e is dropped.
    The squared wavenumber is taken as given, so discrete (finite-difference)
    wavenumbers can be passed in.

    Arguments: kx2_plus_kz2 (k^2, array-like), mu, tau, te.
    Returns: (sigma_plus, sigma_minus), complex arrays; sigma_plus has the
    larger real part.
    """
    b0, d0 = fixed_bed_coefficients(kx2_plus_kz2, mu, tau, te)
    disc = np.sqrt((b0 * b0 - 4.0 * d0).astype(complex))
    return 0.5 * (-b0 + disc), 0.5 * (-b0 - disc)


def fixed_bed_is_stable(kx2_plus_kz2, mu, tau, te) -> bool:
    """True when Re sigma < 0 for both roots of eq. 9 at every given k^2 > 0.

    Arguments: kx2_plus_kz2 (array-like, > 0), mu, tau, te.
    Returns: bool.
    """
    sp, sm = fixed_bed_growth_rates(kx2_plus_kz2, mu, tau, te)
    return bool(np.all(sp.real < 0) and np.all(sm.real < 0))


def fixed_bed_eigenvalues(kx2, kz2, mu, tau, te, *, drag="z", rho=1.0, dv0=0.0):
    """Eigenvalues of the full linearised fixed bed (rho, vx, vz) for one mode.

        d/dt (rho, rho vx_hat, rho vz_hat) = A (rho, rho vx_hat, rho vz_hat)

    for rho_1 ~ sin(kx x) e^{i kz z}, vx ~ cos(kx x) e^{i kz z},
    vz ~ sin(kx x) e^{i kz z} about rho = rho_c, v = 0. With ``drag="z"`` the
    relaxation -v/tau acts on vz only, as in model B (eq. 3): the three
    eigenvalues are then those of a cubic, NOT the roots of eq. 9. With
    ``drag="both"`` (the isotropic -v_L/tau of eq. 15b) they are the two roots
    of eq. 9 plus the shear mode -(1/tau + mu k^2). ``dv0`` (= V0'(rho_c)) adds
    the term -V0' rho_1/tau of the vz equation, which the paper drops (for the
    cutoff law it is one-sided and infinite for beta < 1).

    Arguments: kx2, kz2 (squared wavenumbers, scalars; kx, kz >= 0), mu, tau,
    te; drag ("z" or "both"), rho (base density, only enters with dv0), dv0.
    Returns: complex array of 3 eigenvalues, sorted by decreasing real part.
    """
    kx, kz = math.sqrt(kx2), math.sqrt(kz2)
    k2 = kx2 + kz2
    tx = 1.0 / tau if drag == "both" else 0.0
    if drag not in ("z", "both"):
        raise ValueError("drag must be 'z' or 'both'")
    # unknowns: rho_q, a = rho*vx_q, b = rho*vz_q
    a = np.array(
        [
            [0.0, kx, -1j * kz],
            [-te * kx, -(tx + mu * k2), 0.0],
            [-1j * kz * te - rho * dv0 / tau, 0.0, -(1.0 / tau + mu * k2)],
        ],
        dtype=complex,
    )
    ev = np.linalg.eigvals(a)
    return ev[np.argsort(-ev.real)]


# --------------------------------------------------------------------------- #
# (b) bouncing block, eqs. 11-14
# --------------------------------------------------------------------------- #
def v_hat(gamma, v0, omega, tau):
    """Amplitude of the oscillating block velocity (text after eq. 11).

        Vhat = Gamma V0 / (1 + omega^2 tau^2)

    Arguments: gamma, v0 (= V0(rho0)), omega, tau.
    Returns: Vhat (float or array).
    """
    return gamma * v0 / (1.0 + (omega * tau) ** 2)


def bouncing_velocity(t, gamma, v0, omega, tau):
    """Velocity of the uniform bouncing block in the box frame (eq. 11).

        w0(t) = -V0 + Vhat (sin(omega t) - omega tau cos(omega t))

    the periodic solution of tau dw/dt = V0 (-1 + Gamma sin(omega t)) - w.

    Arguments: t (array-like), gamma, v0, omega, tau.
    Returns: w0(t), same shape as t.
    """
    t = np.asarray(t, dtype=float)
    return -v0 + v_hat(gamma, v0, omega, tau) * (np.sin(omega * t) - omega * tau * np.cos(omega * t))


def launch_threshold(omega, tau, epsilon=0.0):
    """Smallest gamma for which eq. 12 has a solution (eq. 13, corrected).

        Gamma >= (1 + epsilon) (1 + omega^2 tau^2)^{1/2}

    Eq. 13 is printed as (1 + epsilon + omega^2 tau^2)^{1/2} <= Gamma, which is
    the same only for epsilon = 0; the bound above follows from eq. 12 since
    max_t (sin wt - w tau cos wt) = (1 + w^2 tau^2)^{1/2}.

    Arguments: omega, tau, epsilon.
    Returns: the threshold Gamma (float).
    """
    return (1.0 + epsilon) * math.sqrt(1.0 + (omega * tau) ** 2)


def launch_exists(gamma, omega, tau, epsilon=0.0) -> bool:
    """True when the block is launched (eq. 13, corrected, strict).

        Gamma > (1 + epsilon) (1 + omega^2 tau^2)^{1/2}

    At equality the velocity only touches V0 epsilon and there is no flight.

    Arguments: gamma, omega, tau, epsilon.
    Returns: bool.
    """
    return gamma > launch_threshold(omega, tau, epsilon)


def launch_time(gamma, omega, tau, epsilon=0.0):
    """Launch time t0 in [0, 2 pi/omega) (eq. 12).

        Gamma / (1 + omega^2 tau^2) (sin(omega t0) - omega tau cos(omega t0)) = 1 + epsilon

    i.e. w0(t0) = V0 epsilon. epsilon is the block's upward velocity at launch in
    units of V0: epsilon = 0 (default) launches where w0 first crosses zero
    upwards (the gap then grows like (t - t0)^2); epsilon > 0 launches later, at
    the upward crossing of w0 = V0 epsilon. epsilon < 0 would start the flight
    with a shrinking gap, contradicting Delta(t0+) > 0, and is refused. The
    root taken is the upward one:
    omega t0 = atan(omega tau) + arcsin((1 + epsilon) (1 + omega^2 tau^2)^{1/2} / Gamma).

    Arguments: gamma, omega, tau, epsilon (>= 0).
    Returns: t0 (float). Raises ValueError if eq. 13 fails.
    """
    if epsilon < 0:
        raise ValueError("epsilon < 0 gives Delta(t0+) < 0 (no flight)")
    s = launch_threshold(omega, tau, epsilon) / gamma
    if s > 1.0:
        raise ValueError(f"no launch: Gamma={gamma} below threshold {launch_threshold(omega, tau, epsilon)}")
    return (math.atan(omega * tau) + math.asin(s)) / omega


def launch_epsilon(t0, gamma, omega, tau):
    """The epsilon for which a given t0 satisfies eq. 12.

        epsilon = Gamma / (1 + omega^2 tau^2) (sin(omega t0) - omega tau cos(omega t0)) - 1

    Arguments: t0, gamma, omega, tau.
    Returns: epsilon (float).
    """
    return gamma / (1.0 + (omega * tau) ** 2) * (math.sin(omega * t0) - omega * tau * math.cos(omega * t0)) - 1.0


def gap(t, t0, gamma, v0, omega, tau):
    """Gap between block and plate, Delta(t) = int_{t0}^t w0 (eq. 14).

        Delta(t) = -V0 (t - t0) + Vhat [(cos(omega t0) - cos(omega t))/omega
                                        - tau (sin(omega t) - sin(omega t0))]

    with Vhat = Gamma V0 / (1 + omega^2 tau^2). Delta(t0) = 0 exactly.

    Arguments: t (array-like), t0, gamma, v0, omega, tau.
    Returns: Delta(t), same shape as t.
    """
    t = np.asarray(t, dtype=float)
    vh = v_hat(gamma, v0, omega, tau)
    return -v0 * (t - t0) + vh * (
        (math.cos(omega * t0) - np.cos(omega * t)) / omega - tau * (np.sin(omega * t) - math.sin(omega * t0))
    )


def landing_time(t0, gamma, v0, omega, tau, *, xtol=1e-14):
    """Landing time t1: the first root of Delta(t) after t0 (eq. 14).

        Delta(t1) = 0,  Delta > 0 on (t0, t1)

    Bracket: Delta rises while w0 > 0 and peaks at the downward zero t_d of w0
    (Delta(t_d) > 0 when w0(t0) >= 0), then falls monotonically while w0 < 0, and
    Delta(t0 + 2 pi/omega) = -V0 2 pi/omega < 0; so t1 is the unique root in
    [t_d, t0 + 2 pi/omega], found by brentq.

    Arguments: t0 (a launch time with w0(t0) >= 0), gamma, v0, omega, tau; xtol.
    Returns: t1 (float); t1 = t0 when there is no flight.
    """
    period = 2.0 * math.pi / omega
    s0 = math.sqrt(1.0 + (omega * tau) ** 2) / gamma
    if s0 >= 1.0:
        return float(t0)
    phi = math.atan(omega * tau)
    # downward zero of w0 after t0
    td = (phi + math.pi - math.asin(s0)) / omega
    while td <= t0:
        td += period
    if float(bouncing_velocity(t0, gamma, v0, omega, tau)) < -1e-12 * abs(v0):
        raise ValueError("w0(t0) < 0: the gap shrinks at launch")
    f = lambda t: float(gap(t, t0, gamma, v0, omega, tau))  # noqa: E731
    hi = t0 + period
    if f(td) <= 0.0:  # only possible at the threshold, up to rounding
        return float(t0)
    return brentq(f, td, hi, xtol=xtol, rtol=4 * np.finfo(float).eps, maxiter=200)


def flight_time(gamma, omega=1.0, tau=1.0, v0=0.5, epsilon=0.0):
    """Flight time T_f = t1 - t0 of the bouncing block (eqs. 12-14).

    Arguments: gamma, omega, tau, v0, epsilon.
    Returns: T_f (float), 0 when eq. 13 fails (no launch).
    """
    return bouncing_block(gamma, omega=omega, tau=tau, v0=v0, epsilon=epsilon).tf


@dataclass(frozen=True)
class BouncingBlock:
    """Launch time t0, landing time t1 and flight time tf = t1 - t0 of the block."""

    gamma: float
    epsilon: float
    t0: float
    t1: float
    tf: float
    launched: bool


def bouncing_block(gamma, *, omega=1.0, tau=1.0, v0=0.5, epsilon=0.0) -> BouncingBlock:
    """Launch, landing and flight time of the uniform block (eqs. 12-14).

    Arguments: gamma, omega, tau, v0, epsilon (see launch_time).
    Returns: BouncingBlock; without launch (eq. 13 fails) t0 = t1 = nan, tf = 0.
    """
    if not launch_exists(gamma, omega, tau, epsilon):
        return BouncingBlock(gamma, epsilon, math.nan, math.nan, 0.0, False)
    t0 = launch_time(gamma, omega, tau, epsilon)
    t1 = landing_time(t0, gamma, v0, omega, tau)
    return BouncingBlock(gamma, epsilon, t0, t1, t1 - t0, t1 > t0)


def fig10_data(gamma=2.0, *, omega=1.0, tau=1.0, v0=0.5, epsilon=0.0, n=601):
    """Data for Fig. 10: w0(t) (eq. 11) and Delta(t) (eq. 14) over one cycle.

    The cycle runs from t0 to t0 + 2 pi/omega. ``delta`` is eq. 14 itself;
    ``delta_block`` is the gap of the block, Delta during the flight
    [t0, t1] and 0 while it sits on the plate (t1, t0 + 2 pi/omega).

    Arguments: gamma, omega, tau, v0, epsilon, n (number of samples).
    Returns: dict of arrays t, w0, delta, delta_block and floats t0, t1, tf.
    """
    blk = bouncing_block(gamma, omega=omega, tau=tau, v0=v0, epsilon=epsilon)
    if not blk.launched:
        raise ValueError("no launch at this gamma")
    t = np.linspace(blk.t0, blk.t0 + 2 * math.pi / omega, n)
    d = gap(t, blk.t0, gamma, v0, omega, tau)
    db = np.where(t <= blk.t1, np.maximum(d, 0.0), 0.0)
    return {
        "t": t,
        "w0": bouncing_velocity(t, gamma, v0, omega, tau),
        "delta": d,
        "delta_block": db,
        "t0": blk.t0,
        "t1": blk.t1,
        "tf": blk.tf,
    }


def bouncing_block_table(*, omega=1.0, tau=1.0, v0=0.5, epsilon=0.0):
    """The paper's (t0, t1, T_f) at Gamma = 2 and 5 beside values from eqs. 12-14.

    For each quoted pair: the epsilon its t0 implies in eq. 12, Delta(t1_paper)
    from eq. 14 with the paper's own t0 (docs/paper-notes.md item 5: not zero), the landing
    time eq. 14 gives from the paper's t0, and (t0, t1, T_f) computed with the
    given epsilon.

    Arguments: omega, tau, v0, epsilon.
    Returns: list of dicts (one per Gamma).
    """
    rows = []
    for g, t0p, t1p, tfp in PAPER_BLOCK:
        blk = bouncing_block(g, omega=omega, tau=tau, v0=v0, epsilon=epsilon)
        rows.append(
            {
                "gamma": g,
                "paper_t0": t0p,
                "paper_t1": t1p,
                "paper_tf": tfp,
                "paper_t0_implied_epsilon": launch_epsilon(t0p, g, omega, tau),
                "paper_delta_at_paper_t1": float(gap(t1p, t0p, g, v0, omega, tau)),
                "t1_from_paper_t0": landing_time(t0p, g, v0, omega, tau),
                "epsilon": epsilon,
                "t0": blk.t0,
                "t1": blk.t1,
                "tf": blk.tf,
                "eq12_residual": (
                    launch_epsilon(blk.t0, g, omega, tau) - epsilon if blk.launched else math.nan
                ),
                "eq14_residual": float(gap(blk.t1, blk.t0, g, v0, omega, tau)) if blk.launched else math.nan,
            }
        )
    return rows


# --------------------------------------------------------------------------- #
# (c) coefficients of eq. 20 and the flight-time averages (eqs. 20-23)
# --------------------------------------------------------------------------- #
# Time-dependent coefficients are stored as harmonic amplitudes: a dict
#   {"c1": a, "s1": b, "c2": c, "s2": d}  meaning  a cos(wt) + b sin(wt) + c cos(2wt) + d sin(2wt)
# with t the lab time of eq. 11 (the printed text shifts t -> t0 + T; see
# _printed_averages for that literal route).


def coefficients(q, gamma, method="rederived", p: Fig11Params = FIG11):
    """Coefficients of eq. 20 for the plane wave rho_q(t) sin(pi m x/L) e^{i q z}.

        rho_q'' + (B + iC) rho_q' + (D + iE) rho_q = i L_q(t) rho_q' + M_q(t) rho_q + i N_q(t) rho_q

    method="printed" (eqs. 21a-g, docs/paper-notes.md item 3 reading Vhat_p = V0/(1+w^2 tau^2),
    N_q with 1/tau as in the shifted form after eq. 21, E with pihat^2 and no m^2):
        B = mu k^2 + 1/tau,  C = -2 q V0,
        D = T_e k^2 - q^2 (V0^2 + Gamma^2 Vhat_p^2 (1 + w^2 tau^2)/2),
        E = q mu (pihat^2 + q^2) - rho0 q V0/tau,
        L_q = -2 q Gamma Vhat_p S(t),  S = sin wt - w tau cos wt,
        M_q = q^2 Gamma^2 Vhat_p^2 [(w^2 tau^2 - 1)/2 cos 2wt - w tau sin 2wt],
        N_q = -Gamma rho0 q V0'/tau sin wt.
    method="rederived" (jgran.theory.derivations.linearisation; Vhat = Gamma V0/(1+w^2 tau^2)):
        B, C, D and L_q as printed, and
        E = -q mu k^2 V0 - q (V0 + rho0 V0')/tau,
        M_q = printed M_q - 2 q^2 V0 Vhat S(t),
        N_q = -q mu k^2 Vhat S(t) - q Gamma (V0 + rho0 V0')/tau sin wt.
    method="comoving" (plane wave e^{i q xi} in the block frame):
        B as above, C = 0, D = T_e k^2, E = -q rho0 V0'/tau, L_q = M_q = 0,
        N_q = -q Gamma rho0 V0'/tau sin wt.
    Here k^2 = pihat^2 m^2 + q^2, pihat = pi/L.

    Arguments: q (array-like), gamma, method, p (Fig11Params).
    Returns: dict with arrays B, C, D, E and harmonic dicts L, M, N.
    """
    q = np.asarray(q, dtype=float)
    w, tau, mu, te = p.omega, p.tau, p.mu, p.te
    pihat = math.pi / p.L
    k2 = (pihat * p.m) ** 2 + q * q
    wt = w * tau
    vh = v_hat(gamma, p.v0, w, tau)  # = Gamma * Vhat_printed (docs/paper-notes.md item 3)
    zero = np.zeros_like(q)
    B = mu * k2 + 1.0 / tau
    if method == "comoving":
        return {
            "B": B,
            "C": zero,
            "D": te * k2,
            "E": -q * p.rho0 * p.dv0 / tau,
            "L": {"c1": zero, "s1": zero},
            "M": {"c1": zero, "s1": zero, "c2": zero, "s2": zero},
            "N": {"c1": zero, "s1": -q * gamma * p.rho0 * p.dv0 / tau},
        }
    C = -2.0 * q * p.v0
    D = te * k2 - q * q * (p.v0**2 + vh**2 * (1.0 + wt**2) / 2.0)
    L = {"c1": 2.0 * q * vh * wt, "s1": -2.0 * q * vh}  # -2 q vh (sin - wt cos)
    M2 = {"c2": q * q * vh**2 * (wt**2 - 1.0) / 2.0, "s2": -q * q * vh**2 * wt}
    if method == "printed":
        E = q * mu * (pihat**2 + q * q) - p.rho0 * q * p.v0 / tau
        M = {"c1": zero, "s1": zero, **M2}
        N = {"c1": zero, "s1": -gamma * p.rho0 * q * p.dv0 / tau}
    elif method == "rederived":
        E = -q * mu * k2 * p.v0 - q * (p.v0 + p.rho0 * p.dv0) / tau
        # -2 q^2 V0 vh S(t)
        M = {"c1": 2.0 * q * q * p.v0 * vh * wt, "s1": -2.0 * q * q * p.v0 * vh, **M2}
        N = {
            "c1": q * mu * k2 * vh * wt,
            "s1": -q * mu * k2 * vh - q * gamma * (p.v0 + p.rho0 * p.dv0) / tau,
        }
    else:
        raise ValueError(f"method must be one of {METHODS}")
    return {"B": B, "C": C, "D": D, "E": E, "L": L, "M": M, "N": N}


def instantaneous_coefficients(q, gamma, t, method="rederived", p: Fig11Params = FIG11):
    """Time-dependent coefficients of the mode equation, without averaging (eq. 20).

        rho_q'' + P1(t) rho_q' + P0(t) rho_q = 0,
        P1 = B + iC - i L_q(t),  P0 = D + iE - M_q(t) - i N_q(t)

    Arguments: q (array-like), gamma, t (float), method, p.
    Returns: (P1, P0), complex arrays.
    """
    co = coefficients(q, gamma, method, p)

    def val(h):
        out = 0.0
        for key, amp in h.items():
            n = int(key[1:])
            out = out + amp * (math.cos(n * p.omega * t) if key[0] == "c" else math.sin(n * p.omega * t))
        return out

    P1 = co["B"] + 1j * co["C"] - 1j * val(co["L"])
    P0 = co["D"] + 1j * co["E"] - val(co["M"]) - 1j * val(co["N"])
    return P1, P0


def _harmonic_mean(h, t0, t1, omega):
    """Exact mean of sum_n (c_n cos n w t + s_n sin n w t) over [t0, t1]."""
    tf = t1 - t0
    out = 0.0
    for key, amp in h.items():
        n = int(key[1:])
        nw = n * omega
        if key[0] == "c":
            out = out + amp * (math.sin(nw * t1) - math.sin(nw * t0)) / (nw * tf)
        else:
            out = out + amp * (math.cos(nw * t0) - math.cos(nw * t1)) / (nw * tf)
    return out


def _printed_averages(q, gamma, t0, tf, p: Fig11Params):
    """<L_q>, <M_q>, <N_q> literally as printed after eq. 21 (t -> t0 + T, averages over [0, T_f]).

        sin(n w T) -> (1 - cos(n w T_f))/(n w T_f),  cos(n w T) -> sin(n w T_f)/(n w T_f)
    """
    q = np.asarray(q, dtype=float)
    w, tau = p.omega, p.tau
    wt = w * tau
    gv = v_hat(gamma, p.v0, w, tau)  # Gamma * Vhat (docs/paper-notes.md item 3)
    s1 = (1.0 - math.cos(w * tf)) / (w * tf)
    c1 = math.sin(w * tf) / (w * tf)
    s2 = (1.0 - math.cos(2 * w * tf)) / (2 * w * tf)
    c2 = math.sin(2 * w * tf) / (2 * w * tf)
    a0, b0 = math.sin(w * t0), math.cos(w * t0)
    L = -2.0 * q * gv * ((a0 - wt * b0) * c1 + (b0 + wt * a0) * s1)
    a = (wt**2 - 1.0) / 2.0
    M = (
        q * q * gv**2
        * ((a * math.cos(2 * w * t0) - wt * math.sin(2 * w * t0)) * c2
           - (a * math.sin(2 * w * t0) + wt * math.cos(2 * w * t0)) * s2)
    )
    N = -gamma * p.rho0 * q * p.dv0 / tau * (a0 * c1 + b0 * s1)
    return L, M, N


def averaged_coefficients(q, gamma, method="rederived", p: Fig11Params = FIG11):
    """Flight-averaged coefficients of eq. 22 (eqs. 23a-c).

        Ctilde = C - <L_q>,  Dtilde = D - <M_q>,  Etilde = E - <N_q>,
        <f> = T_f^{-1} int_{t0}^{t1} f(t) dt

    For method="printed" the averages are the literal shifted formulas after
    eq. 21; for the others the same exact harmonic means over [t0, t1].

    Arguments: q (array-like), gamma, method, p.
    Returns: dict with B, Ct, Dt, Et (arrays), B0, D0 (fixed bed, eq. 10),
    t0, t1, tf (floats; tf = 0 and the flight averages = nan without launch).
    """
    q = np.asarray(q, dtype=float)
    co = coefficients(q, gamma, method, p)
    k2 = (math.pi * p.m / p.L) ** 2 + q * q
    b0, d0 = fixed_bed_coefficients(k2, p.mu, p.tau, p.te)
    blk = bouncing_block(gamma, omega=p.omega, tau=p.tau, v0=p.v0, epsilon=p.epsilon)
    out = {"B": co["B"], "B0": b0, "D0": d0, "t0": blk.t0, "t1": blk.t1, "tf": blk.tf}
    if blk.tf <= 0.0:
        nan = np.full_like(q, np.nan)
        out.update(Ct=nan, Dt=nan, Et=nan)
        return out
    if method == "printed":
        lm, mm, nm = _printed_averages(q, gamma, blk.t0, blk.tf, p)
    else:
        lm, mm, nm = (_harmonic_mean(co[k], blk.t0, blk.t1, p.omega) for k in ("L", "M", "N"))
    out.update(Ct=co["C"] - lm, Dt=co["D"] - mm, Et=co["E"] - nm)
    return out


def growth_rate_eq26(B, Ct, Dt, Et):
    """Real parts of the two roots of eq. 24, in the closed form of eq. 26.

        Re sigma_pm = -B/2 pm sqrt( 1/2 [ sqrt( ((B^2 - C~^2)/4 - D~)^2 + (E~ - B C~/2)^2 )
                                        + (B^2 - C~^2)/4 - D~ ] )

    Arguments: B, Ct, Dt, Et (array-like).
    Returns: (Re sigma_plus, Re sigma_minus).
    """
    X = (B * B - Ct * Ct) / 4.0 - Dt
    Y = Et - B * Ct / 2.0
    r = np.sqrt(0.5 * (np.hypot(X, Y) + X))
    return -B / 2.0 + r, -B / 2.0 - r


def growth_rates_eq25(B, Ct, Dt, Et):
    """Both complex roots of eq. 24 (eq. 25).

        sigma^2 + (B + i C~) sigma + D~ + i E~ = 0

    Arguments: B, Ct, Dt, Et (array-like).
    Returns: (sigma_plus, sigma_minus), complex; sigma_plus = principal sqrt branch.
    """
    b = np.asarray(B) + 1j * np.asarray(Ct)
    disc = np.sqrt(b * b - 4.0 * (np.asarray(Dt) + 1j * np.asarray(Et)))
    return 0.5 * (-b + disc), 0.5 * (-b - disc)


def _indicator(B, Ct, Dt, Et, criterion):
    """Instability indicator of one constant-coefficient phase."""
    if criterion == "eq28":  # eq. 27 as printed
        return (B * Ct - 2.0 * Et) ** 2 - B * B * (B * B - np.abs(B * B - Ct * Ct - 4.0 * Dt))
    if criterion == "exact":  # same sign as Re sigma_+ for B > 0
        return (B * Ct - 2.0 * Et) ** 2 - B * B * (Ct * Ct + 4.0 * Dt)
    if criterion == "growth":
        return growth_rate_eq26(B, Ct, Dt, Et)[0]
    raise ValueError(f"criterion must be one of {CRITERIA}")


def sigma_eff(q, gamma, method="rederived", p: Fig11Params = FIG11, criterion="eq28"):
    """Effective instability indicator over one vibration period (eq. 28).

        sigma_eff = T_f [(B C~ - 2 E~)^2 - B^2 (B^2 - |B^2 - C~^2 - 4 D~|)]
                    + (2 pi/omega - T_f) [-B0^2 (B0^2 - |B0^2 - 4 D0|)]

    criterion="eq28" is the printed form (the bracket of eq. 27). Eq. 27 is not
    equivalent to Re sigma_+ > 0 when B^2 - C~^2 - 4D~ < 0; criterion="exact"
    replaces each bracket by (B C~ - 2E~)^2 - B^2 (C~^2 + 4 D~), whose sign is
    exactly that of Re sigma_+ (fixed-bed bracket -4 B0^2 D0 < 0). criterion=
    "growth" is the period-mean of Re sigma_+ (eq. 26) with the same weights,
    [T_f Re sigma_+ + (2 pi/omega - T_f) Re sigma_+^fixed] / (2 pi/omega),
    an actual rate (1/time). Without launch T_f = 0 (fixed-bed term only).

    Arguments: q (array-like), gamma, method ("printed", "rederived",
    "comoving"), p (Fig11Params), criterion ("eq28", "exact", "growth").
    Returns: sigma_eff(q), array.
    """
    a = averaged_coefficients(q, gamma, method, p)
    period = 2.0 * math.pi / p.omega
    zero = np.zeros_like(a["B0"])
    fixed = _indicator(a["B0"], zero, a["D0"], zero, criterion)
    if a["tf"] > 0:
        fly = _indicator(a["B"], a["Ct"], a["Dt"], a["Et"], criterion)
        out = a["tf"] * fly + (period - a["tf"]) * fixed
    else:
        out = period * fixed
    if criterion == "growth":
        out = out / period
    return out


def max_sigma_eff(gamma, method="rederived", p: Fig11Params = FIG11, criterion="eq28",
                  q_range=(1e-3, 4.0), n=801):
    """Maximum of sigma_eff over q in q_range and its argmax.

    Dense grid of n points, then a bounded scalar refinement around the best
    grid point.

    Arguments: gamma, method, p, criterion, q_range (qmin, qmax), n.
    Returns: (max sigma_eff, q at the max).
    """
    qs = np.linspace(q_range[0], q_range[1], n)
    s = sigma_eff(qs, gamma, method, p, criterion)
    i = int(np.nanargmax(s))
    lo, hi = qs[max(i - 1, 0)], qs[min(i + 1, n - 1)]
    if hi <= lo:
        return float(s[i]), float(qs[i])
    res = minimize_scalar(
        lambda x: -float(sigma_eff(np.array([x]), gamma, method, p, criterion)[0]),
        bounds=(lo, hi), method="bounded", options={"xatol": 1e-10},
    )
    if -res.fun >= s[i]:
        return float(-res.fun), float(res.x)
    return float(s[i]), float(qs[i])


def critical_gamma(method="rederived", p: Fig11Params = FIG11, criterion="eq28",
                   gamma_range=None, q_range=(1e-3, 4.0), dgamma=0.01, zero_tol=1e-12):
    """Gamma_c: the first gamma where G = max_q sigma_eff crosses zero from below.

        G(Gamma) = max_q sigma_eff(q; Gamma),  G(Gamma_c) = 0,  G <= 0 just below

    Below the launch threshold Gamma_L of eq. 13 there is no flight and G is the
    fixed-bed value G_L. The scan starts just above Gamma_L and steps by dgamma
    to the end of gamma_range (default (Gamma_L, 6)); each bracket with a sign
    change of G is refined by brentq. Two outcomes count as an onset:

    * kind="crossing": G <= 0 at the start of the scan and a bracket
      G(a) <= 0 < G(b) is found; gamma_c is its brentq root (a genuine sign
      change, checked by the caller or the tests);
    * kind="at_launch": G_L <= 0 (|G_L| <= zero_tol counts as 0) but G > 0 at
      the first point above Gamma_L: the onset is the launch threshold itself,
      gamma_c = Gamma_L, not a root of a smooth crossing.

    Arguments: method, p, criterion, gamma_range, q_range, dgamma, zero_tol.
    Returns: dict with kind ("crossing", "at_launch" or "none"), gamma_c, q_c
    (argmax of sigma_eff at gamma_c, or just above it for "at_launch";
    q_c_at_range_end flags a maximum sitting at an end of q_range),
    gamma_launch, G_below_launch, and crossings: every sign change of G found
    in the scan as [gamma, direction (+1 up, -1 down)].
    """
    g_launch = launch_threshold(p.omega, p.tau, p.epsilon)
    if gamma_range is None:
        gamma_range = (g_launch, 6.0)
    G = lambda g: max_sigma_eff(g, method, p, criterion, q_range)[0]  # noqa: E731
    g_below = G(max(g_launch - 1e-3, 0.0))
    g_start = max(gamma_range[0], g_launch + 1e-6)
    gs = np.arange(g_start, gamma_range[1] + 0.5 * dgamma, dgamma)
    vals = [G(g) for g in gs]
    crossings = []
    for a, b, fa, fb in zip(gs[:-1], gs[1:], vals[:-1], vals[1:]):
        if (fa <= 0.0 < fb) or (fa > 0.0 >= fb):
            root = brentq(G, a, b, xtol=1e-12, rtol=1e-13)
            crossings.append([float(root), 1 if fb > fa else -1])
    out = {
        "method": method,
        "criterion": criterion,
        "gamma_launch": g_launch,
        "G_below_launch": g_below,
        "gamma_range": [float(gs[0]), float(gs[-1])],
        "q_range": list(q_range),
        "crossings": crossings,
    }
    if vals[0] > 0.0 and g_below <= zero_tol and gs[0] - g_launch < 1e-3:
        out.update(kind="at_launch", gamma_c=g_launch, q_c=max_sigma_eff(gs[0], method, p, criterion, q_range)[1])
    elif vals[0] <= 0.0 and crossings and crossings[0][1] == 1:
        gc = crossings[0][0]
        out.update(kind="crossing", gamma_c=gc, q_c=max_sigma_eff(gc, method, p, criterion, q_range)[1])
    else:
        out.update(kind="none", gamma_c=None, q_c=None)
    qc = out["q_c"]
    out["q_c_at_range_end"] = bool(qc is not None and min(abs(qc - q_range[0]), abs(qc - q_range[1])) < 1e-6)
    return out


def bouncing_existence(mu=1.0, tau=1.0, te=2.0, L=32.0, m=1):
    """Existence criterion for bouncing solutions (end of section III).

    From eq. 28 at q = 0, sigma_eff(0) = -B(0)^2 (B(0)^2 - |B(0)^2 - 4 D0(0)|) 2 pi/omega
    with B(0) = mu pihat^2 m^2 + 1/tau, D0(0) = T_e pihat^2 m^2: it is > 0 (the
    bouncing state is "always unstable", so does not exist) iff

        (mu pihat^2 + 1/tau)^2 <= 2 T_e pihat^2          (m = 1)

    The paper prints (mu + pihat^2 + 1/tau)^2 <= 2 T_e pihat^2, a typo; both are
    evaluated. (With the sign-exact criterion the q = 0 value is always < 0,
    see docs/stability.md.)

    Arguments: mu, tau, te, L, m.
    Returns: dict with B0^2, 2 D0, 4 D0, exists (corrected), exists_printed_typo.
    """
    ph2 = (math.pi * m / L) ** 2
    b2 = (mu * ph2 + 1.0 / tau) ** 2
    return {
        "B0sq": b2,
        "two_D0": 2 * te * ph2,
        "four_D0": 4 * te * ph2,
        "exists": bool(b2 > 2 * te * ph2),
        "exists_printed_typo": bool((mu + ph2 + 1.0 / tau) ** 2 > 2 * te * ph2),
    }
