"""`jgran sweep` end to end (the command line: parse, checks, sweep, onset analysis, .nc and .json)
against one `solve_batch` call of the same members, side by side in one invocation.

    python benchmarks/sweep_cli.py [MEMBERS] [PERIODS]     # default 64 Gamma members, 200 periods, 32^2

- compile included: each variant in a fresh process (`python -m jgran sweep ...` and a small
  script calling `solve_batch`), wall time of the whole process, three alternating rounds;
- compile excluded: in this process, the CLI's `main([...])` and `solve_batch` each run once to
  compile, then three alternating timed rounds.

Both use what a user gets by default (one CPU device per core for the CLI and for solve_batch
given `devices=jax.local_devices()`). No picture (`--no-plot`): drawing is not solving. Writes
benchmarks/sweep_cli.json.
"""
import json
import os
import subprocess
import sys
import tempfile
import time

import numpy as np

members = int(sys.argv[1]) if len(sys.argv) > 1 else 64
periods = int(sys.argv[2]) if len(sys.argv) > 2 else 200
HERE = os.path.dirname(os.path.abspath(__file__))
ROOT = os.path.dirname(HERE)
env = dict(os.environ, PYTHONPATH=os.pathsep.join([ROOT, os.environ.get("PYTHONPATH", "")]))
tmp = tempfile.mkdtemp(prefix="jgran-sweep-cli-")
CLI = ["sweep", "--gamma", f"0.5:4.0:{members}", "--periods", str(periods), "--no-plot", "--no-progress", "--no-floor",
       "--out", os.path.join(tmp, "s.nc")]
BATCH = f"""
import sys, numpy as np, jax, jgran
jgran.use_cpu_cores()
from jgran import Grid, Params
from jgran.integrate.solve import SolverConfig, planned_steps, solve_batch
from jgran.apps.sweep import batched_params, batched_state, member_table
grid = Grid(32, 32)
_, _, per = member_table({{"gamma": np.linspace(0.5, 4.0, {members})}})
bp = batched_params(Params(), per, {members}); bs = batched_state(grid, None, per, {members}, 0.35, 1e-3, 0)
spp, _ = planned_steps("rk3", bp, grid, bs, None, {periods})
cfg = SolverConfig(method="rk3", periods={periods}, steps_per_period=spp, save_periods=(0, {periods - 4}, {periods}))
def run():
    return np.asarray(solve_batch(bs, bp, grid, cfg, devices=jax.local_devices()).state.rho)
"""


def fresh(kind):
    start = time.perf_counter()
    if kind == "cli":
        subprocess.run([sys.executable, "-m", "jgran", *CLI], env=env, check=True, capture_output=True)
    else:
        subprocess.run([sys.executable, "-c", BATCH + "run()\n"], env=env, check=True, capture_output=True)
    return time.perf_counter() - start


included = {"cli": [], "solve_batch": []}
for rep in range(3):
    for kind in included:
        included[kind].append(fresh(kind))
        print("fresh process", rep, kind, f"{included[kind][-1]:.2f} s", flush=True)

# compile excluded, in this process
import jgran  # noqa: E402

jgran.use_cpu_cores()
from jgran.cli import main  # noqa: E402

scope = {}
exec(BATCH.replace("jgran.use_cpu_cores()", ""), scope)
excluded = {"cli": [], "solve_batch": []}
for rep in range(4):
    for kind in excluded:
        start = time.perf_counter()
        if kind == "cli":
            with open(os.devnull, "w") as devnull:
                stdout, sys.stdout = sys.stdout, devnull
                try:
                    assert main(CLI) == 0
                finally:
                    sys.stdout = stdout
        else:
            scope["run"]()
        t = time.perf_counter() - start
        if rep:
            excluded[kind].append(t)
        print("warm", rep, kind, f"{t:.2f} s", flush=True)

med = lambda d: {k: float(np.median(v)) for k, v in d.items()}  # noqa: E731
out = {"members": members, "periods": periods, "grid": "32x32",
       "compile_included_s": included, "compile_excluded_s": excluded,
       "median_included": med(included), "median_excluded": med(excluded)}
out["ratio_included"] = out["median_included"]["cli"] / out["median_included"]["solve_batch"]
out["ratio_excluded"] = out["median_excluded"]["cli"] / out["median_excluded"]["solve_batch"]
print(json.dumps({k: out[k] for k in ("median_included", "median_excluded", "ratio_included", "ratio_excluded")}, indent=1))
with open(os.path.join(HERE, "sweep_cli.json"), "w") as f:
    json.dump(out, f, indent=1)
