"""float32 against float64 (docs/precision.md): the same runs in both precisions, compared.

    python docs/scripts/precision_study.py [OUT.json]

Each precision runs in its own subprocess (JAX's x64 switch is per process): the default
case at Gamma = 1, 2.25, 3.5 and the long tail (alpha = 0.5, beta = 0.5) at Gamma = 2, 200
periods on 32 x 32, centred scheme, rk3. Reported per case: max|psi| in each precision and
its relative difference, the largest difference of the period-mean density and mass flux
(relative to their maxima), the mass drift of each, and the roll counts.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
import tempfile
import time

CASES = {
    "cutoff Gamma=1": dict(gamma=1.0),
    "cutoff Gamma=2.25": dict(gamma=2.25),
    "cutoff Gamma=3.5": dict(gamma=3.5),
    "longtail alpha=0.5 Gamma=2": dict(gamma=2.0, law="longtail"),
}


def child(precision: str, path: str) -> None:
    import jgran

    jgran.set_precision(precision)
    import numpy as np

    from jgran import Grid, LongTailLaw, Params, initial_state
    from jgran import convection_amplitude, find_rolls, mean_fields, streamfunction
    from jgran import simulate

    g = Grid(32, 32)
    out = {}
    for name, case in CASES.items():
        law = LongTailLaw(alpha=0.5, beta=0.5) if case.get("law") == "longtail" else None
        t0 = time.perf_counter()
        run = simulate(initial_state(g, 0.35), Params(gamma=case["gamma"], law=law), g, periods=200, save_every=50,
                       progress=False)
        m = mean_fields(run, 4)
        psi = streamfunction(m.jx, g)
        rho = np.asarray(run.solution.state.rho, dtype=np.float64)
        mass = rho.sum(axis=(-2, -1))
        out[name] = {"rho_mean": np.asarray(m.rho, np.float64).tolist(), "jx_mean": np.asarray(m.jx, np.float64).tolist(),
                     "jz_mean": np.asarray(m.jz, np.float64).tolist(), "amplitude": float(convection_amplitude(psi)),
                     "rolls": len(find_rolls(psi, g)), "mass_drift": float(np.max(np.abs(mass - mass[0])) / mass[0]),
                     "wall_s": time.perf_counter() - t0}
    out["gradient"] = fit_gradient()
    with open(path, "w") as f:
        json.dump(out, f)


def fit_gradient():
    """d/d(beta, rho_c) of a fit's loss: the squared misfit of the period-mean density (last 4 of 20
    periods, 16 x 16) to data made at beta = 0.7, rho_c = 0.49, taken at the defaults."""
    import jax
    import jax.numpy as jnp

    from jgran import CutoffLaw, Grid, Params, initial_state
    from jgran.integrate.solve import SolverConfig, solve_jit

    g = Grid(16, 16, dx=2.0)
    s0 = initial_state(g, 0.35)
    cfg = SolverConfig(method="rk3", periods=20, steps_per_period=26, save_periods=(0, 16, 20))

    def rho_mean(beta, rho_c):
        sol = solve_jit(s0, Params(law=CutoffLaw(rho_c=rho_c, beta=beta)), g, cfg)
        return (sol.integrals.rho[2] - sol.integrals.rho[1]) / (4 * 2 * jnp.pi)

    data = rho_mean(0.7, 0.49)

    def loss(beta, rho_c):
        return jnp.sum((rho_mean(beta, rho_c) - data) ** 2)

    gb, gr = jax.grad(loss, argnums=(0, 1))(2.0 / 3.0, 0.501)
    return {"dloss_dbeta": float(gb), "dloss_drho_c": float(gr), "loss": float(loss(2.0 / 3.0, 0.501))}


def main(path_out=None):
    import numpy as np

    res = {}
    with tempfile.TemporaryDirectory() as d:
        for prec in ("float64", "float32"):
            p = os.path.join(d, prec + ".json")
            subprocess.run([sys.executable, __file__, "--child", prec, p], check=True,
                           env={**os.environ, "JGRAN_CPU_DEVICES": "1"})
            res[prec] = json.load(open(p))
    table = {}
    ga, gb = res["float64"]["gradient"], res["float32"]["gradient"]
    table["fit gradient"] = {k: {"float64": ga[k], "float32": gb[k], "rel_diff": abs(gb[k] - ga[k]) / abs(ga[k])} for k in ga}
    for name in CASES:
        a, b = res["float64"][name], res["float32"][name]

        def rel(k):
            x, y = np.asarray(a[k]), np.asarray(b[k])
            return float(np.max(np.abs(x - y)) / np.max(np.abs(x)))

        table[name] = {
            "amplitude_float64": a["amplitude"], "amplitude_float32": b["amplitude"],
            "amplitude_rel_diff": abs(b["amplitude"] - a["amplitude"]) / a["amplitude"],
            "rho_mean_rel_diff": rel("rho_mean"), "jx_mean_rel_diff": rel("jx_mean"), "jz_mean_rel_diff": rel("jz_mean"),
            "mass_drift_float64": a["mass_drift"], "mass_drift_float32": b["mass_drift"],
            "rolls_float64": a["rolls"], "rolls_float32": b["rolls"],
            "wall_s_float64": a["wall_s"], "wall_s_float32": b["wall_s"],
        }
    print(json.dumps(table, indent=1))
    if path_out:
        with open(path_out, "w") as f:
            json.dump(table, f, indent=1)


if __name__ == "__main__":
    if len(sys.argv) > 1 and sys.argv[1] == "--child":
        child(sys.argv[2], sys.argv[3])
    else:
        main(sys.argv[1] if len(sys.argv) > 1 else None)
