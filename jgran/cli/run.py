"""`jgran run`: one simulation, written to a netCDF file and a picture.

With `--checkpoint-every N` the run is integrated in pieces of N periods and
after each piece a checkpoint (`OUT.ckpt.nc`, beside the output) is written
atomically; `--resume FILE` continues a run from its checkpoint and writes the
same outputs as an uninterrupted run (bitwise in the fields for euler and rk3).
`--dry-run` checks the flags, the config file and the checkpoint, prints the
plan, and exits without compiling anything. `--movie FILE.gif` (or .mp4) draws
the last `--movie-periods` periods, re-integrated from the snapshot at their
start (`jgran.plots.movie`), after the output file and the picture are written.
"""

from __future__ import annotations

import json
import os
import sys
import time

from .common import check_writable, one_line, one_line_main, warn
from .timings import phase

# flags that a resumed run may change; every other flag is the checkpoint's
RESUME_OVERRIDES = ("out", "plot", "no_plot", "checkpoint_every", "dry_run", "movie", "movie_periods", "frames_per_period")
NOT_STORED = ("_parser", "_main", "command", "config", "resume", "dry_run")


class Default(int):
    """A flag's default, told apart from the same number given on the command line (or in --config)."""


MOVIE_ONLY = ("movie_periods", "frames_per_period")


def add_parser(subparsers):
    from .common import add_model_flags, positive_int

    p = subparsers.add_parser(
        "run",
        help="simulate one vibrated bed (default: the paper's Fig. 3 case)",
        description="Simulate model B in a box and write a netCDF file and a PNG of the mean flow and density profile.",
    )
    add_model_flags(p)
    p.add_argument("--save-every", type=positive_int, default=1, help="keep a snapshot every this many periods (default %(default)s)")
    p.add_argument("--probe", default="auto", help="cell i,j sampled 32 times a period, or 'none' (default: 15,15, the paper's Fig. 2 cell, or the centre cell of a smaller grid)")
    p.add_argument("--initial", default=None, metavar="BRANCH.nc:STATE",
                   help="start from a periodic state stored in a branch file of `jgran continue` (STATE: its index or "
                   "kind, e.g. :end or :0) instead of the fill with noise; the grid flags must be the branch's")
    p.add_argument("--out", default="jgran_run.nc", help="netCDF file to write (default %(default)s)")
    p.add_argument("--plot", default=None, help="PNG to write (default: --out with .png)")
    p.add_argument("--no-plot", action="store_true", help="write no picture")
    g = p.add_argument_group("checkpoint/restart")
    g.add_argument(
        "--checkpoint-every", type=positive_int, default=None, metavar="PERIODS",
        help="integrate in pieces of this many periods and write a checkpoint (--out with .ckpt.nc) after each; "
        "it is removed once the output is written",
    )
    g.add_argument(
        "--resume", default=None, metavar="FILE",
        help="continue the run of this checkpoint (its flags are used; --out, --plot, --no-plot, --checkpoint-every "
        "and the movie's flags may be given)",
    )
    g.add_argument("--dry-run", action="store_true", help="check the flags (and --resume FILE), print the plan, run nothing")
    g = p.add_argument_group("movie")
    g.add_argument("--movie", default=None, metavar="FILE.gif",
                   help="after the run, a movie of its last --movie-periods periods: density, mass flux, plate position "
                   "(.gif with Pillow, or .mp4 with ffmpeg on PATH)")
    g.add_argument("--movie-periods", type=positive_int, default=Default(2), metavar="N",
                   help="periods the movie shows, re-integrated from the saved snapshot at their start (default %(default)s)")
    g.add_argument("--frames-per-period", "--movie-fps", dest="frames_per_period", type=positive_int, default=Default(24), metavar="N",
                   help="movie frames per forcing period, at least 2; it plays one period a second (default %(default)s)")
    p.set_defaults(_parser=p, _main=main)
    return p


def parse_probe(text, grid):
    if str(text).lower() == "auto":
        return (15, 15) if grid.nx > 15 and grid.nz > 15 else (grid.nx // 2, grid.nz // 2)
    if text is None or str(text).lower() == "none":
        return None
    try:
        i, j = (int(v) for v in str(text).split(","))
    except ValueError:
        raise ValueError(f"--probe {text!r}: give two cell indices 'i,j' or 'none'") from None
    if not (0 <= i < grid.nx and 0 <= j < grid.nz):
        raise ValueError(f"--probe {text}: outside the {grid.nx} x {grid.nz} grid")
    return i, j


def _flag(dest: str) -> str:
    return "--" + dest.replace("_", "-")


def stored_flags(args) -> dict:
    """The flags of a run, as the checkpoint keeps them (JSON values)."""
    out = {}
    for k, v in vars(args).items():
        if k in NOT_STORED or k.startswith("_"):
            continue
        if v is None or isinstance(v, (bool, int, float, str)):
            out[k] = v
    for k in ("out", "plot", "movie"):  # absolute: a resumed run writes where the run would have, from any folder
        if isinstance(out.get(k), str) and out[k]:
            out[k] = os.path.abspath(out[k])
    if isinstance(out.get("initial"), str) and ":" in out["initial"]:  # the branch file, from any folder too
        path, _, which = out["initial"].rpartition(":")
        out["initial"] = f"{os.path.abspath(path)}:{which}"
    return out


def _checked_flag(action, value, path):
    """A flag value read from a checkpoint, checked as the command line would check it."""
    import argparse

    name = _flag(action.dest)
    if value is None:
        if action.default is not None:
            raise ValueError(f"{path}: the checkpoint's {name} is empty")
        return None
    flag = action.nargs == 0  # a switch (store_true / store_false)
    if flag or isinstance(value, bool):
        if not (flag and isinstance(value, bool)):
            raise ValueError(f"{path}: the checkpoint's {name} = {value!r} is not a valid value")
        return value
    if action.type is not None:
        try:
            value = action.type(str(value))
        except (argparse.ArgumentTypeError, ValueError, TypeError, OverflowError) as e:
            raise ValueError(f"{path}: the checkpoint's {name}: {e}") from None
    elif not isinstance(value, str):
        raise ValueError(f"{path}: the checkpoint's {name} = {value!r} is not a string")
    if action.choices is not None and value not in action.choices:
        raise ValueError(f"{path}: the checkpoint's {name} = {value!r} is not one of {', '.join(map(str, action.choices))}")
    return value


def merge_resume_flags(args, ck, path):
    """The flags of a resumed run: the checkpoint's, with only RESUME_OVERRIDES taken from the command line."""
    parser = args._parser
    if getattr(args, "config", None):
        raise ValueError("--resume takes its flags from the checkpoint: give no --config with it")
    flags = ck.flags
    if not flags:
        raise ValueError(f"{path}: the checkpoint holds no run flags (it was not written by jgran run)")
    actions = parser.flags
    for k, v in flags.items():
        if k not in actions or k in NOT_STORED:
            raise ValueError(f"{path}: the checkpoint has flag {_flag(k)}, which this jgran run does not know")
        v = _checked_flag(actions[k], v, path)
        given = getattr(args, k)
        default = parser.get_default(k)
        if k in RESUME_OVERRIDES:
            if given == default:
                setattr(args, k, v)
        elif given != default and given != v:
            theirs = "default" if v is None else repr(v)
            raise ValueError(
                f"{_flag(k)} {given} differs from the checkpoint's {theirs}: a resumed run keeps its flags "
                f"(only {', '.join(_flag(f) for f in RESUME_OVERRIDES if f != 'dry_run')} may be given with --resume)"
            )
        else:
            setattr(args, k, v)
    return args


def _remove_stale_parts(ck_path):
    """Temporary files a killed run left half-written beside its checkpoint."""
    folder = os.path.dirname(os.path.abspath(ck_path))
    prefix = os.path.basename(ck_path) + "."
    for name in os.listdir(folder):
        if name.startswith(prefix) and name.endswith(".part"):
            try:
                os.remove(os.path.join(folder, name))
            except OSError:
                pass


def main(args) -> int:
    """Run; every failure leaves as one exception with a one-line message (JGRAN_DEBUG=1: the original)."""
    return one_line_main(_main, args)


def _main(args) -> int:
    from ..integrate import checkpoint as ckm
    from ..integrate import estimate
    from .common import make_model

    ck = None
    given = [f for f in MOVIE_ONLY if not isinstance(getattr(args, f), Default)]
    if args.resume:
        ck = ckm.read_checkpoint(args.resume)
        args = merge_resume_flags(args, ck, args.resume)
    if given and not args.movie:
        two = len(given) > 1
        raise ValueError(f"{' and '.join(_flag(f) for f in given)} only shape{'' if two else 's'} a movie: give --movie "
                         f"FILE.gif with {'them' if two else 'it'}, or drop {'them' if two else 'it'}")
    with phase("plan"):
        grid, params, state0 = make_model(args)
        if getattr(args, "initial", None):
            state0 = initial_from_branch(args.initial, grid, params)
            check_initial_fill(args, state0)
        probe = parse_probe(args.probe, grid)
        run_options = dict(periods=args.periods, method=args.method, dt=args.dt, save_every=args.save_every,
                           average_periods=args.average_periods, probe=probe)
        config, dt = ckm.plan_run(state0, params, grid, **run_options)
    if ck is not None:
        ckm.validate_checkpoint(ck, grid, config, args.resume, params=params)
    check_writable(args.out, "--out")
    plot_path = None if args.no_plot else (args.plot or os.path.splitext(args.out)[0] + ".png")
    if plot_path:
        check_writable(plot_path, "--plot")
    pieces = args.checkpoint_every is not None or ck is not None
    ck_path = ckm.checkpoint_path(args.out)
    if pieces:
        if os.path.abspath(ck_path) == os.path.abspath(args.out):
            raise ValueError(f"--out {args.out}: the checkpoint would overwrite the output; name the output *.nc")
        check_writable(ck_path, "checkpoint")
    every = min(args.checkpoint_every or config.periods, config.periods)  # more than the run: one piece
    movie_start = _check_movie_flags(args, config, plot_path, ck_path if pieces else None)

    if ck is not None and not args.dry_run:
        _remove_stale_parts(ck_path)
    seconds = estimate.estimate_seconds(config, grid)
    if seconds is not None and seconds > 600 and not args.dry_run:
        warn(f"this run is {config.periods * config.steps_per_period:.3g} steps on {grid.nx * grid.nz} cells: roughly "
             f"{estimate.describe_duration(seconds)} on a 2-core CPU (a GPU is much faster); --dry-run shows the plan, "
             "--checkpoint-every N makes it resumable, Ctrl-C stops it")
    if args.dry_run:
        print(_plan_text(args, grid, config, dt, seconds, ck, pieces, every, ck_path, movie_start))
        return 0
    start = time.perf_counter()
    if not pieces:
        from ..integrate.solve import simulate

        with phase("solve"):
            run = simulate(state0, params, grid, **run_options)
        if run.config != config:  # plan_run mirrors simulate; a run in pieces relies on it
            raise RuntimeError("jgran.integrate.checkpoint.plan_run no longer plans what simulate runs (a bug in jgran)")
        elapsed = time.perf_counter() - start
    else:
        with phase("solve"):
            run = _run_in_pieces(args, state0, params, grid, config, dt, every, ck, ck_path)
        if run is None:
            return 130
        elapsed = run.elapsed
    with phase("write"):  # the picture inside it is its own phase, draw
        info = _write_outputs(args, run, params, grid, elapsed, plot_path)
    if pieces and os.path.exists(ck_path):
        os.remove(ck_path)  # the output now holds the whole run
    if args.movie:
        with phase("movie"):
            _make_movie(args, run, movie_start)
    print(json.dumps({k: v for k, v in info.items() if k != "rolls"}))
    return 0


def initial_from_branch(spec, grid, params):
    """--initial BRANCH.nc:STATE: the stored periodic state, on a grid that must be the run's; a
    warning where the run's Params differ from the state's (it then starts off its orbit)."""
    import numpy as np

    from ..files.branch import read_branch
    from ..files.io import grid_attrs, params_attrs

    path, sep, which = str(spec).rpartition(":")
    if not sep or not path or not which:
        raise ValueError(f"--initial {spec}: give BRANCH.nc:STATE (STATE: a stored state's index or kind, e.g. :end)")
    bs = read_branch(path, which)
    mine, theirs = grid_attrs(grid), grid_attrs(bs.grid)
    diff = [k for k in mine if mine[k] != theirs[k]]
    if diff:
        raise ValueError(f"--initial {spec}: the state is on another grid ({', '.join(f'{k} {theirs[k]}' for k in diff)}, "
                         f"the run has {', '.join(f'{k} {mine[k]}' for k in diff)}); give the branch's grid flags")
    pa, pb = params_attrs(params), params_attrs(bs.params)
    off = [k for k in pb if k in pa and pa[k] != pb[k] and not (isinstance(pa[k], float) and np.isclose(pa[k], pb[k],
                                                                                                  rtol=1e-12, atol=0))]
    if off:
        warn(f"--initial {spec}: the state is periodic at {', '.join(f'{k} = {pb[k]:g}' if isinstance(pb[k], float) else f'{k} = {pb[k]}' for k in off)}; "
             f"this run has {', '.join(f'{k} = {pa[k]:g}' if isinstance(pa[k], float) else f'{k} = {pa[k]}' for k in off)}")
    if bs.periods != 1:
        warn(f"--initial {spec}: a period-{bs.periods} state (it repeats after {bs.periods} periods)")
    return bs.state


def check_initial_fill(args, state0) -> None:
    """The run records --mean-density as its fill: with --initial it must be the state's."""
    import numpy as np

    fill = float(np.mean(np.asarray(state0.rho)))
    if abs(fill - args.mean_density) > 1e-9 * abs(fill):
        raise ValueError(f"--initial {args.initial}: the state's fill is {fill:.12g}, not --mean-density "
                         f"{args.mean_density:g}; give --mean-density {fill:.12g}")


def _plan_text(args, grid, config, dt, seconds, ck, pieces, every, ck_path, movie_start) -> str:
    """`--dry-run`'s one line: what the run would do, and roughly how long it would take."""
    from ..integrate import checkpoint as ckm
    from ..integrate import estimate

    steps = f"{config.steps_per_period} steps/period, dt = {dt:.6g}" if dt else "adaptive steps"
    plan = (
        f"plan: {grid.nx} x {grid.nz} cells, {config.method}, {steps}, {config.periods} periods, "
        f"{len(config.save_periods)} snapshots (~{ckm.estimate_bytes(config, grid) / 2**20:.3g} MiB) -> {args.out}"
    )
    if seconds is not None:  # every fixed-step plan gets its estimate (short ones: start-up and compilation add to it)
        extra = ", plus a few seconds to start and compile" if seconds < 60 else ""
        plan += f"; roughly {estimate.describe_duration(max(seconds, 1.0))} on a 2-core CPU{extra}"
    if ck is not None:
        plan += f"; resumes at period {ck.period}"
    if pieces:
        plan += f"; checkpoints every {every} periods to {ck_path}"
    if args.movie:
        plan += (f"; then a movie of periods {movie_start}..{config.periods} "
                 f"({args.movie_periods * args.frames_per_period} frames) -> {args.movie}")
    return plan


def _run_in_pieces(args, state0, params, grid, config, dt, every, ck, ck_path):
    """The run in pieces of `every` periods, a checkpoint after each; None if interrupted (Ctrl-C),
    having said how to continue."""
    from ..integrate import checkpoint as ckm
    from ..integrate.health import BlowUpError

    last = {"period": ck.period if ck else 0, "printed": 0.0}

    def on_checkpoint(c):
        ckm.write_checkpoint(ck_path, c)
        last["period"] = c.period
        now = time.perf_counter()
        if now - last["printed"] > 5 or c.period == config.periods:
            print(f"checkpoint: period {c.period}/{config.periods} -> {ck_path}", flush=True)
            last["printed"] = now

    try:
        return ckm.run_in_pieces(
            state0, params, grid, config, dt, every=every, resume=ck, flags=stored_flags(args), on_checkpoint=on_checkpoint
        )
    except BlowUpError as e:
        kept = f"; the last checkpoint (period {last['period']}) is kept in {ck_path}" if last["period"] else ""
        raise BlowUpError(f"{e}{kept}") from None
    except KeyboardInterrupt:
        where = f"; continue with: jgran run --resume {ck_path}" if last["period"] else ""
        print(f"jgran run: interrupted at period {last['period']}/{config.periods}{where}", file=sys.stderr)
        return None


def _write_outputs(args, run, params, grid, elapsed, plot_path) -> dict:
    """The run file first, then its summary line and the picture; a failure after the file is
    written says in one line that the data are there (the picture alone is a warning)."""
    from ..analysis.diagnostics import summary
    from ..files.io import raw_run_dataset, run_dataset, write_dataset

    attrs = {"mean_density": args.mean_density, "noise": args.noise, "seed": args.seed, "wall_time_s": elapsed}
    if getattr(args, "initial", None):  # the start is that state, not the fill with noise
        attrs["initial"] = args.initial
    try:
        ds = run_dataset(run, args.average_periods, attrs=attrs)
    except Exception as e:  # noqa: BLE001 - the analysis failed: keep the snapshots, then say so
        write_dataset(raw_run_dataset(run, attrs), args.out)
        raise RuntimeError(f"the analysis of the run failed ({type(e).__name__}: {one_line(e)}); its snapshots are in "
                           f"{args.out} (without means, streamfunction or rolls)") from None
    dense = _packing_warning(run, params)
    if dense:
        ds.attrs["rho_bound_warning"] = dense
    write_dataset(ds, args.out)
    # pictures of an older run under the same names would sit beside this run's data as if they were its own
    stale = [p for p in (plot_path, args.movie) if p and os.path.isfile(p)]
    for path in stale:
        os.remove(path)
    if dense:
        warn(dense)
    try:
        info = summary(run, args.average_periods)
    except Exception as e:  # noqa: BLE001
        raise RuntimeError(f"the run's summary failed after its data were written ({type(e).__name__}: {one_line(e)}); "
                           f"the data are in {args.out}") from None
    print(
        f"wrote {args.out}: {args.periods} periods ({run.config.method}, dt = {run.dt if run.dt else 'adaptive'}) in {elapsed:.1f} s; "
        f"{info['n_rolls']} rolls ({ds.attrs['n_main_rolls']} main), convection amplitude max|psi| = {info['amplitude']:.4g}, mass drift {info['mass_drift']:.1e}"
    )
    if plot_path:
        with phase("draw"):
            _draw_picture(args, ds, params, grid, plot_path, removed=plot_path in stale)
    return info


def _draw_picture(args, ds, params, grid, plot_path, removed=False):
    """The PNG of the run, with the fixed bed's profile where it can be computed; a failure is one warning line."""
    from ..plots.plot import plot_run
    from ..theory.fixed_bed import fixed_bed_profile

    fixed = None
    try:  # a reference curve only: the picture is drawn without it if it cannot be had
        fixed = fixed_bed_profile(params.law, args.tau, args.te, grid.lz, args.mean_density)
    except ValueError:
        pass  # no fixed bed exists (a fill at or above rho_c)
    except Exception as e:  # noqa: BLE001 - e.g. its ODE cannot meet its tolerances in float32
        warn(f"the fixed-bed curve (eq. 7) is left out of {plot_path}: it could not be computed "
             f"in {ds.attrs.get('precision', 'this precision')} ({one_line(e).split(' (an internal check')[0]})")
    try:  # a picture of the data: if it fails, the file stays
        plot_run(ds, plot_path, fixed_bed=fixed)
        print(f"wrote {plot_path}")
    except Exception as e:  # noqa: BLE001
        old = "; the older picture of that name was removed" if removed else ""
        warn(f"the picture {plot_path} could not be drawn ({type(e).__name__}: {one_line(e)}){old}; the data are in {args.out}")


def _check_movie_flags(args, config, plot_path, ck_path):
    """The movie's flags, checked before any compile; returns the period it starts at (None: no movie).

    The movie starts from the run's snapshot at period `periods - movie_periods`, so that
    snapshot must be in the save schedule (every --save-every periods, the averaging window, the end).
    """
    if not args.movie:
        return None
    from ..plots.movie import check_movie

    if args.frames_per_period < 2:
        raise ValueError(f"--frames-per-period {args.frames_per_period}: a movie needs at least 2 frames a period "
                         "(with one, every frame shows the same phase)")
    check_movie(args.movie, args.movie_periods, args.frames_per_period, what="--movie")
    if args.movie_periods > config.periods:
        raise ValueError(f"--movie-periods {args.movie_periods}: the run has only {config.periods} periods")
    start = config.periods - args.movie_periods
    if start not in config.save_periods:
        fits = sorted(config.periods - p for p in config.save_periods if p < config.periods)
        near = min(fits, key=lambda n: (abs(n - args.movie_periods), n))
        raise ValueError(
            f"--movie-periods {args.movie_periods} starts the movie at period {start}, which --save-every {args.save_every} "
            f"does not save: give a --save-every that divides {start} (e.g. 1), or --movie-periods {near}")
    from ..plots.movie import frames_path

    others = {"--out": args.out, "--plot": plot_path, "checkpoint": ck_path}
    if any(p and os.path.abspath(p) == os.path.abspath(frames_path(args.movie)) for p in others.values()):
        raise ValueError(f"--movie {args.movie}: its frames would be kept in {frames_path(args.movie)} if it cannot be "
                         "drawn, which is another output's name: give the movie another name")
    for flag, path in others.items():
        if path and os.path.abspath(path) == os.path.abspath(args.movie):
            raise ValueError(f"--movie {args.movie} is the same file as {flag}: give the movie its own name")
    return start


def _make_movie(args, run, start):
    """The movie of the last periods, from the run's snapshot at `start` (after the data are written)."""
    import jax
    import numpy as np

    from ..plots.movie import write_movie

    k = int(np.flatnonzero(np.asarray(run.solution.period_index) == start)[0])
    state = jax.tree_util.tree_map(lambda a: a[k], run.solution.state)
    try:  # a picture of the data: if it fails, the file stays
        n = write_movie(args.movie, state, run.params, run.grid, float(np.asarray(run.solution.t)[k]), args.movie_periods,
                        args.frames_per_period, method=run.config.method, steps_per_period=run.config.steps_per_period,
                        rtol=run.config.rtol, atol=run.config.atol)
        print(f"wrote {args.movie}: {n} frames, periods {start}..{run.config.periods}")
    except Exception as e:  # noqa: BLE001
        text = one_line(e)
        if not text.startswith(f"the movie {args.movie} "):  # write_movie's own sentence says where its frames are
            text = f"the movie {args.movie} could not be made ({type(e).__name__}: {text})"
        warn(f"{text}; the data are in {args.out}")



PACKING_TOLERANCE = 2.0  # warn beyond twice the packing bound (the default case reaches 1.15 x rho_c)


def _packing_warning(run, params) -> str | None:
    """A sentence if the density went beyond what a granular bed can be (`jgran.core.laws.density_bound`), else None."""
    import numpy as np

    from ..core.laws import density_bound

    rho_max = float(np.nanmax(np.asarray(run.solution.state.rho)))
    bound = density_bound(params.law)
    if not rho_max > PACKING_TOLERANCE * bound:  # impacts compress a bed a little past rho_c in the paper's case too
        return None
    return (f"the density reached rho_max = {rho_max:.4g}, {rho_max / bound:.3g} times the packing bound {bound:g} "
            f"of {'this law (its rho_c)' if getattr(params.law, 'cutoff', None) is not None else 'the paper (close packing)'}: "
            "model B has no packing bound, so such a state is not a granular bed (docs/schemes.md)")
