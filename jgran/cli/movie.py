"""`jgran movie`: a movie of one member of a sweep file, from its final state on.

The sweep file (`jgran sweep`) holds each member's state at the end of its run,
t = periods * T (`rho_final`, `vx_final`, `vz_final`), and everything needed to
rebuild the member's grid and parameters: the shared ones as attributes, the
swept ones as coordinates. The movie integrates the next `--periods` periods
with the sweep's method and steps (`jgran.plots.movie`). For a single run, use
`jgran run ... --movie FILE.gif` instead.
"""

from __future__ import annotations

import math
import os

from .common import one_line_main, positive_int


def add_parser(subparsers):
    from .common import one_line_errors

    p = subparsers.add_parser(
        "movie",
        help="a movie (.gif, or .mp4 with ffmpeg) of one member of a sweep file, from its final state on",
        description="Re-integrate a few forcing periods of one sweep member from its final state and draw them: "
        "density as colour, mass flux as arrows, the box moving with the plate.",
    )
    one_line_errors(p)
    p.add_argument("sweep_file", metavar="SWEEP.nc", help="a file written by jgran sweep")
    which = p.add_mutually_exclusive_group(required=True)
    which.add_argument("--member", type=int, default=None, metavar="K",
                       help="the member's flat index, 0 .. members - 1 (a product is ordered as np.meshgrid(..., indexing='ij'))")
    which.add_argument("--at", default=None, metavar="NAME=VALUE,...",
                       help="the member nearest these values of the swept parameters, e.g. gamma=2.5 or gamma=2.5,tau=1")
    p.add_argument("--out", default="movie.gif", metavar="FILE.gif", help="movie to write, .gif or .mp4 (default %(default)s)")
    p.add_argument("--periods", type=positive_int, default=2, metavar="N", help="forcing periods to show (default %(default)s)")
    p.add_argument("--frames-per-period", type=positive_int, default=24, metavar="N",
                   help="frames per forcing period, at least 2; it plays one period a second (default %(default)s)")
    p.set_defaults(_parser=p, _main=main)
    return p


def main(args) -> int:
    return one_line_main(_main, args)


def open_sweep(path):
    """A sweep file as an xarray Dataset; a one-line ValueError if it is not one, or holds no final states."""
    import xarray as xr

    if os.path.isdir(path):
        raise ValueError(f"{path}: is a folder; give a file written by jgran sweep (SWEEP.nc)")
    if not os.path.isfile(path):
        raise ValueError(f"{path}: no such file")
    try:
        ds = xr.open_dataset(path, engine="netcdf4")
    except Exception as e:  # noqa: BLE001 - corrupt or not netCDF
        raise ValueError(f"{path}: not a readable netCDF file ({type(e).__name__}: {e})") from None
    if "swept" not in ds.attrs or "amplitude" not in ds:
        hint = "; for a run file, make the movie with jgran run ... --movie FILE.gif" if "rho" in ds else ""
        raise ValueError(f"{path}: not a file written by jgran sweep{hint}")
    missing = [v for v in ("rho_final", "vx_final", "vz_final") if v not in ds]
    if missing:
        raise ValueError(f"{path}: holds no final states ({', '.join(missing)} missing: written by an older jgran); "
                         "rerun the sweep to make movies of its members")
    return ds


def pick_member(ds, member=None, at=None) -> int:
    """The flat index of the member asked for: `member` (range-checked) or the one nearest `at` ("name=value,...")."""
    import numpy as np

    from ..files.io import member_dims, member_values  # the sweep file's reader

    dims, shape = member_dims(ds)
    size = int(np.prod(shape))
    if member is not None:
        if not 0 <= member < size:
            raise ValueError(f"--member {member}: the sweep has {size} member{'s' if size != 1 else ''} (0 .. {size - 1})")
        return int(member)
    swept = str(ds.attrs["swept"]).split()
    wanted = {}
    for item in str(at).split(","):
        name, sep, value = item.partition("=")
        name = name.strip().replace("-", "_")
        try:
            v = float(value)
        except ValueError:
            v = math.nan
        if not sep or not math.isfinite(v):
            raise ValueError(f"--at {at!r}: give NAME=VALUE pairs separated by commas, e.g. {swept[0]}=1.5")
        if name not in swept:
            raise ValueError(f"--at {name}: not swept in this file (swept: {', '.join(swept)})")
        if name in wanted:
            raise ValueError(f"--at {at!r}: {name} is given twice; give each swept name once")
        wanted[name] = v
    cost = np.zeros(size)
    for name, v in wanted.items():
        vals = np.asarray([member_values(ds, np.unravel_index(k, shape))[name] for k in range(size)], dtype=float)
        lo, hi = float(np.min(vals)), float(np.max(vals))
        # the values as a summary line prints them (%g) still count as inside the range
        slack = 1e-5 * max(abs(lo), abs(hi), hi - lo)
        if not lo - slack <= v <= hi + slack:
            where = f"only {name} = {lo:g}" if hi == lo else f"{name} from {lo:g} to {hi:g}"
            raise ValueError(f"--at {name}={value.strip()}: outside the sweep, which has {where}; give a value in that "
                             "range, or --member K")
        span = (hi - lo) or 1.0  # distances in units of the swept range
        cost += ((vals - v) / span) ** 2
    return int(np.argmin(cost))


def _main(args) -> int:
    import numpy as np

    from ..files.io import member_dims, member_model, member_values  # the sweep file's reader
    from ..plots.movie import check_movie

    if args.frames_per_period < 2:
        raise ValueError(f"--frames-per-period {args.frames_per_period}: a movie needs at least 2 frames a period "
                         "(with one, every frame shows the same phase)")
    check_movie(args.out, args.periods, args.frames_per_period, what="--out")
    path = args.sweep_file
    ds = open_sweep(path)
    with ds:
        k = pick_member(ds, args.member, args.at)
        dims, shape = member_dims(ds)
        index = np.unravel_index(k, shape)
        at = dict(zip(dims, index))
        vals = ", ".join(f"{n} = {v:g}" for n, v in member_values(ds, index).items())
        if int(ds["status"].isel(at).values) != 0:
            reason = str(ds["failure_reason"].isel(at).values) if "failure_reason" in ds else "unknown"
            when = float(ds["failed_time"].isel(at).values) if "failed_time" in ds else math.nan
            raise ValueError(f"member {k} ({vals}) failed at t = {when:.6g} ({reason}): it has no final state to start "
                             "a movie from; pick a member that finished")
        precision = str(ds.attrs.get("precision", ""))
        if precision in ("float64", "float32"):  # before any array is made: the member is integrated as it was
            import jgran

            jgran.set_precision(precision)
        grid, params, state, method, spp, _ = member_model(ds, k, path)
        periods = int(ds.attrs["periods"])
    from ..plots.movie import write_movie

    period = 2 * np.pi / float(params.omega)
    n = write_movie(args.out, state, params, grid, periods * period, args.periods, args.frames_per_period,
                    method=method, steps_per_period=spp or (None if method != "tsit5" else 0),
                    label=f"sweep member {k}: {vals}, {grid.nx} × {grid.nz} cells")
    print(f"wrote {args.out}: {n} frames of member {k} ({vals}), periods {periods}..{periods + args.periods}")
    return 0
