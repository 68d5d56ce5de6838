"""The long-tail law at omega = 15 with the robust scheme over 2000 periods: does the mean flow decay? (docs/schemes.md and docs/validation/numerics.md)"""
import jax
import numpy as np
import time
jax.config.update("jax_enable_x64", True)
from jgran import Grid, Params, initial_state, LongTailLaw
from jgran import simulate
from jgran import mean_fields, streamfunction, convection_amplitude, find_rolls
g = Grid(32, 32, scheme="upwind")
for alpha in (0.1, 0.5, 5.1):
    p = Params(gamma=2.0, omega=15.0, law=LongTailLaw(alpha=alpha, beta=0.5))
    t = time.perf_counter()
    run = simulate(initial_state(g, 0.35), p, g, periods=2000, save_every=100, average_periods=4, check=False, progress=False)
    amp = []
    for k in (300, 1000, 2000):
        # amplitude of the mean over 4 periods ending at period k, from the carried integrals
        idx = list(run.config.save_periods)
        if k - 4 in idx and k in idx:
            i0, i1 = idx.index(k - 4), idx.index(k)
            jx = (np.asarray(run.solution.integrals.jx[i1]) - np.asarray(run.solution.integrals.jx[i0])) / (4 * float(p.period))
            amp.append((k, float(convection_amplitude(streamfunction(jx, g)))))
    psi = streamfunction(mean_fields(run, 4).jx, g)
    r = np.asarray(run.solution.state.rho)
    print(alpha, "spp", run.config.steps_per_period, "amp by period", amp, "rolls", len(find_rolls(psi, g)), f"rho max {r.max():.3g} min {r.min():.3g}", f"{time.perf_counter()-t:.0f}s", flush=True)
