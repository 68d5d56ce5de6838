"""The studies of docs/regimes.md: regime maps, the lid at fixed mass, grid convergence.

    python docs/scripts/regimes.py maps      # the three maps drawn by `jgran sweep` (commands printed)
    python docs/scripts/regimes.py replot    # redraw the kept maps with the current roll definition
    python docs/scripts/regimes.py alpha_omega  # the (alpha, omega) map of the long-tail law (library: neither is Gamma)
    python docs/scripts/regimes.py aspect    # the (Gamma, aspect ratio) map (one sweep per width)
    python docs/scripts/regimes.py lid       # the lid study
    python docs/scripts/regimes.py grids     # grid convergence, default case and a long-tail case
    python docs/scripts/regimes.py grids_fine  # the long-tail case on 64^2 ... 256^2
    python docs/scripts/regimes.py grids_robust  # the default case with the robust scheme, 32^2 ... 256^2
    python docs/scripts/regimes.py periodicity  # are the wide boxes' mean flows periodic?
    python docs/scripts/regimes.py slip      # negative side-wall slip: stable above the bound, not below

Outputs go to docs/figures/regimes/ (PNG, netCDF-free JSON summaries with wall times).
"""
import json
import os
import subprocess
import sys
import time

import numpy as np

OUT = os.path.join(os.path.dirname(__file__), "..", "figures", "regimes")
os.makedirs(OUT, exist_ok=True)
TMP = os.environ.get("JGRAN_STUDY_TMP", "/tmp/jgran_regimes")
os.makedirs(TMP, exist_ok=True)

MAPS = {
    # name: flags of `jgran sweep` (32 x 32 cells, 200 periods, the paper's other defaults)
    "gamma_omega": "--gamma 0.5:8:16 --vary omega=0.5,0.63,0.79,1,1.26,1.59,2 --scheme robust",
    "gamma_slip": "--gamma 0.3:6:20 --vary side_slip=0.01,0.03,0.1,0.3,1,3,10,30,100,300 --x-boundary slip=0",
}
ALPHAS = "0.1,0.2,0.5,1,2,5.1"
OMEGAS = "1,1.6,2.5,4,6.3,10,15"


def dump(name, obj):
    with open(os.path.join(OUT, f"{name}.json"), "w") as f:
        json.dump(obj, f, indent=1, default=float)


def sweep_cli(name, flags):
    nc = os.path.join(TMP, f"{name}.nc")
    cmd = [sys.executable, "-m", "jgran", "sweep", *flags.split(), "--periods", "200", "--no-floor", "--no-progress",
           "--out", nc, "--plot", os.path.join(OUT, f"{name}.png"), "--json", os.path.join(TMP, f"{name}.json")]
    print("$ jgran sweep", flags, flush=True)
    start = time.perf_counter()
    proc = subprocess.run(cmd, capture_output=True, text=True)
    wall = time.perf_counter() - start
    print(proc.stdout[-3000:], proc.stderr[-3000:], flush=True)
    with open(os.path.join(TMP, f"{name}.json")) as f:
        js = json.load(f)
    members = (js.get("regime_summary") or {}).get("members")
    dump(name, {"command": "jgran sweep " + flags + " --periods 200 --no-floor", "wall_s": wall, "members": members,
                "regime_summary": js.get("regime_summary"), "returncode": proc.returncode})


def maps():
    for name, flags in MAPS.items():
        sweep_cli(name, flags)


def alpha_omega():
    """(alpha, omega): two law/forcing numbers, neither Gamma: the library sweep (the CLI's second axis is Gamma)."""
    import jgran
    from jgran import Grid, LongTailLaw, Params
    from jgran import plot_regime_map
    from jgran import sweep, sweep_dataset

    jgran.use_cpu_cores()
    alphas = [float(a) for a in ALPHAS.split(",")]
    omega = [float(w) for w in OMEGAS.split(",")]
    grid = Grid(32, 32, scheme="upwind")
    start = time.perf_counter()
    res = sweep(grid, Params(gamma=2.0, law=LongTailLaw(alpha=0.5, beta=0.5)), {"alpha": alphas, "omega": omega},
                periods=200, progress=False)
    wall = time.perf_counter() - start
    ds = sweep_dataset(res)
    from jgran import write_dataset

    write_dataset(ds, os.path.join(TMP, "alpha_omega.nc"))
    summary = plot_regime_map(ds, os.path.join(OUT, "alpha_omega.png"))
    dump("alpha_omega", {"call": "sweep(Grid(32, 32, scheme='upwind'), Params(gamma=2, law=LongTailLaw(beta=0.5)), "
                         f"{{'alpha': [{ALPHAS}], 'omega': [{OMEGAS}]}}, periods=200)",
                         "wall_s": wall, "members": res.size, "regime_summary": summary, "failures": res.failures()})
    print("alpha_omega", wall, "s", res.failures(), flush=True)


def aspect():
    import jgran
    from jgran import plot_regime_map
    from jgran.apps.studies import aspect_map

    jgran.use_cpu_cores()
    widths = [8, 16, 24, 32, 48, 64, 96, 128]
    gamma = np.linspace(0.5, 6, 12)
    start = time.perf_counter()
    ds = aspect_map(widths, gamma, log=print)
    ds.to_netcdf(os.path.join(TMP, "aspect_gamma.nc"))
    wall = time.perf_counter() - start
    summary = plot_regime_map(ds, os.path.join(OUT, "aspect_gamma.png"))
    dump("aspect_gamma", {"call": f"aspect_map({widths}, np.linspace(0.5, 6, 12))", "wall_s": wall,
                          "members": int(ds.amplitude.size), "regime_summary": summary,
                          "amplitude": ds.amplitude.values.tolist(), "n_rolls": ds.n_rolls.values.tolist(),
                          "gamma": gamma.tolist(), "aspect_ratio": ds.aspect_ratio.values.tolist()})


def lid():
    import jgran
    from jgran.apps.studies import lid_study

    jgran.use_cpu_cores()
    start = time.perf_counter()
    rows = lid_study([24, 28, 32, 40, 48, 64, 96, 128], log=print)
    dump("lid", {"call": "lid_study([24, 28, 32, 40, 48, 64, 96, 128])  # mass 0.35*32*32, nx = 32",
                 "wall_s": time.perf_counter() - start, "rows": rows})


def grids():
    from jgran import LongTailLaw, Params
    from jgran.apps.studies import grid_study

    out = {}
    for name, params in (("default", Params()), ("longtail", Params(gamma=2.0, law=LongTailLaw(alpha=0.5, beta=0.5)))):
        cells = (32, 64, 128) if len(sys.argv) < 3 else tuple(int(c) for c in sys.argv[2].split(","))
        st = grid_study(params, cells=cells, log=print)
        out[name] = st.to_dict()
        out[name]["markdown"] = st.to_markdown()
        print(st.to_markdown(), flush=True)
        dump("grids", out)


def grids_fine():
    """The long-tail case on 64^2, 128^2, 256^2 (its 32^2 flow is another one: grids() shows it)."""
    from jgran import LongTailLaw, Params
    from jgran.apps.studies import grid_study

    st = grid_study(Params(gamma=2.0, law=LongTailLaw(alpha=0.5, beta=0.5)), cells=(64, 128, 256), log=print)
    out = st.to_dict()
    out["markdown"] = st.to_markdown()
    print(st.to_markdown(), flush=True)
    dump("grids_longtail_fine", out)


def grids_robust():
    """The default case with the robust (upwind) scheme on 32^2 ... 256^2: its default ssprk3 up to
    128^2, imex-ssp3 (the SSP IMEX method, the one the robust scheme takes) on 256^2, where ssprk3
    would need 1426 steps per period."""
    from jgran import Params
    from jgran.apps.studies import grid_study

    done = []

    def keep(row):  # the finished grids on disk at once: the 256^2 run takes half an hour
        done.append(row)
        dump("grids_robust_partial", {"rows": done})

    st = grid_study(Params(), cells=(32, 64, 128, 256), method=(None, None, None, "imex-ssp3"), scheme="upwind",
                    log=print, on_row=keep)
    out = st.to_dict()
    out["markdown"] = st.to_markdown()
    print(st.to_markdown(), flush=True)
    dump("grids_robust", out)


def replot():
    """Redraw the maps kept as netCDF in TMP with the current roll definition (no re-run): the roll
    counts are recomputed from each member's psi (`jgran.analysis.diagnostics.find_rolls`)."""
    import xarray as xr

    from jgran.analysis.diagnostics import MAIN_FRACTION, count_rolls
    from jgran.files.io import grid_from_attrs, write_dataset
    from jgran import plot_regime_map

    for name in ("gamma_omega", "gamma_slip", "alpha_omega"):
        path = os.path.join(TMP, f"{name}.nc")
        with xr.open_dataset(path) as f:
            ds = f.load()
        grid = grid_from_attrs(ds.attrs)
        psi = ds["psi"].values
        flat = psi.reshape((-1,) + psi.shape[-2:])
        ok = ds["status"].values.ravel() == 0
        for var, frac in (("n_rolls", 0.05), ("n_main_rolls", MAIN_FRACTION)):
            n = np.array([count_rolls(p, grid, frac) if good else -1 for p, good in zip(flat, ok)])
            ds[var] = (ds["amplitude"].dims, n.reshape(ds["amplitude"].shape))
        write_dataset(ds, path)
        summary = plot_regime_map(ds, os.path.join(OUT, f"{name}.png"))
        with open(os.path.join(OUT, f"{name}.json")) as f:
            js = json.load(f)
        js["regime_summary"] = summary
        js["redrawn"] = "roll counts recomputed from psi: local extrema of psi (find_rolls); digits: main rolls (>= 50 %)"
        dump(name, js)
        print("redrew", name, flush=True)


def periodicity():
    """Is the mean flow of the wide boxes periodic? Single runs of 400 periods, Nx x 32 cells:
    the spread of the one-period amplitudes over the last 50 periods, and the lid residual."""
    import jgran
    from jgran import Grid, Params, initial_state
    from jgran.analysis.diagnostics import period_amplitudes, summary
    from jgran import simulate

    jgran.use_cpu_cores()
    rows = []
    for nx in (32, 64, 96, 128):
        for gamma in (3.0, 6.0):
            g = Grid(nx, 32)
            run = simulate(initial_state(g, 0.35, 1e-3, 0), Params(gamma=gamma), g, periods=400, progress=False)
            _, amps = period_amplitudes(run)
            info = summary(run)
            rows.append({"aspect_ratio": nx / 32, "gamma": gamma, "amplitude": info["amplitude"],
                         "lid_residual": info["lid_residual"], "spread_last_50": float(np.std(amps[-50:]) / np.mean(amps[-50:])),
                         "one_period_amplitude_range_last_50": [float(amps[-50:].min()), float(amps[-50:].max())]})
            print(rows[-1], flush=True)
    dump("periodicity", {"rows": rows, "periods": 400})


def slip():
    """Negative side-wall slip lengths around the bound |b| = max(sqrt(mu tau) coth(Lx / 2 sqrt(mu tau)),
    sqrt(mu tau + dx^2/4)) (= 1.118 here), run past the check (jgran.integrate.solve.solve directly) to see which grow."""
    from jgran import Grid, Params, initial_state
    from jgran import SolverConfig, solve

    grid = Grid(32, 32, x_boundary="slip")
    rows = []
    for b in (-3.0, -1.5, -1.2, -1.13, -1.1, -1.0, -0.7, -0.4):
        cfg = SolverConfig(method="rk3", periods=60, steps_per_period=40, save_periods=tuple(range(0, 61, 10)))
        sol = solve(initial_state(grid, 0.35, 1e-3, 0), Params(side_slip=b), grid, cfg)
        vz = np.asarray(sol.state.vz)
        finite = bool(np.all(np.isfinite(vz)))
        rows.append({"side_slip": b, "finite": finite, "max_vz_per_10_periods": [float(np.nanmax(np.abs(v))) for v in vz]})
        print(rows[-1], flush=True)
    dump("negative_slip", {"rows": rows, "bound": float(np.sqrt(1.25)), "grid": "32x32, dx = 1, Gamma = 2.25, rk3, 40 steps/period"})


if __name__ == "__main__":
    {"maps": maps, "replot": replot, "periodicity": periodicity, "alpha_omega": alpha_omega, "aspect": aspect, "grids_fine": grids_fine, "grids_robust": grids_robust, "lid": lid, "grids": grids, "slip": slip}[sys.argv[1]]()
