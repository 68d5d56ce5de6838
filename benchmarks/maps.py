"""Regime-map throughput: a Gamma x omega map with members at their own step (grouped, the
default) against all members at the finest member's step, side by side in one process.

    python -m benchmarks maps [--nx 16] [--periods 40]
    python -m benchmarks maps --quick          # 8^2, 4 periods

The map: 8 Γ in 0.5..8 × 5 ω in 0.5..2 (40 members), upwind/ssprk3 on the 32 x 32 box, one CPU device
per core. Both variants compiled in a first round, then two alternating timed rounds (medians):
wall time, members per second, the total steps each took and the largest amplitude difference
between them. A full run writes benchmarks/results/maps.json.
"""
from __future__ import annotations

import argparse
import sys
import time

from benchmarks import _record


def main(argv=None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    ap = argparse.ArgumentParser(prog="python -m benchmarks maps", description=__doc__.splitlines()[0])
    ap.add_argument("--nx", type=int, default=16, help="cells per side (box 32 x 32)")
    ap.add_argument("--periods", type=int, default=40)
    ap.add_argument("--quick", action="store_true", help="8^2, 4 periods; writes only to a temporary folder")
    a = ap.parse_args(argv)
    if a.quick:
        a.nx, a.periods = 8, 4

    import jgran

    jgran.use_cpu_cores()
    import numpy as np

    from jgran import Grid, Params, sweep

    nx, periods = a.nx, a.periods
    load0 = _record.load_average()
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
            res = sweep(grid, Params(), values, periods=periods, average_periods=min(4, periods), progress=False, **kw)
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
    out["max_relative_amplitude_difference"] = float(np.nanmax(np.abs(runs["grouped"].amplitude
                                                                      / runs["common"].amplitude - 1)))
    print(f"grouped {out['grouped']['wall_s_median']:.2f} s, common step {out['common']['wall_s_median']:.2f} s: "
          f"{out['speedup_vs_common']:.2f}x for a step ratio of {out['step_ratio']:.2f}")
    _record.write("maps", "maps", out, argv, quick=a.quick, load=[load0, _record.load_average()])
    return 0


if __name__ == "__main__":
    sys.exit(main())
