"""The bifurcation diagram of a Gamma sweep (`jgran sweep`'s picture), from its Dataset."""

from __future__ import annotations

import numpy as np

from ..integrate.health import FINISHED


def plot_bifurcation(ds, path, insets: int = 4, onset: dict | None = None, paper_gamma_c: float | None = 1.5, dpi: int = 100):
    """The bifurcation diagram of a Gamma sweep: amplitude against Gamma, with inset mean flows.

    Top: the mean-flow streamlines of `insets` members spread over the range.
    Bottom left: max|psi| against Gamma (colour: number of rolls; failed
    members as red crosses; continuation branches if present; the paper's
    Gamma_c). Bottom right: the same in log-log with the power-law fit of
    `onset_analysis`.

    Long because it lays out one figure, panel by panel (insets, linear, log-log), each a few
    lines that share the same axes and colour scale.
    """
    import matplotlib
    import matplotlib.ticker

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from .plot import draw_mean_flow

    if "gamma" not in ds.dims:
        raise ValueError("a bifurcation diagram needs Γ among the swept names (this sweep varies " + ", ".join(map(str, ds['amplitude'].dims)) + ")")
    other = [d for d in ds["amplitude"].dims if d != "gamma"]
    line = ds.isel({d: 0 for d in other}) if other else ds
    g = line["gamma"].values
    amp = line["amplitude"].values
    ok = line["status"].values == FINISHED
    rolls = line["n_rolls"].values

    fig = plt.figure(figsize=(11, 7.6))
    n_in = max(1, min(insets, int(ok.sum()) or 1))
    top = fig.add_gridspec(1, n_in, left=0.05, right=0.98, top=0.95, bottom=0.60, wspace=0.25)
    local = (onset or {}).get("local_exponent")
    ratios = [1.6, 1, 0.75] if local else [1.6, 1]
    bottom = fig.add_gridspec(1, len(ratios), left=0.07, right=0.98, top=0.50, bottom=0.08, width_ratios=ratios, wspace=0.3)
    candidates = np.nonzero(ok)[0]
    picks = candidates[np.unique(np.round(np.linspace(0, candidates.size - 1, n_in)).astype(int))] if candidates.size else []
    for n, k in enumerate(picks):
        ax = fig.add_subplot(top[0, n])
        member = line.isel(gamma=int(k))
        member.attrs.update(gamma=float(g[k]), n_rolls=int(rolls[k]), amplitude=float(amp[k]))
        draw_mean_flow(ax, member, title=f"Γ = {g[k]:.3g}: {int(rolls[k])} rolls, max|ψ| = {amp[k]:.2g}", lines="contour")
        ax.tick_params(labelsize=7)
        ax.xaxis.label.set_size(8)
        ax.yaxis.label.set_size(8)

    ax = fig.add_subplot(bottom[0, 0])
    r_lo, r_hi = (int(rolls[ok].min()), int(rolls[ok].max())) if ok.any() else (0, 1)
    cmap = plt.get_cmap("viridis", r_hi - r_lo + 1)
    sc = ax.scatter(g[ok], amp[ok], c=rolls[ok], cmap=cmap, vmin=r_lo - 0.5, vmax=r_hi + 0.5, s=18, zorder=3, label="sweep (from rest)")
    if (~ok).any():
        ax.plot(g[~ok], np.zeros((~ok).sum()), "rx", ms=7, label="failed")
    if "amplitude_up" in ds and "gamma" in ds["amplitude_up"].dims:
        ax.plot(g, ds["amplitude_up"].values, "-", color="tab:orange", lw=2.2, zorder=4, alpha=0.8, label="continuation, Γ up")
        ax.plot(g, ds["amplitude_down"].values, "--", color="tab:red", lw=1.0, zorder=5, label="continuation, Γ down")
    for d in other:
        for i in range(1, ds.sizes[d]):
            sub = ds.isel({d: i})
            ax.plot(g, sub["amplitude"].values, ".-", lw=0.8, label=f"{d} = {float(ds[d].values[i]):g}")
    if onset and onset.get("verdict") == "sharp" and np.isfinite(onset.get("gamma_c", np.nan)):
        gg = np.linspace(onset["gamma_c"], g.max(), 200)
        ax.plot(gg, np.sqrt(np.clip(onset["slope"] * (gg - onset["gamma_c"]), 0, None)), "k-", lw=0.8,
                label=f"A² ∝ Γ − Γc, Γc = {onset['gamma_c']:.3f} ± {onset['gamma_c_err']:.3f}")
    if paper_gamma_c is not None:
        ax.axvline(paper_gamma_c, color="0.5", ls=":", lw=1)
        lo, hi = ax.get_xlim()
        right_half = paper_gamma_c > 0.5 * (lo + hi)  # the label goes inwards, so the axes never clip it
        ax.text(paper_gamma_c, 0.03, f" paper's Γc ≈ {paper_gamma_c:g} " , fontsize=7, color="0.4", va="bottom",
                ha="right" if right_half else "left", transform=ax.get_xaxis_transform())
    ax.set_xlabel("Γ")
    ax.set_ylabel("max |ψ| of the mean mass flux")
    ax.ticklabel_format(axis="y", style="sci", scilimits=(-2, 3), useMathText=True)  # short tick labels: never clipped
    title = f"bifurcation diagram: {ds.attrs.get('nx')}×{ds.attrs.get('nz')}, {ds.attrs.get('periods')} periods, mean over last {ds.attrs.get('average_periods')}"
    ax.set_title(title, fontsize=9)
    cb = fig.colorbar(sc, ax=ax, pad=0.01, ticks=range(r_lo, r_hi + 1))
    cb.set_label("rolls", fontsize=8)
    ax.legend(fontsize=7, loc="upper left")

    ax = fig.add_subplot(bottom[0, 1])
    pos = ok & (amp > 0) & (g > 0)  # a log axis: Gamma = 0 and A = 0 members are left out of this panel
    ax.loglog(g[pos], amp[pos], "o", ms=3, label="sweep")
    if onset and "exponent" in onset and np.count_nonzero(pos) >= 2:
        lo, hi = onset["fit_range"]
        gg = np.geomspace(g[pos].min(), g[pos].max(), 50)
        ax.loglog(gg, onset["prefactor"] * gg ** onset["exponent"], "k--", lw=0.8,
                  label=f"fit on {lo:.2g}..{hi:.2g}: Γ^{onset['exponent']:.2f}±{onset['exponent_err']:.2f}")
        ax.axvspan(lo, hi, color="0.9", zorder=0)
    if onset and onset.get("floor"):
        ax.axhline(onset["floor"], color="0.6", ls=":", lw=1, label="Γ = 0 floor")
    ticks = [t for t in (0.01, 0.02, 0.05, 0.1, 0.25, 0.5, 1, 2, 3, 5, 10) if g[pos].size and g[pos].min() * 0.9 <= t <= g[pos].max() * 1.1]
    if ticks:
        ax.set_xticks(ticks)
        ax.set_xticklabels([f"{t:g}" for t in ticks])
        ax.xaxis.set_minor_formatter(matplotlib.ticker.NullFormatter())
    ax.set_xlabel("Γ")
    ax.set_ylabel("max |ψ|")
    verdict = (onset or {}).get("verdict")
    ax.set_title(f"onset: {verdict}" if verdict else "log-log", fontsize=9)
    ax.legend(fontsize=7)
    if local:
        ax = fig.add_subplot(bottom[0, 2])
        ax.plot(local["gamma"], local["exponent"], ".-", ms=3, lw=0.8)
        ax.axhline(2, color="0.5", ls=":", lw=1)
        ax.set_xlabel("Γ")
        ax.set_ylabel("d ln A / d ln Γ")
        ax.set_title(f"local exponent ({local.get('window', '?')}-point fits)", fontsize=9)
    from .plot import save_png

    save_png(fig, path, dpi, palette=True)
