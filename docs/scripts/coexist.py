"""Coexisting states of model B (docs/continuation.md, "Coexisting states").

    python docs/scripts/coexist.py explore --nx 16 --nz 16 --dx 2 --gammas 6.5,7,7.5,8,8.5,9,9.5,10 \\
        --starts seed0,m1,m2,m3,m4 --periods 400 --segments 20 --tag up16 --mu 1 --scheme upwind
    python docs/scripts/coexist.py confirm explore_16x16_dx2_up16 --members 10:m2,10:seed0,9.5:m2,9.5:m1,9.5:seed0,9.5:m3
    python docs/scripts/coexist.py newton explore_16x16_dx2_up16 --members 10:seed0,9.5:m1 --orbit 1,2
    python docs/scripts/coexist.py figure explore_16x16_dx2_up16 --gamma 10 --states m2,seed0 --out coexist16_g10
    # Gamma = 9: the one-roll final states of Gamma = 9.5 and 10 at lower Gamma (hysteresis)
    python docs/scripts/coexist.py explore --nx 16 --nz 16 --dx 2 --gammas 8.5,8.75,9,9.25 --mu 1 --scheme upwind \\
        --starts npz:explore_16x16_dx2_up16:31,npz:explore_16x16_dx2_up16:35,m2 --periods 400 --segments 20 \\
        --tag hyst16 --steps-per-period 37
    python docs/scripts/coexist.py confirm explore_16x16_dx2_hyst16 \\
        --members 9:npz:explore_16x16_dx2_up16:31,9:npz:explore_16x16_dx2_up16:35,9:m2
    python docs/scripts/coexist.py newton explore_16x16_dx2_hyst16 --members 9:npz:explore_16x16_dx2_up16:31 --orbit 1,2
    python docs/scripts/coexist.py figure explore_16x16_dx2_hyst16 --gamma 9 --states m2,npz:explore_16x16_dx2_up16:31 \\
        --labels "m2,the Γ = 9.5 one-roll state" --out coexist16

`explore`: one vectorised sweep in which every Gamma is run from several initial states (seeded
noise, and flows seeded with m = 1..4 rolls), so that two members at the same Gamma can end on
different states. Per member: max|psi| of the last 4 periods, the main-roll count, and the
relative spread of the segment amplitudes over the last 4 segments (a periodic state: ~0).
The sweep file and the final states go to /tmp/coexist_runs (MBs); the numbers to
docs/figures/coexist/NAME.json.

`confirm`: the chosen members run on from their own final states (same model, same steps per
period), each also from a copy whose density carries a zero-mass noise of relative size --eps.
The m = 2 and m = 4 starts are mirror-symmetric and the period map keeps that symmetry, so only
the perturbed copy can show whether a symmetric state is stable against asymmetric modes; the
asymmetry |y - Sy|/|y| of start and end says whether the perturbation grew.

`newton`: Newton on P^n(y) = y (n periods, no symmetry imposed) from a member's final state, at
its Gamma and steps per period; the residual of every iterate, and where it converges, the
multipliers of P^n.

`figure`: the mean-flow streamfunction of two members at one Gamma side by side, and their
segment amplitudes over the explore run and its `confirm` continuation.
"""

import argparse
import json
import pathlib
import time

import numpy as np

ROOT = pathlib.Path(__file__).resolve().parents[2]
OUT = ROOT / "docs" / "figures" / "coexist"
RUNS = pathlib.Path("/tmp/coexist_runs")  # the sweep files and final states (MBs: not kept in the repository)


def seeded_rolls(grid, m, amp, mean_density=0.35, n=1):
    """The uniform bed with a flow of m rolls across the box and n rolls up it: v = (d_z phi, -d_x phi),
    phi = amp sin(m pi x / Lx) sin(n pi z / Lz), sampled at the faces where vx and vz live."""
    from jgran import State

    lx, lz = grid.nx * float(grid.dx), grid.nz * float(grid.dz)
    xf, zc = grid.x_vx(), grid.z_centres()
    xc, zf = grid.x_centres(), grid.z_faces()[1:-1]
    k, q = m * np.pi / lx, n * np.pi / lz
    vx = amp * q * np.sin(k * xf)[:, None] * np.cos(q * zc)[None, :]
    vz = -amp * k * np.cos(k * xc)[:, None] * np.sin(q * zf)[None, :]
    rho = np.full((grid.nx, grid.nz), mean_density)
    return State(rho=rho, vx=vx, vz=vz)


def initial_states(grid, labels, mean_density=0.35):
    from jgran import initial_state

    out = []
    for lab in labels:
        if lab.startswith("npz:"):  # "npz:NAME:K": member K's final state of an earlier explore
            _, name, k = lab.split(":")
            f = np.load(RUNS / f"{name}_final.npz")
            out.append([f[v][int(k)] for v in ("rho", "vx", "vz")])
            continue
        if lab.startswith("seed"):
            st = initial_state(grid, mean_density, 1e-3, int(lab[4:]))
        else:  # "m2": m rolls across; "m1n3": m across, n up
            m, _, n = lab[1:].partition("n")
            st = seeded_rolls(grid, int(m), 0.5, mean_density, int(n or 1))
        out.append([np.asarray(a) for a in (st.rho, st.vx, st.vz)])
    return out


def explore(a):
    import jgran
    from jgran import Grid, Params, State
    from jgran.apps.sweep import sweep

    grid = Grid(a.nx, a.nz, dx=a.dx, scheme=a.scheme)
    labels = a.starts.split(",")
    gammas = [float(g) for g in a.gammas.split(",")]
    sts = initial_states(grid, labels)
    g_m, lab_m, rho, vx, vz = [], [], [], [], []
    for g in gammas:
        for lab, (r, u, w) in zip(labels, sts):
            g_m.append(g), lab_m.append(lab), rho.append(r), vx.append(u), vz.append(w)
    state0 = State(rho=np.stack(rho), vx=np.stack(vx), vz=np.stack(vz))
    t0 = time.perf_counter()
    # --steps-per-period: the discrete map of another explore run (the sweep's own choice follows its largest Gamma)
    res = sweep(grid, Params(mu=a.mu), {"gamma": np.array(g_m)}, state0=state0, periods=a.periods,
                segments=a.segments, steps_per_period=a.steps_per_period, progress=False)
    wall = time.perf_counter() - t0
    hist = np.asarray(res.history)
    rows = []
    for i in range(res.size):
        rows.append({"gamma": g_m[i], "start": lab_m[i], "amplitude": float(res.amplitude[i]),
                     "n_rolls": int(res.n_rolls[i]), "n_main_rolls": int(res.n_main_rolls[i]),
                     "spread_last4": _spread(hist[i]),
                     "status": int(res.status[i]), "history": hist[i].tolist()})
        r = rows[-1]
        print(f"G={r['gamma']:.3g} {r['start']:6s} A={r['amplitude']:.5f} rolls={r['n_rolls']} main={r['n_main_rolls']}"
              f" spread={r['spread_last4']:.2e} status={r['status']}", flush=True)
    name = f"explore_{a.nx}x{a.nz}_dx{a.dx:g}_{a.tag}"
    OUT.mkdir(parents=True, exist_ok=True)
    RUNS.mkdir(parents=True, exist_ok=True)
    # the sweep file, so that `jgran continue --from FILE.nc:#K` starts from member K's final state
    from jgran.apps.sweep import sweep_dataset
    from jgran.files.io import write_dataset

    write_dataset(sweep_dataset(res, attrs={"starts": ",".join(lab_m)}), RUNS / f"{name}.nc")
    (OUT / f"{name}.json").write_text(json.dumps(
        {"grid": [a.nx, a.nz, a.dx], "mu": a.mu, "scheme": a.scheme, "periods": a.periods, "segments": a.segments, "wall_s": wall,
         "steps_per_period": np.asarray(res.steps_per_period).tolist(), "history_periods": np.asarray(res.history_periods).tolist(),
         "members": rows}, indent=1))
    np.savez(RUNS / f"{name}_final.npz", rho=np.asarray(res.final_state.rho), vx=np.asarray(res.final_state.vx),
             vz=np.asarray(res.final_state.vz), gamma=np.array(g_m), start=np.array(lab_m), psi=np.asarray(res.psi))
    print(f"wall {wall:.1f} s, steps/period {np.unique(np.asarray(res.steps_per_period))}; jgran {jgran.__version__}")


def _explore_file(name):
    """The sweep file of an explore run, loaded, and its members' (gamma, start label)."""
    import xarray as xr

    path = RUNS / f"{name}.nc"
    if not path.is_file():
        raise SystemExit(f"{path}: no such file; run `coexist.py explore` first (it writes the sweep file there)")
    with xr.open_dataset(path, engine="netcdf4") as f:
        ds = f.load()
    return ds, list(zip(np.asarray(ds["gamma"].values, dtype=float), ds.attrs["starts"].split(",")))


def _pick(members, which):
    """Member indices of "G:LABEL,G:LABEL,..."."""
    out = []
    for item in which.split(","):
        g, lab = item.split(":", 1)  # a label may hold colons (npz:NAME:K)
        hits = [k for k, (gk, lk) in enumerate(members) if abs(gk - float(g)) < 1e-9 and lk == lab]
        if not hits:
            raise SystemExit(f"no member {item}; the file has {sorted(set(members))}")
        out.append(hits[0])
    return out


def _pretty(lab):
    """A start label for a title: "npz:NAME:K" is member K's final state of the explore run NAME."""
    if lab.startswith("npz:"):
        _, name, k = lab.split(":")
        return f"#{k} of {name.removeprefix('explore_')}"
    return lab


def _spread(history):
    """(max - min) / |mean| of the last 4 segment amplitudes: about 0 for a periodic state."""
    last = np.asarray(history)[-4:]
    return float((last.max() - last.min()) / max(abs(last.mean()), 1e-300))


def _asymmetry(pm, y):
    """|y - Sy| / |y|: 0 for a mirror-symmetric state."""
    y = np.asarray(y)
    return float(np.linalg.norm(y - np.asarray(pm.mirror_vector(y))) / np.linalg.norm(y))


def confirm(a):
    from jgran import State
    from jgran.analysis.floquet.period_map import PeriodMap
    from jgran.apps.sweep import sweep
    from jgran.files.io import member_model

    ds, members = _explore_file(a.name)
    ks = _pick(members, a.members)
    rng = np.random.default_rng(a.seed)
    rows, rho, vx, vz, g = [], [], [], [], []
    for k in ks:
        grid, params, st, method, spp, _ = member_model(ds, k, a.name)
        r0 = np.asarray(st.rho)
        for eps in (0.0, a.eps):
            # zero-mass density noise: the mass, and so the fill, stay those of the state
            n = rng.standard_normal(r0.shape)
            rho.append(r0 + eps * float(np.mean(r0)) * (n - n.mean()))
            vx.append(np.asarray(st.vx)), vz.append(np.asarray(st.vz)), g.append(members[k][0])
            rows.append({"gamma": members[k][0], "start": members[k][1], "member": k, "eps": eps,
                         "amplitude_before": float(ds["amplitude"].values[k]), "steps_per_period": spp})
    pm = PeriodMap(grid, spp, method)
    state0 = State(rho=np.stack(rho), vx=np.stack(vx), vz=np.stack(vz))
    t0 = time.perf_counter()
    res = sweep(grid, params, {"gamma": np.array(g)}, state0=state0, periods=a.periods, segments=a.segments,
                steps_per_period=spp, method=method, progress=False)
    wall = time.perf_counter() - t0
    hist = np.asarray(res.history)
    fin = res.final_state
    for i, r in enumerate(rows):
        y0 = pm.flatten(State(rho=state0.rho[i], vx=state0.vx[i], vz=state0.vz[i]))
        y1 = pm.flatten(State(rho=fin.rho[i], vx=fin.vx[i], vz=fin.vz[i]))
        r.update({"amplitude": float(res.amplitude[i]), "n_rolls": int(res.n_rolls[i]),
                  "n_main_rolls": int(res.n_main_rolls[i]), "status": int(res.status[i]),
                  "spread_last4": _spread(hist[i]),
                  # a periodic state comes back to itself after whole periods
                  "return_distance": float(np.linalg.norm(np.asarray(y1) - np.asarray(y0)) / np.linalg.norm(y0)),
                  "asymmetry_start": _asymmetry(pm, y0), "asymmetry_end": _asymmetry(pm, y1),
                  "history": hist[i].tolist()})
        print(f"G={r['gamma']:g} {r['start']:6s} eps={r['eps']:.0e} A: {r['amplitude_before']:.5f} -> {r['amplitude']:.5f}"
              f" main={r['n_main_rolls']} spread={r['spread_last4']:.2e} |y(T)-y(0)|/|y|={r['return_distance']:.2e}"
              f" asym {r['asymmetry_start']:.2e} -> {r['asymmetry_end']:.2e} status={r['status']}", flush=True)
    out = OUT / f"confirm_{a.name}.json"
    out.write_text(json.dumps({"from": a.name, "periods": a.periods, "segments": a.segments, "eps": a.eps, "seed": a.seed,
                               "wall_s": wall, "history_periods": np.asarray(res.history_periods).tolist(),
                               "members": rows}, indent=1))
    print(f"wall {wall:.1f} s; wrote {out}")


def newton(a):
    from jgran.analysis.continuation import CorrectorFailed, PeriodicProblem, Settings, correct
    from jgran.files.io import member_model

    ds, members = _explore_file(a.name)
    rows = []
    for k in _pick(members, a.members):
        grid, params, st, method, spp, _ = member_model(ds, k, a.name)
        g = members[k][0]
        for n in (int(v) for v in a.orbit.split(",")):
            problem = PeriodicProblem(grid, params, "gamma", steps_per_period=spp, method=method, symmetric=False,
                                      periods=n, k=a.k)
            y0 = np.asarray(problem.pm.flatten(st))
            problem.bind(y0)
            seen, residual = [], problem.residual

            def logged(x, p, residual=residual, seen=seen):  # every iterate's |P^n(y) - y| / |y|
                r = residual(x, p)
                seen.append(problem.relative(r, x))
                return r

            problem.residual = logged
            row = {"gamma": g, "start": members[k][1], "member": k, "orbit_periods": n, "steps_per_period": spp}
            t0 = time.perf_counter()
            try:
                x, p, _, lin = correct(problem, y0, g, np.zeros_like(y0), 0.0, 0.0,
                                       Settings(tol=a.tol, max_iter=a.max_iter), p_fixed=g)
                problem.residual = residual
                mults = problem.multipliers(x, p)["all"]
                # where Newton went: how far from the start, and whether onto a mirror-symmetric orbit
                row.update(converged=True, info=problem.describe(x, p), linear=lin, asymmetry=_asymmetry(problem.pm, x),
                           distance_from_start=float(np.linalg.norm(x - y0) / np.linalg.norm(y0)),
                           multipliers=[[float(m.real), float(m.imag)] for m in mults.values],
                           max_modulus=float(np.max(np.abs(mults.values))))
            except CorrectorFailed as e:
                row.update(converged=False, reason=str(e))
            row.update(residuals=seen, wall_s=time.perf_counter() - t0)
            rows.append(row)
            print(f"G={g:g} {row['start']:6s} P^{n}: " + ("converged" if row["converged"] else f"failed: {row['reason']}")
                  + f"; residuals {', '.join(f'{v:.2e}' for v in seen)}"
                  + (f"; max|mu| = {row['max_modulus']:.5f}, max|psi| = {row['info']['amplitude']:.5f}, |y - Sy|/|y| = "
                     f"{row['asymmetry']:.1e}, |y - y0|/|y0| = {row['distance_from_start']:.2f}" if row["converged"] else "")
                  + f" ({row['wall_s']:.0f} s)", flush=True)
    out = OUT / f"newton_{a.name}.json"
    out.write_text(json.dumps({"from": a.name, "tol": a.tol, "max_iter": a.max_iter, "members": rows}, indent=1))
    print(f"wrote {out}")


def figure(a):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    ds, members = _explore_file(a.name)
    ex = json.loads((OUT / f"{a.name}.json").read_text())
    cf_path = OUT / f"confirm_{a.name}.json"
    cf = json.loads(cf_path.read_text()) if cf_path.is_file() else None
    labels = a.states.split(",")
    ks = _pick(members, ",".join(f"{a.gamma:g}:{lab}" for lab in labels))
    shown = dict(zip(labels, a.labels.split(","))) if a.labels else {}
    name_of = lambda lab: shown.get(lab, _pretty(lab))  # noqa: E731
    dx = float(ds.attrs["dx"])
    fig = plt.figure(figsize=(11.5, 4.4))
    gs = fig.add_gridspec(1, 3, width_ratios=[1, 1, 1.5])
    for j, (k, lab) in enumerate(zip(ks, labels)):
        ax = fig.add_subplot(gs[0, j])
        psi = np.asarray(ds["psi"].values[k])  # on the cell corners
        lim = float(np.max(np.abs(psi)))
        nx, nz = psi.shape
        ext = [0, (nx - 1) * dx, 0, (nz - 1) * dx]
        im = ax.imshow(psi.T, origin="lower", extent=ext, cmap="RdBu_r", vmin=-lim, vmax=lim)
        ax.contour(np.linspace(0, ext[1], nx), np.linspace(0, ext[3], nz), psi.T, levels=np.linspace(-lim, lim, 11)[1:-1],
                   colors="k", linewidths=0.5)
        m = ex["members"][k]
        ax.set_title(f"ψ of the mean flow, from {name_of(lab)}\nmax|ψ| = {m['amplitude']:.4f}, {m['n_main_rolls']} main roll(s)", fontsize=8)
        ax.set_xlabel("x")
        if j == 0:
            ax.set_ylabel("z")
        fig.colorbar(im, ax=ax, shrink=0.8)
    ax = fig.add_subplot(gs[0, 2])
    hp = np.asarray(ex["history_periods"])
    for c, (k, lab) in zip(("C0", "C3"), zip(ks, labels)):
        ax.plot(hp, ex["members"][k]["history"], "o-", ms=3, color=c, label=f"from {name_of(lab)} (explore)")
        if cf is not None:
            for r in cf["members"]:
                if r["member"] == k:  # the confirm runs go on where explore ended
                    t = hp[-1] + np.asarray(cf["history_periods"])
                    ax.plot(t, r["history"], ("s-" if r["eps"] == 0 else "^--"), ms=3, color=c, mfc="none",
                            label=f"{name_of(lab)}, run on" + (f", ε = {r['eps']:.0e}" if r["eps"] else ""))
    if cf is not None:
        ax.axvline(hp[-1], color="0.5", lw=0.8)
    ax.set_xlabel("period")
    ax.set_ylabel("max|ψ| (last 4 periods of each segment)")
    ax.set_yscale("log")
    ax.legend(fontsize=6, loc="upper center", bbox_to_anchor=(0.5, -0.16), ncol=2)
    ax.grid(alpha=0.3)
    g = ex["grid"]
    fig.suptitle(f"Γ = {a.gamma:g}, {g[0]} × {g[1]}, dx = {g[2]:g}, upwind, {ex['steps_per_period'][ks[0]]} steps/period", fontsize=9)
    fig.tight_layout()
    out = OUT / f"{a.out}.png"
    fig.savefig(out, dpi=130)
    print("wrote", out)


def main():
    ap = argparse.ArgumentParser()
    sub = ap.add_subparsers(dest="cmd", required=True)
    e = sub.add_parser("explore")
    e.add_argument("--nx", type=int, default=48)
    e.add_argument("--nz", type=int, default=16)
    e.add_argument("--dx", type=float, default=2.0)
    e.add_argument("--gammas", default="1.5,2,2.5,3")
    e.add_argument("--starts", default="seed0,seed1,seed2,m1,m2,m3,m4")
    e.add_argument("--periods", type=int, default=200)
    e.add_argument("--segments", type=int, default=10)
    e.add_argument("--tag", default="a")
    e.add_argument("--mu", type=float, default=1.0)
    e.add_argument("--scheme", default="centred")
    e.add_argument("--steps-per-period", type=int, default=None, help="fixed steps per period (default: the sweep's choice)")
    c = sub.add_parser("confirm")
    c.add_argument("name", help="an explore run, e.g. explore_16x16_dx2_up16")
    c.add_argument("--members", required=True, help="GAMMA:START,...")
    c.add_argument("--periods", type=int, default=200)
    c.add_argument("--segments", type=int, default=10)
    c.add_argument("--eps", type=float, default=1e-4, help="relative size of the density noise of the perturbed copy")
    c.add_argument("--seed", type=int, default=0)
    n = sub.add_parser("newton")
    n.add_argument("name")
    n.add_argument("--members", required=True, help="GAMMA:START,...")
    n.add_argument("--orbit", default="1,2", help="periods of the orbit sought (P^n(y) = y)")
    n.add_argument("--tol", type=float, default=1e-10)
    n.add_argument("--max-iter", type=int, default=8)
    n.add_argument("--k", type=int, default=4)
    f = sub.add_parser("figure")
    f.add_argument("name")
    f.add_argument("--gamma", type=float, default=10.0)
    f.add_argument("--states", default="m2,seed0")
    f.add_argument("--out", default="coexist16")
    f.add_argument("--labels", default=None, help="names shown for the --states, comma-separated")
    a = ap.parse_args()
    {"explore": explore, "confirm": confirm, "newton": newton, "figure": figure}[a.cmd](a)


if __name__ == "__main__":
    main()
