"""The exact onset of the discretised model: a Gamma scan of the symmetric periodic state's
leading Floquet multipliers, bisection of the crossing, the JSON report, and the sensitivity of
the onset to the other parameters."""

from __future__ import annotations

import dataclasses
import time
from typing import Sequence

import jax.numpy as jnp
import numpy as np

from ...core.grid import Grid
from ...core.params import Params, number_path, with_number
from ...core.state import State, initial_state
from .multipliers import floquet_multipliers, mode_info, periodic_mean_flow
from .period_map import PeriodMap
from .periodic import find_periodic_state


def _leading(pm, params, y, k, classes):
    out = {}
    for sym in classes:
        out[sym] = floquet_multipliers(pm, params, y, k=k, symmetry=sym)
    return out


def _max_modulus(mults: dict) -> tuple[float, str]:
    best, which = -1.0, ""
    for sym, M in mults.items():
        a = float(np.abs(M.values[0]))
        if a > best:
            best, which = a, sym
    return best, which


def _pairs(values, n):
    return [[float(np.real(v)), float(np.imag(v))] for v in values[:n]]


@dataclasses.dataclass
class _Analysis:
    """One point of a scan: the symmetric periodic state at Gamma and its leading multipliers."""

    pm: PeriodMap
    params: Params
    k: int
    classes: Sequence[str]
    newton_tol: float

    def at(self, g) -> Params:
        return with_number(self.params, "gamma", g)

    def __call__(self, g, y, spin):
        p = self.at(g)
        ps = find_periodic_state(self.pm, p, y, spinup_periods=spin, tol=self.newton_tol, symmetrise=True)
        if not ps.converged:
            return ps, None, None
        mults = _leading(self.pm, p, ps.y, self.k, self.classes)
        return ps, mults, _max_modulus(mults)

    def mode(self, g, y, mults) -> dict:
        """mode_info of the leading mode of `mults` at Gamma = g, its psi as a list (JSON-able)."""
        _, cls = _max_modulus(mults)
        M = mults[cls]
        info = mode_info(self.pm, self.at(g), y, complex(M.values[0]), M.vectors[:, 0])
        psi = info.pop("_psi")
        info.pop("_state")
        info.update(symmetry_class=cls, gamma=g, psi=psi.tolist())
        return info


def _scan(an: _Analysis, gammas, y, spinup_periods, n_report, progress):
    """Analyse each Gamma in turn (each from the previous periodic state) until the largest
    |multiplier| reaches 1 after a stable point. Returns (scan entries, bracket or None, best):
    bracket = ((g, y, mm) stable, (g, y, mm) unstable), best = (max modulus, g, y, mults)."""
    scan, prev, bracket, best = [], None, None, None
    for g in gammas:
        ps, mults, mm = an(g, y, spinup_periods)
        entry = {"gamma": g, "periodic_state": ps.to_dict()}
        if mults is None:
            entry["error"] = _not_found(ps)
            scan.append(entry)
            if progress:
                progress(entry)
            continue
        flow = periodic_mean_flow(an.pm, an.at(g), ps.y)
        entry.update(
            mean_flow_amplitude=flow["amplitude"], mean_flow_n_rolls=flow["n_rolls"],
            mean_flow_lid_residual=flow["lid_residual"],
            max_modulus=mm[0], max_class=mm[1],
            multipliers={s: _pairs(M.values, n_report) for s, M in mults.items()},
            moduli={s: [float(abs(v)) for v in M.values[:n_report]] for s, M in mults.items()},
        )
        scan.append(entry)
        if progress:
            progress(entry)
        if best is None or mm[0] > best[0]:
            best = (mm[0], g, ps.y, mults)
        if mm[0] >= 1.0 and prev is not None and bracket is None:
            bracket = (prev, (g, ps.y, mm))
            break
        if mm[0] < 1.0:
            prev = (g, ps.y, mm)
        y = jnp.asarray(ps.y)
    return scan, bracket, best


def _not_found(ps) -> str:
    """Why no periodic state was found at one Gamma (for the scan entry)."""
    if not ps.residuals:
        return f"periodic state not found: the spin-up of {ps.spinup_periods} periods blew up (non-finite state)"
    if len(ps.residuals) < len(ps.linear_residuals) + 1 or not np.isfinite(ps.residuals[-1]):
        return "periodic state not found: a Newton step blew up (non-finite state)"
    return (f"periodic state not found: Newton stopped at |P(y) - y| / |y| = {ps.residuals[-1]:.3g} after "
            f"{len(ps.linear_residuals)} steps, above the tolerance {ps.tol_used:.3g}")


def _no_crossing(an: _Analysis, out: dict, ok: list, best) -> None:
    """Fill `out` (in place) when no multiplier crossed inside the scan."""
    out["gamma_c"] = None
    if best is not None:
        _, g_b, y_b, mults_b = best
        out["least_stable_mode"] = an.mode(g_b, y_b, mults_b)
    if ok and ok[0]["max_modulus"] >= 1.0:
        out["unstable_at_start"] = True
        out["result"] = (
            f"already unstable at the first Gamma = {ok[0]['gamma']:g} (|multiplier| {ok[0]['max_modulus']:.6f}): "
            f"the crossing, if any, lies below the scanned range; largest |multiplier| {out['max_modulus']:.6f} "
            f"at Gamma = {out['max_modulus_gamma']:g}"
        )
    elif ok:
        out["unstable_at_start"] = False
        out["result"] = (
            f"no multiplier leaves the unit circle for Gamma in [{ok[0]['gamma']:g}, {ok[-1]['gamma']:g}]; "
            f"largest |multiplier| {out['max_modulus']:.6f} at Gamma = {out['max_modulus_gamma']:g}"
        )
    else:
        out["result"] = "no periodic state found at any Gamma scanned (each scan entry's error says why)"


def _bisect(an: _Analysis, bracket, bisect_tol):
    """Halve the bracket to `bisect_tol`, continuing by Newton from the stable side (then the
    unstable one). Returns (lo, hi, history) with lo, hi = (g, y, mm)."""
    (g_lo, y_lo, m_lo), (g_hi, y_hi, m_hi) = bracket
    history = [(g_lo, m_lo[0]), (g_hi, m_hi[0])]
    while g_hi - g_lo > bisect_tol:
        g_mid = 0.5 * (g_lo + g_hi)
        ps, mults, mm = an(g_mid, jnp.asarray(y_lo), 0)
        if mults is None:  # Newton failed from the stable side: try from the other side
            ps, mults, mm = an(g_mid, jnp.asarray(y_hi), 0)
            if mults is None:
                break
        history.append((g_mid, mm[0]))
        if mm[0] < 1.0:
            g_lo, y_lo, m_lo = g_mid, ps.y, mm
        else:
            g_hi, y_hi, m_hi = g_mid, ps.y, mm
    return (g_lo, y_lo, m_lo), (g_hi, y_hi, m_hi), history


def _report_head(grid: Grid, gammas, method, steps_per_period, scan) -> dict:
    out = {
        "method": "floquet",
        "gammas": gammas,
        "grid": {"nx": grid.nx, "nz": grid.nz, "dx": float(grid.dx), "dz": float(grid.dz),
                 "x_boundary": grid.x_boundary, "z_boundary": grid.z_boundary, "scheme": grid.scheme,
                 "precision": str(np.asarray(grid.dx).dtype)},
        "time_stepping": {"method": method, "steps_per_period": int(steps_per_period)},
        "mass_mode": "excluded: restricted to the zero-mass-perturbation subspace (neutral multiplier 1)",
        "scan": scan,
    }
    ok = [e for e in scan if "max_modulus" in e]
    if ok:
        top = max(ok, key=lambda e: e["max_modulus"])
        out["max_modulus"] = top["max_modulus"]
        out["max_modulus_gamma"] = top["gamma"]
    return out


def onset(grid: Grid, params: Params, gammas: Sequence[float], *, state0: State | None = None,
          mean_density: float = 0.35, steps_per_period: int | None = None, method: str | None = None, k: int = 6,
          spinup_periods: int = 100, bisect_tol: float = 1e-3, newton_tol: float = 1e-11,
          symmetry_classes: Sequence[str] = ("symmetric", "antisymmetric"), n_report: int = 6,
          progress=None, return_state: bool = False):
    """Exact Floquet onset of the discretised model: scan `gammas` (ascending), then bisect.

    At each Gamma the symmetric time-periodic state is found (spin-up from the
    previous one, then Newton-shooting) and its leading multipliers are computed
    in each mirror-symmetry class, on the zero-mass subspace (the neutral mass
    multiplier 1 is excluded by construction). The onset Gamma_c is where the
    largest |multiplier| first crosses 1; it is refined by bisection to
    `bisect_tol`, continuing the periodic state by Newton from the stable side
    (Newton converges on the unstable branch as well). `steps_per_period` is
    fixed for the whole scan (by default from `jgran.integrate.solve.choose_steps_per_period`
    at the largest Gamma), so the discrete map is one smooth family in Gamma.

    **Returns:** a JSON-able dict; ``gamma_c`` is None when no multiplier leaves
    the unit circle in the scanned range (then ``max_modulus`` and where it was
    reached say how close it came, and ``least_stable_mode`` describes that
    mode); ``unstable_at_start`` is True when the first Gamma is already unstable.
    With `return_state`, ``(report, y)`` with y the flattened periodic state at
    the upper end of the final bisection bracket (None without a crossing), for
    `onset_sensitivity`.

    The steps are `_scan`, `_bisect` and the report helpers `_report_head`, `_no_crossing`.
    """

    from ...integrate.solve import choose_steps_per_period, default_method

    method = default_method(grid) if method is None else method
    t_start = time.perf_counter()
    gammas = [float(g) for g in gammas]
    if not gammas or any(b <= a for a, b in zip(gammas, gammas[1:])):
        raise ValueError("gammas must be a non-empty ascending list")
    if state0 is None:
        state0 = initial_state(grid, mean_density=mean_density, noise=0.0)
    if steps_per_period is None:
        steps_per_period, _ = choose_steps_per_period(method, with_number(params, "gamma", max(gammas)), grid,
                                                      state0)
    pm = PeriodMap(grid, int(steps_per_period), method)
    an = _Analysis(pm, params, k, symmetry_classes, newton_tol)
    scan, bracket, best = _scan(an, gammas, pm.flatten(state0), spinup_periods, n_report, progress)
    out = _report_head(grid, gammas, method, steps_per_period, scan)
    if bracket is None:
        _no_crossing(an, out, [e for e in scan if "max_modulus" in e], best)
        out["seconds"] = time.perf_counter() - t_start
        return (out, None) if return_state else out

    (g_lo, _, m_lo), (g_hi, y_hi, m_hi), history = _bisect(an, bracket, bisect_tol)
    # linear interpolation of |mu| - 1 inside the final bracket
    gamma_c = g_lo + (1.0 - m_lo[0]) * (g_hi - g_lo) / max(m_hi[0] - m_lo[0], 1e-300)
    mults_c = _leading(pm, an.at(g_hi), y_hi, k, symmetry_classes)
    info = an.mode(g_hi, y_hi, mults_c)
    out.update(
        unstable_at_start=False,
        gamma_c=float(gamma_c),
        gamma_c_bracket=[float(g_lo), float(g_hi)],
        bisection=[[float(a), float(b)] for a, b in history],
        critical_mode=info,
        leading_multipliers_at_onset={s: _pairs(Mv.values, n_report) for s, Mv in mults_c.items()},
        result=_crossing_sentence(gamma_c, info),
        seconds=time.perf_counter() - t_start,
    )
    return (out, np.asarray(y_hi)) if return_state else out


def _crossing_sentence(gamma_c: float, info: dict) -> str:
    article = "an" if info["symmetry"][0] in "aeiou" else "a"
    head = f"Gamma_c = {gamma_c:.4f}: {article} {info['symmetry']} mode crosses the unit circle "
    if info["crossing"] == "complex pair":
        return head + (f"as a complex pair (Neimark-Sacker), arg {abs(info['argument']):.4f} rad per period "
                       "(a new frequency, generically incommensurate with the forcing)")
    if info["crossing"] == "-1":
        return head + "at -1 (period doubling)"
    return head + f"at +1 ({info['n_rolls']} rolls in the mean flux of the mode)"


def onset_sensitivity(grid: Grid, params: Params, gamma_c: float, y_c, names: Sequence[str] = ("tau",), *,
                      steps_per_period: int, method: str = "rk3", symmetry: str = "antisymmetric",
                      rel_step: float = 1e-2, k: int = 4, newton_tol: float = 1e-11) -> dict:
    """dGamma_c/dp by implicit differentiation of |mu_1|(Gamma, p) = 1, the partial derivatives
    taken by central finite differences of the Floquet computation at the onset.

    ``dGamma_c/dp = -(d|mu_1|/dp) / (d|mu_1|/dGamma)``. Each evaluation re-finds the periodic
    state by Newton from `y_c` (the periodic state at Gamma_c) and recomputes the leading
    multiplier of the critical symmetry class. Only meaningful where |mu_1| is smooth in its
    arguments (e.g. a smoothed cutoff law; with the sharp cutoff it is not, see docs/floquet.md).
    """
    pm = PeriodMap(grid, int(steps_per_period), method)
    base = with_number(params, "gamma", gamma_c)

    def modulus(p):
        ps = find_periodic_state(pm, p, y_c, spinup_periods=0, tol=newton_tol, symmetrise=True)
        if not ps.converged:
            raise RuntimeError("Newton did not converge near the onset")
        return float(np.abs(floquet_multipliers(pm, p, ps.y, k=k, symmetry=symmetry).values[0]))

    def partial(p, name, value):
        h = rel_step * max(abs(value), 1e-3)
        up, down = modulus(with_number(p, name, value + h)), modulus(with_number(p, name, value - h))
        return (up - down) / (2 * h), h

    d_gamma, h_gamma = partial(base, "gamma", gamma_c)
    out = {"gamma_c": float(gamma_c), "dmu_dgamma": d_gamma, "gamma_step": h_gamma, "parameters": {}}
    for name in names:
        value = float(np.asarray(number_path(name, params)(params)))
        d_p, h_p = partial(base, name, value)
        out["parameters"][name] = {
            "value": value,
            "step": h_p,
            "dmu_dp": d_p,
            "dgamma_c_dp": -d_p / d_gamma,
        }
    return out
