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
TEST = ["w40_g2", "w40_g2.5", "w40_g4", "w40_g1.5", "w40_g2.25_frictionless", "w40_g2.25_frictionless_all", "w20_g2.25", "w80_g2.25"]
NAMES = ("beta", "rho_c", "te")
OBS = tuple(sys.argv[1].split(",")) if len(sys.argv) > 1 else ("profile", "flux")


def path(name):
    return os.path.join(DATA, f"{name}_cell4.nc")


def predict(name, values):
    """The model's period-mean fields for one observation file with the fitted numbers."""
    ds = jgran.open_run(path(name))
    try:
        c = condition_from_dataset(ds, name, observables=("profile",))
        data = {k: np.asarray(ds[k].values) for k in ("rho_mean", "jx_mean", "jz_mean", "psi")}
        attrs = dict(ds.attrs)
    finally:
        ds.close()
    p = c.params
    for k, v in values.items():
        p = with_number(p, k, v)
    run = jgran.simulate(c.state0, p, c.grid, periods=int(attrs["periods"]), method=str(attrs["method"]),
                         average_periods=int(attrs["average_periods"]))
    mean = jgran.mean_fields(run, int(attrs["average_periods"]))
    from jgran.analysis.diagnostics import centred_fluxes

    jx, jz = (np.asarray(a) for a in centred_fluxes(mean, c.grid))
    psi = np.asarray(jgran.streamfunction(mean.jx, c.grid))
    return c.grid, data, {"rho_mean": np.asarray(mean.rho), "jx_mean": jx, "jz_mean": jz, "psi": psi}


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


def main():
    os.makedirs(OUT, exist_ok=True)
    t0 = time.perf_counter()
    res = jgran.fit([path(n) for n in TRAIN], NAMES, observables=OBS, weights={k: 1.0 for k in OBS},
                    adam_steps=30, lm_steps=6, callback=lambda ph, i, loss, v: print(ph, i, f"{loss:.5g}", v, flush=True))
    fit_s = time.perf_counter() - t0
    values = {k: float(res.values[k]) for k in NAMES}
    start = {k: float(res.initial[k]) for k in NAMES}
    out = {"observables": OBS, "train": TRAIN, "params": values, "start": start, "uncertainties": {k: float(res.uncertainties[k]) for k in NAMES},
           "loss": res.loss, "message": res.message, "fit_seconds": fit_s, "runs": {}}
    for name in TRAIN + TEST:
        if not os.path.exists(path(name)):
            continue
        grid, dem, mod = predict(name, values)
        _, _, mod0 = predict(name, start)
        out["runs"][name] = {"role": "train" if name in TRAIN else "held out", "fitted": compare(grid, dem, mod),
                             "paper_defaults": compare(grid, dem, mod0)}
        r = out["runs"][name]["fitted"]
        print(f"{name:26s} {out['runs'][name]['role']:8s} profile err {r['profile_rms_error']:.3f}/{r['profile_rms_dem']:.3f} "
              f"flux corr {r['flux_correlation']:+.2f} amp {r['amp_model']:.3g}/{r['amp_dem']:.3g} rolls {r['rolls_model']} vs {r['rolls_dem']}",
              flush=True)
    with open(os.path.join(OUT, f"calibration_{'_'.join(OBS)}.json"), "w") as f:
        json.dump(jgran.json_safe(out), f, indent=1)


if __name__ == "__main__":
    main()
