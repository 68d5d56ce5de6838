"""A roofline for jgran's step (issue 34, item 1): XLA's own count of flops and bytes per cell-step,
the achieved GFLOP/s and GB/s, against this CPU's peak; and where the time of a step goes.

    python benchmarks/roofline.py [--grids 32,64,128,256] [--periods 2] [--repeats 3] [--no-profile]
                                  [--out benchmarks/roofline.json]

For each scheme (centred with rk3, upwind with ssprk3: each scheme's default method), float64 and
float32, and each grid n × n:

- **cost**: `jax.jit(step).lower(...).compile().cost_analysis()` of ONE Runge-Kutta step of the
  model's right-hand side with its carried integrals (`jgran.integrate.solve.vector_field`), the
  stages unrolled (`jgran.integrate.stepper.rk_step`: no loop, so XLA counts every stage; a while
  loop's body would be counted once whatever its trip count). "flops" are XLA's (a transcendental
  counted apart), "bytes" the bytes every kernel reads and writes (an upper bound on memory
  traffic: at these sizes much of it stays in cache);
- **time**: `solve_batch` (jgran's looped solver, the lanes layout, one device with XLA's
  threads) over `--periods` periods, compiled first, best of `--repeats` runs; members per run
  64 × (32 / n)², at least 1, so that every grid steps about the same number of cells;
- achieved GFLOP/s = flops per cell-step × cell-steps / s, likewise GB/s, and the fraction of peak;
- **profile** (32², 64 members): per-kernel time of the compiled solve under `jax.profiler`
  (`hlo_profile.kernel_profile`), grouped: kernels holding exp/log/pow (the law), copies and
  transposes, the other fusions (stencils and stage updates).

The peak: two cores × clock × FMA units × vector lanes × 2 flops (stated in the JSON, from
`/proc/cpuinfo`'s flags and clock). Writes `--out` with the machine, versions and date.
"""
from __future__ import annotations

import argparse
import datetime
import json
import os
import platform
import re
import sys
import time
from collections import Counter

HERE = os.path.dirname(os.path.abspath(__file__))


def cpu_info() -> dict:
    with open("/proc/cpuinfo") as f:
        text = f.read()
    model = re.search(r"model name\s*:\s*(.*)", text).group(1)
    mhz = float(re.search(r"cpu MHz\s*:\s*([\d.]+)", text).group(1))
    flags = set(re.search(r"flags\s*:\s*(.*)", text).group(1).split())
    family = int(re.search(r"cpu family\s*:\s*(\d+)", text).group(1))
    cores = len(os.sched_getaffinity(0))
    fma = 2  # FMA pipes per core on Zen 2-5 (and Intel since Haswell)
    avx512 = "avx512f" in flags
    ghz = mhz / 1e3

    def peak(bits, dtype_bits):
        return cores * ghz * fma * (bits // dtype_bits) * 2

    return {"model": model, "cpu_family": family, "mhz": mhz, "cores": cores, "fma": "fma" in flags,
            "avx2": "avx2" in flags, "avx512f": avx512,
            "peak_rule": "cores x GHz x 2 FMA pipes x lanes x 2 flops (the nominal clock of /proc/cpuinfo; no turbo)",
            "peak_gflops_avx2": {"float64": peak(256, 64), "float32": peak(256, 32)},
            "peak_gflops_avx512": {"float64": peak(512, 64), "float32": peak(512, 32)} if avx512 else None}


def setup(n, batch, scheme):
    import jax
    import jax.numpy as jnp

    import jgran

    grid = jgran.Grid(n, n, scheme=scheme)
    s0 = jgran.initial_state(grid, mean_density=0.35, noise=1e-3, seed=0)
    params = jgran.Params(gamma=jnp.linspace(0.5, 4.0, batch)) if batch > 1 else jgran.Params(gamma=2.0)
    state_b = jax.tree_util.tree_map(lambda a: jnp.broadcast_to(a, (batch,) + a.shape) + 0.0, s0) if batch > 1 else s0
    return grid, s0, params, state_b


def step_cost(n, batch, scheme, method):
    """XLA's cost analysis of one unrolled RK step (lanes layout: the batch last), per cell-step."""
    import jax
    import jax.numpy as jnp

    from jgran.integrate.solve import Integrals, vector_field
    from jgran.integrate.stepper import rk_step

    grid, s0, params, _ = setup(n, batch, scheme)
    lanes = (lambda a: jnp.broadcast_to(a[..., None], a.shape + (batch,)) + 0.0) if batch > 1 else (lambda a: a)
    state = jax.tree_util.tree_map(lanes, s0)
    dt = 2 * jnp.pi / 26
    ints = Integrals(rho=state.rho * 0, jx=state.vx * 0, jz=state.vz * 0)

    def step(y, params):
        return rk_step(lambda t, yy: vector_field(t, yy, (params, grid, dt)), 0.3, y, dt, method)

    compiled = jax.jit(step).lower((state, ints), params).compile()
    ca = compiled.cost_analysis()
    ca = ca[0] if isinstance(ca, (list, tuple)) else ca
    cells = n * n * batch
    text = compiled.as_text()
    fusions = len(re.findall(r"^\s*(?:ROOT )?%?[\w.\-]+ = \S+ fusion\(", text, re.M))
    return {"flops_per_cell_step": ca.get("flops", 0.0) / cells,
            "transcendentals_per_cell_step": ca.get("transcendentals", 0.0) / cells,
            "bytes_per_cell_step": ca.get("bytes accessed", 0.0) / cells,
            "fusions_per_step": fusions}


def step_time(n, batch, scheme, method, periods, repeats):
    """Seconds per step of jgran's compiled solve (lanes layout, one device), best of `repeats`."""
    import jax
    import numpy as np

    from jgran.integrate.solve import SolverConfig, solve_batch, solve

    grid, s0, params, state_b = setup(n, batch, scheme)
    spp = 26
    cfg = SolverConfig(method=method, periods=periods, steps_per_period=spp, save_periods=(0, periods))
    if batch > 1:
        def run():
            return np.asarray(solve_batch(state_b, params, grid, cfg).state.rho)
    else:
        import equinox as eqx

        f = eqx.filter_jit(lambda s, p: solve(s, p, grid, cfg))

        def run():
            return np.asarray(f(s0, params).state.rho)
    run()
    best = []
    for _ in range(repeats):
        t = time.perf_counter()
        run()
        best.append(time.perf_counter() - t)
    del jax
    return min(best) / (periods * spp), float(np.median(best)) / (periods * spp)


def profile(scheme, method, steps_periods=2):
    """Per-kernel time of the compiled 32² × 64 solve, grouped by what the kernel computes."""
    import jax
    import numpy as np

    sys.path.insert(0, HERE)
    from hlo_profile import kernel_profile

    from jgran.integrate.solve import SolverConfig, _solve_batch_jit

    grid, _, params, state_b = setup(32, 64, scheme)
    cfg = SolverConfig(method=method, periods=steps_periods, steps_per_period=26, save_periods=(0, steps_periods))
    args = (state_b, params, grid, cfg, 0.0, None, None)
    compiled = _solve_batch_jit.lower(*args).compile()
    text = getattr(compiled, "compiled", compiled).as_text()  # equinox wraps jax's Compiled
    rep = kernel_profile(lambda *a: _solve_batch_jit(*a).state.rho, args, text, steps_periods * 26, top=400)
    groups = Counter()
    for row in rep["top"]:
        tr = row["transcendentals"]
        name = row["kernel"]
        if any(k in tr for k in ("exponential", "log", "power", "exp", "pow", "log-plus-one")):
            g = "law: fusions with exp/log/pow"
        elif "copy" in name or "transpose" in name:
            g = "copies and transposes"
        elif "pad" in name:
            g = "pads (wall ghost faces, unfused)"
        elif "fusion" in name:
            g = "other fusions (stencils, stage updates, integrals)"
        else:
            g = "the rest (small unfused ops, loop control)"
        groups[g] += row["us_per_step"]
    del np, jax
    total = rep["total_us_per_step"]
    return {"total_us_per_step": total, "kernels": rep["kernels"],
            "groups_us_per_step": dict(groups.most_common()),
            "groups_share": {k: v / total for k, v in groups.most_common()} if total else {},
            "top": rep["top"][:12]}


def vector_width(prec: str) -> dict:
    """Which vector registers XLA's code of the step uses: compile the 32² × 64 step with
    `--xla_dump_to` in a child process and count xmm/ymm/zmm operands and FMAs in its object files
    (objdump). XLA emitting ymm only means the AVX2 peak is the ceiling of its code."""
    import glob
    import shutil
    import subprocess
    import tempfile

    if not shutil.which("objdump"):
        return {"note": "objdump not found"}
    d = tempfile.mkdtemp(prefix="jgran-roofline-dump-")
    env = dict(os.environ, XLA_FLAGS=f"--xla_dump_to={d}", PYTHONPATH=os.path.dirname(HERE))
    code = (f"import sys; sys.path.insert(0, {HERE!r}); import jgran; jgran.set_precision({prec!r}); "
            "from roofline import step_cost; step_cost(32, 64, 'centred', 'rk3')")
    subprocess.run([sys.executable, "-c", code], env=env, check=True, capture_output=True)
    objs = [f for f in glob.glob(d + "/*.o") if "jit_step" in f]
    counts = Counter()
    for f in objs:
        asm = subprocess.run(["objdump", "-d", f], capture_output=True, text=True).stdout
        for reg in ("xmm", "ymm", "zmm"):
            counts[reg] += asm.count("%" + reg)
        counts["fma"] += len(re.findall(r"\bvf(?:n?madd|n?msub)", asm))
        counts["fma_zmm"] += len(re.findall(r"\bvf(?:n?madd|n?msub)\w*\s+[^\n]*zmm", asm))
    shutil.rmtree(d, ignore_errors=True)
    return {"precision": prec, "object_files": len(objs), **counts}


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--grids", default="32,64,128,256")
    ap.add_argument("--periods", type=int, default=2)
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--precisions", default="float64,float32")
    ap.add_argument("--schemes", default="centred:rk3,upwind:ssprk3")
    ap.add_argument("--no-profile", action="store_true")
    ap.add_argument("--out", default=os.path.join(HERE, "roofline.json"))
    ap.add_argument("--worker", help=argparse.SUPPRESS)
    a = ap.parse_args()
    if a.worker:  # one precision in its own process (JAX fixes x64 per process for the cleanest count)
        import jgran

        jgran.set_precision(a.worker)
        rows = []
        for sm in a.schemes.split(","):
            scheme, method = sm.split(":")
            for n in (int(g) for g in a.grids.split(",")):
                batch = max(1, 64 * 32 * 32 // (n * n))
                row = {"scheme": scheme, "method": method, "precision": a.worker, "n": n, "members": batch}
                row.update(step_cost(n, batch, scheme, method))
                with open("/proc/loadavg") as f:
                    row["load_before"] = f.read().split()[0]
                best, med = step_time(n, batch, scheme, method, a.periods if n <= 128 else 1, a.repeats)
                row["s_per_step_best"], row["s_per_step_median"] = best, med
                row["cell_steps_per_s"] = n * n * batch / best
                row["gflops"] = row["flops_per_cell_step"] * row["cell_steps_per_s"] / 1e9
                row["gbytes_per_s"] = row["bytes_per_cell_step"] * row["cell_steps_per_s"] / 1e9
                print(json.dumps(row), flush=True)
                rows.append(row)
            if not a.no_profile:
                prof = profile(scheme, method)
                print("PROFILE " + json.dumps({"scheme": scheme, "precision": a.worker, **prof}), flush=True)
                rows.append({"profile": {"scheme": scheme, "precision": a.worker, **prof}})
        print("RESULT " + json.dumps(rows), flush=True)
        return
    import subprocess

    import jax

    cpu = cpu_info()
    rows, profiles = [], []
    for prec in a.precisions.split(","):
        cmd = [sys.executable, __file__, "--worker", prec, "--grids", a.grids, "--periods", str(a.periods),
               "--repeats", str(a.repeats), "--schemes", a.schemes] + (["--no-profile"] if a.no_profile else [])
        p = subprocess.run(cmd, capture_output=True, text=True, env=dict(os.environ, PYTHONPATH=os.path.dirname(HERE)))
        if p.returncode:
            print(p.stderr[-4000:])
            raise SystemExit(p.returncode)
        for r in json.loads(p.stdout.split("RESULT ", 1)[1]):
            (profiles if "profile" in r else rows).append(r.get("profile", r))
    cpu["xla_code_registers"] = [vector_width(p) for p in a.precisions.split(",")]
    for r in rows:
        pk = (cpu["peak_gflops_avx512"] or cpu["peak_gflops_avx2"])[r["precision"]]
        r["fraction_of_peak_avx2"] = r["gflops"] / cpu["peak_gflops_avx2"][r["precision"]]
        r["fraction_of_peak"] = r["gflops"] / pk
    out = {"date": datetime.datetime.now(datetime.timezone.utc).isoformat(timespec="seconds"),
           "machine": cpu, "versions": {"python": platform.python_version(), "jax": jax.__version__,
                                        "jaxlib": __import__("jaxlib").__version__},
           "command": " ".join(sys.argv), "rows": rows, "profiles": profiles}
    with open(a.out, "w") as f:
        json.dump(out, f, indent=1)
    print("| scheme | prec | n | members | flops/cell-step | transc./cell-step | bytes/cell-step | Mcell-steps/s | "
          "GFLOP/s | GB/s | % peak (AVX2) | % peak (AVX-512) |")
    print("|---|---|---|---|---|---|---|---|---|---|---|---|")
    for r in rows:
        print(f"| {r['scheme']} | {r['precision']} | {r['n']}² | {r['members']} | {r['flops_per_cell_step']:.0f} | "
              f"{r['transcendentals_per_cell_step']:.1f} | {r['bytes_per_cell_step']:.0f} | {r['cell_steps_per_s'] / 1e6:.1f} | "
              f"{r['gflops']:.2f} | {r['gbytes_per_s']:.1f} | {100 * r['fraction_of_peak_avx2']:.1f} | {100 * r['fraction_of_peak']:.1f} |")
    for p in profiles:
        print(f"\nprofile {p['scheme']} {p['precision']}: {p['total_us_per_step']:.0f} us/step, {p['kernels']} kernels")
        for g, v in p["groups_us_per_step"].items():
            print(f"  {g}: {v:.0f} us ({100 * p['groups_share'][g]:.0f}%)")


if __name__ == "__main__":
    main()
