"""IMEX time stepping against rk3 at equal accuracy: the implicit solve against one explicit
right-hand side, the default run with rk3 against the IMEX methods per grid, and a 128^2 sweep.

    python -m benchmarks imex --part solve            # solve cost at 32^2, 128^2, 256^2 (~1 min)
    python -m benchmarks imex --part runs --grids 32:50,64:20,128:4,256:1   # n:periods (~6 min)
    python -m benchmarks imex --part sweep            # the 128^2 sweep, rk3 against imex-ssp3, imex-ars232
    python -m benchmarks imex --quick                 # solve at 32^2; runs and sweep at 16^2, 2 periods, 2 methods

`solve`: the median of 7 interleaved rounds of one `jgran.core.model.rhs` (centred, default walls), of the exact
implicit solve `jgran.core.implicit.solve` with its fast sine/cosine transforms, with dense
eigenbases instead (split into even/odd halves, and whole), and with a Navier slip plate and lid (tridiagonal line solves), and of
the linear part `jgran.core.linear.linear_velocities`. `runs`: the default case (Gamma = 2.25, box 32 x 32 at dx = 32/n), the
planner's steps per period, the wall time of the run (compile excluded: the fastest of
`--repeats` calls of the compiled solve, interleaved across the methods), its compile time, and the convection amplitude max|psi| of the last 4
periods' mean flow, for rk3 and each IMEX method; the relative amplitude difference is against
rk3 on the same grid; then, per method, the fitted exponent of time per period against n.
`sweep`: the same small `jgran sweep` (--members Γ on 0.25..3.5, 128², box 32 x 32, --periods periods, no
floor member) per method as a fresh process with JGRAN_TIMINGS=1, the methods interleaved over --repeats
rounds; the solve time (compile excluded) gives the cost per member-period and from it the time of the
64-Γ, 200-period sweep (plus one compile); the amplitudes of each method against rk3's.

A full run writes benchmarks/results/imex.json (one record per part).
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time

from benchmarks import _record


def solve_section(sizes=(32, 128, 256), rounds=7) -> list[dict]:
    """Per grid, every variant compiled first, then `rounds` rounds of n calls each, interleaved
    across the variants (this machine is shared); the median round is reported."""
    import jax
    import numpy as np

    from jgran.core import implicit
    from jgran.core.linear import linear_velocities
    from jgran.core.grid import Grid
    from jgran.core.model import rhs
    from jgran.core.params import Params
    from jgran.core.state import initial_state

    rows = []
    for n in sizes:
        g, p = Grid(n, n, dx=32 / n), Params()
        gs, ps = Grid(n, n, dx=32 / n, z_boundary="slip"), Params(plate_slip=1.0, lid_slip=1.0)
        s = initial_state(g, noise=0.01)
        c = 0.5 * 0.1  # a stage weight times a step: the numbers do not change the cost
        v = (s.vx + 0.1, s.vz - 0.1)
        fns = {
            "rhs": (jax.jit(lambda s: rhs(0.3, s, p, g)), (s,)),
            "fast": (jax.jit(lambda a, b: implicit.solve(a, b, c, p, g, dense=False)), v),
            "dense": (jax.jit(lambda a, b: implicit.solve(a, b, c, p, g, dense=True)), v),
            "dense_full": (jax.jit(lambda a, b: implicit.solve(a, b, c, p, g, dense=True, split=False)), v),
            "slip": (jax.jit(lambda a, b: implicit.solve(a, b, c, ps, gs)), v),
            "apply": (jax.jit(lambda a, b: linear_velocities(a, b, p, g)), v),
        }
        calls = 20 if n <= 128 else 5
        times = {k: [] for k in fns}
        for f, args in fns.values():
            jax.block_until_ready(f(*args))
        for _ in range(rounds):
            for k, (f, args) in fns.items():
                t0 = time.perf_counter()
                for _ in range(calls):
                    out = f(*args)
                jax.block_until_ready(out)
                times[k].append((time.perf_counter() - t0) / calls)
        t = {k: float(np.median(ts)) for k, ts in times.items()}
        row = dict(n=n, **{f"{k}_ms": t[k] * 1e3 for k in fns})
        rows.append(row)
        print(f"{n:4d}^2: rhs {row['rhs_ms']:.3f} ms | solve fast {row['fast_ms']:.3f} ms ({t['fast'] / t['rhs']:.2f} rhs), "
              f"dense split {row['dense_ms']:.3f} ms ({t['dense'] / t['rhs']:.2f}), dense full {row['dense_full_ms']:.3f} ms "
              f"({t['dense_full'] / t['rhs']:.2f}), slip walls {row['slip_ms']:.3f} ms "
              f"({t['slip'] / t['rhs']:.2f}) | apply {row['apply_ms']:.3f} ms ({t['apply'] / t['rhs']:.2f})", flush=True)
    return rows


def runs_section(grids, methods=("rk3", "imex-ssp3", "imex-ars232", "imex-ark324", "imex-ars443"), scheme="centred", repeats=3) -> list[dict]:
    """Per grid: every method compiled first, then `repeats` timed calls interleaved across the
    methods (this machine is shared: interleaving spreads the load over all of them); the
    minimum is reported."""
    import jax
    import numpy as np

    from jgran.analysis.diagnostics import convection_amplitude, mean_fields, streamfunction
    from jgran.core.grid import Grid
    from jgran.core.params import Params
    from jgran.core.state import initial_state
    from jgran.integrate.solve import Run, plan, solve_jit

    rows = []
    for n, periods in grids:
        g, p = Grid(n, n, dx=32 / n, scheme=scheme), Params()
        s0 = initial_state(g, 0.35)
        plans, sols, compile_s, walls = {}, {}, {}, {m: [] for m in methods}
        for m in methods:
            config, dt, _ = plan(s0, p, g, periods=periods, method=m, save_every=periods, average_periods=min(4, periods),
                                 progress=False)
            plans[m] = (config, dt)
            t0 = time.perf_counter()
            sols[m] = jax.block_until_ready(solve_jit(s0, p, g, config))
            compile_s[m] = time.perf_counter() - t0
        for _ in range(repeats):
            for m in methods:
                t0 = time.perf_counter()
                jax.block_until_ready(solve_jit(s0, p, g, plans[m][0]))
                walls[m].append(time.perf_counter() - t0)
        ref = None
        for m in methods:
            (config, dt), sol, wall = plans[m], sols[m], min(walls[m])
            run = Run(solution=sol, grid=g, params=p, config=config, dt=dt)
            amp = float(convection_amplitude(streamfunction(mean_fields(run, min(4, periods)).jx, g)))
            rho = np.asarray(sol.state.rho)
            drift = float(abs(rho[-1].sum() - rho[0].sum()) / rho[0].sum())
            ref = (amp, wall) if ref is None else ref
            row = dict(n=n, periods=periods, method=m, scheme=scheme, steps_per_period=config.steps_per_period, dt=dt,
                       wall_s=wall, walls_s=walls[m], compile_s=compile_s[m] - wall, s_per_period=wall / periods,
                       ms_per_step=wall / (periods * config.steps_per_period) * 1e3, amplitude=amp,
                       amplitude_rel_diff=(amp - ref[0]) / ref[0], speedup=ref[1] / wall, mass_drift=drift)
            rows.append(row)
            print(f"{n:4d}^2 {periods:4d} periods {m:12s}: {config.steps_per_period:4d} steps/period, {wall:7.2f} s "
                  f"({wall / periods * 1e3:8.1f} ms/period, {row['ms_per_step']:6.2f} ms/step; x{row['speedup']:.2f} vs "
                  f"{methods[0]}; compile {row['compile_s']:5.1f} s), max|psi| {amp:.6g} "
                  f"({row['amplitude_rel_diff']:+.2e}), mass drift {drift:.1e}", flush=True)
    return rows


def cost_exponents(rows) -> dict:
    """Per method: the least-squares slope of log(s per period) against log(n), over the grids run."""
    import numpy as np

    out = {}
    for m in dict.fromkeys(r["method"] for r in rows):
        pts = [(r["n"], r["s_per_period"]) for r in rows if r["method"] == m]
        if len(pts) >= 2:
            n, t = np.log([p[0] for p in pts]), np.log([p[1] for p in pts])
            out[m] = float(np.polyfit(n, t, 1)[0])
            print(f"time per period ~ n^{out[m]:.2f} for {m} (n = {', '.join(str(p[0]) for p in pts)})", flush=True)
    return out


def _sweep_one(method, members, periods, folder, n=128):
    out = os.path.join(folder, f"{method}.nc")
    cmd = [sys.executable, "-m", "jgran", "sweep", "--nx", str(n), "--nz", str(n), "--dx", str(32 / n),
           "--gamma", f"0.25:3.5:{members}", "--periods", str(periods), "--average-periods", "1", "--segments", "1",
           "--method", method, "--no-floor", "--no-progress", "--no-plot", "--out", out]
    env = _record.worker_env(JGRAN_TIMINGS="1", JGRAN_CACHE_DIR="off")
    proc = subprocess.run(cmd, capture_output=True, text=True, env=env, check=True, cwd=str(_record.ROOT))
    line = [s for s in proc.stderr.splitlines() + proc.stdout.splitlines() if s.startswith("jgran timings:")][-1]
    timings = json.loads(line.split(":", 1)[1])
    with open(os.path.join(folder, f"{method}.json")) as f:
        js = json.load(f)
    return timings, js


def sweep_section(methods, members=4, periods=12, repeats=3, n=128) -> dict:
    import numpy as np

    load = [os.getloadavg()[0]]
    solve = {m: [] for m in methods}
    compile_s = {m: [] for m in methods}
    amps, steps = {}, {}
    with tempfile.TemporaryDirectory() as folder:
        for r in range(repeats):
            for m in methods:
                t, js = _sweep_one(m, members, periods, folder, n)
                solve[m].append(t["solve_s"])
                compile_s[m].append(t["compile_s"])
                amps[m] = np.array([x["amplitude"] for x in js["members"]])
                steps[m] = js["steps_per_period"]
                print(f"round {r}: {m}: solve {t['solve_s']:.2f} s, compile {t['compile_s']:.2f} s", flush=True)
            load.append(os.getloadavg()[0])
    rows = []
    base = np.median(solve[methods[0]])
    for m in methods:
        med = float(np.median(solve[m]))
        per = med / (members * periods)
        rows.append({"method": m, "steps_per_period": steps[m], "solve_s": solve[m], "solve_median_s": med,
                     "s_per_member_period": per, "speedup": base / med, "compile_median_s": float(np.median(compile_s[m])),
                     "estimated_64x200_s": per * 64 * 200 + float(np.median(compile_s[m])),
                     "amplitude_rel_diff_max": float(np.max(np.abs(amps[m] / amps[methods[0]] - 1)))})
        print(f"{m:12s} {steps[m]} steps/period: solve median {med:.2f} s ({per * 1e3:.0f} ms per member-period), "
              f"{base / med:.2f}x {methods[0]}; 64 x 200 periods ≈ {rows[-1]['estimated_64x200_s'] / 60:.1f} min; "
              f"amplitudes within {rows[-1]['amplitude_rel_diff_max']:.1e} of {methods[0]}")
    out = {"members": members, "periods": periods, "repeats": repeats, "grid": [n, n], "dx": 32 / n,
           "load_average": load, "rows": rows}
    print("load average", load)
    return out


def main(argv=None):
    argv = list(sys.argv[1:] if argv is None else argv)
    ap = argparse.ArgumentParser(prog="python -m benchmarks imex", description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--part", default="solve,runs", help="solve, runs, sweep (comma list)")
    ap.add_argument("--quick", action="store_true", help="solve at 32^2, runs and a 2-member sweep at 16^2 for 2 periods with "
                                                         "rk3 and imex-ssp3; writes only to a temporary folder")
    ap.add_argument("--sizes", default="32,128,256", help="solve part: grid sizes")
    ap.add_argument("--grids", default="32:200,64:50,128:10", help="runs part: n:periods,...")
    ap.add_argument("--methods", default="rk3,imex-ssp3,imex-ars232,imex-ark324,imex-ars443")
    ap.add_argument("--scheme", default="centred")
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--members", type=int, default=4, help="sweep part: members")
    ap.add_argument("--periods", type=int, default=12, help="sweep part: periods")
    ap.add_argument("--sweep-methods", default="rk3,imex-ssp3,imex-ars232")
    a = ap.parse_args(argv)
    sweep_n = 128
    if a.quick:
        a.sizes, a.grids, a.methods, a.repeats = "32", "16:2", "rk3,imex-ssp3", 1
        a.part = "solve,runs,sweep" if a.part == ap.get_default("part") else a.part
        a.members, a.periods, a.sweep_methods, sweep_n = 2, 2, "rk3,imex-ssp3", 16
    import jax

    jax.config.update("jax_enable_x64", True)
    for part in a.part.split(","):
        load0 = _record.load_average()
        if part == "solve":
            out = solve_section(tuple(int(v) for v in a.sizes.split(",")), rounds=2 if a.quick else 7)
        elif part == "runs":
            grids = [tuple(int(x) for x in item.split(":")) for item in a.grids.split(",")]
            rows = runs_section(grids, tuple(a.methods.split(",")), a.scheme, a.repeats)
            out = {"runs": rows, "cost_exponent": cost_exponents(rows)}
        elif part == "sweep":
            out = sweep_section(a.sweep_methods.split(","), a.members, a.periods, a.repeats, sweep_n)
        else:
            raise SystemExit(f"unknown part {part!r} (solve, runs, sweep)")
        _record.write("imex", part, out, argv, quick=a.quick, load=[load0, _record.load_average()])
    return 0


if __name__ == "__main__":
    sys.exit(main())
