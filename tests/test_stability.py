"""Analytic linear stability (paper section III): jgran.theory.stability and its CLI."""

import argparse
import json
import math
import random

import numpy as np
import pytest
from scipy.integrate import solve_ivp

from jgran.theory import stability as st
from cli_helpers import assert_picture

P = st.FIG11


# --------------------------------------------------------------------------- #
# fixed bed, eqs. 8-10
# --------------------------------------------------------------------------- #
def test_fixed_bed_stable_over_modes():
    m = np.arange(1, 65)[:, None]
    q = np.linspace(0.0, 10.0, 201)[None, :]
    for L, mu, tau, te in ((32.0, 1.0, 1.0, 2.0), (8.0, 0.5, 3.0, 3.0), (100.0, 0.01, 0.2, 10.0)):
        k2 = (math.pi * m / L) ** 2 + q**2
        sp_, sm_ = st.fixed_bed_growth_rates(k2, mu, tau, te)
        assert np.all(sp_.real < 0) and np.all(sm_.real < 0)
        assert st.fixed_bed_is_stable(k2, mu, tau, te)
        # roots of sigma^2 + B0 sigma + D0 = 0 with D0 = T_e k^2 (T_e once, docs/paper-notes.md item 2)
        b0, d0 = st.fixed_bed_coefficients(k2, mu, tau, te)
        for s in (sp_, sm_):
            assert np.allclose(s * s + b0 * s + d0, 0, atol=1e-9 * (1 + np.abs(d0)))
        assert np.allclose(sp_ * sm_, te * k2) and np.allclose(sp_ + sm_, -b0)


def test_fixed_bed_full_linearisation():
    rng = np.random.default_rng(0)
    for _ in range(20):
        kx2, kz2 = rng.uniform(0.001, 4, 2)
        mu, tau, te = rng.uniform(0.1, 3, 3)
        ev = st.fixed_bed_eigenvalues(kx2, kz2, mu, tau, te, drag="both")
        roots = st.fixed_bed_growth_rates(kx2 + kz2, mu, tau, te)
        for r in roots:  # isotropic drag: eq. 9's roots plus the shear mode
            assert np.min(np.abs(ev - r)) < 1e-9
        assert np.min(np.abs(ev + (1 / tau + mu * (kx2 + kz2)))) < 1e-9
        evz = st.fixed_bed_eigenvalues(kx2, kz2, mu, tau, te, drag="z")  # model B: drag on v_z only
        assert np.all(evz.real < 0)


# --------------------------------------------------------------------------- #
# bouncing block, eqs. 11-14
# --------------------------------------------------------------------------- #
@pytest.mark.parametrize("gamma", [1.5, 2.0, 2.27, 3.0, 5.0, 8.0])
@pytest.mark.parametrize("eps", [0.0, 0.05, 0.3])
def test_launch_and_landing_satisfy_eqs_12_14(gamma, eps):
    omega, tau, v0 = 1.0, 1.0, 0.5
    if not st.launch_exists(gamma, omega, tau, eps):
        pytest.skip("no launch")
    b = st.bouncing_block(gamma, omega=omega, tau=tau, v0=v0, epsilon=eps)
    lhs = gamma / (1 + (omega * tau) ** 2) * (math.sin(omega * b.t0) - omega * tau * math.cos(omega * b.t0))
    assert abs(lhs - (1 + eps)) < 1e-12  # eq. 12
    assert abs(float(st.bouncing_velocity(b.t0, gamma, v0, omega, tau)) - eps * v0) < 1e-12
    assert abs(float(st.gap(b.t1, b.t0, gamma, v0, omega, tau))) < 1e-12  # eq. 14
    assert b.tf > 0
    # first root: Delta > 0 strictly inside the flight
    tt = np.linspace(b.t0, b.t1, 2001)[1:-1]
    assert np.all(st.gap(tt, b.t0, gamma, v0, omega, tau) > 0)
    # and the derivative of eq. 14 is eq. 11
    h = 1e-6
    t = b.t0 + 0.37 * b.tf
    num = (st.gap(t + h, b.t0, gamma, v0, omega, tau) - st.gap(t - h, b.t0, gamma, v0, omega, tau)) / (2 * h)
    assert abs(num - st.bouncing_velocity(t, gamma, v0, omega, tau)) < 1e-8


def test_launch_threshold_and_flight_time():
    assert st.launch_threshold(1.0, 1.0) == pytest.approx(math.sqrt(2))
    assert not st.launch_exists(1.4, 1.0, 1.0) and st.launch_exists(1.42, 1.0, 1.0)
    assert st.flight_time(1.4) == 0.0
    tfs = [st.flight_time(g) for g in (1.45, 2.0, 3.0, 5.0)]
    assert all(a < b for a, b in zip(tfs, tfs[1:]))  # T_f grows with Gamma
    with pytest.raises(ValueError):
        st.launch_time(2.0, 1.0, 1.0, epsilon=-0.1)


def test_paper_block_pairs_are_inconsistent():
    """docs/paper-notes.md item 5: the quoted (t0, t1) do not satisfy Delta(t1) = 0 with their own t0."""
    rows = st.bouncing_block_table()
    for r in rows:
        assert abs(r["paper_delta_at_paper_t1"]) > 0.1
        # both quoted t0 correspond to epsilon = sqrt(1 + w^2 tau^2) - 1 in eq. 12, not 0
        assert r["paper_t0_implied_epsilon"] == pytest.approx(math.sqrt(2) - 1, abs=1e-3)
        assert abs(r["eq12_residual"]) < 1e-12 and abs(r["eq14_residual"]) < 1e-12
    assert rows[0]["t0"] == pytest.approx(math.pi / 2, abs=1e-12)  # Gamma = 2, epsilon = 0


def test_fig10_data():
    d = st.fig10_data(2.0, n=301)
    assert d["t"][0] == pytest.approx(d["t0"]) and d["t"][-1] == pytest.approx(d["t0"] + 2 * math.pi)
    assert np.all(d["delta_block"] >= 0) and np.all(d["delta_block"][d["t"] > d["t1"]] == 0)
    assert np.allclose(d["w0"], st.bouncing_velocity(d["t"], 2.0, 0.5, 1.0, 1.0))


# --------------------------------------------------------------------------- #
# averaged growth rate, eqs. 20-28
# --------------------------------------------------------------------------- #
def test_eq26_is_real_part_of_eq25():
    rng = np.random.default_rng(1)
    B, C, D, E = rng.uniform(0.1, 3, 50), rng.normal(size=50), rng.normal(size=50) * 3, rng.normal(size=50) * 3
    rp, rm = st.growth_rate_eq26(B, C, D, E)
    sp_, sm_ = st.growth_rates_eq25(B, C, D, E)
    assert np.allclose(np.maximum(rp, rm), np.maximum(sp_.real, sm_.real))
    assert np.allclose(np.minimum(rp, rm), np.minimum(sp_.real, sm_.real))
    for s in (sp_, sm_):
        assert np.allclose(s * s + (B + 1j * C) * s + D + 1j * E, 0, atol=1e-9)
    # the "exact" indicator has the sign of Re sigma_+ ; the printed eq. 27 does not always
    ind = st._indicator(B, C, D, E, "exact")
    assert np.all(np.sign(ind) == np.sign(rp))


def test_printed_averages_equal_harmonic_means():
    for g in (1.6, 2.27, 4.0):
        q = np.linspace(0.01, 2, 7)
        co = st.coefficients(q, g, "printed", P)
        b = st.bouncing_block(g)
        lit = st._printed_averages(q, g, b.t0, b.tf, P)
        gen = [st._harmonic_mean(co[k], b.t0, b.t1, 1.0) for k in ("L", "M", "N")]
        # and both equal a quadrature of the time-dependent coefficients
        tt = np.linspace(b.t0, b.t1, 4001)
        for a, c, key in zip(lit, gen, ("L", "M", "N")):
            assert np.allclose(a, c, rtol=1e-12, atol=1e-13)
            h = co[key]
            f = sum(amp[:, None] * (np.cos if k[0] == "c" else np.sin)(int(k[1:]) * tt)[None, :] for k, amp in h.items())
            assert np.allclose(np.trapezoid(f, tt, axis=1) / b.tf, c, atol=1e-6)


@pytest.mark.parametrize("method", ["printed", "rederived", "comoving"])
def test_sigma_eff_q0_closed_form(method):
    """Text after eq. 28: sigma_eff(0) = -B(0)^2 (B(0)^2 - |B(0)^2 - 4 D0(0)|) 2 pi/omega."""
    for p in (P, P.replace(L=3.0, te=4.0, mu=0.2, tau=2.0, omega=0.8)):
        ph2 = (math.pi / p.L) ** 2
        b0 = p.mu * ph2 + 1 / p.tau
        d0 = p.te * ph2
        want = -(b0**2) * (b0**2 - abs(b0**2 - 4 * d0)) * 2 * math.pi / p.omega
        for g in (1.0, 2.27, 3.5):
            got = float(st.sigma_eff(np.array([0.0]), g, method, p)[0])
            assert got == pytest.approx(want, rel=1e-12, abs=1e-15)


def test_sympy_rederivation_matches_implementation():
    from jgran.theory.derivations import linearisation as li

    rnd = random.Random(7)
    for method in ("rederived", "comoving", "printed"):
        f = li.coefficient_functions(method)
        for _ in range(6):
            p = st.Fig11Params(omega=rnd.uniform(0.3, 3), tau=rnd.uniform(0.3, 3), mu=rnd.uniform(0.1, 2),
                               te=rnd.uniform(0.5, 4), rho0=rnd.uniform(0.1, 0.9), v0=rnd.uniform(0.1, 2),
                               dv0=rnd.uniform(-20, 5), L=rnd.uniform(5, 60), m=rnd.randint(1, 4))
            q, g = rnd.uniform(0.05, 3), rnd.uniform(0.5, 5)
            a = f(q, g, p.omega, p.tau, p.mu, p.te, p.rho0, p.v0, p.dv0, p.L, p.m)
            b = st.coefficients(np.array([q]), g, method, p)
            for k in ("B", "C", "D", "E"):
                assert a[k] == pytest.approx(float(b[k][0]), rel=1e-12, abs=1e-12), (method, k)
            for k in ("L", "M", "N"):
                for h, v in a[k].items():
                    assert v == pytest.approx(float(np.asarray(b[k][h]).reshape(-1)[0]), rel=1e-12, abs=1e-12), (method, k, h)


def test_lab_and_comoving_mode_equations_are_the_same_physics():
    """Exact (unaveraged) mode equations: rho_lab = rho_co exp(-i q int w0), so |rho| agrees."""
    q, g = 0.7, 2.4
    p = P.replace(dv0=-1.0)

    def rhs(method):
        def f(t, y):
            P1, P0 = st.instantaneous_coefficients(np.array([q]), g, t, method, p)
            r, rd = y[0] + 1j * y[1], y[2] + 1j * y[3]
            rdd = -P1[0] * rd - P0[0] * r
            return [rd.real, rd.imag, rdd.real, rdd.imag]

        return f

    w00 = float(st.bouncing_velocity(0.0, g, p.v0, p.omega, p.tau))
    r0, rd0 = 1.0 + 0.3j, -0.2 + 0.5j
    co = solve_ivp(rhs("comoving"), (0, 2 * math.pi), [r0.real, r0.imag, rd0.real, rd0.imag], rtol=1e-10, atol=1e-12,
                   dense_output=True)
    rl = rd0 - 1j * q * w00 * r0
    lab = solve_ivp(rhs("rederived"), (0, 2 * math.pi), [r0.real, r0.imag, rl.real, rl.imag], rtol=1e-10, atol=1e-12,
                    dense_output=True)
    tt = np.linspace(0, 2 * math.pi, 9)
    a = np.hypot(*co.sol(tt)[:2])
    b = np.hypot(*lab.sol(tt)[:2])
    assert np.allclose(a, b, rtol=1e-6)


def test_critical_gamma_is_a_genuine_sign_change():
    r = st.critical_gamma("rederived", P, "exact", gamma_range=(2.1, 2.3), dgamma=0.05)
    assert r["kind"] == "crossing"
    gc = r["gamma_c"]
    G = lambda g: st.max_sigma_eff(g, "rederived", P, "exact")[0]  # noqa: E731
    assert G(gc - 1e-4) < 0 < G(gc + 1e-4)
    assert abs(G(gc)) < 1e-8
    assert 0 < r["q_c"] < 4 and not r["q_c_at_range_end"]


def test_eq28_onset_at_launch():
    """With eq. 28 as printed, max_q sigma_eff is 0 without flight and > 0 as soon as the block flies."""
    for method in ("printed", "rederived"):
        r = st.critical_gamma(method, P, "eq28", gamma_range=(st.launch_threshold(1, 1), 1.6), dgamma=0.1)
        assert r["kind"] == "at_launch" and r["gamma_c"] == pytest.approx(math.sqrt(2))
        assert abs(r["G_below_launch"]) < 1e-12
        assert st.max_sigma_eff(math.sqrt(2) + 1e-3, method, P, "eq28")[0] > 0


def test_existence_criterion():
    e = st.bouncing_existence(1.0, 1.0, 2.0, 32.0)
    assert e["exists"] and e["B0sq"] > e["two_D0"]
    # small box: (mu pihat^2 + 1/tau)^2 <= 2 T_e pihat^2 -> no bouncing state; the printed
    # (mu + pihat^2 + 1/tau)^2 (a typo) would say otherwise here
    e = st.bouncing_existence(1.0, 1.0, 2.1, 3.0)
    assert not e["exists"] and e["exists_printed_typo"]
    assert e["B0sq"] <= e["two_D0"]


# --------------------------------------------------------------------------- #
# CLI
# --------------------------------------------------------------------------- #
def test_cli_main_writes_files(tmp_path):
    from jgran.cli import stability as cli

    parser = argparse.ArgumentParser()
    sub = parser.add_subparsers(dest="command")
    cli.add_parser(sub)
    out = tmp_path / "stab"
    args = parser.parse_args(["stability", "--out", str(out), "--q", "0:2:41", "--criteria", "eq28,exact",
                              "--gamma-max", "2.3", "--dgamma", "0.1", "--gamma", "2.2,2.32"])
    assert cli.main(args) == 0
    for name in ("fig10.png", "fig11.png"):
        assert_picture(out / name)
    rep = json.loads((out / "stability.json").read_text())
    for meth in ("printed", "rederived"):
        r = rep["methods"][meth]
        assert r["criterion"] == "eq28" and "gamma_c" in r and "q_c" in r
        assert set(r["criteria"]) == {"eq28", "exact"}
        assert set(r["q_c_at_gamma"]) == {"2.2", "2.32"}
    assert len(rep["bouncing_block"]) == 2 and rep["fixed_bed"]["stable"]
    ex = rep["methods"]["rederived"]["criteria"]["exact"]
    assert ex["kind"] == "crossing" and 2.1 < ex["gamma_c"] < 2.3
