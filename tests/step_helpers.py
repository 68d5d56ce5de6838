"""One fixed-step run with the step an argument, for the time-order tests: one compile per method and step cap
(`jgran.integrate.solve` takes its steps per period as a static number, so one compile per step count)."""

import diffrax
import equinox as eqx
import jax

from jgran.integrate.solve import Integrals, model_term
from jgran.integrate.stepper import SOLVERS


@eqx.filter_jit
def final_state(method: str, s0, params, grid, t1: float, h, max_steps: int):
    """The state at t1 of `method` from s0 at t = 0 in steps of h (traced; method, t1, max_steps static)."""
    sol = diffrax.diffeqsolve(model_term(method), SOLVERS[method](), 0.0, t1, h, (s0, Integrals(s0.rho, s0.vx, s0.vz)),
                              args=(params, grid, h), stepsize_controller=diffrax.ConstantStepSize(),
                              saveat=diffrax.SaveAt(t1=True), max_steps=max_steps, throw=False)
    return jax.tree_util.tree_map(lambda a: a[-1], sol.ys[0])
