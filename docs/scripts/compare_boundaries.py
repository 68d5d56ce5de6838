"""Does convection survive without side walls? Walled (no-slip), free-slip side walls, periodic box.

Writes docs/figures/boundaries.png and docs/figures/boundaries.json. Run from the repository root:
    .venv/bin/python docs/scripts/compare_boundaries.py
"""

import json
import time

import jax.numpy as jnp
import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import numpy as np

from jgran import Grid, Params, initial_state
from jgran.analysis.diagnostics import convection_amplitude, find_rolls, streamfunction, window_mean
from jgran import SolverConfig, choose_steps_per_period, solve_batch

PERIODS, AVG = 200, 4
GAMMAS = np.array([0.5, 1.0, 1.5, 2.0, 2.25, 2.5, 3.0, 3.5])
CASES = ("no-slip", "free-slip", "periodic")

results, psis = {}, {}
for xb in CASES:
    g = Grid(32, 32, x_boundary=xb)
    s0 = initial_state(g, 0.35, 1e-3, 0)
    p = Params(gamma=jnp.asarray(GAMMAS))
    spp, _ = choose_steps_per_period("rk3", p, g, s0)
    cfg = SolverConfig(method="rk3", periods=PERIODS, steps_per_period=spp, save_periods=(0, PERIODS - 2 * AVG, PERIODS - AVG, PERIODS))
    t = time.perf_counter()
    sol = solve_batch(s0, p, g, cfg)
    elapsed = time.perf_counter() - t
    amps, prev, rolls = [], [], []
    for k0, k1, out in ((2, 3, amps), (1, 2, prev)):
        m = window_mean(sol, k0, k1)
        out.extend(np.asarray(convection_amplitude(streamfunction(m.jx, g))).tolist())
    m = window_mean(sol, 2, 3)
    psi = np.asarray(streamfunction(m.jx, g))
    rolls = [len(find_rolls(psi[i], g)) for i in range(len(GAMMAS))]
    psis[xb] = psi[list(GAMMAS).index(2.25)]
    results[xb] = {"amplitude": amps, "amplitude_previous_window": prev, "n_rolls": rolls, "wall_s": elapsed, "steps_per_period": spp}
    print(xb, f"{elapsed:.1f} s", [f"{a:.3g}" for a in amps], rolls)

json.dump({"gamma": GAMMAS.tolist(), "periods": PERIODS, "average_periods": AVG, **results}, open("docs/figures/boundaries.json", "w"), indent=1)

fig, axes = plt.subplots(1, 4, figsize=(15, 3.6))
for xb, marker in zip(CASES, "os^"):
    axes[0].semilogy(GAMMAS, np.maximum(results[xb]["amplitude"], 1e-12), marker + "-", label=xb)
axes[0].set_xlabel("Γ")
axes[0].set_ylabel("max |ψ| (mean mass flux × length)")
axes[0].legend(title="side walls", fontsize=8)
axes[0].set_title("convection amplitude, 32 × 32, 200 periods", fontsize=9)
g = Grid(32, 32)
for ax, xb in zip(axes[1:], CASES):
    psi = psis[xb]
    lim = np.abs(psi).max() or 1.0
    ax.contourf(g.x_faces(), g.z_faces(), psi.T / lim, levels=np.linspace(-1, 1, 21), cmap="RdBu_r")
    ax.set_aspect("equal")
    ax.set_title(f"{xb}, Γ = 2.25: max|ψ| = {np.abs(psi).max():.2g}", fontsize=9)
fig.tight_layout()
fig.savefig("docs/figures/boundaries.png", dpi=90)
