"""IMEX time stepping (issue 22) measured: the implicit solve against one explicit right-hand
side, and the default run explicit (rk3) against the IMEX methods, side by side.

    python benchmarks/imex.py --sections solve            # solve cost at 32^2, 128^2, 256^2 (~1 min)
    python benchmarks/imex.py --sections runs --grids 32:50,64:20,128:4,256:1   # n:periods (~6 min)
    python benchmarks/imex.py --json benchmarks/imex.json ...

`solve`: the median of 7 interleaved rounds of one `jgran.core.model.rhs` (centred, default walls), of the exact
implicit solve `jgran.core.implicit.solve` with its fast sine/cosine transforms, with dense
eigenbases instead (split into even/odd halves, and whole), and with a Navier slip plate and lid (tridiagonal line solves), and of
the linear part `jgran.core.linear.linear_velocities`. `runs`: the default case (Gamma = 2.25, box 32 x 32 at dx = 32/n), the
planner's steps per period, the wall time of the run (compile excluded: the fastest of
`--repeats` calls of the compiled solve, interleaved across the methods), its compile time, and the convection amplitude max|psi| of the last 4
periods' mean flow, for rk3 and each IMEX method; the relative amplitude difference is against
rk3 on the same grid; then, per method, the fitted exponent of time per period against n.
"""

from __future__ import annotations

import argparse
import json
import time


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


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--sections", default="solve,runs")
    ap.add_argument("--sizes", default="32,128,256", help="solve section: grid sizes")
    ap.add_argument("--grids", default="32:200,64:50,128:10", help="runs section: n:periods,...")
    ap.add_argument("--methods", default="rk3,imex-ssp3,imex-ars232,imex-ark324,imex-ars443")
    ap.add_argument("--scheme", default="centred")
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--json", default=None)
    a = ap.parse_args(argv)
    import jax

    jax.config.update("jax_enable_x64", True)
    out = {}
    sections = a.sections.split(",")
    if "solve" in sections:
        out["solve"] = solve_section(tuple(int(v) for v in a.sizes.split(",")))
    if "runs" in sections:
        grids = [tuple(int(x) for x in item.split(":")) for item in a.grids.split(",")]
        out["runs"] = runs_section(grids, tuple(a.methods.split(",")), a.scheme, a.repeats)
        out["cost_exponent"] = cost_exponents(out["runs"])
    if a.json:
        with open(a.json, "w") as f:
            json.dump(out, f, indent=1)


if __name__ == "__main__":
    main()
