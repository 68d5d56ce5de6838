"""Pictures of observation files: area fraction as colour, streamlines of the mean mass flux."""

from __future__ import annotations

import numpy as np


def wall_flow(ds, columns: int = 1) -> dict:
    """The sense of the mean flow at the side walls: the mean vertical flux jz_mean over the bed
    (cells with rho_mean above a tenth of its maximum) in the `columns` next to each wall, and in the
    middle columns; `down_at_walls`: both wall means < 0 (the rolls of real grains)."""
    jz, rho = np.asarray(ds["jz_mean"].values), np.asarray(ds["rho_mean"].values)
    bed = rho > 0.1 * rho.max()
    nx = jz.shape[0]

    def mean(cols):
        m = bed[cols]
        return float(jz[cols][m].mean()) if m.any() else 0.0

    mid = slice(nx // 2 - max(1, columns // 2), nx // 2 + max(1, columns // 2))
    left, right, middle = mean(slice(0, columns)), mean(slice(nx - columns, nx)), mean(mid)
    return {"jz_left": left, "jz_right": right, "jz_middle": middle, "down_at_walls": bool(left < 0 and right < 0)}


def draw_observation(ax, ds, title=None):
    """Area fraction (colour) and streamlines of the mean mass flux normalised by its maximum."""
    x, z = ds["x"].values, ds["z"].values
    xc, zc = ds["x_corner"].values, ds["z_corner"].values
    phi = ds["phi_mean"].values.T
    im = ax.pcolormesh(xc, zc, phi, cmap="Greys", vmin=0, vmax=max(0.85, float(phi.max())), shading="flat")
    jx, jz = ds["jx_mean"].values.T, ds["jz_mean"].values.T
    speed = np.hypot(jx, jz)
    smax = float(speed.max()) or 1.0
    ax.streamplot(x, z, jx / smax, jz / smax, color=speed / smax, cmap="viridis", density=1.2, linewidth=0.9, arrowsize=0.9)
    ax.set_xlim(xc[0], xc[-1])
    ax.set_ylim(zc[0], zc[-1])
    ax.set_aspect("equal")
    cell = float(ds.attrs.get("cell_diameters", 1.0))
    ax.set_xlabel(f"x (cells of {cell:g} d)")
    ax.set_ylabel("z (cells)")
    w = wall_flow(ds)
    sense = "down at both walls" if w["down_at_walls"] else f"at walls: jz {w['jz_left']:.2g}, {w['jz_right']:.2g}"
    ax.set_title(title or f"DEM, Γ = {ds.attrs.get('gamma', float('nan')):g}, wall friction {ds.attrs.get('dem_wall_friction', '?')}: "
                 f"{ds.attrs.get('n_rolls', '?')} rolls, {sense}", fontsize=8)
    return im


def plot_observation(ds, path):
    """The PNG of `jgran dem`: the mean flow over the area fraction."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from ..plots.plot import save_png

    aspect = ds.sizes["x"] / ds.sizes["z"]
    fig, ax = plt.subplots(figsize=(min(max(4.5 * aspect, 3.5), 12) + 1.2, 4.8))
    im = draw_observation(ax, ds)
    cb = fig.colorbar(im, ax=ax, fraction=0.046, pad=0.02)
    cb.set_label("area fraction", fontsize=8)
    fig.tight_layout()
    save_png(fig, path, dpi=100)
