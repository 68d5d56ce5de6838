"""`jgran dem`: the vibrated bed as 2-D discs in LAMMPS, coarse-grained to an observation file.

    jgran dem --out run/                       # run the defaults, then coarse-grain: run/observation.nc, run/mean_flow.png
    jgran dem --resume run/                    # continue a killed run from its last finished chunk
    jgran dem --coarse-grain run/ --cell 2     # coarse-grain what a run folder holds (no LAMMPS needed)
"""

from __future__ import annotations

import os
import sys

from .common import one_line_main


def _float(text):
    import argparse

    try:
        return float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not a number") from None


def add_parser(subparsers):
    from .common import one_line_errors

    p = subparsers.add_parser(
        "dem", help="a LAMMPS particle simulation of the vibrated bed, coarse-grained to an observation file for jgran fit",
        description="2-D discs (LAMMPS, gran/hooke/history) in a box that moves with the plate, y = A (1 - cos wt). Grain "
                    "units: mean diameter d = 1, g = 1. LAMMPS from the lammps wheel (pip install 'jgran[dem]') or a system lmp.")
    one_line_errors(p)
    p.add_argument("--out", default="dem", metavar="DIR", help="run folder: input, dumps, restarts, observation file (default %(default)s)")
    p.add_argument("--resume", default=None, metavar="DIR", help="continue the run in DIR from its last finished chunk")
    p.add_argument("--coarse-grain", default=None, metavar="DIR", help="only coarse-grain the dumps in DIR (a finished or killed run)")
    g = p.add_argument_group("the experiment (grain units)")
    g.add_argument("--gamma", type=_float, default=2.25, help="Gamma = A w^2 / g (default %(default)s)")
    f = g.add_mutually_exclusive_group()
    f.add_argument("--period", type=_float, default=None, help="forcing period in sqrt(d/g) (default 5)")
    f.add_argument("--frequency", type=_float, default=None, help="forcing frequency f = 1/period in sqrt(g/d)")
    g.add_argument("--width", type=_float, default=40.0, help="box width in grain diameters (default %(default)s)")
    g.add_argument("--height", type=_float, default=40.0, help="plate to lid in grain diameters (default %(default)s)")
    n = g.add_mutually_exclusive_group()
    n.add_argument("--layers", type=_float, default=None, help="fill: grains = layers x floor(width) (default 20)")
    n.add_argument("--grains", type=int, default=None, help="fill: number of grains")
    g.add_argument("--restitution", type=_float, default=0.9, help="normal restitution e in (0, 1] (default %(default)s)")
    g.add_argument("--friction", type=_float, default=0.5, help="grain-grain friction coefficient (default %(default)s)")
    g.add_argument("--wall-friction", type=_float, default=0.5, help="side walls and lid friction; 0: frictionless (default %(default)s)")
    g.add_argument("--plate-friction", type=_float, default=0.5, help="plate friction (default %(default)s)")
    g.add_argument("--polydispersity", type=_float, default=0.1, help="diameters uniform in d (1 +- p) (default %(default)s)")
    g.add_argument("--seed", type=int, default=1, help="seed of the diameters and the start (default %(default)s)")
    g.add_argument("--periods", type=int, default=200, help="recorded periods (default %(default)s)")
    g.add_argument("--spinup", type=int, default=20, help="shaken periods before recording (default %(default)s)")
    g.add_argument("--dt", type=_float, default=1e-3, help="LAMMPS timestep in sqrt(d/g) (default %(default)s)")
    g.add_argument("--frames-per-period", type=int, default=20, help="dumped frames per period (default %(default)s)")
    c = p.add_argument_group("coarse-graining")
    c.add_argument("--cell", type=_float, default=2.0, help="model cell size in grain diameters (default %(default)s)")
    c.add_argument("--phases", type=int, default=8, help="phase bins of the phase-resolved fields (default %(default)s)")
    c.add_argument("--skip-periods", type=int, default=0, help="recorded periods left out at the start (default %(default)s)")
    c.add_argument("--density-scale", type=_float, default=None, help="model density per area fraction (default 0.501/0.82)")
    c.add_argument("--model-walls", default=None, choices=("no-slip", "free-slip"),
                   help="the model's side walls in the observation file (default: no-slip, free-slip if --wall-friction 0)")
    c.add_argument("--fit-periods", type=int, default=40, help="periods the fit integrates the model for (file attribute periods; default %(default)s)")
    c.add_argument("--average-periods", type=int, default=4, help="the model's averaging window at the end (default %(default)s)")
    c.add_argument("--obs", default=None, metavar="FILE.nc", help="observation file (default DIR/observation.nc)")
    c.add_argument("--no-plot", action="store_true", help="no picture of the mean flow")
    p.set_defaults(_parser=p, _main=main)
    return p


def main(args) -> int:
    return one_line_main(_main, args)


def config_from_args(args):
    from ..particles.dem import DemConfig

    period = 5.0
    if args.frequency is not None:
        if not args.frequency > 0:
            raise ValueError(f"--frequency {args.frequency}: must be > 0")
        period = 1.0 / args.frequency
    elif args.period is not None:
        period = args.period
    kw = dict(gamma=args.gamma, period=period, width=args.width, height=args.height, restitution=args.restitution,
              friction=args.friction, wall_friction=args.wall_friction, plate_friction=args.plate_friction,
              polydispersity=args.polydispersity, seed=args.seed, periods=args.periods, spinup=args.spinup, dt=args.dt,
              frames_per_period=args.frames_per_period)
    if args.grains is not None:
        kw.update(grains=args.grains, layers=0.0)
    elif args.layers is not None:
        kw.update(layers=args.layers)
    cfg = DemConfig(**kw)
    if abs(round(period / args.dt) * args.dt - period) > 1e-9 * period:  # a whole number of steps per period
        cfg.dt = period / max(1, round(period / args.dt))
    return cfg


def _check_cg(args, cfg):
    if not args.cell > 0:
        raise ValueError(f"--cell {args.cell}: must be > 0")
    nx = cfg.width / args.cell
    if abs(nx - round(nx)) > 1e-9 * nx or round(nx) < 3 or cfg.height / args.cell < 3:
        raise ValueError(f"--cell {args.cell}: the width {cfg.width:g} must be a whole number (>= 3) of cells, and the height >= 3 cells")
    if args.phases < 1:
        raise ValueError(f"--phases {args.phases}: must be >= 1")
    if args.skip_periods < 0 or args.skip_periods >= cfg.periods:
        raise ValueError(f"--skip-periods {args.skip_periods}: must lie in [0, {cfg.periods})")


def coarse_grain_folder(out, args, cfg=None):
    """Coarse-grain the run in `out`; write the observation file (and picture); returns its path."""
    from ..particles import CellGrid, coarse_grain, observation_dataset, write_observation
    from ..particles.dem import load_frames, read_meta
    from ..particles.observations import DEFAULT_DENSITY_SCALE

    cfg = cfg or read_meta(out)
    _check_cg(args, cfg)
    obs = args.obs or os.path.join(out, "observation.nc")
    from ..files.io import check_writable

    check_writable(obs, "--obs")
    frames, plate = load_frames(out, cfg, args.skip_periods)
    nx, nz = int(round(cfg.width / args.cell)), max(1, int(round(cfg.height / args.cell)))
    fields = coarse_grain(frames, CellGrid(nx, nz, args.cell, args.cell), plate, phases=args.phases)
    walls = args.model_walls or ("free-slip" if cfg.wall_friction == 0 else "no-slip")
    exp = {k: v for k, v in cfg.meta().items() if isinstance(v, (int, float, str))}
    exp["recorded_periods_used"] = (frames.n_frames / cfg.frames_per_period)
    ds = observation_dataset(fields, gamma=cfg.gamma, omega_dem=cfg.omega, experiment=exp, x_boundary=walls,
                             density_scale=args.density_scale or DEFAULT_DENSITY_SCALE,
                             fit_periods=args.fit_periods, average_periods=args.average_periods)
    write_observation(ds, obs)
    print(f"jgran dem: {frames.n_frames} frames ({frames.n_frames / cfg.frames_per_period:g} periods) -> {obs}: "
          f"{nx} x {nz} cells of {args.cell:g} d, amplitude max|psi| = {ds.attrs['amplitude']:.3g}, rolls {ds.attrs['n_rolls']}")
    if not args.no_plot:
        from ..particles.pictures import plot_observation

        png = os.path.splitext(obs)[0] + ".png"
        plot_observation(ds, png)
        print(f"jgran dem: picture {png}")
    return obs


def _main(args) -> int:
    from ..particles.dem import find_engine, read_meta, run_dem

    if args.coarse_grain:
        if not os.path.isdir(args.coarse_grain):
            raise ValueError(f"--coarse-grain {args.coarse_grain}: no such folder")
        coarse_grain_folder(args.coarse_grain, args)
        return 0
    if args.resume:
        if not os.path.isdir(args.resume):
            raise ValueError(f"--resume {args.resume}: no such folder")
        cfg, out = read_meta(args.resume), args.resume
    else:
        cfg, out = config_from_args(args), args.out
    cfg.check()
    _check_cg(args, cfg)
    kind, eng = find_engine()
    if kind is None:
        from ..particles.dem import INSTALL_HINT

        raise ValueError(INSTALL_HINT)
    print(f"jgran dem: LAMMPS from {'the lammps Python module ' + eng.__file__ if kind == 'python' else 'the command ' + eng}; "
          f"{cfg.n_grains} grains, Gamma {cfg.gamma:g}, period {cfg.period:g} sqrt(d/g), A = {cfg.amplitude:.3g} d, "
          f"{cfg.spinup} + {cfg.periods} periods of {cfg.steps_per_period} steps", file=sys.stderr)
    try:
        info = run_dem(cfg, out, resume=bool(args.resume), engine=(kind, eng))
    except KeyboardInterrupt:
        print(f"jgran dem: interrupted; what was written stays in {out} (jgran dem --resume {out}, or --coarse-grain {out})", file=sys.stderr)
        return 130
    print(f"jgran dem: {info['chunks']} chunks in {info['seconds']:.1f} s -> {out}", file=sys.stderr)
    coarse_grain_folder(out, args, cfg)
    return 0
