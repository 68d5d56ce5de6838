"""Pictures of runs, drawn from the Dataset a run writes (so files can be re-plotted)."""

from __future__ import annotations

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402


def save_png(fig, path, dpi=100, palette=False, close=True) -> None:
    """Write `fig` as a PNG, atomically (`jgran.files.io.atomic_write`: a reader never sees half a
    picture, and a failure leaves none). `palette`: quantise to 256 colours, a few times
    smaller with the same look for line art and maps. `close`: close the figure afterwards,
    also when writing fails. The one PNG writer of jgran."""
    import io as _io

    from ..files.io import atomic_write

    def write(tmp):
        if not palette:
            fig.savefig(tmp, dpi=dpi, format="png")
            return
        buf = _io.BytesIO()
        fig.savefig(buf, dpi=dpi, format="png")
        buf.seek(0)
        from PIL import Image  # pillow comes with matplotlib

        # FASTOCTREE and zlib's default level: 0.1 s instead of 0.5 s (MEDIANCUT, optimize=True) for the
        # bifurcation diagram, the same look and a 4 % larger file
        with Image.open(buf) as im:
            im.convert("RGB").quantize(colors=256, method=Image.Quantize.FASTOCTREE).save(tmp, format="PNG")

    try:
        atomic_write(path, write, suffix=".png.part")
    finally:
        if close:
            import matplotlib.pyplot as plt

            plt.close(fig)


def draw_mean_flow(ax, ds, title=None, contours=True, colorbars=False, lines="stream"):
    """Streamlines of the period-averaged mass flux, normalised by its maximum (as the paper draws them).

    The background is psi / max|psi| (red > 0: counter-clockwise rolls, since J = (d_z psi, -d_x psi));
    the streamline colour is |J| / max|J|. `colorbars` draws a labelled bar for each.
    `lines="contour"`: contour lines of psi instead (the streamlines of a divergence-free mean flux,
    as in a periodic state; the rolls that `n_rolls` counts) and a sparse field of arrows of the
    mean flux for its sense, ~20x faster than matplotlib's streamplot: for small pictures such as
    the insets of the bifurcation diagram."""
    x, z = ds["x"].values, ds["z"].values
    jx, jz = ds["jx_mean"].values.T, ds["jz_mean"].values.T  # (z, x) for matplotlib
    speed = np.hypot(jx, jz)
    smax = float(speed.max()) or 1.0
    if contours:
        psi = ds["psi"].values.T
        lim = np.abs(psi).max() or 1.0
        cf = ax.contourf(ds["x_corner"].values, ds["z_corner"].values, psi / lim, levels=np.linspace(-1, 1, 21), cmap="RdBu_r", alpha=0.35)
        if colorbars:
            cb = ax.figure.colorbar(cf, ax=ax, fraction=0.046, pad=0.02, ticks=[-1, -0.5, 0, 0.5, 1])
            cb.set_label("ψ / max|ψ|  (red: counter-clockwise, blue: clockwise)", fontsize=7)
            cb.ax.tick_params(labelsize=7)
    if lines == "contour":
        _draw_psi_lines(ax, ds, jx / smax, jz / smax)
        sp = None
    else:
        sp = ax.streamplot(x, z, jx / smax, jz / smax, color=speed / smax, cmap="viridis", density=1.2, linewidth=0.8, arrowsize=0.8)
    if colorbars and sp is not None:
        cb = ax.figure.colorbar(sp.lines, ax=ax, location="bottom", fraction=0.046, pad=0.13, aspect=40)
        cb.set_label("streamline colour: |mean mass flux| / its maximum", fontsize=7)
        cb.ax.tick_params(labelsize=7)
    ax.set_xlim(0, float(ds["x_corner"].values[-1]))
    ax.set_ylim(0, float(ds["z_corner"].values[-1]))
    ax.set_aspect("equal")
    ax.set_xlabel("x")
    ax.set_ylabel("z")
    ax.set_title(title or f"mean flow, Γ = {ds.attrs.get('gamma', float('nan')):g}: {_rolls_text(ds.attrs)}, max|ψ| = {ds.attrs.get('amplitude', float('nan')):.3g}", fontsize=9)


ARROWS = 7  # arrows along the shorter side of a `lines="contour"` picture


def _draw_psi_lines(ax, ds, ux, uz):
    """Contours of psi at +-5, 20, ..., 80 % of max|psi| (solid: > 0, counter-clockwise; dashed: < 0), and
    arrows of the normalised mean flux on a coarse grid (the longest 0.8 of their spacing)."""
    psi = ds["psi"].values.T
    lim = np.abs(psi).max() or 1.0
    levels = np.array([-0.8, -0.6, -0.4, -0.2, -0.05, 0.05, 0.2, 0.4, 0.6, 0.8])  # 5 %: the weakest roll n_rolls counts
    ax.contour(ds["x_corner"].values, ds["z_corner"].values, psi / lim, levels=levels, colors="0.15", linewidths=0.7,
               linestyles=np.where(levels > 0, "solid", "dashed"))
    x, z = ds["x"].values, ds["z"].values
    step = max(1, min(len(x), len(z)) // ARROWS)
    sl = (slice(step // 2, None, step), slice(step // 2, None, step))
    spacing = step * float(x[1] - x[0]) if len(x) > 1 else 1.0
    ax.quiver(x[sl[1]], z[sl[0]], ux[sl], uz[sl], color="0.1", angles="xy", scale_units="xy", scale=1.0 / (0.8 * spacing),
              width=0.007, headwidth=4, headlength=4.5, pivot="middle", zorder=3)


def draw_profile(ax, ds, column=None, fixed_bed=None):
    """Density against height in one column: period average (+) and the last snapshot (o)."""
    z = ds["z"].values
    i = ds.sizes["x"] // 2 if column is None else column
    ax.plot(ds["rho_mean"].values[i], z, "+", label="period average")
    ax.plot(ds["rho"].values[-1, i], z, "o", mfc="none", ms=4, label=f"t = {float(ds['t'].values[-1]):.4g}")
    if fixed_bed is not None:
        ax.plot(fixed_bed[1], fixed_bed[0], "k-", lw=0.8, label="fixed bed (eq. 7)")
    ax.set_xlabel("ρ")
    ax.set_ylabel("z")
    ax.set_ylim(0, float(ds["z_corner"].values[-1]))
    ax.set_title(f"density at x = {float(ds['x'].values[i]):g}", fontsize=9)
    ax.legend(fontsize=7)


def plot_run(ds, path, fixed_bed=None):
    """The PNG of `jgran run`: mean-flow streamlines beside the density profile."""
    aspect = ds.sizes["x"] / ds.sizes["z"]
    w = min(max(aspect, 0.6), 3)
    fig, (a, b) = plt.subplots(1, 2, figsize=(4.2 * w + 4.2, 5.0), gridspec_kw={"width_ratios": [w * 1.2, 0.8]})
    draw_mean_flow(a, ds, colorbars=True)
    draw_profile(b, ds, fixed_bed=fixed_bed)
    fig.tight_layout()
    save_png(fig, path, dpi=110)


def _rolls_text(attrs) -> str:
    """'4 rolls (2 main)': every roll of at least 5 % of max|psi|, and those of at least half."""
    n, main = attrs.get("n_rolls", "?"), attrs.get("n_main_rolls")
    return f"{n} rolls" + ("" if main is None or main == n else f" ({main} main)")
