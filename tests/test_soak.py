"""Soak and positivity studies (slow: `pytest -m slow tests/test_soak.py -s`; a few minutes on 2 cores).

- 2000 periods of the default 32 x 32 case at Gamma = 2.25 and 3.5: every value
  finite, total mass constant to rounding; at Gamma = 3.5 the same run in pieces
  of 500 periods with checkpoints written and read back is bitwise the same.
- Positivity near the lid at extreme but physical settings (Gamma up to 5,
  T = 0.5, mean density 0.1 and 0.49, omega = 1 and 15): which cases the
  centred mass flux of the paper's scheme survives, and that a donor-bounded
  face density (the remedy proposed in docs/reliability.md) keeps all of them
  positive with mass exact, and leaves the default case bitwise unchanged.
"""

import itertools

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jgran import Grid, Params, initial_state
from jgran.integrate import checkpoint as ckm
from jgran.integrate.solve import BlowUpError, check_blowup, simulate, solve_batch

pytestmark = pytest.mark.slow


def _mass_drift(rho):
    mass = np.sum(rho, axis=(-2, -1))
    return float(np.max(np.abs(mass - mass[..., :1]) / mass[..., :1]))


@pytest.mark.parametrize("gamma", [2.25, 3.5])
def test_soak_2000_periods(gamma, tmp_path):
    g = Grid(32, 32)
    s0 = initial_state(g, 0.35)
    p = Params(gamma=gamma)
    run = simulate(s0, p, g, periods=2000, average_periods=4, probe=(15, 15), progress=False)  # BlowUpError on any bad value
    sol = run.solution
    rho = np.asarray(sol.state.rho)
    for a in jax.tree_util.tree_leaves((sol.state, sol.integrals, sol.probe)):
        assert np.all(np.isfinite(np.asarray(a)))
    drift = _mass_drift(rho)
    steps = 2000 * run.config.steps_per_period
    print(f"\nsoak Gamma = {gamma}: {steps} rk3 steps (dt = {run.dt:.4g}), mass drift max|M(t) - M(0)|/M(0) = {drift:.2e}, "
          f"rho in [{rho.min():.3e}, {rho.max():.4f}], max |v| = {max(float(np.abs(np.asarray(v)).max()) for v in (sol.state.vx, sol.state.vz)):.3g}")
    assert drift < 1e-12  # rounding: ~1e-16 per step, random-walk accumulated; a real leak would be >> 1e-12
    if gamma == 3.5:  # the same run in 4 pieces, each checkpoint written to disk and read back before going on
        cfg, dt = ckm.plan_run(s0, p, g, periods=2000, average_periods=4, probe=(15, 15), progress=False)
        assert cfg == run.config
        path = tmp_path / "soak.ckpt.nc"
        run1 = ckm.run_in_pieces(s0, p, g, cfg, dt, every=500, on_checkpoint=lambda c: ckm.write_checkpoint(path, c))
        ck = ckm.read_checkpoint(path)
        assert ck.period == 2000
        for a, b in zip(jax.tree_util.tree_leaves((run.solution.state, run.solution.integrals, run.solution.probe, run.solution.t)),
                        jax.tree_util.tree_leaves((run1.solution.state, run1.solution.integrals, run1.solution.probe, run1.solution.t))):
            assert np.array_equal(np.asarray(a), np.asarray(b))
        assert np.array_equal(ck.state.rho, np.asarray(run.final_state.rho))


# ------------------------------------------------------------------ positivity near the lid

GAMMAS, TES, MEANS = (2.25, 3.5, 5.0), (0.5, 2.0), (0.1, 0.35, 0.49)
COMBOS = list(itertools.product(GAMMAS, TES, MEANS))

# Regression pin, found with the centred (arithmetic-mean) face density of jgran.core.model (`pytest -m slow
# tests/test_soak.py -k omega_1 -s` prints the table), rk3 at the chosen step, omega = 1,
# 20 periods (the same at a quarter of the step: a property of the space discretisation, not of dt).
CENTRED_FAILS_OMEGA_1 = {(2.25, 0.5, 0.1), (2.25, 0.5, 0.35), (3.5, 0.5, 0.1), (3.5, 0.5, 0.35), (3.5, 0.5, 0.49),
                         (5.0, 0.5, 0.1), (5.0, 0.5, 0.35), (5.0, 0.5, 0.49), (5.0, 2.0, 0.1)}


def _batch(omega, periods, flux_limit=None, **kw):
    g = Grid(32, 32, flux_limit=flux_limit)
    p = Params(gamma=jnp.array([c[0] for c in COMBOS]), omega=omega, te=jnp.array([c[1] for c in COMBOS]))
    s0 = jax.vmap(lambda m: initial_state(g, m))(jnp.array([c[2] for c in COMBOS]))
    cfg, _ = ckm.plan_run(s0, p, g, periods=periods, average_periods=1, **kw)  # one step for all: the most demanding
    solution = solve_batch(s0, p, g, cfg, lanes=False)  # vmap: lanes=True trips over the unbatched leaves (see docs)
    failed, rho_min, drift = set(), {}, {}
    for m, c in enumerate(COMBOS):
        member = jax.tree_util.tree_map(lambda a: a[m], solution)
        rho = np.asarray(member.state.rho)
        try:
            check_blowup(member, g, member=f" {c}")
            rho_min[c], drift[c] = float(rho.min()), _mass_drift(rho)
        except BlowUpError:
            failed.add(c)
    return failed, rho_min, drift, cfg


def _report(title, failed, rho_min, drift):
    print(f"\n{title}: {len(failed)} of {len(COMBOS)} cases blew up")
    for c in COMBOS:
        state = "BLOW-UP (density reached zero)" if c in failed else f"min rho {rho_min[c]:.2e}, mass drift {drift[c]:.1e}"
        print(f"  Gamma {c[0]:<4} T {c[1]:<3} mean {c[2]:<4}: {state}")


def test_positivity_of_the_centred_scheme_omega_1():
    failed, rho_min, drift, _ = _batch(1.0, 20)
    _report("centred mass flux, omega = 1, 20 periods", failed, rho_min, drift)
    assert failed == CENTRED_FAILS_OMEGA_1
    assert all(d < 1e-13 for d in drift.values())


def test_positivity_omega_15_resolved_forcing():
    # omega = 15 at the stability step would be ~2 steps a period: force 32 a period to resolve the forcing
    failed, rho_min, drift, cfg = _batch(15.0, 200, dt=2 * np.pi / 15 / 32)
    _report(f"centred mass flux, omega = 15, 200 periods, {cfg.steps_per_period} steps/period", failed, rho_min, drift)
    assert failed == set()
    assert all(d < 1e-13 for d in drift.values())


def test_positivity_with_a_donor_bounded_face_density():
    failed, rho_min, drift, _ = _batch(1.0, 100, flux_limit=2.0)  # Grid(flux_limit=2): min(mean, 2 x donor cell)
    _report("donor-bounded face density (kappa = 2), omega = 1, 100 periods", failed, rho_min, drift)
    assert failed == set()
    assert all(r > 0 for r in rho_min.values()) and all(d < 1e-13 for d in drift.values())


def test_the_remedy_leaves_the_default_case_bitwise_unchanged():
    g, s0 = Grid(32, 32), initial_state(Grid(32, 32), 0.35)
    ref = simulate(s0, Params(), g, periods=50, average_periods=4)
    new = simulate(s0, Params(), Grid(32, 32, flux_limit=2.0), periods=50, average_periods=4)
    assert np.array_equal(np.asarray(ref.solution.state.rho), np.asarray(new.solution.state.rho))
    assert np.array_equal(np.asarray(ref.solution.state.vz), np.asarray(new.solution.state.vz))
