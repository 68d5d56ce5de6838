"""The brute-force regime map of the (tau, Gamma) plane at mu = 0.5 (smoothed cutoff s = 0.01, 32 x 32,
27 steps per period, 200 periods from rest) with the continuation's Neimark-Sacker curve Gamma_c(tau)
drawn over it (docs/continuation.md, "Gamma_c(tau) over the brute-force map").

    jgran sweep --mu 0.5 --smoothing 0.01 --dt 0.23271056693257727 --gamma 3.0:6.0:13 \\
        --vary tau=0.9:1.15:11 --periods 200 --segments 50 --no-progress --no-plot --out ns_map.nc
    python docs/scripts/ns_map.py ns_map.nc [--curve benchmarks/results/continuation.json]

Each member's `amplitude_history` holds max|psi| of the mean flow over the last 4 periods of each of its
50 segments (4 periods each, so consecutive windows). The NS instability makes the state
quasi-periodic (a second frequency, arg mu = 0.87 rad per period at tau = 1), which shows as a
period-to-period oscillation of these window amplitudes. Over the last two 40-period windows
(segments 31-40 and 41-50) the script measures their relative spread (standard deviation over the
mean) s1, s2 and the growth factor per period r = (s2 / s1)^(1/40), and classes a member:

- periodic: s2 < 1e-6 (the oscillation has died out);
- decaying: r < 1 and s2 >= 1e-6 (still approaching a periodic state; near the curve |mu| -> 1 and 200
  periods are not enough for it to settle);
- not periodic: r >= 1 (the oscillation grows or has saturated: the quasi-periodic state of the NS
  instability);
- failed: the member failed (rho <= 0 or not finite).

Writes docs/figures/continuation_ns_map.png and docs/figures/continuation_ns_map.json.
"""

import argparse
import json
import pathlib

import numpy as np

ROOT = pathlib.Path(__file__).resolve().parents[2]
WINDOW = 10  # segments per window (40 periods)
TOL = 1e-6


def classify(hist):
    """(class, s1, s2, r) of one member's window amplitudes (segments, one value each)."""
    h = np.asarray(hist, dtype=float)
    if not np.all(np.isfinite(h)):
        return "failed", np.nan, np.nan, np.nan
    a, b = h[-2 * WINDOW:-WINDOW], h[-WINDOW:]
    s1, s2 = float(np.std(a) / np.mean(a)), float(np.std(b) / np.mean(b))
    r = float((s2 / s1) ** (1.0 / (4 * WINDOW))) if s1 > 0 else np.nan
    if s2 < TOL:
        return "periodic", s1, s2, r
    return ("decaying" if r < 1 else "not periodic"), s1, s2, r


def extend(path, periods, out):
    """Every finished member of the sweep file `path` run on from its final state for `periods` more
    periods (same model and 27 steps), as one zipped sweep; written to `out` (netCDF)."""
    import time

    import xarray as xr

    from jgran import CutoffLaw, Grid, Params, State
    from jgran.apps.sweep import sweep, sweep_dataset
    from jgran.files.io import write_dataset

    ds = xr.open_dataset(path)
    st = ds["status"].stack(m=("gamma", "tau"))
    ok = np.flatnonzero(st.values == 0)
    pick = lambda v: ds[v].stack(m=("gamma", "tau")).transpose("m", ...).values[ok]  # noqa: E731
    state0 = State(rho=pick("rho_final"), vx=pick("vx_final"), vz=pick("vz_final"))
    g, t = st["gamma"].values[ok], st["tau"].values[ok]
    grid = Grid(int(ds.attrs["nx"]), int(ds.attrs["nz"]), dx=float(ds.attrs["dx"]))
    params = Params(mu=float(ds.attrs["mu"]), law=CutoffLaw(smoothing=float(ds.attrs["law_smoothing"])))
    spp = int(np.unique(ds["steps_per_period"].values)[0])
    t0 = time.perf_counter()
    res = sweep(grid, params, {"gamma": g, "tau": t}, product=False, state0=state0, periods=periods,
                segments=periods // 4, steps_per_period=spp, progress=False)
    print(f"extended {res.size} members by {periods} periods at {spp} steps/period in {time.perf_counter() - t0:.0f} s")
    write_dataset(sweep_dataset(res, attrs={"extends": pathlib.Path(path).name}), out)


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("sweep")
    ap.add_argument("--extend", type=int, default=0, metavar="PERIODS",
                    help="first run every finished member on by PERIODS from its final state (written to --extended)")
    ap.add_argument("--extended", default=None, help="the extended sweep file (default: SWEEP with _ext.nc)")
    ap.add_argument("--curve", default=str(ROOT / "benchmarks" / "results" / "continuation.json"),
                    help="the curve: `python -m benchmarks continuation --part ns-tau`'s results file (its ns-tau record)")
    ap.add_argument("--figure", default=str(ROOT / "docs" / "figures" / "continuation_ns_map.png"))
    ap.add_argument("--json", default=str(ROOT / "docs" / "figures" / "continuation_ns_map.json"))
    a = ap.parse_args()

    import matplotlib
    import xarray as xr

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    ds = xr.open_dataset(a.sweep)
    hist = ds["amplitude_history"]
    taus, gammas = np.asarray(ds["tau"].values), np.asarray(ds["gamma"].values)
    status = ds["status"]
    rows = []
    for i, t in enumerate(taus):
        for j, g in enumerate(gammas):
            sel = dict(tau=i, gamma=j)
            cls, s1, s2, r = classify(hist.isel(**sel).values)
            if int(status.isel(**sel)) != 0:
                cls = "failed"
            rows.append({"tau": float(t), "gamma": float(g), "class": cls, "spread_31_40": s1, "spread_41_50": s2,
                         "growth_per_period": r, "amplitude": float(ds["amplitude"].isel(**sel)),
                         "steps_per_period": int(ds["steps_per_period"].isel(**sel))})
    record = next(r for r in json.loads(pathlib.Path(a.curve).read_text())["records"] if r["part"] == "ns-tau")
    curve = record["numbers"]["curve"]["points"]
    cq, cp = np.array([p["q"] for p in curve]), np.array([p["p"] for p in curve])
    order = np.argsort(cq)
    cq, cp = cq[order], cp[order]

    # where the map and the curve agree: each member against the side of the curve it lies on
    for r_ in rows:
        inside = cq[0] <= r_["tau"] <= cq[-1]
        r_["curve_side"] = (None if not inside else
                            ("unstable" if r_["gamma"] > np.interp(r_["tau"], cq, cp) else "stable"))
    from jgran import json_safe

    pathlib.Path(a.json).write_text(json.dumps(json_safe({"sweep": pathlib.Path(a.sweep).name, "window_segments": WINDOW,
                                                          "tol": TOL, "curve": {"tau": cq.tolist(), "gamma_c": cp.tolist()},
                                                          "members": rows}), indent=1, allow_nan=False))

    style = {"periodic": ("o", "C0", "periodic"), "decaying": ("o", "none", "decaying, not yet periodic"),
             "not periodic": ("s", "C3", "not periodic (oscillation not decaying)"), "failed": ("x", "k", "failed")}
    fig, ax = plt.subplots(figsize=(7.0, 4.8))
    for cls, (m, c, label) in style.items():
        sel = [r_ for r_ in rows if r_["class"] == cls]
        if not sel:
            continue
        x, y = [r_["tau"] for r_ in sel], [r_["gamma"] for r_ in sel]
        if c == "none":
            ax.scatter(x, y, marker=m, facecolors="none", edgecolors="C0", s=40, label=label)
        else:
            ax.scatter(x, y, marker=m, color=c, s=40, label=label)
    ax.plot(cq, cp, "-", color="k", lw=2, label=r"$\Gamma_c(\tau)$, continuation (Neimark–Sacker)")
    ax.set_xlabel(r"$\tau$")
    ax.set_ylabel(r"$\Gamma$")
    ax.set_ylim(gammas.min() - 0.2, gammas.max() + 0.2)
    ax.set_xlim(taus.min() - 0.01, taus.max() + 0.01)
    ax.set_title("μ = 0.5, smoothed cutoff s = 0.01, 32², 27 steps/period, 200 periods from rest", fontsize=9)
    ax.legend(fontsize=7, loc="lower right", framealpha=0.9)
    ax.grid(alpha=0.3)
    fig.tight_layout()
    fig.savefig(a.figure, dpi=130)
    print("wrote", a.figure, a.json)
    counts = {}
    for r_ in rows:
        key = (r_["curve_side"], r_["class"])
        counts[key] = counts.get(key, 0) + 1
    for k, v in sorted(counts.items(), key=str):
        print(k, v)


if __name__ == "__main__":
    main()
