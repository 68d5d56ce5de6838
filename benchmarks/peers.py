"""jgran against what a user would pick instead, on the same equations, grid, method and step:
a batched NumPy version of its scheme (`numpy_reference.py`) and py-pde with its numba backend
(`pypde_model.py`, one thread); and jgran's own scaling in batch and grid, float32, the gradient.

    python -m benchmarks peers [--part main,pypde,batch,grid,dtype,grad] [--periods 10] [--repeats 3]
    python -m benchmarks peers --quick           # the main part, 1 period, 1 repeat
    python -m benchmarks peers --table           # the tables of benchmarks/results/peers.json again

The workload: 64 values of Γ in 0.25-3.5 on the 32 x 32 box, rk3 (Bogacki-Shampine, fixed step, the step
jgran plans), float64 unless said. Every configuration runs in its own subprocess (its own peak memory;
float32 by environment); in each the first call (trace + compile + one run) is timed apart, then `--repeats`
runs of `--periods` periods give the median; the 200-period sweep time is extrapolated from it (x 200 /
periods) and, in the main part, one real 200-period jgran sweep is timed.

Parts: main (jgran on one device and on one device per core, NumPy with the batch trailing and leading),
pypde (py-pde, a hand-written numba loop and its built-in operators; needs `pip install -r
benchmarks/requirements.txt`, its numba compile alone takes a minute or more), batch (batch 1, 8, 64, 256
on 32^2), grid (32^2 .. 256^2), dtype (float32 against float64), grad (one jax.grad w.r.t. Γ against one
forward run), cli-bar (the command itself per step: a 40- less a 4-period `jgran sweep` of the 64 members at
dt 0.05 (about 12 s between the two process walls, so their noise stays small), against NumPy's and the numba loop's time per step). A full run writes benchmarks/results/peers.json (one record per part).

Figures: cell-steps/s = cells x batch x steps / median wall time, compile excluded. Peak memory:
`ru_maxrss` of the configuration's own process.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import platform
import resource
import statistics
import subprocess
import sys
import time
from pathlib import Path

from benchmarks import _record

HERE = Path(__file__).resolve().parent
ROOT = HERE.parent
GAMMA_RANGE = (0.25, 3.5)
MAIN = dict(n=32, batch=64)
SWEEP_PERIODS = 200


# ------------------------------------------------------------------------------------------
# worker side: one configuration per process
# ------------------------------------------------------------------------------------------

def _maxrss_mb() -> float:
    """Peak RSS of this process, MB: `ru_maxrss` (KiB on Linux).

    Linux carries ru_maxrss across exec, so the driver never imports JAX (a
    child would inherit the driver's peak); VmHWM below is the exec'ed image's
    own high-water mark and the two agree when that holds.
    """
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0


def _vmhwm_mb():
    try:
        for line in Path("/proc/self/status").read_text().splitlines():
            if line.startswith("VmHWM:"):
                return int(line.split()[1]) / 1024.0
    except OSError:
        pass
    return None


_CPU_TIMES = []  # process CPU seconds of each timed repeat of the last _timed call


def _timed(fn, repeats):
    """First call (compile + run) and `repeats` further calls; returns (first, [wall times]).

    The process CPU time of each repeat goes to `_CPU_TIMES` (on a shared,
    oversubscribed machine it is steadier than wall time).
    """
    t = time.perf_counter()
    fn()
    first = time.perf_counter() - t
    times = []
    _CPU_TIMES.clear()
    for _ in range(repeats):
        t, c = time.perf_counter(), time.process_time()
        fn()
        times.append(time.perf_counter() - t)
        _CPU_TIMES.append(time.process_time() - c)
    return first, times


def _gammas(batch):
    import numpy as np

    return np.linspace(*GAMMA_RANGE, batch) if batch > 1 else np.array([2.25])


def _jgran_setup(n, batch):
    import jax.numpy as jnp

    import jgran
    from jgran import choose_steps_per_period

    grid = jgran.Grid(n, n)
    state0 = jgran.initial_state(grid, mean_density=0.35, noise=1e-3, seed=0)
    gammas = _gammas(batch)
    params = jgran.Params(gamma=jnp.asarray(gammas))
    # the step jgran chooses for the batch (its most demanding member); older jgran failed here when
    # only gamma was batched, so fall back to asking member by member (the same answer)
    try:
        spp = choose_steps_per_period("rk3", params, grid, state0)[0]
    except Exception:  # noqa: BLE001
        spp = max(choose_steps_per_period("rk3", jgran.Params(gamma=float(g)), grid, state0)[0]
                  for g in (gammas.min(), gammas.max()))
    return grid, state0, params, spp


def work_jgran(cfg):
    import jax

    import jgran
    from jgran import SolverConfig, solve_batch

    if cfg.get("cpu_devices"):  # before anything runs: JAX fixes its devices when it starts
        jgran.use_cpu_cores(None if cfg["cpu_devices"] == "cores" else int(cfg["cpu_devices"]))

    grid, state0, params, spp = _jgran_setup(cfg["n"], cfg["batch"])
    periods = cfg["periods"]
    config = SolverConfig(method="rk3", periods=periods, steps_per_period=spp, save_periods=(0, periods))
    devices = jax.local_devices() if cfg.get("cpu_devices") else None  # split the members over them
    fn = lambda: jax.block_until_ready(solve_batch(state0, params, grid, config, devices=devices))  # noqa: E731
    first, times = _timed(fn, cfg["repeats"])
    out = dict(first_s=first, times_s=times, steps_per_period=spp, dtype=str(state0.rho.dtype), devices=len(jax.devices()))
    sol = solve_batch(state0, params, grid, config, devices=devices)
    import diffrax

    out["all_successful"] = bool(jax.numpy.all(sol.result == diffrax.RESULTS.successful))
    if cfg.get("real_sweep"):
        # one call: a new config compiles anew, so this wall time holds a compile like the one above
        cfg200 = SolverConfig(method="rk3", periods=SWEEP_PERIODS, steps_per_period=spp,
                              save_periods=(0, SWEEP_PERIODS))
        t = time.perf_counter()
        jax.block_until_ready(solve_batch(state0, params, grid, cfg200, devices=devices))
        out["real_sweep_first_s"] = time.perf_counter() - t
    try:  # which stepper solve uses for rk3 (it changes as the library is optimised)
        import jgran.integrate.solve as js

        out["rk3_solver"] = js.SOLVERS["rk3"].__name__
    except Exception:  # noqa: BLE001
        pass
    return out


def work_numpy(cfg):
    import numpy as np

    from benchmarks.numpy_reference import Model, step_times

    n, batch, periods = cfg["n"], cfg["batch"], cfg["periods"]
    dtype = np.float32 if cfg.get("dtype") == "float32" else np.float64
    spp = cfg["steps_per_period"]
    rng = np.random.default_rng(0)
    rho0 = 0.35 * (1 + 1e-3 * rng.standard_normal((n, n)))
    model = Model(n, n, _gammas(batch), layout=cfg.get("layout", "trailing"), dtype=dtype)
    y0 = (model.to_layout(rho0), model.to_layout(np.zeros((n - 1, n))), model.to_layout(np.zeros((n, n - 1))))
    ts = step_times(0.0, 2 * math.pi, periods, spp)
    fn = lambda: model.integrate(*y0, ts, integrals=cfg.get("integrals", True))  # noqa: E731
    first, times = _timed(fn, cfg["repeats"])
    (rho, _, _), _ = model.integrate(*y0, step_times(0.0, 2 * math.pi, 1, spp))
    return dict(first_s=first, times_s=times, steps_per_period=spp, dtype=str(rho.dtype),
                finite=bool(np.all(np.isfinite(rho))))


def work_pypde(cfg):
    import numpy as np

    import pde

    from benchmarks.pypde_model import Sweep

    n, batch, periods = cfg["n"], cfg["batch"], cfg["periods"]
    rng = np.random.default_rng(0)
    rho0 = 0.35 * (1 + 1e-3 * rng.standard_normal((n, n)))
    sw = Sweep(n, n, steps_per_period=cfg["steps_per_period"], fused=cfg["variant"] == "fused")
    compile_s = sw.compile(rho0)
    gam = _gammas(batch)
    fn = lambda: sw.run(rho0, gam, periods)  # noqa: E731
    first, times = _timed(fn, cfg["repeats"])
    data = sw.run(rho0, gam, 1)
    return dict(first_s=first + compile_s, compile_only_s=compile_s, times_s=times,
                steps_per_period=cfg["steps_per_period"], dtype="float64", pypde=pde.__version__,
                finite=bool(np.all(np.isfinite(data))))


def work_grad(cfg):
    import jax
    import jax.numpy as jnp

    import jgran
    from jgran import SolverConfig, solve_batch

    grid, state0, params, spp = _jgran_setup(cfg["n"], cfg["batch"])
    periods = cfg["periods"]
    n_steps = periods * spp
    ckpt = cfg.get("checkpoints")
    config = SolverConfig(method="rk3", periods=periods, steps_per_period=spp, save_periods=(0, periods),
                          checkpoints=(n_steps + 1 if ckpt == "all" else ckpt))

    def loss(gamma):
        sol = solve_batch(state0, jgran.Params(gamma=gamma), grid, config)
        return jnp.sum(sol.state.vz[:, -1] ** 2) + jnp.sum(sol.state.rho[:, -1] ** 2)

    fwd = jax.jit(loss)
    grad = jax.jit(jax.grad(loss))
    g = params.gamma
    f_first, f_times = _timed(lambda: jax.block_until_ready(fwd(g)), cfg["repeats"])
    f_cpu = list(_CPU_TIMES)
    g_first, g_times = _timed(lambda: jax.block_until_ready(grad(g)), cfg["repeats"])
    gr = grad(g)
    return dict(first_s=g_first, times_s=g_times, fwd_first_s=f_first, fwd_times_s=f_times, fwd_cpu_times_s=f_cpu,
                steps_per_period=spp, dtype=str(state0.rho.dtype), checkpoints=str(ckpt),
                grad_finite=bool(jnp.all(jnp.isfinite(gr))))


def work_info(cfg):
    return dict(first_s=0.0, times_s=[0.0], info=machine_info())


def work_spp(cfg):
    _, _, _, spp = _jgran_setup(MAIN["n"], MAIN["batch"])
    return dict(first_s=0.0, times_s=[0.0], steps_per_period=spp)


def work_baseline(cfg):
    if cfg.get("jax"):
        import jax
        import jax.numpy as jnp

        import jgran  # noqa: F401

        jax.block_until_ready(jnp.ones(3) + 1)
    else:
        import numpy  # noqa: F401
    return dict(first_s=0.0, times_s=[0.0])



def work_copy_bandwidth(cfg):
    """Achievable memory bandwidth of the default JAX device: y = 2 x + 1 over a large array (read + write)."""
    import jax
    import jax.numpy as jnp

    import jgran  # noqa: F401  (dtype as in the runs)

    n = int(cfg.get("mbytes", 256) * 2**20 // 8)
    x = jnp.ones((n,), dtype=jnp.float64 if jax.config.jax_enable_x64 else jnp.float32)
    f = jax.jit(lambda a: 2.0 * a + 1.0)
    first, times = _timed(lambda: jax.block_until_ready(f(x)), max(cfg["repeats"], 5))
    nbytes = 2 * x.size * x.dtype.itemsize
    return dict(first_s=first, times_s=times, bytes=nbytes, gb_per_s=nbytes / min(times) / 1e9)


def _device_info():
    """Platform, kind and peak device memory of the default JAX device (if JAX was imported)."""
    if "jax" not in sys.modules:
        return {}
    import jax

    d = jax.devices()[0]
    out = dict(platform=d.platform, device_kind=getattr(d, "device_kind", "?"))
    try:
        stats = d.memory_stats() or {}
        if "peak_bytes_in_use" in stats:
            out["device_peak_mb"] = stats["peak_bytes_in_use"] / 2**20
    except Exception:  # noqa: BLE001  (CPU devices have no stats)
        pass
    return out


WORKERS = {"jgran": work_jgran, "numpy": work_numpy, "pypde": work_pypde,
           "grad": work_grad, "baseline": work_baseline,
           "spp": work_spp, "info": work_info, "copy_bandwidth": work_copy_bandwidth}


def worker_main(cfg):
    out = WORKERS[cfg["impl"]](cfg)
    out["maxrss_mb"] = _maxrss_mb()
    out["vmhwm_mb"] = _vmhwm_mb()
    out["device"] = _device_info()
    out.setdefault("cpu_times_s", list(_CPU_TIMES))
    print("RESULT " + json.dumps(out))


# ------------------------------------------------------------------------------------------
# driver side
# ------------------------------------------------------------------------------------------

def run_job(cfg, timeout):
    env = dict(os.environ)
    if cfg.get("dtype") == "float32":
        env["JGRAN_FLOAT32"] = "1"
    else:
        env.pop("JGRAN_FLOAT32", None)
    if cfg.get("xla_flags") is not None:
        env["XLA_FLAGS"] = cfg["xla_flags"]
    load0 = os.getloadavg()[0]
    t = time.perf_counter()
    try:
        p = subprocess.run(_record.worker_cmd("peers") + ["--worker", json.dumps(cfg)],
                           capture_output=True, text=True, timeout=timeout, env=_record.worker_env(**env), cwd=str(ROOT))
    except subprocess.TimeoutExpired:
        return dict(cfg, error=f"timed out after {timeout} s")
    wall = time.perf_counter() - t
    lines = [l for l in p.stdout.splitlines() if l.startswith("RESULT ")]
    if p.returncode != 0 or not lines:
        tail = (p.stderr or p.stdout).strip().splitlines()[-3:]
        return dict(cfg, error=f"exit {p.returncode}: " + " | ".join(tail))
    res = json.loads(lines[-1][len("RESULT "):])
    res.update(cfg)
    res["process_wall_s"] = wall
    res["load_avg_1min"] = [load0, os.getloadavg()[0]]
    med = statistics.median(res["times_s"])
    res["median_s"] = med
    res["compile_s"] = max(res["first_s"] - med, 0.0)
    if cfg["impl"] not in ("baseline", "spp", "info", "copy_bandwidth"):
        steps = cfg["periods"] * res["steps_per_period"]
        res["cell_steps_per_s"] = cfg["n"] ** 2 * cfg["batch"] * steps / med if med > 0 else None
        res["sweep_s_extrapolated"] = med * SWEEP_PERIODS / cfg["periods"]
        if res.get("cpu_times_s"):
            res["cell_steps_per_cpu_s"] = cfg["n"] ** 2 * cfg["batch"] * steps / statistics.median(res["cpu_times_s"])
    return res


def periods_for(n, batch, base_periods, min_periods=1, max_periods=None):
    """Periods that keep cells x batch x periods near the main workload's (so each job takes similar time)."""
    ref = MAIN["n"] ** 2 * MAIN["batch"]
    p = max(min_periods, round(base_periods * ref / (n * n * batch)))
    return min(p, max_periods) if max_periods else p


def plan(args, spp):
    P, R = args.periods, args.repeats
    jobs = {}
    m = dict(n=MAIN["n"], batch=MAIN["batch"], repeats=R)
    if "main" in args.sections:
        jobs["main"] = [
            dict(impl="baseline", label="baseline (jax + jgran imported)", jax=True, n=0, batch=0, periods=0, repeats=0),
            dict(impl="baseline", label="baseline (numpy imported)", jax=False, n=0, batch=0, periods=0, repeats=0),
            dict(impl="jgran", label="jgran solve_batch (diffrax Bosh3)", periods=P, real_sweep=not args.quick, **m),
            dict(impl="jgran", label="jgran solve_batch, one CPU device per core (jgran.use_cpu_cores())",
                 cpu_devices="cores", periods=P, real_sweep=not args.quick, **m),
            dict(impl="numpy", label="NumPy, batch trailing (nx, nz, B)", layout="trailing", periods=P,
                 steps_per_period=spp, **m),
            dict(impl="numpy", label="NumPy, batch leading (B, nx, nz)", layout="leading", periods=max(1, P // 2),
                 steps_per_period=spp, **m),
        ]
    if "pypde" in args.sections:
        pp = max(1, P // 2)
        jobs["pypde"] = [
            dict(impl="pypde", label="py-pde (numba), fused hand-written rhs loop", variant="fused", periods=pp,
                 steps_per_period=spp, **m),
            dict(impl="pypde", label="py-pde (numba), built-in operators", variant="operators", periods=pp,
                 steps_per_period=spp, **m),
        ]
    if "batch" in args.sections:
        jobs["batch"] = []
        for b in args.batches:
            p = periods_for(MAIN["n"], b, P, min_periods=1, max_periods=4 * P)
            jobs["batch"].append(dict(impl="jgran", label=f"jgran batch {b}", n=MAIN["n"], batch=b, periods=p, repeats=R))
            jobs["batch"].append(dict(impl="numpy", label=f"numpy batch {b}", n=MAIN["n"], batch=b,
                                      periods=max(1, p // 2), repeats=R, steps_per_period=spp))
    if "grid" in args.sections:
        jobs["grid"] = []
        b = args.grid_batch
        for n in args.grids:
            p = periods_for(n, b, P, min_periods=1, max_periods=4 * P)
            jobs["grid"].append(dict(impl="jgran", label=f"jgran {n}x{n}", n=n, batch=b, periods=p, repeats=R))
            jobs["grid"].append(dict(impl="numpy", label=f"numpy {n}x{n}", n=n, batch=b, periods=max(1, p // 2),
                                     repeats=R, steps_per_period=spp))
    if "dtype" in args.sections:
        jobs["dtype"] = [
            dict(impl="jgran", label="jgran float64", dtype="float64", periods=P, **m),
            dict(impl="jgran", label="jgran float32", dtype="float32", periods=P, **m),
            dict(impl="jgran", label="jgran float64, one CPU device per core", dtype="float64", cpu_devices="cores",
                 periods=P, **m),
            dict(impl="jgran", label="jgran float32, one CPU device per core", dtype="float32", cpu_devices="cores",
                 periods=P, **m),
            dict(impl="numpy", label="numpy float64", dtype="float64", periods=max(1, P // 2), steps_per_period=spp, **m),
            dict(impl="numpy", label="numpy float32", dtype="float32", periods=max(1, P // 2), steps_per_period=spp, **m),
        ]
    if "grad" in args.sections:
        gp = max(1, args.grad_periods)
        jobs["grad"] = [
            dict(impl="grad", label=f"jax.grad, {gp} periods, checkpoints default (log n)", checkpoints=None,
                 periods=gp, **m),
            dict(impl="grad", label=f"jax.grad, {gp} periods, a checkpoint every step", checkpoints="all",
                 periods=gp, **m),
        ]
    return jobs


def machine_info():
    info = dict(platform=platform.platform(), python=platform.python_version(), cpus=os.cpu_count())
    try:
        lscpu = subprocess.run(["lscpu"], capture_output=True, text=True).stdout
        for line in lscpu.splitlines():
            k, _, v = line.partition(":")
            if k.strip() in ("Model name", "CPU(s)", "Thread(s) per core", "L2 cache", "L3 cache", "Hypervisor vendor"):
                info[k.strip()] = v.strip()
    except OSError:
        pass
    vers = {}
    for mod in ("jax", "jaxlib", "diffrax", "equinox", "numpy", "numba", "pde"):
        try:
            m = __import__(mod)
            vers[mod] = getattr(m, "__version__", "?")
        except Exception as e:  # noqa: BLE001
            vers[mod] = f"unavailable ({type(e).__name__}: {e})"
    info["versions"] = vers
    try:
        git = lambda *a: subprocess.run(["git", *a], capture_output=True, text=True, cwd=str(ROOT)).stdout.strip()  # noqa: E731
        info["jgran_commit"] = git("rev-parse", "--short", "HEAD")
        info["jgran_uncommitted"] = [l[3:] for l in git("status", "--porcelain", "--", "jgran").splitlines()]
    except OSError:
        pass
    info["load_avg"] = os.getloadavg()
    info["xla_flags"] = os.environ.get("XLA_FLAGS", "")
    return info


def _fmt(x, nd=2):
    if x is None:
        return "-"
    if isinstance(x, float):
        if x >= 1e6:
            return f"{x / 1e6:.{nd}f} M"
        return f"{x:.{nd}f}"
    return str(x)


def _peak(r):
    """Peak RSS of the job's process, MB (VmHWM where known, else ru_maxrss)."""
    return r.get("vmhwm_mb") or r.get("maxrss_mb")


def _table(out, title, cols, rows, fmt, end=True):
    """A markdown table of `rows` (nothing when there are none): an error row for a failed configuration."""
    if not rows:
        return
    out.append(f"### {title}\n")
    out.append("| " + " | ".join(cols) + " |")
    out.append("|" + "---|" * len(cols))
    for r in rows:
        if "error" in r:
            out.append(f"| {r['label']} | error: {r['error'][:120]} |" + " |" * (len(cols) - 2))
        else:
            out.append(fmt(r))
    if end:
        out.append("")


def tables(results):
    out = []
    main = results.get("sections", {}).get("main", []) + results.get("sections", {}).get("pypde", [])
    by = {r.get("label"): r for r in main}
    np_ref = next((r for r in main if r.get("impl") == "numpy" and r.get("layout") == "trailing" and "error" not in r), None)
    jg = next((r for r in main if r.get("impl") == "jgran" and "error" not in r), None)
    base = {r["label"]: r for r in main if r.get("impl") == "baseline" and "error" not in r}
    if main:
        def main_row(r):
            cs = r["cell_steps_per_s"]
            xr = cs / np_ref["cell_steps_per_s"] if np_ref else None
            jr = jg["cell_steps_per_s"] / cs if jg else None
            return (f"| {r['label']} | {_fmt(cs)} | {_fmt(xr)} | {_fmt(jr)} | {_fmt(r.get('cell_steps_per_cpu_s'))} "
                    f"| {_fmt(r['compile_s'], 1)} | "
                    f"{_fmt(r['sweep_s_extrapolated'], 1)} | {_fmt(_peak(r), 0)} | {r['periods']} x {r['repeats']} |")

        _table(out, "Main workload: 64 x Gamma in [0.25, 3.5], 32 x 32, rk3 (Bosh3), fixed step, float64",
               ["implementation", "cell-steps/s", "x NumPy", "jgran / this", "cell-steps per CPU-s", "compile s",
                "s per 64-Gamma sweep (200 periods, extrapolated)", "peak RSS MB", "periods timed"],
               [r for r in main if r.get("impl") != "baseline"], main_row, end=False)
        if jg and "real_sweep_first_s" in jg:
            out.append(f"\nOne real 200-period jgran sweep (one call): {jg['real_sweep_first_s']:.2f} s wall, "
                       f"compile included; less the compile measured above: "
                       f"{jg['real_sweep_first_s'] - jg['compile_s']:.2f} s "
                       f"(extrapolated from the short runs: {jg['sweep_s_extrapolated']:.2f} s).")
        if jg and jg.get("rk3_solver"):
            out.append(f"jgran's rk3 solver at the time of the run: {jg['rk3_solver']}.")
        for k, r in base.items():
            out.append(f"Peak RSS of {k}: {_peak(r):.0f} MB.")
        out.append("")
    sections = results.get("sections", {})

    def scaling_row(r):
        cb = r["n"] ** 2 * r["batch"]
        per = r["median_s"] / (cb * r["periods"]) * 1e6
        return (f"| {r['label']} | {cb} | {r['periods']} | {r['median_s']:.3f} | {per:.3f} | "
                f"{_fmt(r['cell_steps_per_s'])} | {_peak(r):.0f} |")

    for sec, title in (("batch", "Scaling in batch (32 x 32)"), ("grid", "Scaling in grid size")):
        _table(out, title, ["configuration", "cells x batch", "periods", "median s",
                            "s per (cells x batch x period) x 1e6", "cell-steps/s", "peak RSS MB"],
               sections.get(sec, []), scaling_row)
    _table(out, "float32 vs float64 (main workload)", ["configuration", "cell-steps/s", "compile s", "peak RSS MB"],
           sections.get("dtype", []),
           lambda r: (f"| {r['label']} ({r['dtype']}) | {_fmt(r['cell_steps_per_s'])} | {r['compile_s']:.1f} | "
                      f"{_peak(r):.0f} |"))

    def grad_row(r):
        f = statistics.median(r["fwd_times_s"])
        return (f"| {r['label']} | {f:.3f} | {r['median_s']:.3f} | {r['median_s'] / f:.2f} | "
                f"{r['compile_s']:.1f} | {_peak(r):.0f} |")

    _table(out, "Gradient: jax.grad of a scalar of the final state w.r.t. the 64 gammas",
           ["configuration", "forward s", "gradient s", "gradient / forward", "grad compile s", "peak RSS MB"],
           sections.get("grad", []), grad_row)
    if jg:
        out.append("### Against the peers\n")
        if np_ref:
            out.append(f"- jgran / NumPy throughput: {jg['cell_steps_per_s'] / np_ref['cell_steps_per_s']:.2f}x (target >= 10x)")
        pp = [r for r in main if r.get("impl") == "pypde" and "error" not in r]
        for r in pp:
            out.append(f"- jgran / {r['label']}: {jg['cell_steps_per_s'] / r['cell_steps_per_s']:.2f}x (target > 1)")
        per_core = by.get("jgran solve_batch, one CPU device per core (jgran.use_cpu_cores())")
        if per_core and "error" not in per_core and np_ref:
            out.append(f"- jgran with one CPU device per core / NumPy: "
                       f"{per_core['cell_steps_per_s'] / np_ref['cell_steps_per_s']:.2f}x (target >= 10x)")
        out.append(f"- compile time of the sweep: {jg['compile_s']:.1f} s (target < 20 s)")
        out.append("")
    return "\n".join(out)


def _cli_sweep_wall(members, periods, dt, folder):
    """Wall time of one `jgran sweep` process (compile from the persistent cache included) and its steps per period."""
    out = os.path.join(folder, f"bar_{periods}.nc")
    cmd = [sys.executable, "-m", "jgran", "sweep", "--gamma", f"{GAMMA_RANGE[0]}:{GAMMA_RANGE[1]}:{members}",
           "--periods", str(periods), "--dt", str(dt), "--no-floor", "--no-plot", "--no-progress", "--out", out]
    t = time.perf_counter()
    subprocess.run(cmd, capture_output=True, text=True, check=True, env=_record.worker_env(), cwd=str(ROOT))
    wall = time.perf_counter() - t
    with open(os.path.join(folder, f"bar_{periods}.json")) as f:
        spp = int(json.load(f)["steps_per_period"])
    return wall, spp


def cli_bar(args) -> list:
    """The command against the peers per step: the difference of a long and a short `jgran sweep` (so start-up,
    compiles and writing drop out) over the steps between them, against NumPy's and py-pde's numba loop's
    time per step of the same 64 members on 32^2 at the same step. The three run in turn in every round
    (this machine's speed drifts): each speed-up is the median of the rounds' own ratios."""
    import tempfile

    short, long_ = args.bar_periods
    walls = {short: [], long_: []}
    m = dict(n=MAIN["n"], batch=MAIN["batch"], repeats=1, periods=1)
    peers = [dict(impl="numpy", label="NumPy, batch trailing (nx, nz, B)", layout="trailing", **m)]
    if "pypde" in args.available:
        peers.append(dict(impl="pypde", label="py-pde (numba), fused hand-written rhs loop, one core", variant="fused", **m))
    per_round = {cfg["label"]: [] for cfg in peers}  # (peer s per step, the round's CLI s per step)
    last = {}
    with tempfile.TemporaryDirectory() as folder:
        _, spp = _cli_sweep_wall(MAIN["batch"], short, args.bar_dt, folder)  # fills the compilation cache
        steps = (long_ - short) * spp
        for k in range(args.repeats):
            for p in (short, long_):
                w, _ = _cli_sweep_wall(MAIN["batch"], p, args.bar_dt, folder)
                walls[p].append(w)
            cli_round = (walls[long_][-1] - walls[short][-1]) / steps
            print(f"round {k}: jgran sweep {short} / {long_} periods {walls[short][-1]:.2f} / {walls[long_][-1]:.2f} s, "
                  f"{1e3 * cli_round:.2f} ms per step", flush=True)
            for cfg in peers:
                r = run_job(dict(cfg, steps_per_period=spp), args.timeout)
                last[cfg["label"]] = r
                if "error" not in r:
                    per_round[cfg["label"]].append((r["median_s"] / (r["periods"] * spp), cli_round))
                    print(f"  {cfg['label']}: {1e3 * per_round[cfg['label']][-1][0]:.2f} ms per step", flush=True)
    cli_s = (statistics.median(walls[long_]) - statistics.median(walls[short])) / steps
    rows = [dict(impl="cli", label=f"jgran sweep ({long_} - {short} periods, dt {args.bar_dt})", walls_s=walls,
                 steps_per_period=spp, s_per_step=cli_s)]
    for cfg in peers:
        r, pairs = dict(last[cfg["label"]]), per_round[cfg["label"]]
        r["repeats"] = args.repeats
        if pairs:
            r["s_per_step_rounds"] = [a for a, _ in pairs]
            r["s_per_step"] = statistics.median(r["s_per_step_rounds"])
            r["cli_speedup_rounds"] = [a / c for a, c in pairs]
            r["cli_speedup"] = statistics.median(r["cli_speedup_rounds"])  # the median of the rounds' own ratios
            print(f"{r['label']}: {1e3 * r['s_per_step']:.2f} ms per step; the command is {r['cli_speedup']:.2f}x "
                  f"(rounds {', '.join(f'{x:.2f}' for x in r['cli_speedup_rounds'])})", flush=True)
        rows.append(r)
    print(f"jgran sweep: {1e3 * cli_s:.2f} ms per step of {MAIN['batch']} x {MAIN['n']}^2", flush=True)
    return rows


def _sections_of_record(data) -> dict:
    return {"sections": {r["part"]: r["numbers"] for r in data.get("records", [])}}


def main(argv=None):
    argv = list(sys.argv[1:] if argv is None else argv)
    ap = argparse.ArgumentParser(prog="python -m benchmarks peers", description=__doc__.splitlines()[0])
    ap.add_argument("--worker", help=argparse.SUPPRESS)
    ap.add_argument("--part", default="main,pypde,batch,grid,dtype,grad,cli-bar")
    ap.add_argument("--bar-periods", type=lambda v: tuple(int(x) for x in v.split(",")), default=(4, 40),
                    help="cli-bar: the short and the long sweep's periods (default 4,40)")
    ap.add_argument("--bar-dt", type=float, default=0.05, help="cli-bar: the fixed step (default 0.05)")
    ap.add_argument("--periods", type=int, default=10, help="periods per timed run of the main workload")
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--grad-periods", type=int, default=2)
    ap.add_argument("--batches", default="1,8,64,256")
    ap.add_argument("--grids", default="32,64,128,256")
    ap.add_argument("--grid-batch", type=int, default=16)
    ap.add_argument("--quick", action="store_true", help="the main part, 1 period, 1 repeat (other parts: --part; batches 1, 8); "
                                                         "writes only to a temporary folder")
    ap.add_argument("--timeout", type=int, default=900, help="per-job timeout, seconds")
    ap.add_argument("--table", action="store_true", help="only print the tables of benchmarks/results/peers.json")
    args = ap.parse_args(argv)
    if args.worker:
        worker_main(json.loads(args.worker))
        return 0
    if args.table:
        print(tables(_sections_of_record(_record.read("peers"))))
        return 0
    if args.quick:
        args.part = "main" if args.part == ap.get_default("part") else args.part
        args.periods, args.repeats, args.grad_periods = 1, 1, 1
        args.bar_periods = (4, 6)
        args.batches, args.grids = "1,8", "32,64"
    args.sections = [s.strip() for s in args.part.split(",") if s.strip()]
    args.batches = [int(b) for b in args.batches.split(",")]
    args.grids = [int(n) for n in args.grids.split(",")]
    import importlib.util

    args.available = {"pypde"} if importlib.util.find_spec("pde") and importlib.util.find_spec("numba") else set()
    if "pypde" in args.sections and "pypde" not in args.available:
        print("py-pde or numba is not installed (pip install -r benchmarks/requirements.txt): part pypde skipped"
              + (", and cli-bar runs without its numba row" if "cli-bar" in args.sections else ""))
        args.sections.remove("pypde")

    # the driver imports no JAX (see _maxrss_mb); the step comes from a child
    r = run_job(dict(impl="spp", label="steps per period", n=MAIN["n"], batch=MAIN["batch"], periods=0, repeats=0),
                args.timeout)
    if "error" in r:
        raise SystemExit(f"could not get the step from jgran: {r['error']}")
    spp = r["steps_per_period"]
    jobs = plan(args, spp)
    results = {"sections": {}}
    t_all = time.perf_counter()
    for sec, cfgs in jobs.items():
        rows = []
        load0 = _record.load_average()
        for cfg in cfgs:
            r = run_job(cfg, args.timeout)
            rows.append(r)
            msg = r.get("error") or (f"{_fmt(r.get('cell_steps_per_s'))} cell-steps/s, compile {r['compile_s']:.1f} s, "
                                     f"peak {_peak(r):.0f} MB" if r["impl"] != "baseline"
                                     else f"peak {_peak(r):.0f} MB")
            print(f"[{time.perf_counter() - t_all:6.0f} s] {sec}: {cfg['label']}: {msg}", flush=True)
        results["sections"][sec] = rows
        _record.write("peers", sec, rows, argv, quick=args.quick, load=[load0, _record.load_average()],
                      note=_record.LOADED_NOTE + f"; steps per period {spp}; periods timed {args.periods}, "
                           f"repeats {args.repeats}; 200-period sweep times extrapolated from them")
    if "cli-bar" in args.sections:
        load0 = _record.load_average()
        rows = cli_bar(args)
        results["sections"]["cli-bar"] = rows
        _record.write("peers", "cli-bar", rows, argv, quick=args.quick, load=[load0, _record.load_average()])
    print()
    print(tables(results))
    return 0


if __name__ == "__main__":
    sys.exit(main())
