"""The onset of convection from a sweep's amplitudes: a sharp threshold or smooth growth from Gamma = 0."""

from __future__ import annotations

import math

import numpy as np

def _linear_fit(x, y):
    """Least squares y = a x + b: (a, b), their covariance, and the residuals."""
    A = np.stack([x, np.ones_like(x)], axis=1)
    coef, *_ = np.linalg.lstsq(A, y, rcond=None)
    res = y - A @ coef
    dof = max(x.size - 2, 1)
    s2 = float(res @ res) / dof
    cov = s2 * np.linalg.pinv(A.T @ A)  # pinv: an ill-conditioned range (e.g. Gamma 0.01..0.05) is not an error
    return coef, cov, res


def onset_analysis(
    gamma,
    amplitude,
    ok=None,
    *,
    floor: float | None = None,
    small: float | None = None,
    min_points: int = 4,
    floor_factor: float = 10.0,
    local_window: int = 7,
) -> dict:
    """Sharp threshold or smooth growth? Decide from a sweep's amplitudes A(Gamma).

    Two models are fitted to the members with Gamma <= `small` (default: the
    lowest third of the swept range):

    - smooth: A = c Gamma^p, a straight line in log-log (a forced, "streaming"
      mean flow has p = 2: the forcing is linear in Gamma, the mean flux
      quadratic);
    - sharp (supercritical): A^2 = k (Gamma - Gamma_c), a straight line in
      (Gamma, A^2), with Gamma_c and its standard error from the covariance of
      the fit (delta method).

    A threshold inside the range shows as members at the numerical floor
    (A <= `floor_factor` * `floor`, where `floor` is the amplitude at
    Gamma = 0 when known) below a Gamma where A rises; then the sharp model is
    fitted on the first resolved members above it, and the verdict is `"sharp"` if it fits them at
    least as well as the power law (else `"unclear"`). If every member is resolved and the power law
    fits, the verdict is `"smooth"`.

    **Returns:** a dict: `verdict` ("smooth", "sharp" or "unclear"), the power
    law (`exponent`, `exponent_err`, `prefactor`, `power_rms` of its log
    residuals), the threshold fit (`gamma_c`, `gamma_c_err`, `slope`,
    `threshold_rms` of its relative residuals in A), the fit ranges, local
    exponents d ln A / d ln Gamma (least-squares slopes over `local_window`
    neighbouring members), and a sentence `summary`.
    """
    gamma = np.asarray(gamma, dtype=float)
    amp = np.asarray(amplitude, dtype=float)
    ok = np.ones(gamma.shape, bool) if ok is None else np.asarray(ok, bool)
    keep = ok & np.isfinite(amp) & (gamma > 0)
    order = np.argsort(gamma[keep])
    g, a = gamma[keep][order], amp[keep][order]
    out = {"n_members": int(g.size), "floor": None if floor is None else float(floor)}
    if g.size < min_points:
        out.update(verdict="unclear", summary=f"only {g.size} usable members: too few to judge the onset")
        return out
    floor_level = floor_factor * float(floor) if floor is not None and floor > 0 else 0.0
    resolved = a > floor_level
    small = g[0] + (g[-1] - g[0]) / 3 if small is None else float(small)
    window, threshold_inside = _fit_window(g, resolved, small, min_points)
    gw, aw = g[window], a[window]
    if gw.size < 2 or np.count_nonzero(aw > 0) < 2:
        out.update(verdict="unclear", summary=(
            f"only {int(np.count_nonzero(resolved))} of {g.size} members rise above the numerical floor"
            + (f" (10 x the Gamma = 0 amplitude {floor:.3g})" if floor_level else "")
            + ": no mean flow to fit an onset to"))
        return out
    out["fit_range"] = [float(gw[0]), float(gw[-1])]
    out["fit_points"] = int(gw.size)
    out.update(_power_law(gw, aw))
    out.update(_threshold(gw, aw))
    local = _local_exponents(g[resolved], a[resolved], local_window)
    if local is not None:
        out["local_exponent"] = local
    out["verdict"], out["summary"] = _verdict(out, g, gw, resolved, threshold_inside)
    return out


def _fit_window(g, resolved, small, min_points):
    """The members the two models are fitted to: the first resolved ones above a threshold inside the
    range (unresolved members below, resolved above), else the resolved ones with Gamma <= `small`."""
    threshold_inside = bool((not resolved[0]) and resolved.any())
    if threshold_inside:
        first = int(np.argmax(resolved))
        return np.arange(first, min(first + max(min_points, 6), g.size)), True
    window = np.nonzero((g <= small) & resolved)[0]
    if window.size < min_points:
        window = np.nonzero(resolved)[0][:min_points]
    return window, False


def _power_law(gw, aw) -> dict:
    """smooth: ln A = p ln Gamma + ln c."""
    pos = aw > 0
    (p, lnc), cov, res = _linear_fit(np.log(gw[pos]), np.log(aw[pos]))
    return dict(exponent=float(p), exponent_err=float(np.sqrt(cov[0, 0])), prefactor=float(np.exp(lnc)),
                power_rms=float(np.sqrt(np.mean(res**2))))


def _threshold(gw, aw) -> dict:
    """sharp: A^2 = k Gamma + b, Gamma_c = -b / k, its error by the delta method."""
    (k, b), cov2, _ = _linear_fit(gw, aw**2)
    gc = -b / k if k != 0 else math.nan
    grad = np.array([b / k**2, -1.0 / k]) if k != 0 else np.array([math.nan, math.nan])
    gc_err = float(np.sqrt(grad @ cov2 @ grad))
    model = np.sqrt(np.clip(k * (gw - gc), 0.0, None))
    return dict(gamma_c=float(gc), gamma_c_err=gc_err, slope=float(k),
                threshold_rms=float(np.sqrt(np.mean(((aw - model) / aw) ** 2))))


def _local_exponents(g, a, local_window):
    """d ln A / d ln Gamma over the whole range: least-squares slopes over `local_window` neighbours."""
    lg, la = np.log(g), np.log(a)
    if lg.size < 3:
        return None
    h = max(1, min(local_window, lg.size) // 2)
    slopes = [np.polyfit(lg[max(0, i - h): i + h + 1], la[max(0, i - h): i + h + 1], 1)[0] for i in range(lg.size)]
    return {"gamma": [float(x) for x in np.exp(lg)], "exponent": [float(x) for x in slopes], "window": 2 * h + 1}


def _verdict(out, g, gw, resolved, threshold_inside) -> tuple[str, str]:
    """The verdict and its sentence, from the two fits."""
    p, gc, gc_err = out["exponent"], out["gamma_c"], out["gamma_c_err"]
    if threshold_inside and out["threshold_rms"] > out["power_rms"]:
        # members at the floor below a Gamma, but above it a power law fits better than a threshold: one or two
        # members under 10 x the floor are not a threshold (a coarse grid's small-Gamma flow is that weak)
        return "unclear", (
            f"A is under {10:g} x the Gamma = 0 amplitude below Gamma = {g[int(np.argmax(resolved))]:.3g}, but above it "
            f"a power law A = {out['prefactor']:.3g} Gamma^{p:.3f} (rms log residual {out['power_rms']:.2g}) fits "
            f"{gw[0]:.3g}..{gw[-1]:.3g} better than a threshold A^2 = k (Gamma - Gamma_c) (rms relative residual "
            f"{out['threshold_rms']:.2g}, formal Gamma_c = {gc:.3f} +- {gc_err:.3f}): sweep smaller Gamma, or more "
            "periods, to tell"
        )
    if threshold_inside:
        return "sharp", (
            f"sharp onset: A is at the numerical floor below Gamma = {g[int(np.argmax(resolved))]:.3g}; "
            f"A^2 = k (Gamma - Gamma_c) on {gw[0]:.3g}..{gw[-1]:.3g} gives Gamma_c = {gc:.3f} +- {gc_err:.3f}"
        )
    if out["power_rms"] < 0.1 and p > 0 and out["power_rms"] <= out["threshold_rms"]:
        return "smooth", (
            f"no threshold: A > 0 down to the smallest Gamma = {g[0]:.3g} and grows as a power law, "
            f"A = {out['prefactor']:.3g} Gamma^{p:.3f} (+- {out['exponent_err']:.3f}) on {gw[0]:.3g}..{gw[-1]:.3g} "
            f"(rms log residual {out['power_rms']:.2g}); the threshold model A^2 = k (Gamma - Gamma_c) fits worse "
            f"(rms relative residual {out['threshold_rms']:.2g}, formal Gamma_c = {gc:.3f} +- {gc_err:.3f})"
        )
    return "unclear", (
        f"neither model is clearly preferred on {gw[0]:.3g}..{gw[-1]:.3g}: power law p = {p:.3f} "
        f"(rms log residual {out['power_rms']:.2g}), threshold Gamma_c = {gc:.3f} +- {gc_err:.3f} "
        f"(rms relative residual {out['threshold_rms']:.2g})"
    )
