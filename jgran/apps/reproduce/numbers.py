"""The measurements of each case, for the report, the claims and the figures.

Every diagnostic is the library's (`jgran.analysis.diagnostics`: window means, streamfunction,
convection amplitude, lid residual, centred fluxes, rolls; `jgran.theory.fixed_bed`);
they run on the host (NumPy) copies of the solutions that `runner.run_members` keeps. What is
defined here is the reproduction's own reading of them: wall-flow directions, the roll table,
growth or decay of the mean flow, spectra at the probe cell, the Mach number of the forcing.
`analyse` collects them per figure (`_fig1` ... `_longtail`).
"""

from __future__ import annotations

import dataclasses
import math

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

from ...analysis import diagnostics
from ...analysis.diagnostics import MAIN_FRACTION, find_rolls, mean_fields, window_mean
from ...core.grid import Grid
from ...core.laws import CutoffLaw
from ...core.model import rhs
from ...core.params import Params
from ...core.state import uniform_fixed_bed
from ...theory.fixed_bed import fixed_bed_profile, locked_height
from .runner import first_result
from .settings import QUIET, SIGNIFICANT, WALL_BAND, Case, Settings

RHO_C = 0.501  # the cutoff law's rho_c (Fig. 1)

# The library's diagnostics, compiled whole: called eagerly on host arrays, each jax.numpy operation
# would compile on its own for every grid shape (about 160 small compiles, 13 s of a fast run).


@eqx.filter_jit
def _mean_flow(jx, jz, grid: Grid):
    """psi, max |psi|, lid residual and the centred mean flux of the mean mass flux (jx, jz) (`jgran.analysis.diagnostics`)."""
    psi = diagnostics.streamfunction(jx, grid)
    centred = diagnostics.centred_fluxes(diagnostics.MeanFields(rho=None, jx=jx, jz=jz, duration=None), grid)
    return psi, diagnostics.convection_amplitude(psi), diagnostics.lid_residual(psi), centred


@eqx.filter_jit
def _amplitudes(jx, grid: Grid):
    """max |psi| of the mean flows whose x-fluxes `jx` stacks."""
    return diagnostics.convection_amplitude(diagnostics.streamfunction(jx, grid))


# ----------------------------------------------------------------------------- reading a mean flow


def wall_flow(psi, grid: Grid, band: float = WALL_BAND) -> dict:
    """Direction of the mean mass flux along each side wall and in the middle.

    With Jz = -d_x psi and psi = 0 on the walls, the upward flux through the band
    0 < x < w next to the left wall is -psi(w, z), and next to the right wall
    +psi(Lx - w, z); averaged over z and divided by max |psi| it is a signed,
    dimensionless number. "up"/"down" when its size is at least `QUIET`, else "none".
    """
    psi = np.asarray(psi)
    amp = float(np.max(np.abs(psi)))
    k = int(max(1, min(round(band / float(grid.dx)), grid.nx // 4)))
    left = -float(np.mean(psi[k, :])) / amp if amp > 0 else 0.0
    right = float(np.mean(psi[grid.nx - k, :])) / amp if amp > 0 else 0.0
    c0, c1 = grid.nx // 2 - k // 2, grid.nx // 2 - k // 2 + k
    centre = -float(np.mean(psi[c1, :] - psi[c0, :])) / amp if amp > 0 else 0.0

    def word(v):
        return "none" if abs(v) < QUIET else ("up" if v > 0 else "down")

    return {"left": word(left), "right": word(right), "centre": word(centre),
            "left_flux": left, "right_flux": right, "centre_flux": centre, "band": k * float(grid.dx)}


def roll_table(psi, grid: Grid, min_fraction: float = 0.05) -> list[dict]:
    """The rolls of `jgran.analysis.diagnostics.find_rolls` (the one definition: local extrema of psi) as
    the report lists them: sense "ccw"/"cw", position as box fractions (x/Lx, z/Lz), strength
    |psi| / max |psi|; sorted by x."""
    psi = np.asarray(psi, dtype=float)
    amp = float(np.max(np.abs(psi)))
    if not (amp > 0 and np.isfinite(amp)):
        return []
    return [{"sense": "ccw" if r.peak > 0 else "cw", "x": r.x / float(grid.lx), "z": r.z / float(grid.lz),
             "strength": abs(r.peak) / amp} for r in find_rolls(psi, grid, min_fraction, min_amplitude=0.0)]


def interval_amplitudes(run):
    """max |psi| of the mean flow over each saved interval: `diagnostics.period_amplitudes`, all
    intervals in one call (`window_mean` with index arrays, then `streamfunction` and
    `convection_amplitude` over the stack)."""
    sol = run.solution
    t = np.asarray(sol.t)
    k = np.arange(len(t))
    m = window_mean(sol, k[:-1], k[1:])
    return t[1:], np.asarray(_amplitudes(m.jx, run.grid))


def history_numbers(t, a) -> dict:
    """Growth or decay of the mean-flow amplitude over a run (per saved interval)."""
    t, a = np.asarray(t), np.asarray(a)
    n = len(a)
    mid = a[n // 2] if n else float("nan")
    end = a[-1] if n else float("nan")
    peak = float(np.max(a)) if n else float("nan")
    ratio = float(end / mid) if mid > 0 else float("nan")
    trend = "steady" if abs(ratio - 1) < 0.05 else ("decaying" if ratio < 1 else "growing")
    return {"end": float(end), "mid": float(mid), "peak": peak, "end_over_mid": ratio, "end_over_peak": float(end / peak) if peak > 0 else float("nan"),
            "trend": trend, "t_mid": float(t[n // 2]) if n else float("nan")}


_FIXED_BED_CACHE: dict = {}
_FIXED_BED_NZ = (8, 12, 16, 24, 32, 48, 64, 96, 128)  # column sizes sampled in one solve
_FIXED_BED_DENSE = 257


def _fixed_bed_heights(lz):
    parts = [np.linspace(0.0, lz, _FIXED_BED_DENSE)] + [(np.arange(nz) + 0.5) * lz / nz for nz in _FIXED_BED_NZ]
    return np.concatenate(parts)


def fixed_bed_numbers(law, tau, te, lz, mean_density, nz=None):
    """eq. 7 profile at the cell centres of an nz-cell column, or at 257 heights for nz = None.

    One `fixed_bed_profile` solve per law gives every column size at once (its
    compile depends on the number of heights; this keeps that number fixed).
    """
    leaves = tuple(round(float(np.asarray(v)), 12) for v in jax.tree_util.tree_leaves(law))
    key = (type(law).__name__, leaves, tau, te, lz, round(mean_density, 12))
    if key not in _FIXED_BED_CACHE:
        _FIXED_BED_CACHE[key] = fixed_bed_profile(law, tau, te, lz, mean_density, z=_fixed_bed_heights(lz))[1]
    rho = _FIXED_BED_CACHE[key]
    if nz is None:
        return np.linspace(0.0, lz, _FIXED_BED_DENSE), rho[:_FIXED_BED_DENSE]
    if nz in _FIXED_BED_NZ:
        k = _FIXED_BED_DENSE + sum(_FIXED_BED_NZ[: _FIXED_BED_NZ.index(nz)])
        return rho[k : k + nz]
    return fixed_bed_profile(law, tau, te, lz, mean_density, z=(np.arange(nz) + 0.5) * lz / nz)[1]


def _cell_tops(grid: Grid):
    """Height of the top face of each cell (a locked layer ends there)."""
    return grid.z_centres() + 0.5 * float(grid.dz)


def _profile_numbers(case: Case, rho_mean, speed) -> dict:
    """The centre column's mean density against eq. 7, and its locked layer (cutoff law only)."""
    run, grid, law = case.run, case.grid, case.params.law
    ic = grid.nx // 2
    try:
        if not isinstance(law, CutoffLaw):
            raise ValueError("the profile deviation is reported for the cutoff law only")
        fb = fixed_bed_numbers(law, float(case.params.tau), float(case.params.te), float(grid.lz),
                        float(np.mean(np.asarray(run.solution.state.rho[0]))), grid.nz)
        profile_dev = float(np.max(np.abs(rho_mean[ic] - fb)))
    except ValueError:
        fb, profile_dev = None, float("nan")
    cutoff = getattr(law, "cutoff", None)
    locked_top, quiet_bottom = 0.0, None
    if cutoff is not None:
        locked = rho_mean[ic] >= float(cutoff) - 1e-2
        locked_top = locked_height(_cell_tops(grid), rho_mean[ic], float(cutoff), 1e-2) / float(grid.lz)
        # share of the locked layer (centre column) where the mean flux is below QUIET of its maximum
        quiet_bottom = float(np.mean(speed[ic][locked] < QUIET * speed.max())) if locked.any() else float("nan")
    return {"profile_dev": profile_dev, "locked_top": locked_top, "quiet_bottom": quiet_bottom, "_fb": fb}


def _flow_numbers(case: Case, settings: Settings) -> dict:
    """Everything the report says about one case's mean flow (4-period average at the end)."""
    out = {"label": case.label, "nx": case.grid.nx, "nz": case.grid.nz, "dx": float(case.grid.dx), "method": case.method,
           "steps_per_period": case.steps_per_period, "dt": case.dt, "periods": case.periods,
           "batch_wall_s": case.batch_wall_s, "batch_size": case.batch_size, "error": case.error,
           "blowup": case.blowup, "mach": mach_number(case.params, settings.mean_density)}
    if case.run is None:
        out["ok"] = False
        return out
    run, grid = case.run, case.grid
    mean = mean_fields(run, settings.average_periods)
    psi, amp, lid, centred = jax.tree_util.tree_map(np.asarray, _mean_flow(np.asarray(mean.jx), np.asarray(mean.jz), grid))
    rolls = roll_table(psi, grid)
    jx_c, jz_c = centred
    speed = np.hypot(jx_c, jz_c)
    col = speed.max(axis=1) / max(float(speed.max()), 1e-300)  # convection intensity along x
    t, a = interval_amplitudes(run)
    rho_mean = np.asarray(mean.rho)
    rho_last = np.asarray(run.final_state.rho)
    ic = grid.nx // 2
    mass = np.asarray(run.solution.state.rho).sum(axis=(-2, -1))
    prof = _profile_numbers(case, rho_mean, speed)
    band = max(1, int(round(grid.nx / 8)))
    total = float(speed.sum()) or 1.0
    main = [r for r in rolls if r["strength"] >= MAIN_FRACTION]
    out.update(
        ok=True,
        amplitude=float(amp),
        n_rolls=len(rolls),
        n_main=len(main),
        n_sig=sum(r["strength"] >= SIGNIFICANT for r in rolls),
        rolls=rolls,
        walls=wall_flow(psi, grid),
        history=history_numbers(t, a),
        lid_residual=float(lid),
        mass_drift=float(np.max(np.abs(mass - mass[0])) / mass[0]),
        rho_min=float(rho_last.min()),
        rho_max=float(rho_last.max()),
        profile_dev=prof["profile_dev"],
        snapshot_swing=float(np.max(np.abs(rho_last[ic] - rho_mean[ic]))),
        locked_top=prof["locked_top"],
        quiet_bottom=prof["quiet_bottom"],
        quiet_width=float(np.mean(col < QUIET)),
        wall_share=float((speed[:band].sum() + speed[-band:].sum()) / total),
        max_speed=float(speed.max()),
        main_z=float(np.mean([r["z"] for r in main])) if rolls else float("nan"),
        main_x=[r["x"] for r in main],
    )
    out["_psi"] = psi  # for drawing; dropped from numbers.json
    out["_mean"] = mean
    out["_centred"] = (jx_c, jz_c)  # the mean flux at cell centres
    out["_fb"] = prof["_fb"]
    out["_intensity"] = col
    out["_history"] = (t, a)
    return out


def mach_number(params: Params, rho: float) -> float:
    """Largest speed of the bouncing solution (eq. 11) at density rho over the sound speed sqrt(T).

    |w0| <= V0(rho) (1 + Gamma / sqrt(1 + w^2 tau^2)); above 1 the forced motion is supersonic
    and the bed can drive shocks against the lid and plate, which centred fluxes do not keep positive.
    """
    v0 = float(np.asarray(params.law(jnp.asarray(rho))))
    g, w, tau, te = (float(np.asarray(getattr(params, k))) for k in ("gamma", "omega", "tau", "te"))
    return v0 * (1 + g / math.sqrt(1 + (w * tau) ** 2)) / math.sqrt(te)


def spectrum(signal, per_period: int, periods: int):
    """One-sided amplitude spectrum of the last `periods` whole periods; frequencies in units of omega."""
    x = np.asarray(signal)[-periods * per_period:]
    x = x - x.mean()
    amp = 2 * np.abs(np.fft.rfft(x)) / len(x)
    freq = np.arange(len(amp)) / periods
    return freq, amp


def harmonic_numbers(signal, per_period: int, periods: int, n_harmonics: int = 5) -> dict:
    """Amplitudes at omega and its harmonics, and the share of the signal's power they hold."""
    freq, amp = spectrum(signal, per_period, periods)
    idx = [k * periods for k in range(1, n_harmonics + 1) if k * periods < len(amp)]
    power = amp[1:] ** 2
    harm = amp[idx]
    return {"harmonics": [float(h) for h in harm], "relative": [float(h / harm[0]) if harm[0] > 0 else float("nan") for h in harm],
            "power_at_harmonics": float(np.sum(amp[idx] ** 2) / np.sum(power)) if np.sum(power) > 0 else float("nan"),
            "all_harmonics_power": float(np.sum(amp[periods::periods] ** 2) / np.sum(power)) if np.sum(power) > 0 else float("nan")}


def corner_rolls(rolls) -> dict:
    """Small rolls in the top corners and whether they turn against the main roll on their side."""
    main = [r for r in rolls if r["strength"] >= MAIN_FRACTION]
    out = {"n": 0, "counter_rotating": 0, "list": []}
    for r in rolls:
        if r["strength"] >= MAIN_FRACTION or r["z"] < 0.6 or 0.25 < r["x"] < 0.75:
            continue
        side = [m for m in main if (m["x"] < 0.5) == (r["x"] < 0.5)]
        counter = bool(side) and all(m["sense"] != r["sense"] for m in side)
        out["n"] += 1
        out["counter_rotating"] += int(counter)
        out["list"].append(r)
    return out


def _one_period_spread(run, tail: int) -> dict:
    """max |psi| of each of the last `tail` one-period means: do they scatter (random) or repeat?"""
    sp = list(run.config.save_periods)
    amps = []
    for p in range(run.config.periods - tail, run.config.periods):
        if p in sp and p + 1 in sp:
            m = window_mean(run.solution, sp.index(p), sp.index(p + 1))
            amps.append(float(_amplitudes(m.jx, run.grid)))
    amps = np.asarray(amps)
    return {"n": int(len(amps)), "mean": float(amps.mean()) if len(amps) else float("nan"),
            "cv": float(amps.std() / amps.mean()) if len(amps) and amps.mean() > 0 else float("nan")}


def public_numbers(d):
    """A copy without the private (drawing) entries, for JSON."""
    if isinstance(d, dict):
        return {k: public_numbers(v) for k, v in d.items() if not str(k).startswith("_")}
    if isinstance(d, (list, tuple)):
        return [public_numbers(v) for v in d]
    if isinstance(d, np.ndarray):
        return d.tolist() if d.size <= 64 else None
    if isinstance(d, (np.floating, np.integer)):
        return d.item()
    return d


# ----------------------------------------------------------------------------- the numbers of each figure


class _Measure:
    """`_flow_numbers` of a case, each case measured once; a case not run gives {"ok": False, "skipped": True}."""

    def __init__(self, settings: Settings):
        self.settings, self.cache = settings, {}

    def __call__(self, case):
        if case is None:
            return {"ok": False, "skipped": True}
        if id(case) not in self.cache:
            self.cache[id(case)] = _flow_numbers(case, self.settings)
        return self.cache[id(case)]


def sweep_numbers(results) -> dict:
    return {float(np.asarray(c.params.gamma)): c for c in results["sweep"]}


def _fig1(num, results, settings):
    """Fig. 1a (the law) and Fig. 1b (the PDE relaxed at Gamma = 0 against eq. 7)."""
    rho = np.linspace(0.0, 0.6, 601)
    law = CutoffLaw()
    num["fig1a"] = {"rho_c": RHO_C, "beta": 2 / 3, "v0_at_0": float(law(0.0)), "rho": rho, "v0": np.asarray(law(jnp.asarray(rho)))}
    c0 = sweep_numbers(results)[0.0]
    grid = c0.grid
    rho_pde = np.asarray(c0.run.final_state.rho)
    z = grid.z_centres()
    fb = fixed_bed_numbers(law, 1.0, 2.0, float(grid.lz), settings.mean_density, grid.nz)
    zd, fbd = fixed_bed_numbers(law, 1.0, 2.0, float(grid.lz), settings.mean_density)
    st = c0.run.final_state
    ic = grid.nx // 2
    num["fig1b"] = {
        "max_diff": float(np.max(np.abs(rho_pde - fb[None, :]))),
        "max_diff_rel": float(np.max(np.abs(rho_pde - fb[None, :])) / RHO_C),
        "lateral_spread": float(np.max(rho_pde.max(axis=0) - rho_pde.min(axis=0))),
        "checkerboard": float(np.max(np.abs(np.diff(rho_pde[ic] - fb, 2)))),
        "max_speed": float(max(np.abs(np.asarray(st.vx)).max(), np.abs(np.asarray(st.vz)).max())),
        "locked_ode": locked_height(zd, fbd, RHO_C, 1e-6),
        "locked_pde": locked_height(_cell_tops(grid), rho_pde[ic], RHO_C, 1e-6),
        "rho_lid_ode": float(fb[-1]), "rho_lid_pde": float(rho_pde[ic, -1]),
        "periods": c0.periods, "t_end": float(np.asarray(c0.run.solution.t)[-1]),
        "_z": z, "_pde": rho_pde, "_ode": (zd, fbd),
    }


def _uniform_bed(num, results, settings):
    """Section II.A: the discrete right-hand side at the uniform bed rho = rho_c (exactly stationary)."""
    grid = results["sweep"][0].grid
    ub = uniform_fixed_bed(grid, RHO_C)
    worst = {}
    rhs_jit = eqx.filter_jit(rhs)
    for g in (0.0, settings.gamma_convection):
        d = rhs_jit(0.7, ub, Params(gamma=g), grid)
        worst[f"{g:g}"] = float(max(jnp.max(jnp.abs(d.rho)), jnp.max(jnp.abs(d.vx)), jnp.max(jnp.abs(d.vz))))
    num["uniform_bed"] = worst


def _fig2(num, results, settings, measure):
    """Fig. 2: the bouncing state at the probe cell (harmonics, amplitudes, the weak mean flow)."""
    cb = sweep_numbers(results)[settings.gamma_bouncing]
    grid, sol = cb.grid, cb.run.solution
    pt = np.asarray(sol.probe_t)
    ppp = settings.probe_per_period
    K = min(settings.spectrum_periods, cb.periods)
    fb2 = measure(cb)
    i, j = results["probe_cell"]
    mean = fb2["_mean"]
    jxc, jzc = fb2["_centred"]
    rho_bar = float(np.asarray(mean.rho)[i, j])
    vz = np.asarray(sol.probe["vz"])
    rr = np.asarray(sol.probe["rho"])
    last = slice(-ppp, None)
    f2 = {
        "gamma": settings.gamma_bouncing, "cell": [int(i), int(j)],
        "cell_xz": [float(grid.x_centres()[i]), float(grid.z_centres()[j])],
        "vz": harmonic_numbers(vz, ppp, K), "rho": harmonic_numbers(rr, ppp, K),
        "vz_amplitude": float(0.5 * (vz[last].max() - vz[last].min())),
        "rho_amplitude": float(0.5 * (rr[last].max() - rr[last].min())),
        "rho_mean_cell": rho_bar,
        "mean_speed_cell": float(math.hypot(jxc[i, j], jzc[i, j]) / rho_bar),
        "flow": public_numbers(fb2),
        "_t": pt, "_vz": vz, "_rho": rr, "_spec_vz": spectrum(vz, ppp, K), "_spec_rho": spectrum(rr, ppp, K),
    }
    f2["mean_over_oscillation"] = f2["mean_speed_cell"] / f2["vz_amplitude"]
    num["fig2"] = f2


def _onset(num, results, settings, measure):
    """The mean-flow amplitude against Gamma: fitted exponent, local exponents, ratios below Gamma = 1.5."""
    onset = []
    for g, c in sorted(sweep_numbers(results).items()):
        f = measure(c)
        onset.append({"gamma": g, "amplitude": f.get("amplitude", float("nan")), "n_main": f.get("n_main"),
                      "trend": f.get("history", {}).get("trend"), "end_over_mid": f.get("history", {}).get("end_over_mid"),
                      "_history": f.get("_history")})
    gs = np.array([o["gamma"] for o in onset])
    amps = np.array([o["amplitude"] for o in onset])
    pos = gs > 0
    slope = float(np.polyfit(np.log(gs[pos]), np.log(amps[pos]), 1)[0]) if pos.sum() >= 2 else float("nan")
    local = np.diff(np.log(amps[pos])) / np.diff(np.log(gs[pos])) if pos.sum() >= 2 else np.array([])
    a_ref = amps[np.argmin(np.abs(gs - settings.gamma_convection))]
    below = [o for o in onset if 0 < o["gamma"] < 1.5]
    num["onset"] = {"rows": onset, "exponent": slope, "local_exponents": [float(v) for v in local],
                    "ratio_below": [(o["gamma"], o["amplitude"] / a_ref) for o in below],
                    "gamma0_amplitude": float(amps[gs == 0][0]) if np.any(gs == 0) else float("nan")}


def _fig3(num, results, settings, measure):
    """Fig. 3: rk3 and Euler on n^2 and (2n)^2 cells, and the time-step check."""
    f3 = {"rk3_n": measure(sweep_numbers(results)[settings.gamma_convection]),
          "euler_n": measure(first_result(results, "fig3_euler")),
          "rk3_2n": measure(first_result(results, "fig3_fine_rk3")),
          "euler_2n": measure(first_result(results, "fig3_fine_euler"))}
    num["fig3"] = f3
    keys = ("amplitude", "dt", "steps_per_period", "n_main")
    dtc = [{"method": m, "factor": 1, **public_numbers({k: v for k, v in f3[f"{m}_n"].items() if k in keys})}
           for m in ("rk3", "euler") if f3[f"{m}_n"].get("ok")]
    for k in settings.dt_check:
        for m in ("rk3", "euler"):
            f = measure(first_result(results, f"fig3_dt_{m}_{k}"))
            if f.get("ok"):
                dtc.append({"method": m, "factor": k, **{key: f[key] for key in keys}})
    num["fig3_dt"] = dtc


def _aspect(num, results, settings, measure):
    """Figs. 4-5: every aspect ratio (Nx/Nz = 1 is Fig. 3's rk3 case), with its corner rolls."""
    num["aspect"] = {}
    for ar in settings.aspects:
        f = num["fig3"]["rk3_n"] if ar == 1.0 else measure(results[f"aspect_{ar:g}"][0])
        if f.get("ok"):
            f["corner_rolls"] = corner_rolls(f["rolls"])
        num["aspect"][f"{ar:g}"] = f
    ct = first_result(results, "aspect_0.5_tall")
    if ct is not None:
        num["aspect"]["0.5 tall"] = measure(ct)


def _longtail(num, results, settings, measure):
    """Figs. 6-9: each alpha and omega; at high omega the scatter of one-period means; the launch threshold."""
    lt = {}
    for w in settings.omegas:
        for c in results[f"longtail_w{w:g}"]:
            a = float(np.asarray(c.params.law.alpha))
            f = measure(c)
            if f.get("ok") and w > 1.0:
                f["one_period"] = _one_period_spread(c.run, settings.tail_hf)
            lt[f"{a:g}_{w:g}"] = f
    c9 = first_result(results, "fig9_resolved")
    f9 = measure(c9)
    if f9.get("ok"):
        f9["one_period"] = _one_period_spread(c9.run, settings.tail_hf)
    lt["0.5_resolved"] = f9
    num["longtail"] = lt
    # eq. 13 with epsilon = 0: a block on the plate is launched only if Gamma > sqrt(1 + w^2 tau^2)
    num["launch_threshold"] = {f"{w:g}": math.sqrt(1 + w**2) for w in settings.omegas}
    c8 = first_result(results, "fig8_fine")
    if c8 is not None:
        num["fig8_fine"] = {"nx": c8.grid.nx, "periods": c8.periods, "steps_per_period": c8.steps_per_period,
                            "ok": c8.error is None, "blowup": c8.blowup}


def analyse(results: dict, settings: Settings, done=None) -> dict:
    """Numbers for the report from the cases of `run_all`, one figure at a time; `done(name, num)`
    after each (reproduce writes them to numbers.json as they come)."""
    num = {"settings": dataclasses.asdict(settings)}
    measure = _Measure(settings)
    steps = (("Fig. 1", lambda: _fig1(num, results, settings)),
             ("the uniform bed", lambda: _uniform_bed(num, results, settings)),
             ("Fig. 2", lambda: _fig2(num, results, settings, measure)),
             ("the onset", lambda: _onset(num, results, settings, measure)),
             ("Fig. 3", lambda: _fig3(num, results, settings, measure)),
             ("Figs. 4-5", lambda: _aspect(num, results, settings, measure)),
             ("Figs. 6-9", lambda: _longtail(num, results, settings, measure)))
    for name, step in steps:
        step()
        if done is not None:
            done(name, num)
    return num
