"""How long a user waits for the first result of the command line, first and second invocation.

    python -m benchmarks first-result [--repeats 3] [--label current] [--cases sweep,run] [--env NAME=VALUE]
    python -m benchmarks first-result --quick     # both commands on an 8 x 16 box, 4 periods, one repeat

Two commands, each as a fresh process (`python -m jgran ...`, wall time of the whole process):
- sweep: `jgran sweep --gamma 0.25:3.5:64 --nx 32 --nz 32 --periods 4` (files and the diagram);
- run:   `jgran run` (the README's command: 32², 200 periods, the file and the picture).
Each repeat gives each command a fresh, empty compilation cache (JGRAN_CACHE_DIR=a new folder):
its first invocation fills it, the second uses it. JGRAN_TIMINGS=1 makes the CLI print its own
breakdown (jgran/cli/timings.py: import, compile, plan, solve, write, draw, other) on stderr;
medians over the repeats are reported. The load average is recorded before and after: the
machine is shared, so timings are only comparable within one invocation of this script.
A full run writes benchmarks/results/first-result.json (one record per --label).
"""
import argparse
import json
import os
import shutil
import statistics
import subprocess
import sys
import tempfile
import time

from benchmarks import _record

HERE = os.path.dirname(os.path.abspath(__file__))
ROOT = os.path.dirname(HERE)
CASES = {
    "sweep": ["sweep", "--gamma", "0.25:3.5:64", "--nx", "32", "--nz", "32", "--periods", "4"],
    "run": ["run"],
}
QUICK_CASES = {
    "sweep": ["sweep", "--gamma", "0.5:1.5:4", "--nx", "8", "--nz", "16", "--periods", "4"],
    "run": ["run", "--nx", "8", "--nz", "16", "--periods", "4"],
}
TARGETS = {"sweep": {"first": 10.0, "second": 6.0}, "run": {"second": 4.0}}


def invoke(case, folder, cache, extra_env=(), cases=CASES):
    env = dict(os.environ, **dict(extra_env), JGRAN_TIMINGS="1", JGRAN_CACHE_DIR=cache,
               PYTHONPATH=os.pathsep.join([ROOT, os.environ.get("PYTHONPATH", "")]))
    out = os.path.join(folder, f"{case}.nc")
    start = time.perf_counter()
    p = subprocess.run([sys.executable, "-m", "jgran", *cases[case], "--out", out], env=env, cwd=folder,
                       capture_output=True, text=True)
    wall = time.perf_counter() - start
    if p.returncode:
        raise SystemExit(f"jgran {case} failed ({p.returncode}):\n{p.stderr[-2000:]}")
    lines = [ln for ln in p.stderr.splitlines() if ln.startswith("jgran timings: ")]
    if not lines:
        raise SystemExit(f"jgran {case} printed no timings (JGRAN_TIMINGS=1):\n{p.stderr[-2000:]}")
    return {"wall_s": round(wall, 3), **json.loads(lines[-1][len("jgran timings: "):])}


def medians(rows):
    keys = sorted({k for r in rows for k in r if isinstance(r[k], (int, float))})
    return {k: round(statistics.median(r.get(k, 0.0) for r in rows), 3) for k in keys}


def main(argv=None):
    argv = list(sys.argv[1:] if argv is None else argv)
    ap = argparse.ArgumentParser(prog="python -m benchmarks first-result", description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="both commands on an 8 x 16 box for a few periods, one "
                                                         "repeat; writes only to a temporary folder")
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--label", default="current")
    ap.add_argument("--cases", default="sweep,run")
    ap.add_argument("--env", action="append", default=[], metavar="NAME=VALUE",
                    help="an environment variable for the commands (e.g. EQX_ON_ERROR=off: an experiment, see README)")
    a = ap.parse_args(argv)
    commands = QUICK_CASES if a.quick else CASES
    if a.quick:
        a.repeats = 1
    cases = a.cases.split(",")
    extra_env = [tuple(kv.split("=", 1)) for kv in a.env]
    raw = {c: {"first": [], "second": []} for c in cases}
    load_before = os.getloadavg()
    started = time.strftime("%Y-%m-%d %H:%M:%S UTC", time.gmtime())
    for rep in range(a.repeats):
        for case in cases:  # alternating, so that a change of load hits both
            folder = tempfile.mkdtemp(prefix=f"jgran-first-{case}-")
            cache = os.path.join(folder, "cache")
            try:
                for which in ("first", "second"):
                    row = invoke(case, folder, cache, extra_env, commands)
                    raw[case][which].append(row)
                    print(f"{case} {which} #{rep + 1}: {row['wall_s']:.2f} s  {row}", flush=True)
            finally:
                shutil.rmtree(folder, ignore_errors=True)
    import jax

    result = {
        "started": started, "repeats": a.repeats, "env": dict(extra_env), "commands": {c: "jgran " + " ".join(commands[c]) for c in cases},
        "load_average_before": [round(x, 2) for x in load_before],
        "load_average_after": [round(x, 2) for x in os.getloadavg()],
        "cpus": os.cpu_count(), "python": sys.version.split()[0], "jax": jax.__version__,
        "median": {c: {w: medians(raw[c][w]) for w in raw[c]} for c in cases},
        "targets_s": {c: TARGETS[c] for c in cases},
        "raw": raw,
    }
    _record.write("first-result", a.label, result, argv, quick=a.quick,
                  load=[result["load_average_before"][0], result["load_average_after"][0]])
    keys = ("wall_s", "import_s", "compile_s", "compiles", "cache_hits", "plan_s", "solve_s", "write_s", "draw_s", "other_s")
    print(f"\nmedians of {a.repeats} ({a.label}; load {load_before[0]:.1f} -> {os.getloadavg()[0]:.1f}):")
    print("case   invocation " + " ".join(f"{k[:-2] if k.endswith('_s') else k:>9}" for k in keys))
    for c in cases:
        for w in ("first", "second"):
            m = result["median"][c][w]
            print(f"{c:6} {w:10} " + " ".join(f"{m.get(k, 0):9.2f}" if k.endswith("_s") else f"{m.get(k, 0):9g}" for k in keys))
    return 0


if __name__ == "__main__":
    sys.exit(main())
