"""The measurements of docs/schemes.md and docs/validation/numerics.md: the cases the centred scheme cannot run, with the upwind scheme.

    python docs/scripts/robust_study.py PART OUT.json     PART in stress, fig8, gamma10, enskog, grids

Each part writes its numbers as JSON (min/max rho, mass drift, finiteness, amplitude max|psi|,
rolls, wall time). Single process, float64, the planner's step unless said.
"""

from __future__ import annotations

import json
import sys
import time

import jax

jax.config.update("jax_enable_x64", True)
import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402

from jgran import EnskogLaw, Grid, LongTailLaw, Params, initial_state  # noqa: E402
from jgran.analysis.diagnostics import convection_amplitude, find_rolls, mean_fields, streamfunction  # noqa: E402
from jgran.integrate.solve import plan, simulate, solve_batch  # noqa: E402


def summary(run, grid, t0):
    rho = np.asarray(run.solution.state.rho)
    vz = np.asarray(run.solution.state.vz)
    finite = bool(np.isfinite(rho).all() and np.isfinite(vz).all())
    mass = rho.sum(axis=(-2, -1))
    out = {
        "steps_per_period": run.config.steps_per_period, "method": run.config.method, "finite": finite,
        "rho_min": float(np.nanmin(rho)), "rho_max": float(np.nanmax(rho)),
        "mass_drift": float(np.nanmax(np.abs(mass - mass[..., :1])) / mass[..., 0].max()),
        "wall_s": round(time.perf_counter() - t0, 1),
    }
    if finite:
        psi = streamfunction(mean_fields(run, 4).jx, grid)
        out["amplitude"] = float(convection_amplitude(psi))
        rolls = find_rolls(psi, grid)
        out["rolls"] = len(rolls)
        out["roll_centres"] = [(r.x, r.z, r.sense) for r in rolls]
    return out


def one(grid, params, mean=0.35, periods=200, **kw):
    t0 = time.perf_counter()
    run = simulate(initial_state(grid, mean), params, grid, periods=periods, check=False, **kw)
    return summary(run, grid, t0)


def stress():
    """Gamma x T x mean density, omega = 1, 200 periods, 32 x 32, cutoff law: one batched solve."""
    gammas, tes, means = (2.25, 3.5, 5.0), (0.5, 2.0), (0.1, 0.35, 0.49)
    g = Grid(32, 32, scheme="upwind")
    G, T, M = (a.ravel() for a in np.meshgrid(gammas, tes, means, indexing="ij"))
    params = Params(gamma=jnp.asarray(G), te=jnp.asarray(T))
    states = jax.vmap(lambda m: initial_state(g, m))(jnp.asarray(M))
    config, dt, _ = plan(jax.tree_util.tree_map(lambda a: a[0], states), params, g, periods=200)
    t0 = time.perf_counter()
    sol = solve_batch(states, params, g, config)
    rho = np.asarray(sol.state.rho)
    wall = time.perf_counter() - t0
    rows = []
    for k in range(G.size):
        r = rho[k]
        m = r.sum(axis=(-2, -1))
        rows.append({"gamma": G[k], "te": T[k], "mean": M[k], "finite": bool(np.isfinite(r).all()),
                     "rho_min": float(r.min()), "rho_max": float(r.max()), "mass_drift": float(np.max(np.abs(m - m[0])) / m[0])})
    return {"steps_per_period": config.steps_per_period, "method": config.method, "wall_s": round(wall, 1), "cases": rows}


def fig8():
    g = Grid(32, 32, scheme="upwind")
    out = {}
    for omega in (1.0, 15.0):
        for alpha in (0.1, 0.5, 5.1):
            p = Params(gamma=2.0, omega=omega, law=LongTailLaw(alpha=alpha, beta=0.5))
            out[f"alpha={alpha} omega={omega}"] = one(g, p, periods=300)
            print(alpha, omega, out[f"alpha={alpha} omega={omega}"], flush=True)
    return out


def gamma10():
    g = Grid(32, 32, scheme="upwind")
    return {f"gamma={gm}": one(g, Params(gamma=gm), periods=300) for gm in (6.5, 8.0, 10.0)}


def enskog():
    """The Enskog law at the default Gamma: both schemes at mean 0.35, then the upwind scheme at
    other fills and with voids=True; when the first non-finite snapshot comes and rho_max before it."""
    law = EnskogLaw()
    out = {"V0": {str(r): float(law(r)) for r in (0.0, 0.2, 0.269, 0.35, 0.6, 0.9, 0.99)}}
    for scheme, mean, voids in (("centred", 0.35, False), ("upwind", 0.35, False), ("upwind", 0.2, False),
                                ("upwind", 0.1, False), ("upwind", 0.35, True)):
        g = Grid(32, 32, scheme=scheme)
        t0 = time.perf_counter()
        try:
            run = simulate(initial_state(g, mean), Params(gamma=2.25, law=EnskogLaw(voids=voids)), g, periods=20, check=False)
        except ValueError as e:  # refused before computing
            out[f"{scheme} mean={mean} voids={voids}"] = {"refused": str(e)}
            continue
        rho = np.asarray(run.solution.state.rho)
        ok = np.isfinite(rho).all(axis=(1, 2)) & (rho > 0).all(axis=(1, 2))
        bad = None if ok.all() else int(np.argmin(ok))
        out[f"{scheme} mean={mean} voids={voids}"] = {
            "ok": bool(ok.all()), "first_bad_saved_period": bad,
            "rho_max_by_period": [float(np.nanmax(r)) for r in rho[: (bad or len(rho)) + 1][:8]],
            "rho_min": float(np.nanmin(rho)), "wall_s": round(time.perf_counter() - t0, 1)}
        print(scheme, mean, voids, out[f"{scheme} mean={mean} voids={voids}"], flush=True)
    return out


def grids():
    out = {}
    for n in (32, 64, 128):
        for scheme in ("centred", "upwind"):
            g = Grid(n, n, dx=32.0 / n, scheme=scheme)
            out[f"{scheme} {n}"] = one(g, Params(gamma=2.25), periods=200, save_every=50)
            print(scheme, n, out[f"{scheme} {n}"], flush=True)
    return out


if __name__ == "__main__":
    part, path = sys.argv[1], sys.argv[2]
    res = {"stress": stress, "fig8": fig8, "gamma10": gamma10, "enskog": enskog, "grids": grids}[part]()
    with open(path, "w") as f:
        json.dump(res, f, indent=1, default=float)
    print(json.dumps(res, default=float)[:3000])
