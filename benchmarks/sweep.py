"""`jgran sweep` against one library `solve_batch` call of the same work, side by side; float32 against float64.

    python -m benchmarks sweep [--rounds 3] [--members 64] [--periods 200] [--variants a,b,...]
    python -m benchmarks sweep --inproc 2 float32 --periods 100    # lib, cli, cli --segments 1 in one process
    python -m benchmarks sweep --quick                             # 8 members, 4 periods, float32, one round

The work: 64 Γ × 32² × 200 periods, rk3 at the planned steps (26 per period), float64 and float32.
Variants, each in a fresh process, alternated round by round (medians over the rounds):

- `lib-1dev-<prec>`: one `solve_batch` call (default layout: lanes) on one CPU device (XLA's own
  threads), compiled in a first call, then timed (`np.asarray` of the result included);
- `lib-2dev-<prec>`: the same, split over one CPU device per core (`devices=jax.local_devices()`);
- `libvmap-<N>dev-<prec>`: the same with every Params leaf batched (what `sweep` builds): the vmap layout;
- `old-<N>dev-<prec>`: the CLI of the copy of jgran at `--before` (before the change);
- `cli-<N>dev-<prec>`: `python -m jgran sweep --gamma 0.5:4.0:64 --periods 200 --no-plot --no-floor
  --no-progress` with `JGRAN_CPU_DEVICES=<N>` (`cores` for 2) and `JGRAN_TIMINGS=1`: its `solve_s`
  (compile excluded) and its whole wall time (`total_s`, compile from the persistent cache).

Throughput: cells × members × steps / seconds. The machine load (`/proc/loadavg`) is recorded
before and after every run. `--worker lib DEVICES PREC` runs one library variant (used internally).
A full run writes benchmarks/results/sweep.json (part `fresh-processes`, or `inproc`).
"""
from __future__ import annotations

import argparse
import json
import os
import re
import resource
import subprocess
import sys
import tempfile
import time

from benchmarks import _record

HERE = os.path.dirname(os.path.abspath(__file__))
ROOT = os.path.dirname(HERE)


def load() -> str:
    with open("/proc/loadavg") as f:
        return " ".join(f.read().split()[:3])


def worker(devices: int, prec: str, members: int, periods: int, vmap: bool = False) -> dict:
    import jgran

    if devices > 1:
        jgran.use_cpu_cores(devices)
    jgran.set_precision(prec)
    import jax
    import numpy as np

    from jgran import Grid, Params
    from jgran.apps.sweep import batched_params, batched_state, member_table
    from jgran.integrate.solve import SolverConfig, planned_steps, solve_batch

    grid = Grid(32, 32)
    _, _, per = member_table({"gamma": np.linspace(0.5, 4.0, members)})
    # what a user writes: only Γ batched (one clock: the lanes layout); --vmap: every leaf batched (vmap layout)
    bp = batched_params(Params(), per, members) if vmap else Params(gamma=np.asarray(per["gamma"]))
    bs = batched_state(grid, None, per, members, 0.35, 1e-3, 0)
    spp, _ = planned_steps("rk3", bp, grid, bs, None, periods)
    cfg = SolverConfig(method="rk3", periods=periods, steps_per_period=spp, save_periods=(0, periods - 4, periods))
    devs = jax.local_devices() if devices > 1 else None

    def run():
        return np.asarray(solve_batch(bs, bp, grid, cfg, devices=devs).state.rho)

    t = time.perf_counter()
    run()
    compile_run = time.perf_counter() - t
    t = time.perf_counter()
    run()
    return {"solve_s": time.perf_counter() - t, "first_call_s": compile_run, "steps_per_period": int(spp),
            "devices": len(jax.local_devices()), "dtype": str(bs.rho.dtype)}


def inproc(devices: int, prec: str, members: int, periods: int, rounds: int, variants: list) -> dict:
    """In one process (one device count, one precision): the library call, the CLI's `main` (its solve_s
    from JGRAN_TIMINGS), the CLI with the vmap layout (every Params leaf batched: each member on its own clock) and the CLI with one
    segment (`cli-1seg`: no per-segment round trips), alternated."""
    import contextlib
    import io

    os.environ["JGRAN_TIMINGS"] = "1"
    import jgran

    if devices > 1:
        jgran.use_cpu_cores(devices)
    jgran.set_precision(prec)
    import jax
    import numpy as np

    import jgran.apps.sweep.run as sweep_run
    from jgran import Grid, Params
    from jgran.cli import main as cli_main
    from jgran.integrate.solve import SolverConfig, planned_steps, solve_batch

    grid = Grid(32, 32)
    gammas = np.linspace(0.5, 4.0, members)
    bp = Params(gamma=gammas)
    from jgran.apps.sweep import batched_state, member_table

    _, _, per = member_table({"gamma": gammas})
    bs = batched_state(grid, None, per, members, 0.35, 1e-3, 0)
    spp, _ = planned_steps("rk3", bp, grid, bs, None, periods)
    cfg = SolverConfig(method="rk3", periods=periods, steps_per_period=spp, save_periods=(0, periods - 4, periods))
    devs = jax.local_devices() if devices > 1 else None
    tmp = tempfile.mkdtemp(prefix="jgran-sweep-speed-")
    args = ["sweep", "--gamma", f"0.5:4.0:{members}", "--periods", str(periods), "--precision", prec, "--no-plot",
            "--no-floor", "--no-progress", "--out", os.path.join(tmp, "s.nc")]
    shared = sweep_run.shared_leaves

    def run(v):
        if v == "lib":
            t = time.perf_counter()
            np.asarray(solve_batch(bs, bp, grid, cfg, devices=devs).state.rho)
            return time.perf_counter() - t
        return run_cli(v)

    def run_cli(v):
        sweep_run.shared_leaves = (lambda p: p) if v == "cli-vmap" else shared
        err = io.StringIO()
        try:
            with contextlib.redirect_stdout(io.StringIO()), contextlib.redirect_stderr(err):
                assert cli_main(args + (["--segments", "1"] if v == "cli-1seg" else [])) == 0
        finally:
            sweep_run.shared_leaves = shared
        return json.loads(re.search(r"jgran timings: (\{.*\})", err.getvalue()).group(1))["solve_s"]

    times = {v: [] for v in variants}
    cpu = {v: [] for v in variants}  # process CPU seconds of the whole call (CLI: parse to files written)
    loads = []
    for r in range(rounds + 1):  # round 0 compiles
        for v in variants:
            before = load()
            c = time.process_time()
            t = run(v)
            c = time.process_time() - c
            if r:
                times[v].append(t)
                cpu[v].append(c)
                loads.append((before, load()))
            print(r, devices, prec, v, f"{t:.2f} s", f"cpu {c:.2f} s", f"load {before}", file=sys.stderr, flush=True)
    med = {v: float(np.median(x)) for v, x in times.items()}
    med_cpu = {v: float(np.median(x)) for v, x in cpu.items()}
    return {"devices": len(jax.local_devices()), "precision": prec, "steps_per_period": int(spp), "times_s": times,
            "cpu_s": cpu, "median_s": med, "median_cpu_s": med_cpu, "loads": loads,
            "cli_over_lib_throughput": med["lib"] / med["cli"] if "lib" in med and "cli" in med else None,
            "cli_over_lib_by_cpu": med_cpu["lib"] / med_cpu["cli"] if "lib" in med_cpu and "cli" in med_cpu else None}


def cli(devices: str, prec: str, members: int, periods: int, tmp: str, root: str = ROOT) -> dict:
    env = dict(os.environ, PYTHONPATH=root, JGRAN_TIMINGS="1", JGRAN_CPU_DEVICES=devices)
    cmd = [sys.executable, "-m", "jgran", "sweep", "--gamma", f"0.5:4.0:{members}", "--periods", str(periods),
           "--precision", prec, "--no-plot", "--no-floor", "--no-progress", "--out", os.path.join(tmp, "s.nc")]
    # cwd=root: `python -m` puts the working folder first on sys.path, before PYTHONPATH
    p = subprocess.run(cmd, env=env, capture_output=True, text=True, check=True, cwd=root)
    m = re.search(r"jgran timings: (\{.*\})", p.stderr)
    t = json.loads(m.group(1))
    return {"solve_s": t["solve_s"], "total_s": t["total_s"], "compile_s": t["compile_s"], "timings": t}


def main(argv=None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    ap = argparse.ArgumentParser(prog="python -m benchmarks sweep", description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="8 members, 4 periods, float32, library and CLI on "
                    "2 devices, one round; writes only to a temporary folder")
    ap.add_argument("--rounds", type=int, default=3)
    ap.add_argument("--members", type=int, default=64)
    ap.add_argument("--periods", type=int, default=200)
    ap.add_argument("--variants", default="lib-1dev,lib-2dev,cli-2dev,cli-1dev")
    ap.add_argument("--precisions", default="float64,float32")
    ap.add_argument("--label", default="", help="the record's part is fresh-processes-LABEL (default: fresh-processes)")
    ap.add_argument("--before", default=None, help="a copy of jgran before the change: variants old-<N>dev run its CLI")
    ap.add_argument("--worker", nargs=2, metavar=("DEVICES", "PREC"))
    ap.add_argument("--vmap", action="store_true", help=argparse.SUPPRESS)
    ap.add_argument("--inproc", nargs=2, metavar=("DEVICES", "PREC"),
                    help="one process: lib, cli (and cli-vmap) alternated over --rounds (after a compile round)")
    ap.add_argument("--inproc-variants", default="lib,cli,cli-vmap")
    a = ap.parse_args(argv)
    if a.worker:
        print("RESULT " + json.dumps(worker(int(a.worker[0]), a.worker[1], a.members, a.periods, a.vmap)), flush=True)
        return 0
    if a.quick:
        a.members, a.periods, a.rounds, a.variants, a.precisions = 8, 4, 1, "lib-2dev,cli-2dev", "float32"
        a.inproc_variants = a.inproc_variants if a.inproc else None
    load0 = _record.load_average()
    if a.inproc:
        if a.quick:
            a.inproc_variants = "lib,cli"
        res = inproc(int(a.inproc[0]), a.inproc[1], a.members, a.periods, a.rounds, a.inproc_variants.split(","))
        print("RESULT " + json.dumps(res), flush=True)
        _record.write("sweep", f"inproc-{a.inproc[0]}dev-{a.inproc[1]}", res, argv, quick=a.quick,
                      load=[load0, _record.load_average()])
        return 0
    import numpy as np

    tmp = tempfile.mkdtemp(prefix="jgran-sweep-speed-")
    names = [f"{v}-{p}" for p in a.precisions.split(",") for v in a.variants.split(",")]
    runs = {n: [] for n in names}
    for r in range(a.rounds):
        for n in names:
            kind, dev, prec = n.split("-")
            before = load()
            ru = resource.getrusage(resource.RUSAGE_CHILDREN)
            if kind in ("lib", "libvmap"):
                p = subprocess.run(_record.worker_cmd("sweep") + ["--worker", dev[0], prec, "--members",
                                   str(a.members), "--periods", str(a.periods)] + (["--vmap"] if kind == "libvmap" else []),
                                   env=_record.worker_env(), cwd=ROOT, capture_output=True, text=True, check=True)
                res = json.loads(p.stdout.split("RESULT ", 1)[1])
            else:
                res = cli("cores" if dev == "2dev" else "1", prec, a.members, a.periods, tmp,
                          a.before if kind == "old" else ROOT)
            ru1 = resource.getrusage(resource.RUSAGE_CHILDREN)
            res["process_cpu_s"] = (ru1.ru_utime - ru.ru_utime) + (ru1.ru_stime - ru.ru_stime)  # the whole process
            res["load_before"], res["load_after"] = before, load()
            runs[n].append(res)
            print(r, n, f"solve {res['solve_s']:.2f} s", f"total {res.get('total_s', float('nan')):.2f} s",
                  f"cpu {res['process_cpu_s']:.2f} s", f"(load {before} -> {res['load_after']})", flush=True)
    cells_steps = 32 * 32 * a.members * a.periods * 26
    med = {n: float(np.median([x["solve_s"] for x in v])) for n, v in runs.items()}
    summary = {n: {"median_solve_s": m, "Mcell_steps_per_s": cells_steps / m / 1e6} for n, m in med.items()}
    for n in names:
        summary[n]["median_process_cpu_s"] = float(np.median([x["process_cpu_s"] for x in runs[n]]))
        if not n.startswith("lib"):
            summary[n]["median_total_s"] = float(np.median([x["total_s"] for x in runs[n]]))
    out = {"label": a.label,
           "work": {"members": a.members, "periods": a.periods, "grid": "32x32", "method": "rk3", "steps_per_period": 26},
           "rounds": a.rounds, "runs": runs, "summary": summary}
    print(json.dumps(summary, indent=1))
    part = "fresh-processes" + (f"-{a.label}" if a.label else "")  # a label keeps its own record
    _record.write("sweep", part, out, argv, quick=a.quick, load=[load0, _record.load_average()])
    return 0


if __name__ == "__main__":
    sys.exit(main())
