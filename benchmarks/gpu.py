"""The step and large batches on an accelerator, with the achieved memory bandwidth.

Runs the main workload of the peers section (64 x Gamma, 32 x 32, rk3, jgran's
step, float64) on the default JAX device, then the large cases
-- 4096 x 32^2 and 64 x 256^2 -- with
scaling in batch and grid, float32 vs float64, and for every row the achieved
memory bandwidth against the card's.

Bytes a step must move (a lower bound, what the kernels cannot avoid): each of
the 3 right-hand sides of a Bosh3 step (FSAL) reads the state (rho, vx, vz:
N = nx nz + (nx-1) nz + nx (nz-1) values) and writes its derivative (N) and
the integrands of the carried time integrals (N), so

    bytes/step >= 3 x 3 N x itemsize x batch          ("minimal")

and with the stage combinations that a stage-by-stage method also has to do
(the input of stage 2, y + dt/2 k1, reads y and k1 and writes y2, 2N values
each with the integrals; stage 3, y + 3dt/4 k2, the same; the update
y + dt (2/9 k1 + 1/3 k2 + 4/9 k3) reads y and three stages, writes y1)

    bytes/step ~= minimal + (6 + 6 + 10) N x itemsize x batch                  ("with stages")

Achieved bandwidth = bytes/step x steps / median wall time. The card's figure
is the datasheet peak where the device name is known (table below) and, in
any case, the measured bandwidth of a large `2 x + 1` (read + write) on the
same device.

    python -m benchmarks gpu                # on a GPU machine (a few minutes)
    python -m benchmarks gpu --quick        # tiny version of every case, runs on the CPU too

A full run writes benchmarks/results/gpu.json.

numpy and py-pde are CPU programs and are left out here (`peers.py` has them).
"""

from __future__ import annotations

import argparse
import os
import sys
import time
from pathlib import Path

from benchmarks import _record, peers

HERE = Path(__file__).resolve().parent

# datasheet peak memory bandwidth, GB/s (matched by substring of jax's device_kind, most specific first)
PEAK_GBS = [
    ("H200", 4800.0), ("H100 PCIe", 2000.0), ("H100", 3350.0), ("GH200", 4000.0),
    ("A100-SXM4-80GB", 2039.0), ("A100-PCIE-80GB", 1935.0), ("A100", 1555.0),
    ("L40S", 864.0), ("L4", 300.0), ("A10G", 600.0), ("V100", 900.0), ("T4", 320.0),
    ("RTX 4090", 1008.0), ("RTX 3090", 936.0),
]


def peak_gbs(kind: str):
    for name, gbs in PEAK_GBS:
        if name.lower() in (kind or "").lower():
            return gbs
    return None


def state_values(n: int) -> int:
    """N: values of one state (rho, vx, vz) on an n x n MAC grid."""
    return n * n + 2 * (n - 1) * n


def bytes_per_step(n, batch, itemsize):
    N = state_values(n) * batch * itemsize
    minimal = 3 * 3 * N
    stages = (2 + 2 + 2) + (2 + 2 + 2) + (2 + 6 + 2)
    return minimal, minimal + stages * N


def plan(args, spp):
    R, P = args.repeats, args.periods
    jobs = []
    main = dict(n=32, batch=64, repeats=R)
    jobs.append(dict(impl="copy_bandwidth", label="copy bandwidth (2x+1, read+write)", n=0, batch=0, periods=0,
                     repeats=R, mbytes=args.copy_mbytes))
    jobs.append(dict(impl="jgran", label="jgran solve_batch", periods=P, section="main", **main))
    for b in args.batches:
        p = peers.periods_for(32, b, args.scale_periods, 1, 4 * args.scale_periods)
        jobs.append(dict(impl="jgran", label=f"jgran batch {b}, 32x32", n=32, batch=b, periods=p, repeats=R,
                         section="batch"))
    for n in args.grids:
        p = peers.periods_for(n, args.grid_batch, args.scale_periods, 1, 4 * args.scale_periods)
        jobs.append(dict(impl="jgran", label=f"jgran {args.grid_batch} x {n}x{n}", n=n, batch=args.grid_batch,
                         periods=p, repeats=R, section="grid"))
    for dt in ("float64", "float32"):
        jobs.append(dict(impl="jgran", label=f"jgran {dt}", dtype=dt, periods=P, section="dtype", **main))
        big = args.big_batch
        jobs.append(dict(impl="jgran", label=f"jgran {dt}, {big} x 32x32", dtype=dt, n=32, batch=big,
                         periods=peers.periods_for(32, big, args.scale_periods, 1), repeats=R, section="dtype"))
    return jobs


def main(argv=None):
    argv = list(sys.argv[1:] if argv is None else argv)
    ap = argparse.ArgumentParser(prog="python -m benchmarks gpu", description=__doc__.splitlines()[0])
    ap.add_argument("--quick", "--small", dest="small", action="store_true",
                    help="tiny cases, for a smoke test (runs on the CPU too); writes only to a temporary folder")
    ap.add_argument("--periods", type=int, default=20, help="periods per timed run of the main workload")
    ap.add_argument("--scale-periods", type=int, default=20, help="periods at 64 x 32^2 work in the scaling rows")
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--batches", default="1,8,64,256,1024,4096")
    ap.add_argument("--grids", default="32,64,128,256")
    ap.add_argument("--grid-batch", type=int, default=64)
    ap.add_argument("--big-batch", type=int, default=4096)
    ap.add_argument("--copy-mbytes", type=float, default=1024)
    ap.add_argument("--timeout", type=int, default=600)
    args = ap.parse_args(argv)
    if args.small:
        args.periods, args.scale_periods, args.repeats = 1, 1, 2
        args.batches, args.grids, args.grid_batch, args.big_batch = "1,64,256", "32,64", 8, 256
        args.copy_mbytes = 64
    args.batches = [int(b) for b in str(args.batches).split(",")]
    args.grids = [int(n) for n in str(args.grids).split(",")]
    os.environ.setdefault("XLA_PYTHON_CLIENT_PREALLOCATE", "false")  # so peak device memory means something

    info = peers.run_job(dict(impl="info", label="machine", n=0, batch=0, periods=0, repeats=0), args.timeout)
    spp_job = peers.run_job(dict(impl="spp", label="steps per period", n=32, batch=64, periods=0, repeats=0),
                              args.timeout)
    spp = spp_job["steps_per_period"]
    rows = []
    t0 = time.perf_counter()
    for cfg in plan(args, spp):
        r = peers.run_job(cfg, args.timeout)
        if "error" not in r and r["impl"] in ("jgran", "scan"):
            item = 4 if r.get("dtype") == "float32" else 8
            lo, hi = bytes_per_step(r["n"], r["batch"], item)
            steps = r["periods"] * r["steps_per_period"]
            r["gb_per_s_minimal"] = lo * steps / r["median_s"] / 1e9
            r["gb_per_s_with_stages"] = hi * steps / r["median_s"] / 1e9
        rows.append(r)
        msg = r.get("error") or (f"{r.get('gb_per_s', 0):.1f} GB/s" if r["impl"] == "copy_bandwidth" else
                                 f"{peers._fmt(r.get('cell_steps_per_s'))} cell-steps/s, "
                                 f"{r.get('gb_per_s_minimal', 0):.1f} GB/s (minimal bytes)")
        print(f"[{time.perf_counter() - t0:6.0f} s] {cfg['label']}: {msg}", flush=True)

    dev = next((r.get("device") for r in rows if r.get("device")), {})
    kind = dev.get("device_kind", "?")
    copy = next((r for r in rows if r["impl"] == "copy_bandwidth" and "error" not in r), None)
    peak = peak_gbs(kind)
    results = dict(machine=info.get("info", info), device=dev, datasheet_peak_gb_per_s=peak,
                   copy_gb_per_s=copy["gb_per_s"] if copy else None, steps_per_period=spp, rows=rows,
                   small=args.small)
    _record.write("gpu", "gpu", results, argv, quick=args.small,
                  note=f"device {dev.get('platform', '?')} ({kind})")

    ref = peak or (copy["gb_per_s"] if copy else None)
    print(f"\n### jgran on {dev.get('platform', '?')} ({kind}); datasheet peak "
          f"{peak if peak else 'unknown'} GB/s, measured 2x+1 copy {results['copy_gb_per_s'] or 0:.0f} GB/s\n")
    print("| configuration | cells x batch | periods | cell-steps/s | compile s | GB/s (minimal bytes) | "
          "GB/s (with stages) | % of peak (with stages) | % of copy (with stages) | peak device MB |")
    print("|---|---|---|---|---|---|---|---|---|---|")
    jg = next((r for r in rows if r.get("section") == "main" and r["impl"] == "jgran" and "error" not in r), None)
    for r in rows:
        if r["impl"] == "copy_bandwidth":
            continue
        if "error" in r:
            print(f"| {r['label']} | error: {r['error'][:100]} | | | | | | | | |")
            continue
        hi = r["gb_per_s_with_stages"]
        pk = f"{100 * hi / peak:.1f}%" if peak else "-"
        cp = f"{100 * hi / copy['gb_per_s']:.1f}%" if copy else "-"
        dmb = r.get("device", {}).get("device_peak_mb")
        print(f"| {r['label']} | {r['n'] ** 2 * r['batch']} | {r['periods']} | {peers._fmt(r['cell_steps_per_s'])} "
              f"| {r['compile_s']:.1f} | {r['gb_per_s_minimal']:.1f} | {hi:.1f} | {pk} | {cp} | "
              f"{f'{dmb:.0f}' if dmb else '-'} |")
    if jg:
        print(f"\nMain workload sweep (64 x 32^2, 200 periods), extrapolated: {jg['sweep_s_extrapolated']:.2f} s; "
              f"compile {jg['compile_s']:.1f} s.")
    if ref is None:
        print("(no bandwidth reference)")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
