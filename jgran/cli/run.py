"""`jgran run`: one simulation, written to a netCDF file and a picture."""

from __future__ import annotations

import json
import os
import time


def add_parser(subparsers):
    from .common import add_model_flags, positive_int

    p = subparsers.add_parser(
        "run",
        help="simulate one vibrated bed (default: the paper's Fig. 3 case)",
        description="Simulate model B in a box and write a netCDF file and a PNG of the mean flow and density profile.",
    )
    add_model_flags(p)
    p.add_argument("--save-every", type=positive_int, default=1, help="keep a snapshot every this many periods (default %(default)s)")
    p.add_argument("--probe", default="15,15", help="cell i,j sampled 32 times a period, or 'none' (default %(default)s, the paper's Fig. 2 cell)")
    p.add_argument("--out", default="jgran_run.nc", help="netCDF file to write (default %(default)s)")
    p.add_argument("--plot", default=None, help="PNG to write (default: --out with .png)")
    p.add_argument("--no-plot", action="store_true", help="write no picture")
    p.set_defaults(_parser=p, _main=main)
    return p


def parse_probe(text, grid):
    if text is None or str(text).lower() == "none":
        return None
    try:
        i, j = (int(v) for v in str(text).split(","))
    except ValueError:
        raise ValueError(f"--probe {text!r}: give two cell indices 'i,j' or 'none'") from None
    if not (0 <= i < grid.nx and 0 <= j < grid.nz):
        raise ValueError(f"--probe {text}: outside the {grid.nx} x {grid.nz} grid")
    return i, j


def main(args) -> int:
    from ..diagnostics import summary
    from ..fixed_bed import fixed_bed_profile
    from ..io import run_dataset, write_dataset
    from ..plot import plot_run
    from ..solve import simulate
    from .common import make_model

    grid, params, state0 = make_model(args)
    probe = parse_probe(args.probe, grid)
    start = time.perf_counter()
    run = simulate(
        state0,
        params,
        grid,
        periods=args.periods,
        method=args.method,
        dt=args.dt,
        save_every=args.save_every,
        average_periods=args.average_periods,
        probe=probe,
    )
    elapsed = time.perf_counter() - start
    ds = run_dataset(run, args.average_periods, attrs={"mean_density": args.mean_density, "noise": args.noise, "seed": args.seed, "wall_time_s": elapsed})
    write_dataset(ds, args.out)
    info = summary(run, args.average_periods)
    print(
        f"wrote {args.out}: {args.periods} periods ({args.method}, dt = {run.dt if run.dt else 'adaptive'}) in {elapsed:.1f} s; "
        f"{info['n_rolls']} rolls, convection amplitude max|psi| = {info['amplitude']:.4g}, mass drift {info['mass_drift']:.1e}"
    )
    if not args.no_plot:
        path = args.plot or os.path.splitext(args.out)[0] + ".png"
        fixed = None
        try:
            fixed = fixed_bed_profile(params.law, args.tau, args.te, grid.lz, args.mean_density)
        except ValueError:
            pass
        plot_run(ds, path, fixed_bed=fixed)
        print(f"wrote {path}")
    print(json.dumps({k: v for k, v in info.items() if k != "rolls"}))
    return 0
