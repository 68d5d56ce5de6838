"""`jgran sweep`: a bifurcation diagram in one vectorised call, written to netCDF, JSON and a PNG."""

from __future__ import annotations

import argparse
import json
import math
import os
import sys

SWEEPABLE = ("gamma", "omega", "tau", "mu", "te", "rho_c", "beta", "alpha", "mean_density")


def value_spec(text):
    """START:STOP:COUNT (evenly spaced, both ends included), a comma list, or one number."""
    import numpy as np

    text = str(text).strip()
    try:
        if ":" in text:
            parts = text.split(":")
            if len(parts) != 3:
                raise ValueError
            start, stop, count = float(parts[0]), float(parts[1]), int(parts[2])
            if count < 1:
                raise argparse.ArgumentTypeError(f"{text!r}: COUNT must be at least 1")
            values = np.linspace(start, stop, count)
        else:
            values = np.asarray([float(v) for v in text.split(",") if v.strip()])
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r}: give START:STOP:COUNT (e.g. 0.25:3.5:64), a list a,b,c, or one number") from None
    if values.size == 0 or not np.all(np.isfinite(values)):
        raise argparse.ArgumentTypeError(f"{text!r}: the values must be finite numbers")
    return values


def vary_spec(text):
    name, sep, spec = str(text).partition("=")
    name = name.strip().replace("-", "_")
    if not sep or name not in SWEEPABLE or name == "gamma":
        raise argparse.ArgumentTypeError(
            f"{text!r}: give NAME=START:STOP:COUNT with NAME one of {', '.join(n for n in SWEEPABLE if n != 'gamma')}"
        )
    return name, value_spec(spec)


def add_parser(subparsers):
    from .common import add_model_flags, positive_int

    p = subparsers.add_parser(
        "sweep",
        conflict_handler="resolve",  # --gamma takes a range here instead of one value
        help="sweep Γ (or any parameter) in one vectorised call: bifurcation diagram",
        description=(
            "Run many values of Γ (and optionally a second parameter) as one vectorised, device-sharded batch; "
            "write per-member amplitude, rolls, status and mean fields to netCDF, the numbers and the onset "
            "analysis to JSON, and the bifurcation diagram to a PNG."
        ),
    )
    add_model_flags(p)
    p.add_argument("--gamma", type=value_spec, default=value_spec("0.25:3.5:14"),
                   help="Γ values: START:STOP:COUNT, a list a,b,c, or one number (default 0.25:3.5:14)")
    g = p.add_argument_group("sweep")
    g.add_argument("--vary", type=vary_spec, default=None, metavar="NAME=SPEC",
                   help=f"a second swept parameter ({', '.join(n for n in SWEEPABLE if n != 'gamma')}); product with --gamma unless --zip")
    g.add_argument("--zip", action="store_true", help="pair --gamma and --vary member by member instead of their product")
    g.add_argument("--segments", type=positive_int, default=10, help="check/progress points along the run (default %(default)s)")
    g.add_argument("--chunk-size", type=positive_int, default=None, help="members per compiled call (default: all that fit in memory)")
    g.add_argument("--continuation", action="store_true", help="also step Γ up then down from each previous final state (hysteresis)")
    g.add_argument("--continuation-periods", type=positive_int, default=None, help="periods per continuation step (default: --periods / 2)")
    g.add_argument("--no-floor", action="store_true", help="do not add the Γ = 0 member that measures the numerical floor of the amplitude")
    g.add_argument("--distributed", action="store_true", help="call jax.distributed.initialize() first (multi-host clusters; see docs/sweep.md)")
    g.add_argument("--no-progress", action="store_true", help="no progress bar")
    g = p.add_argument_group("output")
    g.add_argument("--out", default="sweep.nc", help="netCDF file to write (default %(default)s)")
    g.add_argument("--plot", default=None, help="bifurcation diagram PNG (default: --out with .png)")
    g.add_argument("--no-plot", action="store_true", help="write no picture")
    g.add_argument("--json", default=None, help="JSON of the per-member numbers and the onset analysis (default: --out with .json)")
    g.add_argument("--insets", type=int, default=4, help="mean-flow insets in the diagram (default %(default)s)")
    p.set_defaults(_parser=p, _main=main)
    return p


def _values(args):
    import numpy as np

    values = {"gamma": np.asarray(args.gamma, dtype=float)}
    product = not args.zip
    if args.vary is not None:
        name, v = args.vary
        if v.size == 1 and product:
            raise ValueError(f"--vary {name}: give several values (a single one is just --{name.replace('_', '-')})")
        values[name] = v
        if values["gamma"].size == 1:
            values = {name: v}  # Γ fixed: a sweep over the other parameter alone
    elif args.zip:
        raise ValueError("--zip pairs --gamma with --vary: give --vary NAME=SPEC too")
    return values, product


def main(args) -> int:
    import jax
    import numpy as np

    if args.distributed:
        jax.distributed.initialize()
    from ..io import write_dataset
    from ..sweep import FAILED, continuation, onset_analysis, plot_bifurcation, subset, sweep, sweep_dataset
    from .common import make_model

    values, product = _values(args)
    gammas = values.get("gamma")
    if args.vary is not None and "gamma" not in values:
        args.gamma = float(args.gamma[0])  # the fixed Γ of a sweep over another parameter
    else:
        args.gamma = float(np.asarray(gammas)[0])
    md = values.get("mean_density")
    if md is not None:
        args.mean_density = float(np.min(md))  # make_model validates a scalar; the sweep builds one state per value
    grid, params, state0 = make_model(args)
    if args.law != "cutoff" and "rho_c" in values:
        raise ValueError(f"--vary rho_c needs --law cutoff (the {args.law} law has no locking density)")
    if args.law != "longtail" and "alpha" in values:
        raise ValueError(f"--vary alpha needs --law longtail (the {args.law} law has no alpha)")
    if args.law == "enskog" and "beta" in values:
        raise ValueError("--vary beta needs --law cutoff or longtail")
    floor = not args.no_floor and list(values) == ["gamma"] and not np.any(values["gamma"] == 0)
    run_values = {"gamma": np.concatenate([values["gamma"], [0.0]])} if floor else values
    common = dict(
        periods=args.periods,
        average_periods=args.average_periods,
        method=args.method,
        dt=args.dt,
    )
    show = not args.no_progress
    result = sweep(
        grid, params, run_values, product=product,
        state0=None if md is not None else state0, mean_density=args.mean_density, noise=args.noise, seed=args.seed,
        segments=args.segments, chunk_size=args.chunk_size, progress=show, **common,
    )
    floor_amp = None
    if floor:
        floor_amp = float(result.amplitude[-1]) if result.status[-1] != FAILED else None
        result = subset(result, np.arange(result.size - 1))
    onset = None
    if "gamma" in result.names and len(result.names) == 1:
        onset = onset_analysis(result.values["gamma"], result.amplitude, result.ok, floor=floor_amp)
    cont = None
    if args.continuation:
        if list(result.names) != ["gamma"]:
            raise ValueError("--continuation needs a sweep over --gamma alone")
        cont = continuation(
            grid, params, result.axes["gamma"], state0=state0, periods=args.continuation_periods or max(args.periods // 2, args.average_periods),
            average_periods=args.average_periods, method=args.method, dt=args.dt,
            steps_per_period=result.config.steps_per_period or None, chunk_size=args.chunk_size, progress=show,
        )
    if jax.process_index() != 0:
        return 0
    extra = {"mean_density": args.mean_density if md is None else "swept", "noise": args.noise, "seed": args.seed}
    if floor_amp is not None:
        extra["amplitude_at_gamma_0"] = floor_amp
    ds = sweep_dataset(result, onset=onset, cont=cont, attrs=extra)
    write_dataset(ds, args.out)
    n_fail = int(np.sum(result.status == FAILED))
    print(
        f"wrote {args.out}: {result.size} members x {args.periods} periods ({result.config.method}, "
        f"{result.config.steps_per_period or 'adaptive'} steps/period) on {result.devices} device(s) in {result.wall_time:.1f} s "
        f"(compile included); {n_fail} failed; max amplitude {np.nanmax(result.amplitude) if result.ok.any() else float('nan'):.4g}"
    )
    for line in result.failures():
        print("  " + line)
    if onset is not None:
        print("onset: " + onset["summary"])
    if cont is not None:
        h = cont.hysteresis()
        print(f"continuation ({cont.periods} periods a step, {cont.wall_time:.1f} s): max |A_up - A_down| / max A = "
              f"{h['max_rel_difference']:.3g}; hysteresis: {'yes, at Γ = ' + ', '.join(f'{x:.3g}' for x in h['gamma_split']) if h['hysteresis'] else 'none'}")
    json_path = args.json or os.path.splitext(args.out)[0] + ".json"
    numbers = {
        "swept": list(result.names),
        "members": [result.member(k) for k in range(result.size)],
        "periods": args.periods,
        "average_periods": args.average_periods,
        "grid": [grid.nx, grid.nz],
        "method": result.config.method,
        "scheme": grid.scheme,
        "steps_per_period": result.config.steps_per_period,
        "devices": result.devices,
        "wall_time_s": result.wall_time,
        "amplitude_at_gamma_0": floor_amp,
        "onset": onset,
    }
    if cont is not None:
        gc, up, down = cont.branches()
        numbers["continuation"] = {"gamma": gc.tolist(), "amplitude_up": up.tolist(), "amplitude_down": down.tolist(),
                                   "periods_per_step": cont.periods, "wall_time_s": cont.wall_time, **cont.hysteresis()}
    with open(json_path, "w") as f:
        json.dump(_clean(numbers), f, indent=1)
    print(f"wrote {json_path}")
    if not args.no_plot:
        if "gamma" not in ds.dims:
            print("no diagram: the plot needs Γ among the swept parameters", file=sys.stderr)
        else:
            path = args.plot or os.path.splitext(args.out)[0] + ".png"
            plot_bifurcation(ds, path, insets=args.insets, onset=onset)
            print(f"wrote {path}")
    return 0


def _clean(obj):
    """JSON-safe: NaN/inf -> None, numpy scalars -> Python."""
    if isinstance(obj, dict):
        return {k: _clean(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [_clean(v) for v in obj]
    if hasattr(obj, "item") and not isinstance(obj, (str, bytes)):
        obj = obj.item()
    if isinstance(obj, float) and not math.isfinite(obj):
        return None
    return obj
