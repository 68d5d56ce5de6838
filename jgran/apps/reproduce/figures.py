"""The PNGs of the reproduction: one function per figure (`_fig01` ... `_fig09`), each returning
the file names it wrote; `draw_figures` draws them all. PNGs go through `jgran.plots.plot.save_png`."""

from __future__ import annotations

import os

import numpy as np

from ...core.laws import CutoffLaw
from ...integrate.health import describe_blowup
from .numbers import fixed_bed_numbers, sweep_numbers
from .runner import case_of, first_result
from .settings import QUIET, Case, Settings
from .text import fmt

STREAM_DENSITY = {"full": 1.0, "fast": 0.5}


def _dataset(case: Case, f: dict):
    """A minimal xarray Dataset of a case's mean flow, as `jgran.plots.plot` draws it."""
    import xarray as xr

    grid, run = case.grid, case.run
    jx, jz = f["_centred"]
    return xr.Dataset(
        {"jx_mean": (("x", "z"), jx), "jz_mean": (("x", "z"), jz), "psi": (("x_corner", "z_corner"), f["_psi"]),
         "rho_mean": (("x", "z"), np.asarray(f["_mean"].rho)), "rho": (("t", "x", "z"), np.asarray(run.final_state.rho)[None])},
        coords={"x": grid.x_centres(), "z": grid.z_centres(), "x_corner": grid.x_faces(), "z_corner": grid.z_faces(),
                "t": [float(np.asarray(run.solution.t)[-1])]},
        attrs={"gamma": float(np.asarray(case.params.gamma)), "amplitude": f["amplitude"], "n_rolls": f["n_rolls"]},
    )


def draw_flow(ax, grid, jx, jz, psi, title, density=1.0):
    """Streamlines of a mean mass flux normalised by its maximum (as the paper draws them) over psi/max|psi|.

    Like `jgran.plots.plot.draw_mean_flow`, from arrays and with a chosen streamline density.
    """
    x, z = grid.x_centres(), grid.z_centres()
    jx, jz = np.asarray(jx).T, np.asarray(jz).T
    speed = np.hypot(jx, jz)
    smax = float(speed.max()) or 1.0
    lim = float(np.abs(psi).max()) or 1.0
    ax.contourf(grid.x_faces(), grid.z_faces(), np.asarray(psi).T / lim, levels=np.linspace(-1, 1, 21), cmap="RdBu_r", alpha=0.35)
    ax.streamplot(x, z, jx / smax, jz / smax, color=speed / smax, cmap="viridis", density=density, linewidth=0.8, arrowsize=0.8)
    ax.set_xlim(0, float(grid.lx))
    ax.set_ylim(0, float(grid.lz))
    ax.set_aspect("equal")
    ax.set_xlabel("x")
    ax.set_ylabel("z")
    ax.set_title(title, fontsize=8)


def _flow_panel(ax, case, f, title, density=1.0):
    if not f.get("ok"):
        text = "not run in this mode" if f.get("skipped") else (
            "blew up\n" + describe_blowup(f.get("blowup")).replace(": ", ":\n")
            + f"\n\nMach number of the forced motion (eq. 11): {fmt(f.get('mach'), 2)}")
        ax.text(0.5, 0.5, text, ha="center", va="center", fontsize=7, transform=ax.transAxes)
        ax.set_title(title, fontsize=8)
        ax.set_xticks([])
        ax.set_yticks([])
        return
    jx, jz = f["_centred"]
    draw_flow(ax, case.grid, jx, jz, f["_psi"], f"{title}\n{f['n_main']} main rolls ({f['n_rolls']} ≥5%), max|ψ| = {f['amplitude']:.3g}",
              density)


def footer(settings: Settings) -> str:
    """The line every figure carries: which run made it (scheme and precision included)."""
    import jgran

    scheme = {"centred": "centred scheme (the paper's)", "upwind": "upwind scheme (robust)"}.get(settings.scheme, settings.scheme)
    return f"jgran reproduce, {settings.label} run, {scheme}, {jgran.precision()}"


def _save(fig, path, settings: Settings, dpi=90):
    """Write a PNG quantised to a 256-colour palette (`jgran.plots.plot.save_png`), the run's `footer` in its
    bottom-right corner; returns its file name."""

    from ...plots.plot import save_png

    fig.text(0.998, 0.002, footer(settings), ha="right", va="bottom", fontsize=6, color="0.35")
    save_png(fig, path, dpi, palette=True)
    return os.path.basename(path)


def _fig01(plt, results, num, settings, out, panel) -> list[str]:
    """Fig. 1: (a) the cutoff law, (b) the PDE at rest against eq. 7."""
    files = []
    fig, (a, b) = plt.subplots(1, 2, figsize=(8, 3.6))
    f1 = num["fig1a"]
    a.plot(f1["rho"], f1["v0"], "k-")
    a.axvline(0.501, color="0.6", lw=0.8, ls="--")
    a.set_xlabel("ρ")
    a.set_ylabel("V₀(ρ)")
    a.set_title("(a) cutoff law, ρ_c = 0.501, β = 2/3", fontsize=9)
    g = num["fig1b"]
    zd, fbd = g["_ode"]
    b.plot(fbd, zd, "k-", lw=1, label="eq. 7 (ODE, mass constraint)")
    b.plot(g["_pde"].mean(axis=0), g["_z"], "o", mfc="none", ms=3.5, label=f"PDE at Γ = 0, t = {g['t_end']:.0f}")
    b.set_xlabel("ρ")
    b.set_ylabel("z")
    b.set_title(f"(b) fixed bed: max |Δρ| = {g['max_diff']:.2g}", fontsize=9)
    b.legend(fontsize=7)
    fig.tight_layout()
    files.append(_save(fig, os.path.join(out, "fig01_mean_speed_fixed_bed.png"), settings))
    return files


def _fig02(plt, results, num, settings, out, panel) -> list[str]:
    """Fig. 2: the probe cell's v_z and rho, their spectrum, and the mean-flow amplitude against time."""
    files = []
    f2 = num["fig2"]
    ppp = settings.probe_per_period
    fig, ax = plt.subplots(2, 2, figsize=(8.5, 6))
    n_show = 6 * ppp
    t = f2["_t"][-n_show:]
    ax[0, 0].plot(t, f2["_vz"][-n_show:], "k-", lw=0.9)
    ax[0, 0].set_title(f"(a) v_z at cell {tuple(f2['cell'])}, Γ = {f2['gamma']:g}", fontsize=9)
    ax[0, 0].set_xlabel("t")
    ax[0, 1].plot(t, f2["_rho"][-n_show:], "k-", lw=0.9)
    ax[0, 1].set_title("(b) ρ at the same cell", fontsize=9)
    ax[0, 1].set_xlabel("t")
    for key, lab in (("_spec_vz", "v_z"), ("_spec_rho", "ρ")):
        fr, am = f2[key]
        ax[1, 0].semilogy(fr[1:], am[1:] / am[1:].max(), lw=0.9, label=lab)
    ax[1, 0].set_xlim(0, 8)
    ax[1, 0].set_ylim(1e-8, 2)
    ax[1, 0].set_xlabel("frequency / ω")
    ax[1, 0].set_title(f"(c) spectrum, last {min(settings.spectrum_periods, settings.periods)} periods", fontsize=9)
    ax[1, 0].legend(fontsize=7)
    for o in num["onset"]["rows"]:
        if o["_history"] is None or o["gamma"] == 0:
            continue
        tt, aa = o["_history"]
        period = 2 * np.pi
        ax[1, 1].semilogy(tt / period, aa, lw=1.6 if o["gamma"] == f2["gamma"] else 0.7,
                          color="k" if o["gamma"] == f2["gamma"] else None, label=f"Γ = {o['gamma']:g}")
    ax[1, 1].set_xlabel("period")
    ax[1, 1].set_ylabel("max|ψ| of each saved interval's mean")
    ax[1, 1].set_title("(d) mean-flow amplitude against time", fontsize=9)
    ax[1, 1].legend(fontsize=6, ncol=2)
    fig.tight_layout()
    files.append(_save(fig, os.path.join(out, "fig02_bouncing.png"), settings))
    return files


def _fig02_onset(plt, results, num, settings, out, panel) -> list[str]:
    """The onset: mean-flow amplitude against Gamma, linear and log-log."""
    files = []
    fig, (a, b) = plt.subplots(1, 2, figsize=(8, 3.4))
    rows = num["onset"]["rows"]
    gs = np.array([r["gamma"] for r in rows])
    am = np.array([r["amplitude"] for r in rows])
    a.plot(gs, am, "ko-", ms=4)
    a.axvline(1.5, color="0.6", ls="--", lw=0.8)
    a.text(1.52, am.max() * 0.9, "paper's Γ_c ≈ 1.5", fontsize=7)
    a.set_xlabel("Γ")
    a.set_ylabel("max|ψ| (4-period mean)")
    a.set_title("mean-flow amplitude against Γ (cutoff law)", fontsize=9)
    pos = gs > 0
    b.loglog(gs[pos], am[pos], "ko", ms=4)
    p = num["onset"]["exponent"]
    gg = np.array([gs[pos].min(), gs[pos].max()])
    c = np.exp(np.mean(np.log(am[pos]) - p * np.log(gs[pos])))
    b.loglog(gg, c * gg**p, "r-", lw=0.8, label=f"fit ∝ Γ^{p:.2f}")
    b.set_xlabel("Γ")
    b.legend(fontsize=7)
    b.set_title("log-log", fontsize=9)
    fig.tight_layout()
    files.append(_save(fig, os.path.join(out, "fig02_onset.png"), settings))
    return files


def _fig03(plt, results, num, settings, out, panel) -> list[str]:
    """Fig. 3: the mean flow of both methods on both grids, and the density profiles."""
    files = []
    sweep = sweep_numbers(results)
    from ...plots.plot import draw_profile

    f3 = num["fig3"]
    n = settings.n
    cases3 = {"rk3_n": sweep[settings.gamma_convection], "euler_n": first_result(results, "fig3_euler"),
              "rk3_2n": first_result(results, "fig3_fine_rk3"), "euler_2n": first_result(results, "fig3_fine_euler")}
    fig, ax = plt.subplots(2, 2, figsize=(8, 8))
    for (k, c), axx in zip(cases3.items(), ax.ravel()):
        m, res = k.split("_")
        cells = n if res == "n" else 2 * n
        panel(axx, c, f3[k], f"{m}, {cells}×{cells} cells, Γ = {settings.gamma_convection:g}")
    fig.tight_layout()
    files.append(_save(fig, os.path.join(out, "fig03_mean_flow.png"), settings))
    fig, ax = plt.subplots(1, 2, figsize=(7, 3.8))
    for axx, k in zip(ax, ("rk3_n", "rk3_2n")):
        if f3[k].get("ok"):
            draw_profile(axx, _dataset(cases3[k], f3[k]), fixed_bed=num["fig1b"]["_ode"])
            axx.set_title(f"{cases3[k].grid.nx}² cells: " + axx.get_title(), fontsize=8)
    fig.tight_layout()
    files.append(_save(fig, os.path.join(out, "fig03_density.png"), settings))
    return files


def _fig04(plt, results, num, settings, out, panel) -> list[str]:
    """Fig. 4: Nx/Nz = 0.5 (and the tall box) with the centre column's density."""
    files = []
    c4 = results["aspect_0.5"][0]
    f4 = num["aspect"]["0.5"]
    c4t = first_result(results, "aspect_0.5_tall")
    f4t = num["aspect"].get("0.5 tall", {"ok": False, "skipped": True})
    fig, ax = plt.subplots(1, 3, figsize=(9.5, 5.2), gridspec_kw={"width_ratios": [0.55, 1, 1.1]})
    panel(ax[0], c4, f4, f"(a) {c4.grid.nx}×{c4.grid.nz}")
    if c4t is not None:
        panel(ax[1], c4t, f4t, f"(b) {c4t.grid.nx}×{c4t.grid.nz}")
    else:
        ax[1].axis("off")
    for c, f, mark in ((c4, f4, "+"), (c4t, f4t, "x")):
        if c is not None and f.get("ok"):
            i = c.grid.nx // 2
            z = c.grid.z_centres()
            ax[2].plot(f["_mean"].rho[i], z, mark, ms=4, label=f"{c.grid.nx}×{c.grid.nz}: period mean")
            ax[2].plot(np.asarray(c.run.final_state.rho)[i], z, "o", mfc="none", ms=3, label=f"{c.grid.nx}×{c.grid.nz}: t = {float(np.asarray(c.run.solution.t)[-1]):.0f}")
            zf, rf = fixed_bed_numbers(CutoffLaw(), 1.0, 2.0, float(c.grid.lz), settings.mean_density)
            ax[2].plot(rf, zf, "k-", lw=0.7)
    ax[2].set_xlabel("ρ")
    ax[2].set_ylabel("z")
    ax[2].set_title("(c) density in the centre column\n(lines: eq. 7)", fontsize=8)
    ax[2].legend(fontsize=6)
    fig.tight_layout()
    files.append(_save(fig, os.path.join(out, "fig04_aspect_0.5.png"), settings))
    return files


def _fig05(plt, results, num, settings, out, panel) -> list[str]:
    """Fig. 5: Nx/Nz = 2 and 4, and the convection intensity across the box."""
    files = []
    fig = plt.figure(figsize=(9, 7))
    gs5 = fig.add_gridspec(3, 2, height_ratios=[1.1, 0.75, 0.45])
    a = fig.add_subplot(gs5[0, :])
    panel(a, results["aspect_2"][0], num["aspect"]["2"], "(a) Nx/Nz = 2")
    b = fig.add_subplot(gs5[1, :])
    panel(b, results["aspect_4"][0], num["aspect"]["4"], "(b) Nx/Nz = 4")
    c = fig.add_subplot(gs5[2, :])
    for ar in ("1", "2", "4"):
        f = num["aspect"][ar]
        if f.get("ok"):
            xs = (np.arange(len(f["_intensity"])) + 0.5) / len(f["_intensity"])
            c.plot(xs, f["_intensity"], label=f"Nx/Nz = {ar}")
    c.axhline(QUIET, color="0.6", ls="--", lw=0.8)
    c.set_xlabel("x / Lx")
    c.set_ylabel("column max |J̄| / max")
    c.legend(fontsize=7)
    c.set_title("(c) convection intensity across the box", fontsize=8)
    fig.tight_layout()
    files.append(_save(fig, os.path.join(out, "fig05_aspect_2_4.png"), settings))
    return files


def _fig06_08(plt, results, num, settings, out, panel) -> list[str]:
    """Figs. 6-8: the long-tail law at each alpha, omega = 1 and the high omega side by side."""
    files = []
    for fig_no, alpha in ((6, 0.1), (7, 0.5), (8, 5.1)):
        if alpha not in settings.alphas:
            continue
        fig, ax = plt.subplots(1, 2, figsize=(8, 4.4))
        for axx, w, tag in zip(ax, settings.omegas, "ab"):
            c = case_of(results, f"longtail_w{w:g}", f"alpha={alpha:g} ")
            panel(axx, c, num["longtail"][f"{alpha:g}_{w:g}"], f"({tag}) α = {alpha:g}, ω = {w:g}, Γ = {settings.gamma_longtail:g}")
        fig.tight_layout()
        files.append(_save(fig, os.path.join(out, f"fig{fig_no:02d}_longtail_alpha_{alpha:g}.png"), settings))
    return files


def _fig09(plt, results, num, settings, out, panel) -> list[str]:
    """Fig. 9: the high-frequency case and the mean-flow amplitude of every alpha there."""
    files = []
    w = max(settings.omegas)
    fig, (a, b) = plt.subplots(1, 2, figsize=(8.5, 4.2))
    if num["longtail"]["0.5_resolved"].get("ok"):
        panel(a, first_result(results, "fig9_resolved"), num["longtail"]["0.5_resolved"],
                    f"(a) α = 0.5, ω = {w:g}, {settings.hf_resolved_steps} steps/period")
    else:
        panel(a, case_of(results, f"longtail_w{w:g}", "alpha=0.5 "), num["longtail"][f"0.5_{w:g}"],
                    f"(a) α = 0.5, ω = {w:g}, automatic dt")
    period = 2 * np.pi / w
    for key, lab in [(f"{al:g}_{w:g}", f"α = {al:g}, auto dt") for al in settings.alphas] + [("0.5_resolved", f"α = 0.5, {settings.hf_resolved_steps} steps/period")]:
        f = num["longtail"].get(key, {})
        if f.get("ok"):
            tt, aa = f["_history"]
            b.semilogy(tt / period, np.maximum(aa, 1e-300), lw=0.9, label=lab)
    b.set_xlabel("period")
    b.set_ylabel("max|ψ| of each saved interval's mean")
    b.set_title(f"(b) mean-flow amplitude at ω = {w:g}", fontsize=9)
    b.legend(fontsize=7)
    fig.tight_layout()
    files.append(_save(fig, os.path.join(out, "fig09_high_frequency.png"), settings))
    return files

FIGURES = (_fig01, _fig02, _fig02_onset, _fig03, _fig04, _fig05, _fig06_08, _fig09)


def draw_figures(results: dict, num: dict, settings: Settings, out: str, failed=None) -> list[str]:
    """Every PNG of the reproduction into `out`; returns their file names.

    With `failed(name, exception)`, a figure that cannot be drawn is reported there and the others
    are still drawn; without it the first failure is raised."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    dens = STREAM_DENSITY.get(settings.label, 1.0)

    def panel(*args, **kw):
        return _flow_panel(*args, density=dens, **kw)

    files = []
    for draw in FIGURES:
        try:
            files += draw(plt, results, num, settings, out, panel)
        except Exception as e:  # noqa: BLE001 - one figure's failure does not take the others with it
            plt.close("all")
            if failed is None:
                raise
            failed(draw.__name__.lstrip("_"), e)
    return files
