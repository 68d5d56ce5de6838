"""The step: its speed per scheme, precision and grid against this CPU's peak, and the robust step
against the centred one.

    python -m benchmarks step [--part roofline,robust] [--grids 32,64,128,256] [--periods 2] [--repeats 3]
    python -m benchmarks step --quick            # 32^2, float64, one repeat, no profile

Part `roofline`, for each scheme (centred with rk3, upwind with ssprk3: each scheme's default method), float64 and
float32, and each grid n × n:
- **cost**: `jax.jit(step).lower(...).compile().cost_analysis()` of ONE Runge-Kutta step of the
  model's right-hand side with its carried integrals (`jgran.integrate.solve.vector_field`), the
  stages unrolled (`unrolled_step` below: no loop, so XLA counts every stage; a while
  loop's body would be counted once whatever its trip count). "flops" are XLA's (a transcendental
  counted apart), "bytes" the bytes every kernel reads and writes (an upper bound on memory
  traffic: at these sizes much of it stays in cache);
- **time**: `solve_batch` (jgran's looped solver, the lanes layout, one device with XLA's
  threads) over `--periods` periods, compiled first, best of `--repeats` runs; members per run
  64 × (32 / n)², at least 1, so that every grid steps about the same number of cells;
- achieved GFLOP/s = flops per cell-step × cell-steps / s, likewise GB/s, and the fraction of peak;
- **profile** (32², 64 members): per-kernel time of the compiled solve under `jax.profiler`
  (`kernel_profile` below), grouped: kernels holding exp/log/pow (the law), copies and
  transposes, the other fusions (stencils and stage updates).

The peak: two cores × clock × FMA units × vector lanes × 2 flops (stated in the JSON, from
`/proc/cpuinfo`'s flags and clock).

Part `robust`: per grid n (32, 64, 128; 65536 / n² members, Γ in 0.25-3.5, so every grid steps the same
cell count), float64, `solve_batch` (its default layout: vmap below 16 members; one device, compile excluded): the upwind scheme with
ssprk3 and the centred scheme with rk3 on the same step grid, timed in interleaved rounds, median per
step, the ratio, and the XLA kernels of one right-hand side and of each solve's time-step loop body.

Part `before` (not in the default parts; `--before DIR`, a checkout of an earlier jgran): that
jgran (imported as a package of another name) and this one compiled in the same process, each
scheme's default method, 64 × (32 / n)² members, timed in interleaved rounds: the speed-up as the
median of each round's ratio, and how far the two give the same ρ after `--periods` periods.

Part `lanes` (not in the default parts): per precision (a process each), grid (`--robust-grids`), scheme and
member count (`--lanes-members`, Γ in 0.25-3.5, about 2e6 cell-steps a call), `solve_batch` with the members
as the fastest axis (lanes) and with vmap, interleaved rounds: the median of the rounds' vmap / lanes time
ratios (> 1: lanes faster), from which `jgran.integrate.solve.LANES_MIN_MEMBERS` is chosen.

A full run writes benchmarks/results/step.json (one record per part).
"""
from __future__ import annotations

import argparse
import json
import os
import re
import subprocess
import sys
import time
from collections import Counter

from benchmarks import _record

HERE = os.path.dirname(os.path.abspath(__file__))

TRIVIAL = {"parameter", "constant", "get-tuple-element", "tuple", "bitcast", "after-all", "partition-id",
           "replica-id", "opt-barrier"}
TRANSCENDENTAL = ("exponential", "log", "log-plus-one", "power", "sine", "cosine", "exponential-minus-one",
                  "sqrt", "rsqrt", "tanh", "divide")

# ------------------------------------------------------------------------------------------
# HLO text: kernels and their transcendentals
# ------------------------------------------------------------------------------------------

_COMP_RE = re.compile(r"^(ENTRY )?%?([\w.\-]+) \(.*\) -> .* \{$")
_INSTR_RE = re.compile(r"^\s*(ROOT )?%?([\w.\-]+) = (.+?) ([\w\-]+)\((.*)$")


def parse_hlo(text):
    """computation name -> list of (name, opcode, rest-of-line); and the entry's name."""
    comps, entry, cur = {}, None, None
    for line in text.splitlines():
        m = _COMP_RE.match(line)
        if m:
            cur = m.group(2)
            comps[cur] = []
            if m.group(1):
                entry = cur
            continue
        if line.startswith("}"):
            cur = None
            continue
        if cur is None:
            continue
        m = _INSTR_RE.match(line)
        if m:
            comps[cur].append((m.group(2), m.group(4), m.group(5)))
    return comps, entry


def _trip_count(rest):
    m = re.search(r'"known_trip_count":\{"n":"(\d+)"\}', rest)
    return int(m.group(1)) if m else None


def count_kernels(comps, name, depth=0, trips=None):
    """Kernels executed by one run of computation `name`: top-level non-trivial instructions,
    nested while bodies times their known trip counts (conditions and unknown trips counted once).

    **Returns:** dict(kernels, fusions, ops Counter of top-level opcodes, whiles [(body, trip)]).
    """
    kernels, fusions, ops, whiles = 0, 0, Counter(), []
    for iname, op, rest in comps.get(name, []):
        if op in TRIVIAL:
            continue
        if op == "while":
            body = re.search(r"body=%?([\w.\-]+)", rest).group(1)
            trip = _trip_count(rest)
            sub = count_kernels(comps, body, depth + 1)
            n = trip if trip else 1
            kernels += n * sub["kernels"]
            fusions += n * sub["fusions"]
            ops.update({k: n * v for k, v in sub["ops"].items()})
            whiles.append((body, trip, sub["kernels"]))
            whiles.extend(sub["whiles"])
            continue
        if op == "conditional":
            kernels += 1
            ops["conditional"] += 1
            continue
        kernels += 1
        ops[op] += 1
        if op == "fusion":
            fusions += 1
    return dict(kernels=kernels, fusions=fusions, ops=ops, whiles=whiles)


def transcendentals(comps, names):
    """Transcendental opcodes inside fused computations called from the given computations."""
    out = Counter()
    seen = set()

    def visit(cname):
        if cname in seen:
            return
        seen.add(cname)
        for _, op, rest in comps.get(cname, []):
            if op in TRANSCENDENTAL:
                out[op] += 1
            for called in re.findall(r"(?:calls|body|condition|to_apply)=%?([\w.\-]+)", rest):
                visit(called)

    for n in names:
        visit(n)
    return out


def innermost_loop(comps, entry):
    """The while body with the most kernels below the entry (the time-step loop)."""
    info = count_kernels(comps, entry)
    if not info["whiles"]:
        return None
    return max(info["whiles"], key=lambda w: w[2])


def kernel_profile(f, args, compiled_text, steps, top=8):
    """Run `f(*args)` once under `jax.profiler.trace`; per-kernel time per step, largest first.

    XLA's CPU runtime records one event per executed kernel (thunk) on the
    thread that ran it; events are summed by kernel name over all threads and
    divided by `steps`. Under contention, a kernel's duration also holds the
    time its threads waited to be scheduled.
    """
    import glob
    import tempfile

    import jax

    comps, _ = parse_hlo(compiled_text)
    where = {}
    for cname, instrs in comps.items():
        for iname, op, rest in instrs:
            if op in TRIVIAL:
                continue
            m = re.search(r'op_name="([^"]+)"', rest)
            called = re.search(r"calls=%?([\w.\-]+)", rest)
            tr = transcendentals(comps, [called.group(1)]) if called else Counter()
            where[iname] = (m.group(1).split("/")[-1] if m else "", dict(tr))
    with tempfile.TemporaryDirectory() as d:
        jax.block_until_ready(f(*args))
        with jax.profiler.trace(d):
            jax.block_until_ready(f(*args))
        path = glob.glob(d + "/**/*.xplane.pb", recursive=True)[0]
        pdata = jax.profiler.ProfileData.from_file(path)
        tot, cnt = Counter(), Counter()
        for plane in pdata.planes:
            if not plane.name.startswith("/host:CPU"):
                continue
            for line in plane.lines:
                if line.name == "python":
                    continue
                for e in line.events:
                    if e.name.startswith("ThunkExecutor") or e.name.startswith("while") or e.name in ("conditional",):
                        continue
                    tot[e.name] += e.duration_ns
                    cnt[e.name] += 1
    total = sum(tot.values())
    rows = []
    for name, ns in tot.most_common(top):
        op, tr = where.get(name, ("", {}))
        rows.append(dict(kernel=name, us_per_step=ns / 1e3 / steps, share=ns / total if total else 0.0,
                         calls_per_step=cnt[name] / steps, op=op, transcendentals=tr))
    return dict(total_us_per_step=total / 1e3 / steps, kernels=len(tot), top=rows)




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


def unrolled_step(f, t, y, h, method):
    """One step of `method` with its three stages written out, so that XLA's cost analysis counts each
    (jgran's solvers loop over the stages: a loop body is counted once whatever its trip count).
    rk3: Bogacki-Shampine (its 4th evaluation is the next step's first, FSAL); ssprk3: Shu-Osher."""
    import jax

    def comb(*terms):  # sum of coefficient * pytree
        return jax.tree_util.tree_map(lambda *xs: sum(c * x for c, x in zip(terms[::2], xs)), *terms[1::2])

    k1 = f(t, y)
    if method == "rk3":
        k2 = f(t + h / 2, comb(1.0, y, h / 2, k1))
        k3 = f(t + 3 * h / 4, comb(1.0, y, 3 * h / 4, k2))
        return comb(1.0, y, 2 * h / 9, k1, h / 3, k2, 4 * h / 9, k3)
    if method == "ssprk3":
        y1 = comb(1.0, y, h, k1)
        y2 = comb(0.75, y, 0.25, y1, h / 4, f(t + h, y1))
        return comb(1 / 3, y, 2 / 3, y2, 2 * h / 3, f(t + h / 2, y2))
    raise ValueError(f"no unrolled step for {method!r} (rk3, ssprk3)")


def step_cost(n, batch, scheme, method):
    """XLA's cost analysis of one unrolled RK step (lanes layout: the batch last), per cell-step."""
    import jax
    import jax.numpy as jnp

    from jgran.integrate.solve import Integrals, vector_field

    grid, s0, params, _ = setup(n, batch, scheme)
    lanes = (lambda a: jnp.broadcast_to(a[..., None], a.shape + (batch,)) + 0.0) if batch > 1 else (lambda a: a)
    state = jax.tree_util.tree_map(lanes, s0)
    dt = 2 * jnp.pi / 26
    ints = Integrals(rho=state.rho * 0, jx=state.vx * 0, jz=state.vz * 0)

    def step(y, params):
        return unrolled_step(lambda t, yy: vector_field(t, yy, (params, grid, dt)), 0.3, y, dt, method)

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
    if batch > 1:  # one initial state, Γ batched: a sweep's case (solve_batch then takes the lanes layout)
        def run():
            return np.asarray(solve_batch(s0, params, grid, cfg).state.rho)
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
    """Per-kernel time of the compiled 32² × 64 solve, grouped by what the kernel computes: one
    initial state, Γ batched (a sweep's case, the lanes layout, as `step_time` times it)."""
    import jax
    import numpy as np

    from jgran.integrate.solve import SolverConfig, _solve_batch_jit

    grid, s0, params, _ = setup(32, 64, scheme)
    cfg = SolverConfig(method=method, periods=steps_periods, steps_per_period=26, save_periods=(0, steps_periods))
    args = (s0, params, grid, cfg, 0.0, True, None)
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
    env = _record.worker_env(XLA_FLAGS=f"--xla_dump_to={d}")
    code = (f"import jgran; jgran.set_precision({prec!r}); "
            "from benchmarks.step import step_cost; step_cost(32, 64, 'centred', 'rk3')")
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


def roofline_worker(a):
    """One precision in its own process (JAX fixes x64 per process for the cleanest count)."""
    import jgran

    jgran.set_precision(a.worker)
    rows = []
    for sm in a.schemes.split(","):
        scheme, method = sm.split(":")
        for n in (int(g) for g in a.grids.split(",")):
            batch = max(1, 64 * 32 * 32 // (n * n))
            row = {"scheme": scheme, "method": method, "precision": a.worker, "n": n, "members": batch}
            row.update(step_cost(n, batch, scheme, method))
            row["load_before"] = os.getloadavg()[0]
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


def roofline(a) -> dict:
    import subprocess

    cpu = cpu_info()
    rows, profiles = [], []
    for prec in a.precisions.split(","):
        cmd = _record.worker_cmd("step") + ["--worker", prec, "--grids", a.grids, "--periods", str(a.periods),
                                            "--repeats", str(a.repeats), "--schemes", a.schemes]
        cmd += ["--no-profile"] if a.no_profile else []
        p = subprocess.run(cmd, capture_output=True, text=True, env=_record.worker_env(), cwd=str(_record.ROOT))
        if p.returncode:
            print(p.stderr[-4000:])
            raise SystemExit(p.returncode)
        for r in json.loads(p.stdout.split("RESULT ", 1)[1]):
            (profiles if "profile" in r else rows).append(r.get("profile", r))
    if not a.quick:
        cpu["xla_code_registers"] = [vector_width(p) for p in a.precisions.split(",")]
    for r in rows:
        pk = (cpu["peak_gflops_avx512"] or cpu["peak_gflops_avx2"])[r["precision"]]
        r["fraction_of_peak_avx2"] = r["gflops"] / cpu["peak_gflops_avx2"][r["precision"]]
        r["fraction_of_peak"] = r["gflops"] / pk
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
    return {"peak": cpu, "rows": rows, "profiles": profiles}


ROBUST_METHOD = {"centred": "rk3", "upwind": "ssprk3"}
ROBUST_CELLS = 65536


def _rhs_kernels(grid, params, s0, batch, dt):
    import jax
    import jax.numpy as jnp

    from jgran.integrate.solve import Integrals, vector_field

    lanes = jax.tree_util.tree_map(lambda a: jnp.broadcast_to(a[..., None], a.shape + (batch,)) + 0.0, s0)
    y = (lanes, Integrals(lanes.rho, lanes.vx, lanes.vz))
    f = jax.jit(lambda y, p: vector_field(0.3, y, (p, grid, dt)))
    comps, entry = parse_hlo(f.lower(y, params).compile().as_text())
    return count_kernels(comps, entry)["kernels"]


def _loop_kernels(f, args):
    comps, entry = parse_hlo(f.lower(*args).compile().as_text())
    loop = innermost_loop(comps, entry)
    return None if loop is None else loop[2]


def robust(a) -> dict:
    """The upwind (ssprk3) step against the centred (rk3) one on the same step grid, interleaved rounds."""
    import statistics

    import jax
    import jax.numpy as jnp

    import jgran  # noqa: F401  (float64)
    from jgran import Grid, Params, initial_state
    from jgran.integrate.solve import SolverConfig, solve_batch

    todo, info = [], {}
    for n in a.robust_grids:
        batch = max(1, ROBUST_CELLS // (n * n))
        params = Params(gamma=jnp.linspace(0.25, 3.5, batch))
        for scheme in ("centred", "upwind"):
            g = Grid(n, n, scheme=scheme)
            s0 = initial_state(g, 0.35, noise=1e-2, seed=0)
            cfg = SolverConfig(method=ROBUST_METHOD[scheme], periods=a.robust_periods, steps_per_period=a.robust_steps,
                               save_periods=(0, a.robust_periods))
            f = jax.jit(lambda s, p, g=g, cfg=cfg: solve_batch(s, p, g, cfg))
            jax.block_until_ready(f(s0, params))
            dt = float(params.period) / a.robust_steps
            info[(n, scheme)] = dict(batch=batch, rhs_kernels=_rhs_kernels(g, params, s0, batch, dt),
                                     loop_kernels=_loop_kernels(f, (s0, params)), samples=[], cpu=[])
            todo.append(((n, scheme), f, (s0, params)))
    steps = a.robust_periods * a.robust_steps
    for _ in range(a.robust_repeats):
        for key, f, args in todo:
            t, c = time.perf_counter(), time.process_time()
            jax.block_until_ready(f(*args))
            info[key]["samples"].append((time.perf_counter() - t) / steps)
            info[key]["cpu"].append((time.process_time() - c) / steps)
    rows = []
    print("| n | batch | centred rk3 us/step | upwind ssprk3 us/step | upwind / centred per step (wall) | "
          "CPU time ratio | rhs kernels (centred, upwind) | loop-body kernels (centred, upwind) |")
    print("|---|---|---|---|---|---|---|---|")
    for n in a.robust_grids:
        c, u = info[(n, "centred")], info[(n, "upwind")]
        tc, tu = statistics.median(c["samples"]), statistics.median(u["samples"])
        # the ratio of each round's pair, medianed: robust to a load change between rounds
        pair = statistics.median(x / y for x, y in zip(u["samples"], c["samples"]))
        cc, cu = statistics.median(c["cpu"]), statistics.median(u["cpu"])
        rows.append(dict(n=n, batch=c["batch"], centred_s_per_step=tc, upwind_s_per_step=tu, ratio=tu / tc,
                         ratio_of_pairs=pair, centred_cpu_s_per_step=cc, upwind_cpu_s_per_step=cu, cpu_ratio=cu / cc,
                         rhs_kernels=(c["rhs_kernels"], u["rhs_kernels"]),
                         loop_kernels=(c["loop_kernels"], u["loop_kernels"]), samples=(c["samples"], u["samples"]),
                         cpu=(c["cpu"], u["cpu"])))
        print(f"| {n}² | {c['batch']} | {tc * 1e6:.0f} | {tu * 1e6:.0f} | **{tu / tc:.2f}** (pairs {pair:.2f}) | "
              f"{cu / cc:.2f} | {c['rhs_kernels']}, {u['rhs_kernels']} | {c['loop_kernels']}, {u['loop_kernels']} |")
    print(f"\n(float64, {steps} steps per call, median of {a.robust_repeats} interleaved rounds, jax {jax.__version__})")
    return {"rows": rows}


def before_worker(cfg: dict) -> dict:
    """One case of part `before`, in its own process (its precision): old and new, interleaved."""
    import importlib
    import shutil
    import statistics
    import tempfile

    import numpy as np

    folder = tempfile.mkdtemp()
    shutil.copytree(os.path.join(cfg["before"], "jgran"), os.path.join(folder, "jgran_before"))
    sys.path.insert(0, folder)
    packages = {"before": importlib.import_module("jgran_before"), "now": importlib.import_module("jgran")}
    n, batch, scheme, periods = cfg["n"], max(1, 64 * 32 * 32 // (cfg["n"] ** 2)), cfg["scheme"], cfg["periods"]
    runs = {}
    for key, pkg in packages.items():
        pkg.set_precision(cfg["precision"])
        solve_mod = importlib.import_module(pkg.__name__ + ".integrate.solve")
        grid = pkg.Grid(n, n, scheme=scheme)
        s0 = pkg.initial_state(grid, mean_density=0.35, noise=1e-3, seed=0)
        params = pkg.Params(gamma=np.linspace(0.5, 4.0, batch)) if batch > 1 else pkg.Params(gamma=2.0)
        c = solve_mod.SolverConfig(method=cfg["method"], periods=periods, steps_per_period=26, save_periods=(0, periods))
        args = (s0, params, grid, c, 0.0, True if batch > 1 else None, None)
        compiled = solve_mod._solve_batch_jit.lower(*args).compile()
        runs[key] = (lambda compiled=compiled, args=args: np.asarray(compiled(*args).state.rho))
    rho = {k: r() for k, r in runs.items()}
    times = {k: [] for k in runs}
    for i in range(cfg["repeats"]):
        for k in (("before", "now") if i % 2 == 0 else ("now", "before")):
            t = time.perf_counter()
            runs[k]()
            times[k].append(time.perf_counter() - t)
    steps = periods * 26
    shutil.rmtree(folder)
    return dict(scheme=scheme, method=cfg["method"], precision=cfg["precision"], n=n, members=batch,
                s_per_step={k: statistics.median(v) / steps for k, v in times.items()},
                speedup=statistics.median(b / w for b, w in zip(times["before"], times["now"])),
                rho_max_rel_diff=float(np.max(np.abs(rho["now"] - rho["before"])) / np.max(np.abs(rho["before"]))),
                bitwise=bool(np.array_equal(rho["now"], rho["before"])), samples=times)


def before(a) -> dict:
    import subprocess

    if not a.before:
        raise SystemExit("part before needs --before DIR (a checkout of the jgran to compare with)")
    rows = []
    print("| scheme (method) | prec | n | members | before us/step | now us/step | speed-up (median of rounds) | "
          "max rel. diff of rho |")
    print("|---|---|---|---|---|---|---|---|")
    for prec in a.precisions.split(","):
        for n in (int(x) for x in a.grids.split(",")):
            for sm in a.schemes.split(","):
                scheme, method = sm.split(":")
                cfg = dict(before=os.path.abspath(a.before), scheme=scheme, method=method, precision=prec, n=n,
                           periods=a.periods, repeats=a.before_repeats)
                p = subprocess.run(_record.worker_cmd("step") + ["--before-worker", json.dumps(cfg)], capture_output=True,
                                   text=True, env=_record.worker_env(), cwd=str(_record.ROOT))
                if p.returncode:
                    print(p.stderr[-4000:])
                    raise SystemExit(p.returncode)
                r = json.loads(p.stdout.split("RESULT ", 1)[1])
                rows.append(r)
                print(f"| {scheme} ({method}) | {prec} | {n}² | {r['members']} | {r['s_per_step']['before'] * 1e6:.0f} | "
                      f"{r['s_per_step']['now'] * 1e6:.0f} | **{r['speedup']:.2f}** | "
                      f"{'0 (bitwise)' if r['bitwise'] else format(r['rho_max_rel_diff'], '.1e')} |", flush=True)
    return {"before": os.path.abspath(a.before), "rows": rows}


def lanes_worker(a) -> dict:
    """Part `lanes` in this process's precision (`--lanes-worker PREC`)."""
    import statistics

    import jgran

    jgran.set_precision(a.lanes_worker)
    import jax
    import jax.numpy as jnp

    from jgran import Grid, Params, initial_state
    from jgran.integrate.solve import SolverConfig, solve_batch

    todo = []
    for n in a.robust_grids:
        for scheme in ("centred", "upwind"):
            g = Grid(n, n, scheme=scheme)
            s0 = initial_state(g, 0.35, noise=1e-2, seed=0)
            for m in a.lanes_members:
                p = Params(gamma=jnp.linspace(0.25, 3.5, m))
                steps = max(4, int(2e6 / (n * n * m)))
                cfg = SolverConfig(method=ROBUST_METHOD[scheme], periods=1, steps_per_period=steps, save_periods=(0, 1))
                fs = {lay: jax.jit(lambda s, p, g=g, cfg=cfg, lay=lay: solve_batch(s, p, g, cfg, lanes=lay == "lanes"))
                      for lay in ("lanes", "vmap")}
                for f in fs.values():
                    jax.block_until_ready(f(s0, p))
                todo.append((dict(n=n, scheme=scheme, members=m, steps=steps), fs, (s0, p), {k: [] for k in fs}))
    for _ in range(a.robust_repeats):
        for _, fs, args, times in todo:
            for k, f in fs.items():
                t = time.perf_counter()
                jax.block_until_ready(f(*args))
                times[k].append(time.perf_counter() - t)
    rows = []
    for row, _, _, times in todo:
        ratio = statistics.median(v / lane for v, lane in zip(times["vmap"], times["lanes"]))
        rows.append(dict(row, precision=a.lanes_worker, vmap_over_lanes=ratio, lanes_s=times["lanes"], vmap_s=times["vmap"]))
    return {"rows": rows}


def lanes(a) -> dict:
    """Part `lanes`: one process per precision (`lanes_worker`)."""
    rows = []
    for prec in a.precisions.split(","):
        cmd = [sys.executable, "-m", "benchmarks", "step", "--lanes-worker", prec,
               "--robust-grids", ",".join(map(str, a.robust_grids)), "--lanes-members", ",".join(map(str, a.lanes_members)),
               "--robust-repeats", str(a.robust_repeats)]
        out = subprocess.run(cmd, capture_output=True, text=True, check=True, env=_record.worker_env())
        rows += json.loads([ln for ln in out.stdout.splitlines() if ln.startswith("RESULT ")][-1][7:])["rows"]
    print("| precision | n | scheme | members | vmap / lanes time (> 1: lanes faster) |")
    print("|---|---|---|---|---|")
    for r in rows:
        print(f"| {r['precision']} | {r['n']}² | {r['scheme']} | {r['members']} | {r['vmap_over_lanes']:.2f} |")
    return {"rows": rows}


def main(argv=None):
    argv = list(sys.argv[1:] if argv is None else argv)
    ap = argparse.ArgumentParser(prog="python -m benchmarks step", description=__doc__.splitlines()[0])
    ap.add_argument("--part", default="roofline,robust", help="roofline, robust, before, lanes (comma list)")
    ap.add_argument("--quick", action="store_true", help="a small version (32^2, float64, one repeat, no profile); writes "
                                                         "only to a temporary folder")
    ap.add_argument("--grids", default="32,64,128,256")
    ap.add_argument("--periods", type=int, default=2)
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--precisions", default="float64,float32")
    ap.add_argument("--schemes", default="centred:rk3,upwind:ssprk3")
    ap.add_argument("--no-profile", action="store_true")
    ap.add_argument("--robust-grids", type=lambda s: [int(x) for x in s.split(",")], default=[32, 64, 128])
    ap.add_argument("--robust-steps", type=int, default=52, help="steps per period (the same for both schemes)")
    ap.add_argument("--robust-periods", type=int, default=2)
    ap.add_argument("--robust-repeats", type=int, default=7)
    ap.add_argument("--before", help="part before: a checkout of the jgran to compare with (its jgran/ folder is used)")
    ap.add_argument("--before-repeats", type=int, default=9)
    ap.add_argument("--lanes-members", type=lambda s: [int(x) for x in s.split(",")], default=[2, 4, 8, 16, 32])
    ap.add_argument("--lanes-worker", help=argparse.SUPPRESS)
    ap.add_argument("--worker", help=argparse.SUPPRESS)
    ap.add_argument("--before-worker", help=argparse.SUPPRESS)
    a = ap.parse_args(argv)
    if a.worker:
        return roofline_worker(a)
    if a.lanes_worker:
        print("RESULT " + json.dumps(lanes_worker(a)))
        return 0
    if a.before_worker:
        print("RESULT " + json.dumps(before_worker(json.loads(a.before_worker))))
        return 0
    if a.quick:
        a.grids, a.periods, a.repeats, a.no_profile, a.precisions = "32", 1, 1, True, "float64"
        a.robust_grids, a.robust_steps, a.robust_periods, a.robust_repeats = [32], 26, 1, 1
        a.before_repeats = 3
    for part in a.part.split(","):
        load0 = _record.load_average()
        numbers = {"roofline": roofline, "robust": robust, "before": before, "lanes": lanes}[part](a)
        _record.write("step", part, numbers, argv, quick=a.quick, load=[load0, _record.load_average()])
    return 0


if __name__ == "__main__":
    sys.exit(main())
