"""The planner's Courant number of the upwind scheme against 1/2 on the hard cases (docs/schemes.md and docs/validation/numerics.md).

    python docs/scripts/courant_check.py C     e.g. 1.0 and 0.5
"""
import jax
import time
import numpy as np
import sys
jax.config.update("jax_enable_x64", True)
import jgran.integrate.timestep as ts
ts.UPWIND_COURANT = float(sys.argv[1])
from jgran import Grid, Params, initial_state, LongTailLaw
from jgran import simulate
from jgran import mean_fields, streamfunction, convection_amplitude
cases = {"default": (Params(gamma=2.25), 0.35, 200), "gamma10": (Params(gamma=10.0), 0.35, 200),
         "fig8": (Params(gamma=2.0, law=LongTailLaw(alpha=5.1, beta=0.5)), 0.35, 200),
         "stress": (Params(gamma=5.0, te=0.5), 0.1, 200)}
g = Grid(32, 32, scheme="upwind")
for k, (p, m, per) in cases.items():
    t = time.perf_counter()
    run = simulate(initial_state(g, m), p, g, periods=per, check=False, progress=False)
    r = np.asarray(run.solution.state.rho)
    amp = convection_amplitude(streamfunction(mean_fields(run, 4).jx, g)) if np.isfinite(r).all() else float("nan")
    print(sys.argv[1], k, run.config.steps_per_period, "finite", np.isfinite(r).all(), f"min {r.min():.3g} max {r.max():.4g} amp {amp:.6g} t {time.perf_counter()-t:.1f}", flush=True)
