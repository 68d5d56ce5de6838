"""The paper's Figs. 10 and 11 (the bouncing block and the averaged growth rates) from jgran.theory.stability."""

from __future__ import annotations

import numpy as np

from ..theory.stability import FIG11, Fig11Params, fig10_data, sigma_eff

def plot_fig10(path, gamma=2.0, *, omega=1.0, tau=1.0, v0=0.5, epsilon=0.0):
    """Fig. 10: w0(t) (eq. 11) and the gap Delta(t) (eq. 14) over one cycle, saved to path.

    Arguments: path, gamma, omega, tau, v0, epsilon.
    Returns: the data dict of fig10_data.
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    d = fig10_data(gamma, omega=omega, tau=tau, v0=v0, epsilon=epsilon)
    fig, ax = plt.subplots(figsize=(6, 4))
    ax.plot(d["t"], d["delta"], "C0--", lw=0.8, label=r"$\Delta(t)$, eq. 14")
    ax.plot(d["t"], d["delta_block"], "C0", label=r"gap of the block")
    ax.plot(d["t"], d["w0"], "C1", label=r"$w_0(t)$, eq. 11")
    ax.axhline(0, color="k", lw=0.5)
    lo = 1.15 * min(float(d["w0"].min()), 0.0)
    hi = 1.3 * max(float(d["w0"].max()), float(d["delta_block"].max()))
    ax.set_ylim(lo, hi)
    for x, lab in ((d["t0"], "$t_0$"), (d["t1"], "$t_1$")):
        ax.axvline(x, color="gray", lw=0.5)
        ax.annotate(lab, (x, ax.get_ylim()[1]), ha="center", va="bottom")
    ax.set_xlabel("t")
    ax.set_ylabel(r"gap $\Delta$ and speed $w_0$ (dimensionless)")
    ax.set_title(rf"Bouncing block, $\Gamma$={gamma}, $T_f$={d['tf']:.4f}")
    ax.legend(fontsize=8)
    fig.tight_layout()
    from .plot import save_png

    save_png(fig, path, dpi=120)
    return d


def plot_fig11(path, gammas=(2.2, 2.27, 2.32), q=None, p: Fig11Params = FIG11,
               methods=("printed", "rederived"), criteria=("eq28",)):
    """Fig. 11: sigma_eff(q) (eq. 28) for several gamma; one panel per (criterion, method), saved to path.

    Arguments: path, gammas, q (array; default linspace(0, 2, 401)), p,
    methods, criteria (rows; "eq28" is the printed eq. 28).
    Returns: dict {criterion: {method: {gamma: sigma_eff array}}} and "q".
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    if q is None:
        q = np.linspace(0.0, 2.0, 401)
    q = np.asarray(q, dtype=float)
    out = {"q": q}
    fig, axes = plt.subplots(len(criteria), len(methods), figsize=(5 * len(methods), 3.6 * len(criteria)),
                             squeeze=False)
    for row, crit in zip(axes, criteria):
        out[crit] = {}
        for ax, meth in zip(row, methods):
            out[crit][meth] = {}
            tops = []
            for g in gammas:
                s = sigma_eff(q, g, meth, p, crit)
                out[crit][meth][g] = s
                tops.append(float(np.nanmax(s)))
                ax.plot(q, s, label=rf"$\Gamma$={g}")
            ax.axhline(0, color="k", lw=0.5)
            top = max(tops)
            top = top if top > 0 else max(abs(v) for v in tops)
            if top > 0:  # zoom on the maxima; the large-q fall-off is off scale
                ax.set_ylim(-2.0 * top, 1.5 * top)
            ax.set_xlabel("q")
            ax.set_ylabel(r"$\sigma_{\rm eff}$")
            ax.set_title(f"{meth}, criterion {crit}", fontsize=10)
            ax.legend(fontsize=8)
    fig.tight_layout()
    from .plot import save_png

    save_png(fig, path, dpi=110)
    return out
