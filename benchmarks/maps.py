"""Regime-map throughput: a Gamma x omega map with members at their own step (grouped, the
default) against all members at the finest member's step, side by side in one process.

    python benchmarks/maps.py [NX] [PERIODS]      # default 16 cells, 40 periods

Writes benchmarks/maps.json: the median wall time of two timed rounds of each (compiled in a
first round), members per second, the total steps each took and the largest amplitude
difference between them.
"""
import json
import os
import sys
import time

import numpy as np

import jgran
from jgran import Grid, Params
from jgran import sweep

jgran.use_cpu_cores()
nx = int(sys.argv[1]) if len(sys.argv) > 1 else 16
periods = int(sys.argv[2]) if len(sys.argv) > 2 else 40
grid = Grid(nx, nx, dx=32.0 / nx, scheme="upwind")
values = {"gamma": np.linspace(0.5, 8, 8), "omega": [0.5, 0.71, 1.0, 1.41, 2.0]}
out = {"grid": f"{nx}x{nx} (box 32 x 32), upwind, ssprk3", "periods": periods, "members": 40}
runs, times = {}, {"grouped": [], "common": []}
spp_max = None
for rep in range(3):  # round 0 compiles both; rounds 1, 2 are timed, alternating
    for name in ("grouped", "common"):
        if name == "common" and spp_max is None:
            spp_max = int(runs["grouped"].steps_per_period.max())
        kw = {} if name == "grouped" else {"steps_per_period": spp_max}
        start = time.perf_counter()
        res = sweep(grid, Params(), values, periods=periods, average_periods=4, progress=False, **kw)
        wall = time.perf_counter() - start
        runs[name] = res
        if rep:
            times[name].append(wall)
        print(rep, name, f"{wall:.2f} s", flush=True)
for name, res in runs.items():
    wall = float(np.median(times[name]))
    out[name] = {"wall_s_median": wall, "wall_s": times[name], "members_per_s": res.size / wall,
                 "steps": int(np.sum(res.steps_per_period) * periods),
                 "steps_per_period": sorted(set(int(s) for s in res.steps_per_period))}
out["step_ratio"] = out["common"]["steps"] / out["grouped"]["steps"]
out["speedup_vs_common"] = out["common"]["wall_s_median"] / out["grouped"]["wall_s_median"]
out["max_relative_amplitude_difference"] = float(np.max(np.abs(runs["grouped"].amplitude / runs["common"].amplitude - 1)))
print(json.dumps(out, indent=1))
with open(os.path.join(os.path.dirname(__file__), "maps.json"), "w") as f:
    json.dump(out, f, indent=1)
