"""The centred and the upwind (robust) scheme side by side, one invocation (issue 13).

Workload: 64 values of Gamma in 0.25-3.5 on the 32 x 32 box, float64, each scheme with its
default method and the step its planner chooses. Per scheme, in its own subprocess (own peak
memory): steps per period, cell-steps/s of `solve_batch` (compile excluded, median of
`--repeats` calls of `--periods` periods), the 200-period sweep time extrapolated from it, and
peak RSS. The schemes' subprocesses alternate over `--rounds` rounds (centred, upwind, centred,
upwind, ...), so a change of machine load falls on both; each scheme's numbers are from its
round with the median time, and every round's median is kept in the JSON.

    python benchmarks/schemes.py [--periods 10] [--repeats 3] [--rounds 2] [--json benchmarks/schemes.json]
"""

from __future__ import annotations

import argparse
import json
import os
import resource
import statistics
import subprocess
import sys
import time


def measure(scheme: str, periods: int, repeats: int) -> dict:
    import jax

    jax.config.update("jax_enable_x64", True)
    import jax.numpy as jnp
    import numpy as np

    from jgran import Grid, Params, initial_state
    from jgran import plan, solve_batch

    g = Grid(32, 32, scheme=scheme)
    gammas = jnp.linspace(0.25, 3.5, 64)
    params = Params(gamma=gammas)
    s0 = initial_state(g, 0.35)
    config, dt, _ = plan(s0, params, g, periods=periods, average_periods=1, save_every=periods)
    t0 = time.perf_counter()
    jax.block_until_ready(solve_batch(s0, params, g, config))
    first = time.perf_counter() - t0
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        sol = jax.block_until_ready(solve_batch(s0, params, g, config))
        times.append(time.perf_counter() - t0)
    med = statistics.median(times)
    steps = periods * config.steps_per_period
    rho = np.asarray(sol.state.rho)
    return {
        "scheme": scheme, "method": config.method, "steps_per_period": config.steps_per_period, "dt": dt,
        "median_s": med, "times_s": times, "compile_s": first - med,
        "cell_steps_per_s": 64 * 32 * 32 * steps / med,
        "sweep_200_periods_s": med * 200 / periods,
        "finite": bool(np.isfinite(rho).all()), "rho_min": float(rho.min()),
        "peak_rss_mb": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024,
    }


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--periods", type=int, default=10)
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--rounds", type=int, default=2, help="alternating rounds of the two subprocesses")
    ap.add_argument("--json", default=os.path.join(os.path.dirname(__file__), "schemes.json"))
    ap.add_argument("--child", default=None, help=argparse.SUPPRESS)
    a = ap.parse_args()
    if a.child:
        print(json.dumps(measure(a.child, a.periods, a.repeats)))
        return
    rounds = {"centred": [], "upwind": []}
    for _ in range(a.rounds):
        for scheme in rounds:
            out = subprocess.run([sys.executable, __file__, "--child", scheme, "--periods", str(a.periods),
                                  "--repeats", str(a.repeats)], capture_output=True, text=True, check=True)
            rounds[scheme].append(json.loads(out.stdout.strip().splitlines()[-1]))
    rows = {}
    for scheme, runs in rounds.items():
        ranked = sorted(runs, key=lambda r: r["median_s"])
        rows[scheme] = dict(ranked[(len(ranked) - 1) // 2], round_medians_s=[r["median_s"] for r in runs])
    c, u = rows["centred"], rows["upwind"]
    rows["ratios_upwind_over_centred"] = {
        "steps_per_period": u["steps_per_period"] / c["steps_per_period"],
        "time_per_step": (u["median_s"] / u["steps_per_period"]) / (c["median_s"] / c["steps_per_period"]),
        "sweep_time": u["sweep_200_periods_s"] / c["sweep_200_periods_s"],
        "peak_rss": u["peak_rss_mb"] / c["peak_rss_mb"],
    }
    rows["load_avg"] = os.getloadavg()
    with open(a.json, "w") as f:
        json.dump(rows, f, indent=1)
    print("| scheme | method | steps/period | cell-steps/s | 200-period sweep (s) | compile (s) | peak RSS (MB) |")
    print("|---|---|---|---|---|---|---|")
    for k in ("centred", "upwind"):
        r = rows[k]
        print(f"| {k} | {r['method']} | {r['steps_per_period']} | {r['cell_steps_per_s'] / 1e6:.1f} M | "
              f"{r['sweep_200_periods_s']:.1f} | {r['compile_s']:.1f} | {r['peak_rss_mb']:.0f} |")
    print("upwind / centred:", {k: round(v, 2) for k, v in rows["ratios_upwind_over_centred"].items()})


if __name__ == "__main__":
    main()
