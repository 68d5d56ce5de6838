"""Reference outputs of the centred scheme (3 wall kinds, integrals, the flux limit) and of both schemes with free-slip walls, to compare bitwise across a change:

    python docs/scripts/centred_reference.py before.npz   # on the old commit
    python docs/scripts/centred_reference.py after.npz    # on the new one, then compare the arrays with numpy
"""
import sys
import numpy as np
import jax
jax.config.update("jax_enable_x64", True)
from jgran import Grid
from jgran import Params
from jgran import initial_state
from jgran import simulate
from jgran import LongTailLaw
out = {}
for xb in ("no-slip", "free-slip", "periodic"):
    g = Grid(12, 10, x_boundary=xb)
    p = Params(gamma=2.25)
    s0 = initial_state(g, 0.35, noise=1e-2, seed=1)
    run = simulate(s0, p, g, periods=3, average_periods=1)
    for k in ("rho", "vx", "vz"):
        out[f"{xb}_{k}"] = np.asarray(getattr(run.solution.state, k))
    out[f"{xb}_jx"] = np.asarray(run.solution.integrals.jx)
g = Grid(12, 10, flux_limit=2.0)
run = simulate(initial_state(g, 0.2, noise=1e-2), Params(gamma=3.0, law=LongTailLaw(alpha=1.0)), g, periods=2, average_periods=1)
out["fl_rho"] = np.asarray(run.solution.state.rho)
# the upwind scheme and a free-slip plate/lid too (both schemes' wall ghosts)
for scheme in ("centred", "upwind"):
    for xb, zb in (("no-slip", "free-slip"), ("free-slip", "no-slip"), ("no-slip", "no-slip")):
        g = Grid(12, 10, x_boundary=xb, z_boundary=zb, scheme=scheme)
        run = simulate(initial_state(g, 0.35, noise=1e-2, seed=2), Params(gamma=2.25), g, periods=2, average_periods=1)
        for k in ("rho", "vx", "vz"):
            out[f"{scheme}_{xb}_{zb}_{k}"] = np.asarray(getattr(run.solution.state, k))
np.savez(sys.argv[1], **out)
print(len(out), "arrays")
