"""The pictures and numbers of docs/particles.md from the committed observation files (no LAMMPS needed).

    python docs/scripts/particles_figures.py        # docs/figures/particles/{mean_flows.png, amplitude.png, summary.json}
"""

import glob
import json
import os
import sys

sys.path.insert(0, os.path.join(os.path.dirname(__file__), "..", ".."))

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import numpy as np
import xarray as xr

from jgran.particles.pictures import draw_observation, wall_flow
from jgran.plots.plot import save_png

HERE = os.path.dirname(__file__)
DATA = os.path.join(HERE, "..", "data", "particles")
OUT = os.path.join(HERE, "..", "figures", "particles")


def summary(ds):
    """The numbers of one observation file: amplitude, rolls (sense, height), wall flow, bed, temperature."""
    import jgran

    a = ds.attrs
    grid = jgran.Grid(nx=int(a["nx"]), nz=int(a["nz"]), dx=1.0)
    rolls = jgran.find_rolls(ds["psi"].values, grid, min_fraction=0.25)
    rho = ds["rho_mean"].values
    prof = rho.mean(axis=0)
    z = ds["z"].values
    bed = float(np.sum(prof * 1.0) / max(prof.max(), 1e-12))  # bed height (cells) of a bed at its peak density
    w = wall_flow(ds)
    top = float(z[np.flatnonzero(prof >= 0.2 * prof.max())[-1]] + 0.5)  # the bed's top: the last row above 20 % of the peak
    psi = ds["psi"].values
    amp_bed = float(np.abs(psi[:, ds["z_corner"].values <= top]).max())  # the dilute top's noise left out
    return {
        "bed_top_cells": top, "amplitude_bed": amp_bed,
        "gamma": float(a["gamma"]), "width_d": float(a["dem_width"]), "height_d": float(a["dem_height"]),
        "wall_friction": float(a["dem_wall_friction"]), "grains": int(a["dem_n_grains"]),
        "amplitude": float(a["amplitude"]), "rolls_25pct": [{"sense": r.sense, "x": r.x, "z": r.z, "peak": r.peak} for r in rolls],
        "jz_wall_left": w["jz_left"], "jz_wall_right": w["jz_right"], "jz_middle": w["jz_middle"], "down_at_walls": w["down_at_walls"],
        "bed_height_cells": bed, "rho_peak": float(prof.max()), "z_rho_peak": float(z[np.argmax(prof)]),
        "T_model_bed": float(np.sum(ds["temperature"].values * rho) / np.sum(rho)),
        "T_grains_bed": float(np.sum(ds["temperature_grains"].values * rho) / np.sum(rho)),
    }


def main():
    os.makedirs(OUT, exist_ok=True)
    files = sorted(glob.glob(os.path.join(DATA, "*.nc")))
    files = [f for f in files if "_cell4" not in f]
    order = ["w40_g1.5", "w40_g2", "w40_g2.25", "w40_g2.5", "w40_g3", "w40_g4", "w40_g2.25_frictionless",
             "w40_g2.25_frictionless_all", "w20_g2.25", "w20_tall_g2.25", "w80_g2.25"]
    files.sort(key=lambda f: order.index(os.path.basename(f)[:-3]) if os.path.basename(f)[:-3] in order else 99)
    out = {}
    n = len(files)
    cols = 3
    rows = -(-n // cols)
    fig, axes = plt.subplots(rows, cols, figsize=(5.2 * cols, 4.3 * rows), squeeze=False)
    for ax, f in zip(axes.flat, files):
        name = os.path.basename(f)[:-3]
        with xr.open_dataset(f) as ds:
            ds = ds.load()
        out[name] = summary(ds)
        draw_observation(ax, ds, title=f"{name}: {len(out[name]['rolls_25pct'])} rolls, max|ψ| {ds.attrs['amplitude']:.3g}, "
                         f"{'down' if out[name]['down_at_walls'] else 'NOT down'} at walls")
    for ax in list(axes.flat)[n:]:
        ax.axis("off")
    fig.tight_layout()
    save_png(fig, os.path.join(OUT, "mean_flows.png"), dpi=70)
    g = sorted((v["gamma"], v["amplitude_bed"], -0.5 * (v["jz_wall_left"] + v["jz_wall_right"]))
               for k, v in out.items() if k.startswith("w40_g") and "frictionless" not in k)
    fig, (ax, bx, cx) = plt.subplots(1, 3, figsize=(12.5, 3.4))
    cal_path = os.path.join(OUT, "calibration_profile.json")
    if os.path.exists(cal_path):  # the fitted model against the DEM, both on the 4-d cells of the fit
        with open(cal_path) as f:
            cal = json.load(f)
        pts = sorted((out.get(k, {}).get("gamma", float("nan")), r["fitted"]["amp_dem"], r["fitted"]["amp_model"])
                     for k, r in cal["runs"].items() if k.startswith("w40_g") and "frictionless" not in k and "error" not in r["fitted"])
        cx.plot([p[0] for p in pts], [p[1] for p in pts], "o-", label="DEM")
        cx.plot([p[0] for p in pts], [p[2] for p in pts], "s--", label="model B, fitted (rolls of the opposite sense)")
        cx.set_xlabel("Γ")
        cx.set_ylabel("max|ψ|, 4-d cells (model units)")
        cx.legend(fontsize=7)
    else:
        cx.axis("off")
    ax.plot([a for a, _, _ in g], [b for _, b, _ in g], "o-", label="DEM, 40 d box, frictional walls")
    bx.plot([a for a, _, _ in g], [c for _, _, c in g], "o-", label="DEM, 40 d box, frictional walls")
    for k, v in out.items():
        if "frictionless" in k:
            lab = "frictionless side walls and lid" if k.endswith("frictionless") else "frictionless walls and plate"
            ax.plot(v["gamma"], v["amplitude_bed"], "s", label=lab)
            bx.plot(v["gamma"], -0.5 * (v["jz_wall_left"] + v["jz_wall_right"]), "s", label=lab)
    ax.set_xlabel("Γ")
    ax.set_ylabel("max|ψ| in the bed (model units)")
    bx.set_xlabel("Γ")
    bx.set_ylabel("downward flux at the walls, −jz (model units)")
    ax.legend(fontsize=7)
    fig.tight_layout()
    save_png(fig, os.path.join(OUT, "amplitude.png"), dpi=100)
    with open(os.path.join(OUT, "summary.json"), "w") as f:
        json.dump(out, f, indent=1)
    for k, v in out.items():
        print(f"{k:28s} G={v['gamma']:<5g} amp={v['amplitude']:.4f} amp_bed={v['amplitude_bed']:.4f} rolls={len(v['rolls_25pct'])} down={v['down_at_walls']} "
              f"jz(L,M,R)=({v['jz_wall_left']:+.4f},{v['jz_middle']:+.4f},{v['jz_wall_right']:+.4f}) bed={v['bed_height_cells']:.1f} "
              f"rho_peak={v['rho_peak']:.3f}@{v['z_rho_peak']:.1f} T={v['T_model_bed']:.4f} "
              + " ".join(f"{r['sense'][:5]}({r['x']:.0f},{r['z']:.0f})" for r in v["rolls_25pct"]))


if __name__ == "__main__":
    main()
