"""Where the time of a jgran step goes: kernels in the compiled HLO, and timed ablations.

For the main workload's shapes (64 x Gamma, 32 x 32, float64) this script

1. compiles one right-hand side, one Euler step, one Bosh3 step (stages written
   out, and stages in a fori_loop) and the diffrax `solve_batch` loop, and
   counts the kernels XLA emits (`fusion` instructions and the other
   non-trivial top-level instructions) per right-hand side / per step, reading
   the while-loop bodies of the compiled module (`.compile().as_text()`), with
   nested loops multiplied by their known trip counts;
2. counts the transcendental operations (exp, log, log1p, pow, sin) in them;
3. times steps inside a `lax.scan` of many steps (so per-call dispatch does not
   count): Euler, Bosh3 both ways, diffrax; and Euler steps with the law of
   V0 swapped (cutoff with its smoothing branch as jgran has it, cutoff power
   alone, long-tail law, V0 = 0) and with/without the carried integrals, to
   show what the transcendentals and the integrals cost.

    python benchmarks/hlo_profile.py [--steps 520] [--batch 64] [--n 32] [--dump DIR]

Prints a markdown report; `--json FILE` also writes the numbers.
"""

from __future__ import annotations

import argparse
import json
import re
import statistics
import sys
import time
from collections import Counter
from pathlib import Path

import numpy as np

import jax
import jax.numpy as jnp

import jgran
from jgran.core.laws import CutoffLaw, FunctionLaw, LongTailLaw, with_optional_leaves
from jgran.core.model import rhs
from jgran.integrate.solve import SolverConfig, batch_axes, solve_batch

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE))
from scan_stepper import face_fluxes, make_solve  # noqa: E402

TRIVIAL = {"parameter", "constant", "get-tuple-element", "tuple", "bitcast", "after-all", "partition-id",
           "replica-id", "opt-barrier"}
TRANSCENDENTAL = ("exponential", "log", "log-plus-one", "power", "sine", "cosine", "exponential-minus-one",
                  "sqrt", "rsqrt", "tanh", "divide")


# ------------------------------------------------------------------------------------------
# HLO text parsing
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


# ------------------------------------------------------------------------------------------
# the pieces
# ------------------------------------------------------------------------------------------

def setup(n, batch):
    grid = jgran.Grid(n, n)
    s0 = jgran.initial_state(grid, mean_density=0.35, noise=1e-2, seed=0)
    gam = jnp.linspace(0.25, 3.5, batch)
    params = jgran.Params(gamma=gam)
    state_b = jax.tree_util.tree_map(lambda a: jnp.broadcast_to(a, (batch,) + a.shape) + 0.0, s0)
    return grid, s0, params, state_b


def cutoff_power_only(rho, theta):
    rho_c, beta = theta
    u = rho_c - rho
    pos = u > 0
    return jnp.where(pos, jnp.where(pos, u, 1.0) ** beta, 0.0)


def cutoff_exp_log(rho, theta):
    """(rho_c - rho)^beta as exp(beta log u): not bitwise the same as pow (a few ulp), for comparison."""
    rho_c, beta = theta
    u = rho_c - rho
    pos = u > 0
    return jnp.where(pos, jnp.exp(beta * jnp.log(jnp.where(pos, u, 1.0))), 0.0)


def zero_law(rho, theta):
    return jnp.zeros_like(rho)


def laws():
    return {
        "cutoff (jgran CutoffLaw: exp(beta log u), smoothing off)": None,
        "cutoff with a smoothing leaf of 0 (smooth branch evaluated: exp + log1p + exp + log)":
            with_optional_leaves(CutoffLaw()),
        "cutoff, power u**beta (FunctionLaw; differs from exp(beta log u) by ulps)": FunctionLaw(
            cutoff_power_only, (jnp.asarray(0.501), jnp.asarray(2.0 / 3.0)), 0.501),
        "cutoff as exp(beta log u) (FunctionLaw, the same as jgran's CutoffLaw)": FunctionLaw(
            cutoff_exp_log, (jnp.asarray(0.501), jnp.asarray(2.0 / 3.0)), 0.501),
        "long-tail law (no transcendental)": LongTailLaw(),
        "V0 = 0 (no law at all)": FunctionLaw(zero_law, (), None),
    }


def with_law(params, law):
    return params if law is None else jgran.Params(gamma=params.gamma, law=law)


def make_euler_scan(grid, steps, dt, integrals=True):
    """lax.scan of `steps` Euler steps of the batched state (and, optionally, the integrals)."""

    def one(y, params):
        def step(y, t):
            state = y[0]
            d = rhs(t, state, params, grid)
            new = jax.tree_util.tree_map(lambda a, b: a + dt * b, state, d)
            if integrals:
                flux = (state.rho,) + tuple(face_fluxes(state, grid))
                ints = jax.tree_util.tree_map(lambda a, b: a + dt * b, y[1], flux)
                return (new, ints), None
            return (new,), None

        ts = dt * jnp.arange(steps, dtype=params.gamma.dtype)
        y, _ = jax.lax.scan(step, y, ts)
        return y

    return one


def _y0(state, integrals):
    if not integrals:
        return (state,)
    return (state, (jnp.zeros_like(state.rho), jnp.zeros_like(state.vx), jnp.zeros_like(state.vz)))


def make_diffrax(grid, periods, steps_per_period, batch_inside=True, solver=None):
    """diffrax Bosh3 + StepTo over the same step grid, final state only (SaveAt(t1=True)).

    `batch_inside=True`: ONE diffeqsolve whose state has a leading batch axis and
    whose vector field vmaps the right-hand side over the batch (time, step and
    loop predicate stay unbatched scalars). `False`: vmap around diffeqsolve, as
    `solve_batch` does (the while loop's predicate and carry become batched).
    With `batch_inside` the step grid is shared, so omega must not be batched.
    """
    import diffrax

    from scan_stepper import vector_field

    solver = solver or diffrax.Bosh3()
    n = periods * steps_per_period

    def one_solve(y0, period, params, vf):
        ts = period * (jnp.arange(n + 1, dtype=y0[0].rho.dtype) / steps_per_period)
        sol = diffrax.diffeqsolve(diffrax.ODETerm(vf), solver, ts[0], ts[-1], None, y0, args=params,
                                  stepsize_controller=diffrax.StepTo(ts=ts), saveat=diffrax.SaveAt(t1=True),
                                  max_steps=n, throw=False)
        return jax.tree_util.tree_map(lambda a: a[-1], sol.ys)

    if batch_inside:
        def run(state_b, params):
            axes = batch_axes(params)

            def vf(t, y, p):
                return jax.vmap(lambda yy, pp: vector_field(t, yy, pp, grid), in_axes=(0, axes))(y, p)

            assert jnp.ndim(params.omega) == 0, "batch_inside needs a shared omega"
            return one_solve(_y0(state_b, True), params.period, params, vf)
    else:
        def run(state_b, params):
            def vf(t, y, p):
                return vector_field(t, y, p, grid)

            return jax.vmap(lambda s, p: one_solve(_y0(s, True), p.period, p, vf),
                            in_axes=(0, batch_axes(params)))(state_b, params)
    return jax.jit(run)


def time_call(f, *args, repeats=5):
    jax.block_until_ready(f(*args))
    ts = []
    for _ in range(repeats):
        t = time.perf_counter()
        jax.block_until_ready(f(*args))
        ts.append(time.perf_counter() - t)
    return statistics.median(ts)


def kernel_profile(f, args, compiled_text, steps, top=8):
    """Run `f(*args)` once under `jax.profiler.trace`; per-kernel time per step, largest first.

    XLA's CPU runtime records one event per executed kernel (thunk) on the
    thread that ran it; events are summed by kernel name over all threads and
    divided by `steps`. Under contention, a kernel's duration also holds the
    time its threads waited to be scheduled.
    """
    import glob
    import tempfile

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


def report_module(label, compiled_text, per, dump=None):
    comps, entry = parse_hlo(compiled_text)
    loop = innermost_loop(comps, entry)
    if dump:
        Path(dump).mkdir(parents=True, exist_ok=True)
        (Path(dump) / (re.sub(r"\W+", "_", label) + ".hlo.txt")).write_text(compiled_text)
    if loop is None:
        info = count_kernels(comps, entry)
        tr = transcendentals(comps, [entry])
        return dict(label=label, where="entry", kernels=info["kernels"], fusions=info["fusions"],
                    ops=dict(info["ops"]), transcendentals=dict(tr), per=per)
    body, trip, _ = loop
    info = count_kernels(comps, body)
    tr = transcendentals(comps, [body])
    return dict(label=label, where=f"loop body {body} (trip {trip})", kernels=info["kernels"],
                fusions=info["fusions"], ops=dict(info["ops"]), transcendentals=dict(tr), per=per)


def transcendental_costs(shape=(64, 32, 31), repeats=5, n=100):
    """Per-element cost (ns) of the law's operations, XLA (jit) vs NumPy, float64, process CPU time."""
    x = np.random.default_rng(0).uniform(0.01, 0.5, shape)
    xj = jnp.asarray(x)
    ops = {
        "u ** (2/3)  (pow)": (lambda a: np.power(a, 2 / 3), lambda a: a ** (2 / 3)),
        "exp(2/3 log u)": (lambda a: np.exp(2 / 3 * np.log(a)), lambda a: jnp.exp(2 / 3 * jnp.log(a))),
        "exp": (np.exp, jnp.exp),
        "log": (np.log, jnp.log),
        "log1p(exp(-u))  (CutoffLaw smoothing branch)": (lambda a: np.log1p(np.exp(-a)),
                                                         lambda a: jnp.log1p(jnp.exp(-a))),
        "1 / u": (lambda a: 1 / a, lambda a: 1 / a),
        "2 u + 1  (memory-bound reference)": (lambda a: 2 * a + 1, lambda a: 2 * a + 1),
    }

    def bench(f, a):
        out = f(a)
        jax.block_until_ready(out)
        ts = []
        for _ in range(repeats):
            c = time.process_time()
            for _ in range(n):
                out = f(a)
            jax.block_until_ready(out)
            ts.append((time.process_time() - c) / n)
        return statistics.median(ts) / a.size * 1e9

    rows = []
    for name, (fn, fj) in ops.items():
        rows.append(dict(op=name, numpy_ns=bench(fn, x), xla_ns=bench(jax.jit(fj), xj)))
    return rows


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--n", type=int, default=32)
    ap.add_argument("--batch", type=int, default=64)
    ap.add_argument("--steps", type=int, default=520, help="steps per timed scan (26 per period)")
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--dump", default=None, help="write the compiled HLO texts into this folder")
    ap.add_argument("--json", default=None)
    ap.add_argument("--no-trace", action="store_true", help="skip the per-kernel profiler traces")
    args = ap.parse_args(argv)

    grid, s0, params, state_b = setup(args.n, args.batch)
    spp = 26
    dt = 2 * np.pi / spp
    axes_p = batch_axes(params)
    cells = args.n**2 * args.batch
    rows, timings = [], []

    # --- kernel counts -----------------------------------------------------------------
    f_rhs = jax.jit(jax.vmap(lambda s, p: rhs(0.3, s, p, grid), in_axes=(0, axes_p)))
    rows.append(report_module("one right-hand side (vmapped over 64)", f_rhs.lower(state_b, params).compile().as_text(),
                              "rhs", args.dump))

    def vm(fn):
        return jax.jit(jax.vmap(fn, in_axes=(0, axes_p)))

    euler = make_euler_scan(grid, args.steps, dt, integrals=True)
    f_euler = vm(lambda s, p: euler(_y0(s, True), p))
    rows.append(report_module("Euler step (+ integrals), lax.scan body", f_euler.lower(state_b, params).compile().as_text(),
                              "step", args.dump))
    periods = args.steps // spp
    f_stages = vm(make_solve(grid, periods, spp, "stages"))
    f_loop = vm(make_solve(grid, periods, spp, "stage_loop"))
    rows.append(report_module("Bosh3 step, stages written out, lax.scan body",
                              f_stages.lower(state_b, params).compile().as_text(), "step", args.dump))
    rows.append(report_module("Bosh3 step, stages in fori_loop, lax.scan body",
                              f_loop.lower(state_b, params).compile().as_text(), "step", args.dump))
    config = SolverConfig(method="rk3", periods=periods, steps_per_period=spp, save_periods=(0, periods))
    f_dfx = jax.jit(lambda s, p: solve_batch(s, p, grid, config))
    dfx_text = f_dfx.lower(s0, params).compile().as_text()
    rows.append(report_module("diffrax Bosh3 step (solve_batch), innermost while body", dfx_text, "step", args.dump))

    # --- timings of whole scans (interleaved rounds: load drifts hit every variant alike) ---
    todo = []

    def per_step(label, f, *a):
        jax.block_until_ready(f(*a))  # compile
        todo.append((label, f, a))

    per_step("Euler step + integrals", f_euler, state_b, params)
    f_euler_noint = vm(lambda s, p: make_euler_scan(grid, args.steps, dt, integrals=False)(_y0(s, False), p))
    per_step("Euler step, no integrals", f_euler_noint, state_b, params)
    for name, law in laws().items():
        p2 = with_law(params, law)
        f = jax.jit(jax.vmap(lambda s, p: make_euler_scan(grid, args.steps, dt, integrals=False)(_y0(s, False), p),
                             in_axes=(0, batch_axes(p2))))
        per_step(f"Euler step, no integrals, law: {name}", f, state_b, p2)
    per_step("Bosh3 step, stages written out (scan)", f_stages, state_b, params)
    per_step("Bosh3 step, stage fori_loop (scan)", f_loop, state_b, params)
    per_step("Bosh3 step, diffrax solve_batch", f_dfx, s0, params)
    p_pow = with_law(params, laws()["cutoff, power u**beta (FunctionLaw; differs from exp(beta log u) by ulps)"])
    f_dfx_pow = jax.jit(lambda s, p: solve_batch(s, p, grid, config))
    per_step("Bosh3 step, diffrax solve_batch, law: cutoff as u**beta", f_dfx_pow, s0, p_pow)
    p_smooth = with_law(params, with_optional_leaves(CutoffLaw()))
    f_dfx_smooth = jax.jit(lambda s, p: solve_batch(s, p, grid, config))
    per_step("Bosh3 step, diffrax solve_batch, law: cutoff with a smoothing leaf 0 (the law before this change)",
             f_dfx_smooth, s0, p_smooth)
    f_dfx_noint_equiv = vm(make_solve(grid, periods, spp, "stage_loop", integrals=False))
    per_step("Bosh3 step, stage fori_loop (scan), no integrals", f_dfx_noint_equiv, state_b, params)

    per_step("Bosh3 step, diffrax, ONE diffeqsolve with the batch inside the vector field, SaveAt(t1)",
             make_diffrax(grid, periods, spp, batch_inside=True), state_b, params)
    per_step("Bosh3 step, diffrax, vmap around diffeqsolve, SaveAt(t1)",
             make_diffrax(grid, periods, spp, batch_inside=False), state_b, params)
    try:
        from jgran.integrate.stepper import LoopedBosh3
    except ImportError:
        LoopedBosh3 = None
    if LoopedBosh3 is not None:
        per_step("Bosh3 step, jgran LoopedBosh3, ONE diffeqsolve with the batch inside the vector field, SaveAt(t1)",
                 make_diffrax(grid, periods, spp, batch_inside=True, solver=LoopedBosh3()), state_b, params)
        per_step("Bosh3 step, jgran LoopedBosh3, batch inside, law: cutoff as u**beta",
                 make_diffrax(grid, periods, spp, batch_inside=True, solver=LoopedBosh3()), state_b, p_pow)
    samples = {label: [] for label, _, _ in todo}
    cpu = {label: [] for label, _, _ in todo}
    for _ in range(args.repeats):
        for label, f, a in todo:
            t, c = time.perf_counter(), time.process_time()
            jax.block_until_ready(f(*a))
            samples[label].append(time.perf_counter() - t)
            cpu[label].append(time.process_time() - c)
    for label, _, _ in todo:
        t = statistics.median(samples[label])
        c = statistics.median(cpu[label])
        timings.append(dict(label=label, s_per_step=t / args.steps, cell_steps_per_s=cells * args.steps / t,
                            cpu_s_per_step=c / args.steps, samples=samples[label], cpu_samples=cpu[label]))
    euler_t = timings[0]["s_per_step"]

    traces = []
    if not args.no_trace:
        for label, f, a in todo:
            if label in ("Euler step + integrals", "Bosh3 step, stages written out (scan)",
                         "Bosh3 step, stage fori_loop (scan)", "Bosh3 step, diffrax solve_batch"):
                text = f.lower(*a).compile().as_text()
                traces.append((label, kernel_profile(f, a, text, args.steps)))

    # --- report --------------------------------------------------------------------------
    print(f"## HLO kernels and step costs: {args.batch} x Gamma, {args.n} x {args.n}, "
          f"{jnp.zeros(()).dtype}, jax {jax.__version__}, {jax.devices()[0].platform}\n")
    print("| compiled function | counted in | kernels | of which fusions | transcendental ops in them | top-level opcodes |")
    print("|---|---|---|---|---|---|")
    for r in rows:
        ops = ", ".join(f"{k} {v}" for k, v in sorted(r["ops"].items(), key=lambda kv: -kv[1]))
        tr = ", ".join(f"{k} {v}" for k, v in sorted(r["transcendentals"].items()))
        print(f"| {r['label']} | {r['where']} | {r['kernels']} | {r['fusions']} | {tr} | {ops} |")
    print()
    euler_c = timings[0]["cpu_s_per_step"]
    print(f"| step ({args.steps} steps in one lax.scan / diffrax loop, median of {args.repeats} interleaved rounds) "
          f"| wall us per step | x Euler (wall) | CPU us per step | x Euler (CPU) | cell-steps/s (wall) |")
    print("|---|---|---|---|---|---|")
    for t in timings:
        print(f"| {t['label']} | {t['s_per_step'] * 1e6:.0f} | {t['s_per_step'] / euler_t:.2f} | "
              f"{t['cpu_s_per_step'] * 1e6:.0f} | {t['cpu_s_per_step'] / euler_c:.2f} | "
              f"{t['cell_steps_per_s'] / 1e6:.1f} M |")
    for label, tr in traces:
        print(f"\nKernel profile, {label}: {tr['kernels']} distinct kernels, "
              f"{tr['total_us_per_step']:.0f} us of kernel time per step; largest:\n")
        print("| kernel | us per step | share | runs per step | from (jax op) | transcendentals inside |")
        print("|---|---|---|---|---|---|")
        for r in tr["top"]:
            t = ", ".join(f"{k} {v}" for k, v in r["transcendentals"].items())
            print(f"| {r['kernel']} | {r['us_per_step']:.0f} | {100 * r['share']:.0f}% | {r['calls_per_step']:.1f} | "
                  f"{r['op']} | {t} |")
    costs = transcendental_costs()
    print(f"\nPer-element cost of the law's operations, float64, {64 * 32 * 31} elements (process CPU time):\n")
    print("| operation | NumPy ns/element | XLA (jit) ns/element | XLA / NumPy |")
    print("|---|---|---|---|")
    for c in costs:
        print(f"| {c['op']} | {c['numpy_ns']:.2f} | {c['xla_ns']:.2f} | {c['xla_ns'] / c['numpy_ns']:.1f} |")
    if args.json:
        Path(args.json).write_text(json.dumps(dict(kernels=rows, timings=timings, traces=traces, op_costs=costs),
                                              indent=1, default=str))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
