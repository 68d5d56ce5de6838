"""`jgran continue` against the brute-force `jgran sweep` of the same range, side by side; and the
Neimark-Sacker point continued in tau.

Part `timing` (the default):

Per scheme (centred, upwind): first the sweep (`--members` values of Γ from --start to --stop, each
integrated --periods periods from rest), then the continuation of the periodic state over the same
range, at the sweep's own steps per period (so that both are the same discrete map), with the
multipliers at every point and `--at` the sweep's Γ values (Newton solves there: the amplitudes
are compared at equal Γ, not interpolated). Both run end to end as the commands a user types
(subprocesses: compiles, start-up and file writing included); wall and CPU time of each.

Agreement: where the continued state is stable and the sweep member finished, |A_sweep - A_cont| /
A_cont, against 1e-4; the sweep's own convergence is the relative change of its amplitude between
its last two segments (`amplitude_history`), so a member that is still drifting is named as such.

    python -m benchmarks continuation                               # both schemes, 0.25..10, 40 members
    python -m benchmarks continuation --schemes upwind --start 8 --stop 10 --members 9   # a reduced range
    python -m benchmarks continuation --quick                       # centred, 8^2, 3 members, 10 periods

Part `ns-tau`: the Neimark-Sacker point of model B at mu = 0.5 (smoothed cutoff s = 0.01, 27 steps per
period) continued in tau: Gamma_c(tau) by `continue_special_point`, and dGamma_c/dtau at tau = 1 by
`special_point_gradient`, with the figure docs/figures/continuation_ns_tau.png (about 1000 s at 32^2):

    python -m benchmarks continuation --part ns-tau [--n 32] [--taus 0.96,0.98,1.02,1.04,1.06]
    python -m benchmarks continuation --part ns-tau --plot-only     # the figure again from the results file

A full run writes benchmarks/results/continuation.json: one record per timing case
(`timing-<scheme><n>_<start>-<stop>_<members>x<periods>`) and one for `ns-tau`.
"""

from __future__ import annotations

import argparse
import json
import os
import resource
import subprocess
import sys
import tempfile
import time

import numpy as np

from benchmarks import _record

HERE = os.path.dirname(os.path.abspath(__file__))


def timed(cmd, log):
    """Run `cmd`; (wall seconds, CPU seconds of the child, return code); its output to `log`."""
    r0 = resource.getrusage(resource.RUSAGE_CHILDREN)
    t0 = time.perf_counter()
    with open(log, "w") as f:
        rc = subprocess.run(cmd, stdout=f, stderr=subprocess.STDOUT, env=_record.worker_env(),
                            cwd=str(_record.ROOT)).returncode
    wall = time.perf_counter() - t0
    r1 = resource.getrusage(resource.RUSAGE_CHILDREN)
    return wall, (r1.ru_utime - r0.ru_utime) + (r1.ru_stime - r0.ru_stime), rc


def jgran_cmd():
    return [sys.executable, "-m", "jgran"]  # this checkout's jgran (PYTHONPATH from the entry point)


def one_case(scheme, a, folder, previous=None):
    import xarray as xr

    from jgran import read_branch

    load = os.getloadavg()
    grid = ["--nx", str(a.n), "--nz", str(a.n), "--scheme", scheme]
    sweep_nc = os.path.join(folder, f"sweep_{scheme}{a.n}.nc")
    sweep = jgran_cmd() + ["sweep", *grid, "--gamma", f"{a.start}:{a.stop}:{a.members}", "--periods", str(a.periods),
                           "--segments", str(a.segments), "--no-progress", "--no-plot", "--out", sweep_nc]
    if previous is None:
        print("$", " ".join(sweep[1:]), flush=True)
        s_wall, s_cpu, rc = timed(sweep, sweep_nc + ".log")
    else:  # --reanalyse: the files and times of the earlier invocation
        s_wall, s_cpu, rc = previous["sweep"]["wall_s"], previous["sweep"]["cpu_s"], 0
        load = previous["load_average_at_start"]
    if rc:
        raise SystemExit(f"the sweep failed (rc {rc}); see {sweep_nc}.log")
    with xr.open_dataset(sweep_nc) as ds:
        g = ds["gamma"].values.astype(float)
        amp = ds["amplitude"].values.astype(float)
        ok = ds["status"].values == 0
        hist = ds["amplitude_history"].values.astype(float)
        spp = int(ds.attrs["steps_per_period"])
        # members may run at their own steps (sweep groups): only those at the continuation's are the same map
        member_spp = ds["steps_per_period"].values.astype(int) if "steps_per_period" in ds else np.full(g.size, spp)
        method = str(ds.attrs["method"])
    print(f"  sweep: {s_wall:.1f} s wall, {s_cpu:.1f} s CPU; {spp} steps/period ({method}), {int(ok.sum())}/{g.size} finished",
          flush=True)
    branch_nc = os.path.join(folder, f"branch_{scheme}{a.n}.nc")
    at = ",".join(repr(float(v)) for v in g[1:-1])  # the ends are the branch's own first and last points
    cont = jgran_cmd() + ["continue", *grid, "--method", method, "--steps-per-period", str(spp), "--start", str(a.start),
                          "--stop", str(a.stop), "--ds", str(a.ds), "--ds-max", str(a.ds_max), "--noise", "0",
                          "--k", str(a.k), "--at", at, "--out", branch_nc, "--sweep", sweep_nc]
    if previous is None:
        print("$", " ".join(cont[1:]), flush=True)
        c_wall, c_cpu, rc = timed(cont, branch_nc + ".log")
    else:
        c_wall, c_cpu, rc = previous["continuation"]["wall_s"], previous["continuation"]["cpu_s"], 0
    if rc:
        raise SystemExit(f"the continuation failed (rc {rc}); see {branch_nc}.log")
    br = read_branch(branch_nc)
    bp, ba, bst = br["p"].values, br["amplitude"].values, br["stable"].values.astype(bool)
    b0 = br["point_branch"].values == 0
    bp, ba, bst = bp[b0], ba[b0], bst[b0]
    stop_reason = str(br["branch_stop_reason"].values[0])
    special = [{"kind": str(k), "p": float(p), "modulus": float(m)} for k, p, m, b in
               zip(br["special_kind"].values, br["special_p"].values, br["special_modulus"].values,
                   br["special_branch"].values) if b == 0]
    rows, worst = [], 0.0
    for j, gv in enumerate(g):
        hit = np.flatnonzero(np.isclose(bp, gv, rtol=1e-12, atol=1e-12))
        drift = float(abs(hist[j, -1] - hist[j, -2]) / abs(hist[j, -1])) if hist.shape[1] > 1 and ok[j] else None
        row = {"gamma": float(gv), "sweep_amplitude": float(amp[j]), "sweep_finished": bool(ok[j]),
               "sweep_drift_last_segments": drift, "sweep_steps_per_period": int(member_spp[j])}
        if hit.size:
            k = int(hit[0])
            rel = float(abs(amp[j] - ba[k]) / abs(ba[k])) if ok[j] else None
            row.update(branch_amplitude=float(ba[k]), stable=bool(bst[k]), relative_difference=rel)
            if rel is not None and bst[k]:
                worst = max(worst, rel)
        rows.append(row)
    compared = [r for r in rows if r.get("relative_difference") is not None and r["stable"]
                and r["sweep_steps_per_period"] == spp]
    other_map = [r["gamma"] for r in rows if r["sweep_steps_per_period"] != spp]
    worst = max((r["relative_difference"] for r in compared), default=0.0)
    out = {
        "scheme": scheme, "load_average_at_start": list(load), "n": a.n, "gamma_range": [a.start, a.stop], "members": a.members, "periods": a.periods,
        "segments": a.segments, "steps_per_period": spp, "method": method,
        "sweep": {"command": " ".join(["jgran"] + sweep[1:]), "wall_s": s_wall, "cpu_s": s_cpu},
        "continuation": {"command": " ".join(["jgran"] + cont[1:]), "wall_s": c_wall, "cpu_s": c_cpu,
                         "points": int(b0.sum()), "requested_points": int(br["requested"].values[b0].sum()),
                         "gamma_reached": float(bp.max()), "stop_reason": stop_reason, "special_points": special,
                         "first_crossing": special[0] if special else None},
        "ratio_wall_continuation_over_sweep": c_wall / s_wall,
        "compared_stable_members": len(compared),
        "not_compared_other_steps": other_map,
        "max_relative_difference_stable": worst if compared else None,
        "within_1e-4": [r["gamma"] for r in compared if r["relative_difference"] <= 1e-4],
        "above_1e-4": [{"gamma": r["gamma"], "rel": r["relative_difference"], "sweep_drift": r["sweep_drift_last_segments"]}
                       for r in compared if r["relative_difference"] > 1e-4],
        "per_member": rows,
    }
    print(f"  continuation: {c_wall:.1f} s wall, {c_cpu:.1f} s CPU; {out['continuation']['points']} points to Γ = "
          f"{bp.max():.4g} ({stop_reason}); {len(special)} special points", flush=True)
    print(f"  amplitudes at {len(compared)} stable members: max relative difference {worst:.2e}; "
          f"{len(out['above_1e-4'])} above 1e-4", flush=True)
    return out


def plot_ns_tau(data, path):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    pts = data["curve"]["points"]
    tau = np.array([p["q"] for p in pts])
    gc = np.array([p["p"] for p in pts])
    slope = np.array([p["dp_dq"] for p in pts])
    fig, ax = plt.subplots(figsize=(6.4, 4.2))
    ax.plot(tau, gc, "o-", color="C0", label=r"$\Gamma_c(\tau)$, continue_special_point")
    for t, g, s in zip(tau, gc, slope):  # the implicit-differentiation slope at each point
        dt = 0.006
        ax.plot([t - dt, t + dt], [g - s * dt, g + s * dt], color="C3", lw=1.5)
    ax.plot([], [], color="C3", label=r"slope $d\Gamma_c/d\tau$ (implicit differentiation)")
    ax.set_xlabel(r"$\tau$")
    ax.set_ylabel(r"$\Gamma_c$ (Neimark–Sacker)")
    ax.set_title(f"μ = 0.5, smoothed cutoff, {data['grid']}², {data['steps_per_period']} steps: "
                 "unstable above the curve", fontsize=9)
    for leg, reason in data["curve"]["stop_reasons"].items():
        if reason != "reached the last value":
            ax.annotate(f"{leg}: {reason[:70]}…", xy=(0.02, 0.02 if leg == "down" else 0.08), xycoords="axes fraction",
                        fontsize=6)
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8, loc="upper left")
    fig.tight_layout()
    fig.savefig(path, dpi=130)
    print("wrote", path)


def ns_tau(a, argv):
    import jgran  # noqa: F401
    from jgran import CutoffLaw, Grid, Params, initial_state
    from jgran.analysis.continuation import PeriodicProblem, continue_branch, start_periodic
    from jgran.analysis.continuation.gradients import special_point_gradient
    from jgran.analysis.continuation.two_param import continue_special_point

    t0 = time.perf_counter()
    n = a.ns_n
    grid = Grid(n, n) if n == 32 else Grid(n, n, dx=32 / n)
    params = Params(gamma=4.2, mu=0.5, law=CutoffLaw(smoothing=0.01))
    pr = PeriodicProblem(grid, params, "gamma", steps_per_period=27, k=4)
    ps = start_periodic(pr, pr.pm.flatten(initial_state(grid, noise=0.0)), 4.2, spinup_periods=200, tol=1e-10)
    assert ps.converged
    br = continue_branch(pr, ps.y, 4.2, 4.45 if n == 32 else 6.0, ds=0.25, locate_tol=1e-3, tol=1e-10)
    ns = [sp for sp in br.special if sp["kind"] == "Neimark-Sacker"]
    out = {"grid": n, "steps_per_period": 27, "mu": 0.5, "smoothing": 0.01, "branch_seconds": time.perf_counter() - t0,
           "branch_stop": br.stop_reason, "special": [{k: v for k, v in sp.items() if not k.startswith("_")}
                                                       for sp in br.special]}
    print(f"branch: {time.perf_counter() - t0:.0f} s, special points {[(s['kind'], s['p']) for s in br.special]}",
          flush=True)
    if not ns:
        _record.write("continuation", "ns-tau", json.loads(json.dumps(out, default=str)), argv)
        raise SystemExit("no Neimark-Sacker point on the branch")
    sp = ns[0]
    t1 = time.perf_counter()
    g = special_point_gradient(pr, sp, "tau")
    out["gradient"] = {k: v for k, v in g.items() if not k.startswith("_")}
    out["gradient_seconds"] = time.perf_counter() - t1
    print(f"gradient: dGamma_c/dtau = {g['dp_dq']:.4f} ({time.perf_counter() - t1:.0f} s; left residual "
          f"{g['left_residual']:.1e}, linear {g['linear_residual']:.1e}, dh/dGamma {g['dh_dp']:.4e}, "
          f"dh/dtau {g['dh_dq']:.4e})", flush=True)

    def save(curve):
        out["curve"] = curve.to_dict()
        out["total_seconds"] = time.perf_counter() - t0
        _record.write("continuation", "ns-tau", json.loads(json.dumps(out, default=str)), argv)
        last = curve.points[-1]
        print(f"  tau = {last['q']:.4f}: Gamma_c = {last['p']:.5f}, dGamma_c/dtau = {last['dp_dq']:.3f}, "
              f"{len(last.get('secant', []))} evaluations, {last['seconds']:.0f} s", flush=True)

    taus = [float(v) for v in a.taus.split(",")]
    curve = continue_special_point(pr, sp, "tau", taus, p_tol=1e-4, p_bounds=(0.25, 10.0), on_point=save)
    save(curve)
    print("stops:", curve.stop_reasons, "\nlog:", "\n  ".join(curve.log), flush=True)
    print(f"total {time.perf_counter() - t0:.0f} s")
    plot_ns_tau(json.loads(json.dumps(out, default=str)), a.figure)



def main(argv=None):
    argv = list(sys.argv[1:] if argv is None else argv)
    ap = argparse.ArgumentParser(prog="python -m benchmarks continuation", description=__doc__.split("\n")[0])
    ap.add_argument("--part", default="timing", help="timing, ns-tau")
    ap.add_argument("--quick", action="store_true", help="timing: centred, 8^2, 0.5..1.5, 3 members, 10 periods; "
                                                         "writes only to a temporary folder")
    ap.add_argument("--schemes", default="centred,upwind")
    ap.add_argument("--n", type=int, default=32)
    ap.add_argument("--start", type=float, default=0.25)
    ap.add_argument("--stop", type=float, default=10.0)
    ap.add_argument("--members", type=int, default=40)
    ap.add_argument("--periods", type=int, default=200)
    ap.add_argument("--segments", type=int, default=4, help="sweep segments (the convergence check; default 4)")
    ap.add_argument("--ds", type=float, default=0.5)
    ap.add_argument("--ds-max", type=float, default=1.0)
    ap.add_argument("--k", type=int, default=4)
    ap.add_argument("--folder", default=None, help="where the sweep and branch files go (default: a temporary folder)")
    ap.add_argument("--reanalyse", action="store_true",
                    help="compare again from the files in --folder of the earlier invocation (its times kept)")
    ap.add_argument("--ns-n", type=int, default=32, help="ns-tau: the grid")
    ap.add_argument("--taus", default="0.96,0.98,1.02,1.04,1.06", help="ns-tau: the tau values")
    ap.add_argument("--figure", default=str(_record.ROOT / "docs" / "figures" / "continuation_ns_tau.png"))
    ap.add_argument("--plot-only", action="store_true", help="ns-tau: the figure again from the results file")
    a = ap.parse_args(argv)
    if a.part == "ns-tau":
        if a.plot_only or a.quick:
            rec = next(r for r in _record.read("continuation")["records"] if r["part"] == "ns-tau")
            fig = a.figure if not a.quick else os.path.join(tempfile.mkdtemp(prefix="jgran-ns-tau-"), "ns_tau.png")
            plot_ns_tau(rec["numbers"], fig)
            return 0
        ns_tau(a, argv)
        return 0
    if a.quick:
        a.schemes, a.n, a.start, a.stop, a.members, a.periods, a.segments = "centred", 8, 0.5, 1.5, 3, 10, 2
        a.k = 2
    from jgran import json_safe

    folder = a.folder or tempfile.mkdtemp(prefix="jgran-continuation-")
    os.makedirs(folder, exist_ok=True)
    old = {r["part"]: r["numbers"] for r in _record.read("continuation")["records"]}
    for scheme in a.schemes.split(","):
        key = f"timing-{scheme}{a.n}_{a.start:g}-{a.stop:g}_{a.members}x{a.periods}"
        r = one_case(scheme, a, folder, previous=old[key] if a.reanalyse else None)
        _record.write("continuation", key, json.loads(json.dumps(json_safe(r), allow_nan=False)), argv, quick=a.quick)
    return 0


if __name__ == "__main__":
    sys.exit(main())
