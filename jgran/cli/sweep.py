"""`jgran sweep`: a bifurcation diagram in one vectorised call, written to netCDF, JSON and a PNG."""

from __future__ import annotations

import argparse
import math
import os

MAX_VALUES = 100_000  # values of one swept parameter
from ..core.params import NUMBERS

SWEEPABLE = NUMBERS + ("rho_c", "beta", "alpha", "mean_density")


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
            if count > MAX_VALUES:
                raise argparse.ArgumentTypeError(f"{text!r}: COUNT {count} is more than the {MAX_VALUES} values one sweep takes")
            if not (math.isfinite(start) and math.isfinite(stop)):
                raise argparse.ArgumentTypeError(f"{text!r}: START and STOP must be finite numbers")
            values = np.linspace(start, stop, count)
        else:
            items = text.split(",")
            if any(not v.strip() for v in items):
                raise argparse.ArgumentTypeError(f"{text!r}: an empty entry in the list; give numbers separated by single commas")
            values = np.asarray([float(v) for v in items])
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
    g.add_argument("--vary", type=vary_spec, default=None, action="append", metavar="NAME=SPEC",
                   help=f"a second swept parameter ({', '.join(n for n in SWEEPABLE if n != 'gamma')}); product with --gamma unless --zip")
    g.add_argument("--zip", action="store_true", help="pair --gamma and --vary member by member instead of their product")
    g.add_argument("--segments", type=positive_int, default=10, help="check/progress points along the run (default %(default)s)")
    g.add_argument("--chunk-size", type=positive_int, default=None, help="members per compiled call (default: all that fit in memory)")
    g.add_argument("--continuation", action="store_true", help="also step Γ up then down from each previous final state (hysteresis)")
    g.add_argument("--continuation-periods", type=positive_int, default=None, help="periods per continuation step (default: --periods / 2)")
    g.add_argument("--no-floor", action="store_true", help="do not add the Γ = 0 member that measures the numerical floor of the amplitude")
    g.add_argument("--distributed", action="store_true", help="call jax.distributed.initialize() first (multi-host clusters; see docs/sweep.md)")
    g.add_argument("--coordinator", default=None, metavar="HOST:PORT",
                   help="with --distributed: process 0's address and a free port (default: detected, e.g. SLURM, "
                        "or $JAX_COORDINATOR_ADDRESS)")
    g.add_argument("--num-processes", type=positive_int, default=None, metavar="N",
                   help="with --distributed: how many processes take part (default: detected); give --process-id too")
    g.add_argument("--process-id", type=int, default=None, metavar="I",
                   help="with --distributed: this process's number, 0 to N-1 (default: detected); process 0 writes the files")
    g.add_argument("--no-progress", action="store_true", help="no progress bar")
    g = p.add_argument_group("output")
    g.add_argument("--out", default="sweep.nc", help="netCDF file to write (default %(default)s)")
    g.add_argument("--plot", default=None, help="bifurcation diagram PNG, or the regime map of a two-name product (default: --out with .png)")
    g.add_argument("--no-plot", action="store_true", help="write no picture")
    g.add_argument("--json", default=None, help="JSON of the per-member numbers and the onset analysis (default: --out with .json)")
    g.add_argument("--insets", type=int, default=4, help="mean-flow insets in the diagram (default %(default)s)")
    p.set_defaults(_parser=p, _main=main)
    return p


def _values(args):
    import numpy as np

    values = {"gamma": np.asarray(args.gamma, dtype=float)}
    product = not args.zip
    if isinstance(args.vary, tuple):  # one NAME=SPEC from a --config file (not appended)
        args.vary = [args.vary]
    if args.vary is not None and len(args.vary) > 1:
        raise ValueError(f"--vary given {len(args.vary)} times ({', '.join(n for n, _ in args.vary)}): "
                         "a sweep varies Γ and at most one other parameter")
    if args.vary is not None:
        name, v = args.vary[0]
        if v.size == 1 and product:
            raise ValueError(f"--vary {name}: give several values (a single one is just --{name.replace('_', '-')})")
        values[name] = v
        if values["gamma"].size == 1:
            values = {name: v}  # Γ fixed: a sweep over the other parameter alone
    elif args.zip:
        raise ValueError("--zip pairs --gamma with --vary: give --vary NAME=SPEC too")
    return values, product


def main(args) -> int:
    from .common import one_line_main

    return one_line_main(_main, args)


def _check_before_computing(args, values):
    """Every cross-flag rule and output path, before anything compiles (issue: results lost after the sweep)."""
    from .common import check_writable

    if args.continuation:
        if list(values) != ["gamma"]:
            raise ValueError("--continuation needs a sweep over --gamma alone (no --vary)")
        cp = args.continuation_periods
        if cp is not None and cp < args.average_periods:
            raise ValueError(f"--continuation-periods {cp} is shorter than the averaging window --average-periods "
                             f"{args.average_periods}: give at least {args.average_periods}")
    paths = {"--out": args.out, "--json": _json_path(args)}
    if not args.no_plot:
        paths["--plot"] = _plot_path(args)
    for flag, path in paths.items():
        check_writable(path, flag)
    resolved = {flag: os.path.abspath(path) for flag, path in paths.items()}
    if len(set(resolved.values())) < len(resolved):
        raise ValueError(f"{', '.join(f'{k} {v}' for k, v in paths.items())}: two outputs are the same file; give distinct names")


def _distributed_options(args):
    return {k: v for k, v in (("coordinator_address", getattr(args, "coordinator", None)),
                              ("num_processes", getattr(args, "num_processes", None)),
                              ("process_id", getattr(args, "process_id", None))) if v is not None}


def _initialize_distributed(args):
    """`jax.distributed.initialize` with --coordinator/--num-processes/--process-id (each left to JAX's
    detection where not given), after checking them: a bad value is one line, before any compute."""
    import jax

    given = _distributed_options(args)
    if given and not args.distributed:
        raise ValueError("--coordinator, --num-processes and --process-id go with --distributed")
    address = given.get("coordinator_address")
    if address is not None:
        host, sep, port = str(address).rpartition(":")
        if not sep or not host or not port.isdigit() or not 0 < int(port) < 65536:
            raise ValueError(f"--coordinator {address!r}: give HOST:PORT, e.g. localhost:12357 or node001:1234")
    n, i = given.get("num_processes"), given.get("process_id")
    if (n is None) != (i is None):
        raise ValueError("--num-processes and --process-id come together: give both, or neither (detected)")
    if n is not None:
        if not 0 <= i < n:
            raise ValueError(f"--process-id {i}: give 0 to {n - 1} (--num-processes {n})")
        if address is None and not os.environ.get("JAX_COORDINATOR_ADDRESS"):
            raise ValueError("--num-processes/--process-id without a coordinator: give --coordinator HOST:PORT")
    if jax.config.jax_cpu_collectives_implementation is None:  # the CPU client only: cross-process CPU collectives
        jax.config.update("jax_cpu_collectives_implementation", "gloo")
    jax.distributed.initialize(**given)


def _json_path(args):
    return args.json or os.path.splitext(args.out)[0] + ".json"


def _plot_path(args):
    return args.plot or os.path.splitext(args.out)[0] + ".png"


def _main(args) -> int:
    import jax

    if args.distributed or _distributed_options(args):
        _initialize_distributed(args)
    grid, params, state0, values, product, md = _model(args)
    _check_before_computing(args, values)
    result, onset, floor_amp = _run_sweep(args, grid, params, state0, values, product, md)
    leader = jax.process_index() == 0
    if leader:  # the data first
        _write_files(args, grid, result, onset, None, floor_amp, md)
        _report(args, result, onset)
    cont = _run_continuation(args, grid, params, state0, result, leader, onset, floor_amp, md) if args.continuation else None
    if leader and not args.no_plot:
        _draw(args, result, onset, cont)
    return 0


def _model(args):
    """The model of the flags, and the swept values (each name checked by the one resolver)."""
    import numpy as np

    from ..apps.sweep import STATE_NAMES, parameter_path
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
    for name in values:  # e.g. rho_c needs a law that has one: the law's own leaves, whatever the law
        if name not in STATE_NAMES:
            parameter_path(name, params)
    return grid, params, state0, values, product, md


def _run_sweep(args, grid, params, state0, values, product, md):
    """The sweep (with a Gamma = 0 member for the numerical floor, dropped afterwards), then its onset
    analysis, which may fail alone. **Returns:** (result, onset or None, the floor's amplitude or None)."""
    import numpy as np

    from ..apps.sweep import FAILED, onset_analysis, subset, sweep
    from .common import warn

    floor = not args.no_floor and list(values) == ["gamma"] and not np.any(values["gamma"] == 0)
    run_values = {"gamma": np.concatenate([values["gamma"], [0.0]])} if floor else values
    result = sweep(
        grid, params, run_values, product=product,
        state0=None if md is not None else state0, mean_density=args.mean_density, noise=args.noise, seed=args.seed,
        segments=args.segments, chunk_size=args.chunk_size, progress=not args.no_progress,
        periods=args.periods, average_periods=args.average_periods, method=args.method, dt=args.dt,
    )
    floor_amp = None
    if floor:
        floor_amp = float(result.amplitude[-1]) if result.status[-1] != FAILED else None
        result = subset(result, np.arange(result.size - 1))
    onset = None
    if "gamma" in result.names and len(result.names) == 1:
        try:  # an analysis of the data: if it fails, the data are still written
            onset = onset_analysis(result.values["gamma"], result.amplitude, result.ok, floor=floor_amp)
        except Exception as e:  # noqa: BLE001
            warn(f"onset analysis failed ({type(e).__name__}: {e}); the sweep's data are written without it")
    return result, onset, floor_amp


def _report(args, result, onset) -> None:
    import numpy as np

    from ..apps.sweep import FAILED

    n_fail = int(np.sum(result.status == FAILED))
    print(
        f"wrote {args.out}: {result.size} members x {args.periods} periods ({result.config.method}, "
        f"{_steps_text(result)}) on {result.devices} device(s) in {result.wall_time:.1f} s "
        f"(compile included); {n_fail} failed; max amplitude {np.nanmax(result.amplitude) if result.ok.any() else float('nan'):.4g}"
    )
    print(f"wrote {_json_path(args)}")
    for line in result.failures():
        print("  " + line)
    if onset is not None:
        print("onset: " + onset["summary"])


def _run_continuation(args, grid, params, state0, result, leader, onset, floor_amp, md):
    """Gamma up and down from the sweep's states; it may fail alone (the sweep's files stay).
    The leader rewrites the files with it."""
    from ..apps.sweep import continuation
    from .common import warn

    cont = None
    try:
        cont = continuation(
            grid, params, result.axes["gamma"], state0=state0,
            periods=args.continuation_periods or max(args.periods // 2, args.average_periods),
            average_periods=args.average_periods, method=args.method, dt=args.dt,
            steps_per_period=result.config.steps_per_period or None, chunk_size=args.chunk_size,
            progress=not args.no_progress,
        )
    except Exception as e:  # noqa: BLE001
        warn(f"continuation failed ({type(e).__name__}: {e}); {args.out} holds the sweep without it")
    if cont is not None and leader:
        _write_files(args, grid, result, onset, cont, floor_amp, md)
        h = cont.hysteresis()
        settled = cont.periods >= 4 * args.average_periods
        print(f"continuation ({cont.periods} periods a step, {cont.wall_time:.1f} s): max |A_up - A_down| / max A = "
              f"{h['max_rel_difference']:.3g}; hysteresis: "
              f"{'yes, at Γ = ' + ', '.join(f'{x:.3g}' for x in h['gamma_split']) if h['hysteresis'] else 'none'}"
              + ("" if settled else f" (caveat: {cont.periods} periods a step may not let a state settle; "
                                    "give --continuation-periods of several times the averaging window)"))
        print(f"wrote {args.out} and {_json_path(args)} again, with the continuation")
    return cont


def _draw(args, result, onset, cont) -> None:
    """The sweep's picture (a regime map for two product names, else the bifurcation diagram);
    it may fail alone, with a one-line warning (the files stay)."""
    from ..apps.sweep import sweep_dataset
    from .common import warn

    if result.product and len(result.names) > 2:
        print(f"no picture: the regime map needs two swept names, this sweep has {len(result.names)} "
              f"({', '.join(result.names)})")
        return
    if not _is_map(result) and "gamma" not in result.names:
        warn("no diagram: the plot needs Γ among the swept parameters")
        return
    path = _plot_path(args)
    try:  # a picture of the data: if it fails, the files stay
        ds = sweep_dataset(result, onset=onset, cont=cont)
        if _is_map(result):  # two product names: a regime map instead of the bifurcation diagram
            from ..plots.regime_map import plot_regime_map

            plot_regime_map(ds, path)
            print(f"wrote {path} (regime map: {result.names[0]} x {result.names[1]})")
        else:
            from ..plots.bifurcation import plot_bifurcation

            plot_bifurcation(ds, path, insets=args.insets, onset=onset)
            print(f"wrote {path}")
    except Exception as e:  # noqa: BLE001
        what = "the regime map" if _is_map(result) else "the diagram"
        warn(f"{what} {path} could not be drawn ({type(e).__name__}: {e}); the data are in {args.out}")


def _steps_text(result) -> str:
    """'26 steps/period', or '17-144 steps/period in 4 groups' where members ran at their own steps."""
    import numpy as np

    if not result.config.steps_per_period:
        return "adaptive steps"
    steps = np.unique(result.steps_per_period) if result.steps_per_period is not None else [result.config.steps_per_period]
    if len(steps) == 1:
        return f"{steps[0]} steps/period"
    return f"{steps.min()}-{steps.max()} steps/period in {len(steps)} groups"


def _write_files(args, grid, result, onset, cont, floor_amp, md):
    """The sweep's netCDF file and its JSON numbers (atomic writes)."""
    import numpy as np

    from ..files.io import write_dataset, write_json
    from ..apps.sweep import sweep_dataset

    extra = {"mean_density": args.mean_density if md is None else "swept", "noise": args.noise, "seed": args.seed}
    if floor_amp is not None:
        extra["amplitude_at_gamma_0"] = floor_amp
    ds = sweep_dataset(result, onset=onset, cont=cont, attrs=extra)
    write_dataset(ds, args.out)
    numbers = {
        "swept": list(result.names),
        "members": [result.member(k) for k in range(result.size)],
        "periods": args.periods,
        "average_periods": args.average_periods,
        "grid": [grid.nx, grid.nz],
        "method": result.config.method,
        "scheme": grid.scheme,
        "precision": str(np.asarray(grid.dx).dtype),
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
    if _is_map(result):
        from ..plots.regime_map import regime_summary

        try:  # an analysis of the data: if it fails, the numbers are still written
            numbers["regime_summary"] = regime_summary(ds)
        except Exception as e:  # noqa: BLE001
            from .common import warn

            warn(f"regime summary failed ({type(e).__name__}: {e}); {_json_path(args)} is written without it")
    write_json(_json_path(args), _clean(numbers))


def _is_map(result):
    """A product of exactly two names: drawn as a regime map (`jgran.regime_map`)."""
    return result.product and len(result.names) == 2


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
