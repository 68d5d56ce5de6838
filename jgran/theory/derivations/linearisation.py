"""Sympy re-derivation of the mode equation (eq. 20) of the uniform bouncing block.

Starting from model B (eqs. 1-3) with V(rho, t) = V0(rho)(-1 + Gamma sin wt):

1. base state rho = rho0, v = w0(t) z_hat with w0 of eq. 11 (checked to solve
   eqs. 1-3 exactly);
2. linearisation rho = rho0 + e rho_L, v = (e u, w0 + e v), first order in e,
   in the box (lab) frame - so the advection w0 d_z of the perturbation is kept;
3. the plane wave rho_L = R(t) sin(kx x) e^{i q z}, u = A(t) cos(kx x) e^{i q z},
   v = W(t) sin(kx x) e^{i q z}, kx = pi m / L (eq. 19; "lab" frame), or the
   same wave riding with the block, e^{i q (z - Delta(t))}, Delta' = w0
   ("comoving" frame, eq. 15's xi);
4. elimination of u, v through the divergence amplitude d = -kx A + i q W
   (possible only when the drag -v/tau acts on both components, as eq. 15b
   writes it; with model B's drag on v_z only no scalar equation exists - this
   is checked too);
5. the scalar equation R'' + P1(t) R' + P0(t) R = 0 is split into the constant
   and harmonic parts of eq. 20:
       P1 = B + iC - i L(t),   P0 = D + iE - M(t) - i N(t).

Run ``python -m jgran.theory.derivations.linearisation`` to print the coefficients,
their differences from eqs. 21a-g as printed, and the checks (exit status 0
when all pass). `coefficient_functions` gives numeric versions used by
tests/test_stability.py to check jgran.theory.stability.coefficients.
"""

from __future__ import annotations

import functools
import sys

import sympy as sp

# --------------------------------------------------------------------------- #
# symbols
# --------------------------------------------------------------------------- #
t, x, z = sp.symbols("t x z", real=True)
eps = sp.Symbol("epsilon", real=True)
q, omega, tau, mu, te, rho0, v0, gamma, L = sp.symbols(
    "q omega tau mu T_e rho_0 V_0 Gamma L", positive=True
)
m = sp.Symbol("m", positive=True, integer=True)
dv0 = sp.Symbol("V_0p", real=True)  # V0'(rho0)
pihat = sp.pi / L
# the derivation keeps kx = pi m / L and Vhat = Gamma V0 / (1 + w^2 tau^2) as
# symbols (polynomial algebra is fast); SUBS puts their values in at the end
kx, Vh = sp.symbols("k_x Vhat", positive=True)
wt = omega * tau
vhat = gamma * v0 / (1 + wt**2)  # text after eq. 11
SUBS = {kx: pihat * m, Vh: vhat}
k2 = kx**2 + q**2
S = sp.sin(omega * t) - wt * sp.cos(omega * t)
w0 = -v0 + Vh * S  # eq. 11

# harmonic placeholders
_s1, _c1, _s2, _c2 = sp.symbols("s1 c1 s2 c2", real=True)
HARMONICS = {"L": ("c1", "s1"), "M": ("c1", "s1", "c2", "s2"), "N": ("c1", "s1")}

PARAMS = (q, gamma, omega, tau, mu, te, rho0, v0, dv0, L, m)


def base_state_residuals():
    """Residuals of eqs. 1-3 at rho = rho0, v = w0(t) z_hat (all must simplify to 0)."""
    return [sp.expand(r.subs(Vh, vhat)) for r in _model_b(drag="isotropic", order=0)[0]]


def _model_b(drag="isotropic", order=1):
    """Model B about the bouncing block, expanded to the given order in eps.

    drag="isotropic": -v/tau in both momentum equations (eq. 15b);
    drag="z": -v_z/tau only (eq. 3, the model as simulated).
    """
    R = sp.Function("rho_L")(x, z, t)
    U = sp.Function("u")(x, z, t)
    W = sp.Function("v")(x, z, t)
    V0 = sp.Function("V0")
    rho = rho0 + eps * R
    vx = eps * U
    vz = w0 + eps * W
    g = -1 + gamma * sp.sin(omega * t)

    def lap(f):
        return sp.diff(f, x, 2) + sp.diff(f, z, 2)

    mass = sp.diff(rho, t) + sp.diff(rho * vx, x) + sp.diff(rho * vz, z)
    xmom = sp.diff(vx, t) + vx * sp.diff(vx, x) + vz * sp.diff(vx, z) + te / rho * sp.diff(rho, x) - mu * lap(vx)
    if drag == "isotropic":
        xmom += vx / tau
    elif drag != "z":
        raise ValueError("drag must be 'isotropic' or 'z'")
    zmom = (
        sp.diff(vz, t) + vx * sp.diff(vz, x) + vz * sp.diff(vz, z)
        - (V0(rho) * g - vz) / tau + te / rho * sp.diff(rho, z) - mu * lap(vz)
    )
    out = []
    for e in (mass, xmom, zmom):
        e = sp.diff(e, eps, order).subs(eps, 0).doit() if order else e.subs(eps, 0)
        # V0'(rho0) appears as Subs(Derivative(V0(xi), xi), xi, rho0) or Derivative(V0(rho0), rho0)
        e = e.replace(lambda a: isinstance(a, (sp.Subs, sp.Derivative)) and a.has(V0), lambda a: dv0)
        assert not any(isinstance(a, sp.Derivative) and a.has(V0) for a in sp.preorder_traversal(e))
        e = e.subs(V0(rho0), v0)
        out.append(sp.expand(e))
    return out, (R, U, W)


def _mode_equations(frame="lab", drag="isotropic"):
    """The three linear equations for the amplitudes R, A, W of the plane wave."""
    (mass, xmom, zmom), (R, U, W) = _model_b(drag=drag, order=1)
    Rq, Aq, Wq = (sp.Function(n)(t) for n in ("R", "A", "W"))
    if frame == "lab":
        phase = sp.exp(sp.I * q * z)
    elif frame == "comoving":
        Delta = sp.Function("Delta")(t)
        phase = sp.exp(sp.I * q * (z - Delta))
    else:
        raise ValueError("frame must be 'lab' or 'comoving'")
    sx, cx = sp.sin(kx * x), sp.cos(kx * x)
    subs = {R: Rq * sx * phase, U: Aq * cx * phase, W: Wq * sx * phase}
    eqs = []
    for e, shape in ((mass, sx), (xmom, cx), (zmom, sx)):
        e = e.subs(subs).doit()
        if frame == "comoving":
            e = e.subs(sp.Derivative(Delta, t), w0)
        e = sp.expand(sp.powsimp(sp.expand(e / (shape * phase))))
        assert not e.has(x) and not e.has(z), e
        eqs.append(sp.expand(e))
    return eqs, (Rq, Aq, Wq)


def scalar_mode_equation(frame="lab", drag="isotropic"):
    """R'' + P1 R' + P0 R (eqs. 16-19) for the given frame; None if it does not close.

    Returns (P1, P0) as sympy expressions in t, or None when the divergence
    equation still contains the vertical amplitude W (drag="z").
    """
    (mass, xmom, zmom), (Rq, Aq, Wq) = _mode_equations(frame, drag)
    d = sp.Function("d")(t)
    # divergence of the momentum equations: -kx * (x) + i q * (z)
    div = sp.expand(-kx * xmom + sp.I * q * zmom)
    div = sp.expand(div.subs(Aq, (sp.I * q * Wq - d) / kx).doit())
    if not (_is_zero(div.diff(Wq)) and _is_zero(div.diff(sp.Derivative(Wq, t)))):
        return None
    # continuity gives d = -(R' + i q w_rel R)/rho0
    mass_d = sp.expand(mass.subs(Aq, (sp.I * q * Wq - d) / kx))
    dsol = sp.expand(-mass_d.subs(d, 0) / mass_d.coeff(d))
    assert not dsol.has(Wq)
    eq = sp.expand(-rho0 * div.subs(sp.Derivative(d, t), sp.diff(dsol, t)).subs(d, dsol).doit())
    r2, r1, r0 = sp.symbols("r2 r1 r0")
    eq = eq.subs(sp.Derivative(Rq, (t, 2)), r2).subs(sp.Derivative(Rq, t), r1).subs(Rq, r0)
    eq = sp.expand(eq)
    lead = sp.cancel(eq.coeff(r2))
    P1 = sp.expand(eq.coeff(r1) / lead)
    P0 = sp.expand(eq.coeff(r0) / lead)
    assert _is_zero(eq - lead * (r2 + P1 * r1 + P0 * r0))
    return P1, P0


def _is_zero(e) -> bool:
    """Exact zero test for rational functions of the symbols (no simplify)."""
    return sp.expand(sp.numer(sp.together(sp.expand(e)))) == 0


def _tidy(e):
    """Canonical compact form of a rational expression."""
    return sp.factor(sp.cancel(sp.together(e)))


def _harmonic_split(expr):
    """Split a trig polynomial in omega t (degree <= 2) into const + c1 cos + s1 sin + c2 cos2 + s2 sin2."""
    sn, cs = sp.symbols("_sn _cs")
    e = sp.expand(sp.expand_trig(expr)).subs({sp.sin(omega * t): sn, sp.cos(omega * t): cs})
    assert not e.has(t), e
    poly = sp.Poly(e, sn, cs)
    table = {
        (0, 0): 1,
        (1, 0): _s1,
        (0, 1): _c1,
        (2, 0): (1 - _c2) / 2,
        (0, 2): (1 + _c2) / 2,
        (1, 1): _s2 / 2,
    }
    out = 0
    for mon, coef in poly.terms():
        if mon not in table:
            raise ValueError(f"harmonic of order > 2: {mon}")
        out += coef * table[mon]
    out = sp.expand(out)
    parts = {k: sp.expand(out.coeff(h)) for k, h in (("c1", _c1), ("s1", _s1), ("c2", _c2), ("s2", _s2))}
    parts["const"] = sp.expand(out.subs({_c1: 0, _s1: 0, _c2: 0, _s2: 0}))
    return parts


def _re_im(e):
    """Real and imaginary parts of an expanded expression with real symbols."""
    e = sp.expand(e)
    im = sp.expand(e.coeff(sp.I))
    re = sp.expand(e - sp.I * im)
    assert not re.has(sp.I) and not im.has(sp.I)
    return re, im


@functools.lru_cache(maxsize=None)
def derive(frame="lab"):
    """Coefficients B, C, D, E, L_q, M_q, N_q of eq. 20 re-derived from eqs. 1-3.

    Arguments: frame ("lab": wave e^{i q z} in the box frame, eq. 19;
    "comoving": e^{i q xi}, xi = z - Delta(t)).
    Returns: dict of sympy expressions; L, M, N are dicts of harmonic
    amplitudes {"c1", "s1"[, "c2", "s2"]} in the lab time t.
    """
    P1, P0 = scalar_mode_equation(frame, "isotropic")
    h1 = {k: _re_im(v) for k, v in _harmonic_split(P1).items()}
    h0 = {k: _re_im(v) for k, v in _harmonic_split(P0).items()}
    for k in ("c1", "s1", "c2", "s2"):
        assert _is_zero(h1[k][0]), f"time-dependent real part in the rho' coefficient: {k}"
    assert _is_zero(h1["c2"][1]) and _is_zero(h1["s2"][1])
    for k in ("c2", "s2"):
        assert _is_zero(h0[k][1]), "second harmonic in N"
    out = {
        "B": _tidy(h1["const"][0]),
        "C": _tidy(h1["const"][1]),
        "D": _tidy(h0["const"][0]),
        "E": _tidy(h0["const"][1]),
        "L": {k: _tidy(-h1[k][1]) for k in HARMONICS["L"]},
        "M": {k: _tidy(-h0[k][0]) for k in HARMONICS["M"]},
        "N": {k: _tidy(-h0[k][1]) for k in HARMONICS["N"]},
    }
    return out


def printed():
    """Eqs. 21a-g as printed, with the reading of docs/paper-notes.md item 3, Vhat_p = V0/(1 + w^2 tau^2).

    N_q uses the 1/tau of the time-shifted form after eq. 21 (eq. 21g prints 1/2);
    E uses pihat^2 without m^2, as printed.
    """
    vp = v0 / (1 + wt**2)
    D0 = te * k2
    Lt = -2 * q * gamma * vp * S
    Mt = q**2 * ((wt**2 - 1) / 2 * gamma**2 * vp**2 * sp.cos(2 * omega * t)
                 - wt * gamma**2 * vp**2 * sp.sin(2 * omega * t))
    Nt = -gamma * rho0 * q * dv0 / tau * sp.sin(omega * t)
    return {
        "B": mu * (pihat**2 * m**2 + q**2) + 1 / tau,
        "C": -2 * q * v0,
        "D": D0 - q**2 * (v0**2 + gamma**2 * vp**2 / 2 * (1 + wt**2)),
        "E": q * mu * (pihat**2 + q**2) - rho0 * q * v0 / tau,
        "L": {k: v for k, v in _harmonic_split(Lt).items() if k in HARMONICS["L"]},
        "M": {k: v for k, v in _harmonic_split(Mt).items() if k in HARMONICS["M"]},
        "N": {k: v for k, v in _harmonic_split(Nt).items() if k in HARMONICS["N"]},
    }


def closed_forms(frame="lab"):
    """The hand-simplified forms implemented in jgran.theory.stability.coefficients.

    lab:      B = mu k^2 + 1/tau, C = -2 q V0,
              D = T_e k^2 - q^2 (V0^2 + Vhat^2 (1 + w^2 tau^2)/2),
              E = -q mu k^2 V0 - q (V0 + rho0 V0')/tau,
              L = -2 q Vhat S(t), M = q^2 Vhat^2 [(w^2tau^2-1)/2 cos 2wt - w tau sin 2wt] - 2 q^2 V0 Vhat S(t),
              N = -q mu k^2 Vhat S(t) - q Gamma (V0 + rho0 V0')/tau sin wt
    comoving: B as above, C = 0, D = T_e k^2, E = -q rho0 V0'/tau, L = M = 0,
              N = -q Gamma rho0 V0'/tau sin wt
    """
    B = mu * k2 + 1 / tau
    if frame == "comoving":
        Nt = -q * gamma * rho0 * dv0 / tau * sp.sin(omega * t)
        zero = sp.Integer(0)
        return {
            "B": B, "C": zero, "D": te * k2, "E": -q * rho0 * dv0 / tau,
            "L": {k: zero for k in HARMONICS["L"]},
            "M": {k: zero for k in HARMONICS["M"]},
            "N": {k: v for k, v in _harmonic_split(Nt).items() if k in HARMONICS["N"]},
        }
    Lt = -2 * q * Vh * S
    Mt = (q**2 * Vh**2 * ((wt**2 - 1) / 2 * sp.cos(2 * omega * t) - wt * sp.sin(2 * omega * t))
          - 2 * q**2 * v0 * Vh * S)
    Nt = -q * mu * k2 * Vh * S - q * gamma * (v0 + rho0 * dv0) / tau * sp.sin(omega * t)
    return {
        "B": B,
        "C": -2 * q * v0,
        "D": te * k2 - q**2 * (v0**2 + Vh**2 * (1 + wt**2) / 2),
        "E": -q * mu * k2 * v0 - q * (v0 + rho0 * dv0) / tau,
        "L": {k: v for k, v in _harmonic_split(Lt).items() if k in HARMONICS["L"]},
        "M": {k: v for k, v in _harmonic_split(Mt).items() if k in HARMONICS["M"]},
        "N": {k: v for k, v in _harmonic_split(Nt).items() if k in HARMONICS["N"]},
    }


def _flat(c):
    for k in ("B", "C", "D", "E"):
        yield k, c[k]
    for k in ("L", "M", "N"):
        for h in HARMONICS[k]:
            yield f"{k}.{h}", c[k][h]


def difference(a, b):
    """Term-by-term simplified a - b of two coefficient dicts (flattened keys)."""
    fb = {k: sp.sympify(v).subs(SUBS) for k, v in _flat(b)}
    out = {}
    for k, v in _flat(a):
        dlt = sp.sympify(v).subs(SUBS) - fb[k]
        out[k] = 0 if _is_zero(dlt) else _tidy(dlt)
    return out


def shift_identities():
    """Check the time-shifted L_q, M_q, N_q after eq. 21 against eqs. 21e-g.

    Returns dict: L and M agree (True/False), and the ratio N_shifted / N_21g
    (2/tau: eq. 21g's 1/2 and the shifted form's 1/tau differ unless tau = 2).
    """
    t0, T = sp.symbols("t_0 T", real=True)
    vp = v0 / (1 + wt**2)
    L21 = -2 * q * gamma * vp * S
    M21 = q**2 * ((wt**2 - 1) / 2 * gamma**2 * vp**2 * sp.cos(2 * omega * t) - wt * gamma**2 * vp**2 * sp.sin(2 * omega * t))
    N21 = -gamma * rho0 * q * dv0 / 2 * sp.sin(omega * t)
    Ls = -2 * q * gamma * vp * ((sp.sin(omega * t0) - wt * sp.cos(omega * t0)) * sp.cos(omega * T)
                                + (sp.cos(omega * t0) + wt * sp.sin(omega * t0)) * sp.sin(omega * T))
    a = (wt**2 - 1) / 2
    Ms = q**2 * gamma**2 * vp**2 * ((a * sp.cos(2 * omega * t0) - wt * sp.sin(2 * omega * t0)) * sp.cos(2 * omega * T)
                                    - (a * sp.sin(2 * omega * t0) + wt * sp.cos(2 * omega * t0)) * sp.sin(2 * omega * T))
    Ns = -gamma * rho0 * q * dv0 / tau * (sp.sin(omega * t0) * sp.cos(omega * T) + sp.cos(omega * t0) * sp.sin(omega * T))
    sh = {t: t0 + T}

    def same(a_, b_):
        return sp.simplify(sp.expand_trig(sp.expand(a_.subs(sh) - b_))) == 0

    return {
        "L": same(L21, Ls),
        "M": same(M21, Ms),
        "N_ratio": sp.simplify(sp.expand_trig(Ns) / sp.expand_trig(N21.subs(sh))),
    }


def coefficient_functions(method="rederived"):
    """Numeric functions of the sympy coefficients, for cross-checks.

    Arguments: method ("rederived" = lab frame, "comoving", "printed").
    Returns: f(q, gamma, omega, tau, mu, te, rho0, v0, dv0, L, m) -> dict with
    the same layout as jgran.theory.stability.coefficients (floats).
    """
    c = {"rederived": lambda: derive("lab"), "comoving": lambda: derive("comoving"), "printed": printed}[method]()
    flat = {k: sp.sympify(v).subs(SUBS) for k, v in _flat(c)}
    keys = list(flat)
    fn = sp.lambdify(PARAMS, [flat[k] for k in keys], modules="math")

    def f(*args):
        vals = fn(*args)
        out = {"L": {}, "M": {}, "N": {}}
        for k, v in zip(keys, vals):
            if "." in k:
                a, h = k.split(".")
                out[a][h] = float(v)
            else:
                out[k] = float(v)
        return out

    return f


def main(argv=None) -> int:
    """Print the derivation and run every check; return 0 when all pass."""
    ok = True

    def check(name, cond):
        nonlocal ok
        ok &= bool(cond)
        print(f"  [{'ok' if cond else 'FAIL'}] {name}")

    print("Model B about the uniform bouncing block rho0, w0(t) z_hat (eq. 11)")
    check("w0(t) of eq. 11 solves eqs. 1-3 (zeroth order)", all(_is_zero(r) for r in base_state_residuals()))
    check("model B with drag on v_z only (eq. 3) has no closed scalar rho equation",
          scalar_mode_equation("lab", "z") is None)
    sid = shift_identities()
    check("time-shifted L_q after eq. 21 equals eq. 21e at t = t0 + T", sid["L"])
    check("time-shifted M_q after eq. 21 equals eq. 21f at t = t0 + T", sid["M"])
    print(f"  N_q shifted / N_q eq. 21g = {sid['N_ratio']}  (1/tau vs 1/2; eq. 18 gives 1/tau)")
    pr = printed()
    for frame in ("lab", "comoving"):
        c = derive(frame)
        print(f"\nFrame '{frame}': rho_q'' + (B + iC) rho_q' + (D + iE) rho_q = i L rho_q' + M rho_q + i N rho_q")
        for k, v in _flat(c):
            print(f"  {k:5s} = {v}")
        diff = difference(c, closed_forms(frame))
        check(f"{frame}: sympy result equals the closed forms in jgran.theory.stability", all(v == 0 for v in diff.values()))
        if frame == "lab":
            print("  rederived - printed (eqs. 21a-g, docs/paper-notes.md item 3 reading):")
            for k, v in difference(c, pr).items():
                print(f"    {k:5s}: {v}")
    try:
        import math
        import random

        import numpy as np

        from jgran.theory import stability as st

        rnd = random.Random(1)
        worst = 0.0
        for method in ("rederived", "comoving", "printed"):
            f = coefficient_functions(method)
            for _ in range(5):
                p = st.Fig11Params(omega=rnd.uniform(0.3, 3), tau=rnd.uniform(0.3, 3), mu=rnd.uniform(0.1, 2),
                                   te=rnd.uniform(0.5, 4), rho0=rnd.uniform(0.1, 0.9), v0=rnd.uniform(0.1, 2),
                                   dv0=rnd.uniform(-20, 5), L=rnd.uniform(5, 60), m=rnd.randint(1, 4))
                qq, g = rnd.uniform(0.05, 3), rnd.uniform(0.5, 5)
                a = f(qq, g, p.omega, p.tau, p.mu, p.te, p.rho0, p.v0, p.dv0, p.L, p.m)
                b = st.coefficients(np.array([qq]), g, method, p)
                for k in ("B", "C", "D", "E"):
                    worst = max(worst, abs(a[k] - float(b[k][0])) / (1 + abs(a[k])))
                for k in ("L", "M", "N"):
                    for h in HARMONICS[k]:
                        bv = float(np.asarray(b[k].get(h, 0.0)).reshape(-1)[0])
                        worst = max(worst, abs(a[k][h] - bv) / (1 + abs(a[k][h])))
        print()
        check(f"numeric: jgran.theory.stability.coefficients matches sympy (max rel. err {worst:.1e})",
              worst < 1e-12 and math.isfinite(worst))
    except ImportError as exc:  # pragma: no cover
        print(f"  (skipped numeric cross-check: {exc})")
    print("\nall checks passed" if ok else "\nSOME CHECKS FAILED")
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
