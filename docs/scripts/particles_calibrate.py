"""A first calibration of model B on the committed DEM data (docs/particles.md): fit on a training subset,
predict the held-out runs, and compare them run by run.

    python docs/scripts/particles_calibrate.py profile,flux   # docs/figures/particles/calibration_profile_flux.json
    python docs/scripts/particles_calibrate.py profile        # the density profile alone: calibration_profile.json

The observation files at 4-d cells (`*_cell4.nc`, 10 cells across a 40-d box) keep the PDE small.
"""

import json
import os
import sys
import time

sys.path.insert(0, os.path.join(os.path.dirname(__file__), "..", ".."))

import numpy as np  # noqa: E402

import jgran  # noqa: E402
from jgran.apps.fit.data import condition_from_dataset  # noqa: E402
from jgran.core.params import with_number  # noqa: E402

HERE = os.path.dirname(__file__)
DATA = os.path.join(HERE, "..", "data", "particles")
OUT = os.path.join(HERE, "..", "figures", "particles")
TRAIN = ["w40_g2.25", "w40_g3"]
TEST = ["w40_g2", "w40_g2.5", "w40_g4", "w40_g1.5", "w40_g2.25_frictionless", "w40_g2.25_frictionless_all", "w20_g2.25", "w20_tall_g2.25", "w80_g2.25"]
NAMES = ("beta", "rho_c", "te")
OBS = tuple(sys.argv[1].split(",")) if len(sys.argv) > 1 else ("profile", "flux")


def path(name):
    return os.path.join(DATA, f"{name}_cell4.nc")


def predict(name, values, scheme=None):
    """The model's period-mean fields for one observation file with the fitted numbers."""
    ds = jgran.open_run(path(name))
    try:
        c = condition_from_dataset(ds, name, observables=("profile",))
        data = {k: np.asarray(ds[k].values) for k in ("rho_mean", "jx_mean", "jz_mean", "psi")}
        attrs = dict(ds.attrs)
    finally:
        ds.close()
    p = c.params
    if scheme is not None:  # the same model on the robust scheme (where the centred one loses positivity)
        c.grid = jgran.Grid(c.grid.nx, c.grid.nz, dx=1.0, x_boundary=c.grid.x_boundary, scheme=scheme)
        c.state0 = jgran.initial_state(c.grid, float(attrs_mean(name)), 1e-3, 0)
    for k, v in values.items():
        p = with_number(p, k, v)
    run = jgran.simulate(c.state0, p, c.grid, periods=int(attrs["periods"]), method=str(attrs["method"]),
                         average_periods=int(attrs["average_periods"]))
    mean = jgran.mean_fields(run, int(attrs["average_periods"]))
    from jgran.analysis.diagnostics import centred_fluxes

    jx, jz = (np.asarray(a) for a in centred_fluxes(mean, c.grid))
    psi = np.asarray(jgran.streamfunction(mean.jx, c.grid))
    return c.grid, data, {"rho_mean": np.asarray(mean.rho), "jx_mean": jx, "jz_mean": jz, "psi": psi}


def attrs_mean(name):
    ds = jgran.open_run(path(name))
    try:
        return ds.attrs["mean_density"]
    finally:
        ds.close()


def compare(grid, dem, mod):
    """Per run: profile error, flux-field correlation, max|psi| ratio, rolls (>= 25 % of max|psi|) and wall sense."""
    pd, pm = dem["rho_mean"].mean(0), mod["rho_mean"].mean(0)
    fd = np.concatenate([dem["jx_mean"].ravel(), dem["jz_mean"].ravel()])
    fm = np.concatenate([mod["jx_mean"].ravel(), mod["jz_mean"].ravel()])
    corr = float(np.corrcoef(fd, fm)[0, 1]) if np.std(fm) > 0 else float("nan")

    def rolls(psi):
        return [(r.sense[:5], round(r.x, 1), round(r.z, 1)) for r in jgran.find_rolls(psi, grid, min_fraction=0.25)]

    def wall(j):
        return float(j[0].mean()), float(j[-1].mean())

    return {
        "profile_rms_error": float(np.sqrt(np.mean((pm - pd) ** 2))), "profile_rms_dem": float(np.sqrt(np.mean(pd**2))),
        "flux_correlation": corr,
        "amp_dem": float(np.abs(dem["psi"]).max()), "amp_model": float(np.abs(mod["psi"]).max()),
        "amp_ratio": float(np.abs(mod["psi"]).max() / np.abs(dem["psi"]).max()),
        "rolls_dem": rolls(dem["psi"]), "rolls_model": rolls(mod["psi"]),
        "jz_walls_dem": wall(dem["jz_mean"]), "jz_walls_model": wall(mod["jz_mean"]),
    }


def side_by_side(name, values, png):
    """DEM and fitted model, the same drawing: density as colour, mean-flux streamlines normalised by each maximum."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from jgran.plots.plot import save_png

    grid, dem, mod = predict(name, values)
    fig, axes = plt.subplots(1, 2, figsize=(10, 4.4))
    x, z = grid.x_centres(), grid.z_centres()
    xf, zf = grid.x_faces(), grid.z_faces()
    for ax, f, title in ((axes[0], dem, f"DEM {name}"), (axes[1], mod, "model B, fitted " + ", ".join(f"{k} {v:.3g}" for k, v in values.items()))):
        im = ax.pcolormesh(xf, zf, f["rho_mean"].T, cmap="Greys", vmin=0, vmax=0.55, shading="flat")
        jx, jz = f["jx_mean"].T, f["jz_mean"].T
        sp = np.hypot(jx, jz)
        m = float(sp.max()) or 1.0
        ax.streamplot(x, z, jx / m, jz / m, color=sp / m, cmap="viridis", density=1.0, linewidth=0.9)
        ax.set_aspect("equal")
        ax.set_xlim(xf[0], xf[-1])
        ax.set_ylim(zf[0], zf[-1])
        ax.set_title(f"{title}\nmax|ψ| {np.abs(f['psi']).max():.3g}, wall jz {f['jz_mean'][0].mean():+.2g} / {f['jz_mean'][-1].mean():+.2g}", fontsize=8)
    fig.colorbar(im, ax=axes, fraction=0.03, label="ρ")
    save_png(fig, png, dpi=90)


def main():
    os.makedirs(OUT, exist_ok=True)
    t0 = time.perf_counter()
    res = jgran.fit([path(n) for n in TRAIN], NAMES, observables=OBS, weights={k: 1.0 for k in OBS},
                    adam_steps=30, lm_steps=15, callback=lambda ph, i, loss, v: print(ph, i, f"{loss:.5g}", v, flush=True))
    fit_s = time.perf_counter() - t0
    values = {k: float(res.values[k]) for k in NAMES}
    start = {k: float(res.initial[k]) for k in NAMES}
    out = {"observables": OBS, "train": TRAIN, "params": values, "start": start, "uncertainties": {k: float(res.uncertainties[k]) for k in NAMES},
           "loss": res.loss, "message": res.message, "fit_seconds": fit_s, "runs": {}}
    for name in TRAIN + TEST:
        if not os.path.exists(path(name)):
            continue
        role = "train" if name in TRAIN else "held out"
        out["runs"][name] = {"role": role}
        for key, vals in (("fitted", values), ("paper_defaults", start)):
            for scheme in (None, "robust"):
                try:
                    grid, dem, mod = predict(name, vals, scheme)
                    out["runs"][name][key] = {**compare(grid, dem, mod), "scheme": scheme or "centred"}
                    break
                except Exception as e:  # noqa: BLE001 - a model run that blows up is a result too
                    out["runs"][name][key] = {"error": str(e).split(":")[0] + ": " + str(e).split(":")[1][:80]}
        r = out["runs"][name]["fitted"]
        if "error" in r:
            print(f"{name:26s} {role:8s} {r['error']}", flush=True)
            continue
        print(f"{name:26s} {out['runs'][name]['role']:8s} [{r['scheme']}] profile err {r['profile_rms_error']:.3f}/{r['profile_rms_dem']:.3f} "
              f"flux corr {r['flux_correlation']:+.2f} amp {r['amp_model']:.3g}/{r['amp_dem']:.3g} rolls {r['rolls_model']} vs {r['rolls_dem']}",
              flush=True)
    side_by_side("w40_g2.25", values, os.path.join(OUT, f"side_by_side_{'_'.join(OBS)}.png"))
    with open(os.path.join(OUT, f"calibration_{'_'.join(OBS)}.json"), "w") as f:
        json.dump(jgran.json_safe(out), f, indent=1)


if __name__ == "__main__":
    main()
