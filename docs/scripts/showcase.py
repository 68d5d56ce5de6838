"""Issue 22's showcase: a grid-converged bifurcation diagram of the default case.

64 values of Γ on 0.25..3.5, 200 periods from rest, the box 32 x 32 on 32², 64² and 128² cells
(dx = 1, 1/2, 1/4): rk3 on the two coarse grids (their default), imex-ssp3 on 128² (the explicit
step there is viscous-limited: 359 steps per period against 53). Per Γ, the three amplitudes give
the observed order p = log2((A32 - A64) / (A64 - A128)) and the Richardson value
A128 + (A128 - A64) / (2^p - 1) (`jgran.apps.studies.richardson`), where the differences shrink
monotonically.

    python docs/scripts/showcase.py run      # the three sweeps (`jgran sweep`, one after the other)
    python docs/scripts/showcase.py figure   # docs/figures/showcase/bifurcation_grids.png and .json

The netCDF files go to $JGRAN_SHOWCASE_TMP (default /tmp/showcase); each sweep's JSON and diagram
to docs/figures/showcase/.
"""
import json
import os
import subprocess
import sys
import time

import numpy as np

HERE = os.path.dirname(os.path.abspath(__file__))
OUT = os.path.join(HERE, "..", "figures", "showcase")
TMP = os.environ.get("JGRAN_SHOWCASE_TMP", "/tmp/showcase")
GAMMA = "0.25:3.5:64"
GRIDS = {  # cells: (dx, method)
    32: (1.0, None),
    64: (0.5, None),
    128: (0.25, "imex-ssp3"),
}


def paths(n):
    return os.path.join(TMP, f"s{n}.nc"), os.path.join(OUT, f"sweep{n}.json"), os.path.join(OUT, f"sweep{n}.png")


def run():
    os.makedirs(TMP, exist_ok=True)
    os.makedirs(OUT, exist_ok=True)
    for n, (dx, method) in GRIDS.items():
        nc, js, png = paths(n)
        if os.path.exists(nc) and os.path.exists(js):
            print(f"{n}²: {nc} exists, kept", flush=True)
            continue
        cmd = [sys.executable, "-m", "jgran", "sweep", "--nx", str(n), "--nz", str(n), "--dx", str(dx),
               "--gamma", GAMMA, "--periods", "200", "--no-progress", "--out", nc, "--json", js, "--plot", png]
        if method:
            cmd += ["--method", method]
        print("$", " ".join(cmd[2:]), flush=True)
        start = time.perf_counter()
        subprocess.run(cmd, check=True)
        print(f"{n}²: {time.perf_counter() - start:.1f} s wall", flush=True)


def load(n):
    import xarray as xr

    nc, js, _ = paths(n)
    with xr.open_dataset(nc) as ds:
        gamma = ds["gamma"].values
        amp = ds["amplitude"].values
        ok = ds["status"].values == 0
        hist = ds["amplitude_history"].values  # (gamma, segment): amplitude at each segment's end
    with open(js) as f:
        meta = json.load(f)
    # relative change of the amplitude over the last segment: how far from converged the sweep is
    drift = np.abs(hist[:, -1] - hist[:, -2]) / np.abs(hist[:, -1])
    keep = gamma > 0  # the Γ = 0 floor member
    return {"gamma": gamma[keep], "amplitude": np.where(ok, amp, np.nan)[keep], "drift": drift[keep],
            "wall_s": meta["wall_time_s"], "method": meta["method"], "steps_per_period": meta["steps_per_period"]}


def figure():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from jgran.apps.studies import richardson

    runs = {n: load(n) for n in GRIDS}
    gamma = runs[32]["gamma"]
    for n in GRIDS:
        assert np.allclose(runs[n]["gamma"], gamma), "the three sweeps must share their Γ values"
    amps = np.stack([runs[n]["amplitude"] for n in GRIDS])  # (3, members)
    order = np.full(gamma.size, np.nan)
    limit = np.full(gamma.size, np.nan)
    for k in range(gamma.size):
        if np.all(np.isfinite(amps[:, k])):
            p, a = richardson(amps[:, k])
            if p is not None:
                order[k], limit[k] = p, a
    asym = np.isfinite(order)
    err32 = (amps[0] - limit) / limit
    err128 = (amps[2] - limit) / limit

    fig, (ax, bx) = plt.subplots(2, 1, figsize=(7.5, 7.2), sharex=True, gridspec_kw={"height_ratios": [2.2, 1]})
    styles = {32: ("C0", "o"), 64: ("C1", "s"), 128: ("C2", "^")}
    for n in GRIDS:
        c, m = styles[n]
        steps = np.atleast_1d(runs[n]["steps_per_period"])
        steps = f"{steps.min()}" if steps.min() == steps.max() else f"{steps.min()}–{steps.max()}"
        label = f"{n}² ({runs[n]['method']}, {steps} steps/period)"
        ax.plot(gamma, runs[n]["amplitude"], m + "-", color=c, ms=3, lw=1, label=label)
    ax.plot(gamma[asym], limit[asym], "k--", lw=1.2, label="Richardson extrapolation (32², 64², 128²)")
    ax.set_ylabel("max |ψ| of the mean flow")
    ax.set_yscale("log")
    ax.grid(alpha=0.3, which="both")
    ax.legend(loc="lower right", fontsize=8)
    ax.set_title("Default case (box 32 × 32, 200 periods from rest), 64 Γ on three grids", fontsize=10)
    bx.plot(gamma[asym], order[asym], "k.", ms=4, label="observed order p")
    bx.axhline(2.0, color="0.5", lw=0.8, ls=":")
    bx.set_ylabel("observed order p")
    bx.set_ylim(0, 4)
    bx.grid(alpha=0.3)
    cx = bx.twinx()
    cx.plot(gamma, 100 * err32, "C0-", lw=1, label="32² error vs Richardson (%)")
    cx.plot(gamma, 100 * err128, "C2-", lw=1, label="128² error vs Richardson (%)")
    cx.set_ylabel("error (%)")
    h1, l1 = bx.get_legend_handles_labels()
    h2, l2 = cx.get_legend_handles_labels()
    bx.legend(h1 + h2, l1 + l2, fontsize=7, loc="upper right")
    bx.set_xlabel("Γ")
    fig.tight_layout()
    png = os.path.join(OUT, "bifurcation_grids.png")
    fig.savefig(png, dpi=130)
    print("wrote", png)

    def stats(a):
        a = a[np.isfinite(a)]
        return {"n": int(a.size), "median": float(np.median(a)), "min": float(a.min()), "max": float(a.max())} if a.size else None

    out = {
        "gamma": gamma.tolist(),
        "grids": {str(n): {"amplitude": runs[n]["amplitude"].tolist(), "drift_last_segment": runs[n]["drift"].tolist(),
                           "wall_s": runs[n]["wall_s"], "method": runs[n]["method"],
                           "steps_per_period": runs[n]["steps_per_period"]} for n in GRIDS},
        "order": [None if not np.isfinite(v) else float(v) for v in order],
        "richardson": [None if not np.isfinite(v) else float(v) for v in limit],
        "summary": {"members_in_asymptotic_range": int(asym.sum()), "order": stats(order),
                    "error_32_percent": stats(100 * err32), "error_64_percent": stats(100 * (amps[1] - limit) / limit),
                    "error_128_percent": stats(100 * err128),
                    "drift_128": stats(runs[128]["drift"])},
    }
    with open(os.path.join(OUT, "bifurcation_grids.json"), "w") as f:
        json.dump(out, f, indent=1)
    print(json.dumps(out["summary"], indent=1))


if __name__ == "__main__":
    {"run": run, "figure": figure}[sys.argv[1]]()
