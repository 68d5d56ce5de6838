"""Issue 22's sweep target: a 128² Γ sweep with rk3 against the IMEX methods, side by side.

Each method runs the same small `jgran sweep` (MEMBERS Γ on 0.25..3.5, 128², box 32 x 32,
PERIODS periods, no floor member) as a fresh process with JGRAN_TIMINGS=1, the methods
interleaved over REPEATS rounds; the solve time (compile excluded) gives the cost per
member-period, and from it the time of the 64-Γ, 200-period sweep (plus one compile).

    python benchmarks/imex_sweep.py [--members 4] [--periods 12] [--repeats 3] [--methods rk3,imex-ssp3,imex-ars232]

Writes benchmarks/imex_sweep.json. The amplitudes of each method are compared with rk3's.
"""
import argparse
import json
import os
import subprocess
import sys
import tempfile

import numpy as np


def one(method, members, periods, folder):
    out = os.path.join(folder, f"{method}.nc")
    cmd = [sys.executable, "-m", "jgran", "sweep", "--nx", "128", "--nz", "128", "--dx", "0.25",
           "--gamma", f"0.25:3.5:{members}", "--periods", str(periods), "--average-periods", "1", "--segments", "1",
           "--method", method, "--no-floor", "--no-progress", "--no-plot", "--out", out]
    env = dict(os.environ, JGRAN_TIMINGS="1", JGRAN_CACHE_DIR="off")
    proc = subprocess.run(cmd, capture_output=True, text=True, env=env, check=True)
    line = [s for s in proc.stderr.splitlines() + proc.stdout.splitlines() if s.startswith("jgran timings:")][-1]
    timings = json.loads(line.split(":", 1)[1])
    with open(os.path.join(folder, f"{method}.json")) as f:
        js = json.load(f)
    return timings, js


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--members", type=int, default=4)
    ap.add_argument("--periods", type=int, default=12)
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--methods", default="rk3,imex-ssp3,imex-ars232")
    ap.add_argument("--json", default=os.path.join(os.path.dirname(__file__), "imex_sweep.json"))
    a = ap.parse_args()
    methods = a.methods.split(",")
    load = [os.getloadavg()[0]]
    solve = {m: [] for m in methods}
    compile_s = {m: [] for m in methods}
    amps, steps = {}, {}
    with tempfile.TemporaryDirectory() as folder:
        for r in range(a.repeats):
            for m in methods:
                t, js = one(m, a.members, a.periods, folder)
                solve[m].append(t["solve_s"])
                compile_s[m].append(t["compile_s"])
                amps[m] = np.array([x["amplitude"] for x in js["members"]])
                steps[m] = js["steps_per_period"]
                print(f"round {r}: {m}: solve {t['solve_s']:.2f} s, compile {t['compile_s']:.2f} s", flush=True)
            load.append(os.getloadavg()[0])
    rows = []
    base = np.median(solve[methods[0]])
    for m in methods:
        med = float(np.median(solve[m]))
        per = med / (a.members * a.periods)
        rows.append({"method": m, "steps_per_period": steps[m], "solve_s": solve[m], "solve_median_s": med,
                     "s_per_member_period": per, "speedup": base / med, "compile_median_s": float(np.median(compile_s[m])),
                     "estimated_64x200_s": per * 64 * 200 + float(np.median(compile_s[m])),
                     "amplitude_rel_diff_max": float(np.max(np.abs(amps[m] / amps[methods[0]] - 1)))})
        print(f"{m:12s} {steps[m]} steps/period: solve median {med:.2f} s ({per * 1e3:.0f} ms per member-period), "
              f"{base / med:.2f}x {methods[0]}; 64 x 200 periods ≈ {rows[-1]['estimated_64x200_s'] / 60:.1f} min; "
              f"amplitudes within {rows[-1]['amplitude_rel_diff_max']:.1e} of {methods[0]}")
    out = {"members": a.members, "periods": a.periods, "repeats": a.repeats, "grid": [128, 128], "dx": 0.25,
           "load_average": load, "rows": rows}
    with open(a.json, "w") as f:
        json.dump(out, f, indent=1)
    print("load average", load)


if __name__ == "__main__":
    main()
