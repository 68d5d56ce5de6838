"""The per-segment tax of jgran.apps.sweep: a sweep (cut into segments for health checks, progress and
failure location) against one solve_batch call of the same members, side by side.

    python benchmarks/segment_tax.py [MEMBERS] [PERIODS]     # default 16 members, 100 periods, 32^2

Both compiled in a first round, then five alternating timed rounds (medians). Writes
benchmarks/segment_tax.json.
"""
import json
import os
import sys
import time

import numpy as np

import jgran
from jgran import Grid, Params
from jgran.integrate.solve import SolverConfig, planned_steps, solve_batch
from jgran.apps.sweep import batched_params, batched_state, member_table, sweep

jgran.use_cpu_cores()
members = int(sys.argv[1]) if len(sys.argv) > 1 else 16
periods = int(sys.argv[2]) if len(sys.argv) > 2 else 100
grid = Grid(32, 32)
gammas = np.linspace(0.5, 4.0, members)
shape, axes, per = member_table({"gamma": gammas})
bp = batched_params(Params(), per, members)
bs = batched_state(grid, None, per, members, 0.35, 1e-3, 0)
spp, _ = planned_steps("rk3", bp, grid, bs, None, periods)
cfg = SolverConfig(method="rk3", periods=periods, steps_per_period=spp, save_periods=(0, periods - 4, periods))
times = {"sweep_10_segments": [], "sweep_1_segment": [], "solve_batch": []}


def run(name):
    start = time.perf_counter()
    if name == "solve_batch":
        sol = solve_batch(bs, bp, grid, cfg)
        np.asarray(sol.state.rho)
    else:
        sweep(grid, Params(), {"gamma": gammas}, periods=periods, segments=10 if "10" in name else 1, progress=False)
    return time.perf_counter() - start


for rep in range(6):
    for name in times:
        t = run(name)
        if rep:
            times[name].append(t)
        print(rep, name, f"{t:.2f} s", flush=True)
med = {k: float(np.median(v)) for k, v in times.items()}
out = {"grid": "32x32", "members": members, "periods": periods, "steps_per_period": int(spp), "wall_s": times,
       "median_s": med, "tax_10_segments": med["sweep_10_segments"] / med["solve_batch"],
       "tax_1_segment": med["sweep_1_segment"] / med["solve_batch"]}
print(json.dumps(out, indent=1))
with open(os.path.join(os.path.dirname(__file__), "segment_tax.json"), "w") as f:
    json.dump(out, f, indent=1)
