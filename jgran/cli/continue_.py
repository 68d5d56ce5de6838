"""`jgran continue`: pseudo-arclength continuation of the periodic state in one Params number,
with Floquet multipliers by symmetry class at every point, bifurcation points located, and
(--switch) the branches that bifurcate at pitchforks and period doublings continued.

Writes the branch file (netCDF with the periodic states, `jgran.files.branch`, and its numbers as
JSON beside it; both rewritten atomically after every point: nothing computed is lost) and a picture (amplitude max|psi| against the parameter, stable solid, unstable dashed, special
points marked; below it the largest |multiplier| of each class). docs/continuation.md.
"""

from __future__ import annotations

import math
import os
import sys
import time

from .common import check_writable, finite_float, one_line_main, positive_int, warn


def add_parser(subparsers):
    from .common import add_model_flags

    p = subparsers.add_parser(
        "continue",
        help="continue the periodic state in a parameter: branch, Floquet stability, bifurcation points",
        description=(
            "Pseudo-arclength continuation of the time-periodic state of model B in one Params number "
            "(--param, default gamma) from --start to --stop: Newton-Krylov on the period map with the mass held "
            "fixed and the mirror symmetry imposed (the floquet machinery of `jgran stability --floquet`), the "
            "leading Floquet multipliers of each symmetry class at every point, folds, pitchforks, period doublings "
            "and Neimark-Sacker points located by bisection. The model flags are those of `jgran run`; --periods is "
            "the spin-up from rest before the first Newton solve. Writes the branch file (netCDF with the periodic states, "
            "its numbers also as JSON) after every point, and a PNG."
        ),
    )
    add_model_flags(p, spinup=True)
    g = p.add_argument_group("continuation")
    g.add_argument("--param", default="gamma", help="the Params number continued: gamma, tau, mu, omega, te, beta, "
                   "rho_c, ... (default %(default)s)")
    g.add_argument("--start", type=finite_float, default=None,
                   help="the parameter's value at the first point (default with --from: the start file's value)")
    g.add_argument("--stop", type=finite_float, required=True, help="the parameter's value where the branch ends")
    g.add_argument("--ds", type=finite_float, default=0.25, help="first arclength step (about a parameter step) "
                   "(default %(default)s)")
    g.add_argument("--ds-min", type=finite_float, default=1e-3, help="smallest step: a corrector failing below it "
                   "ends the branch (default %(default)s)")
    g.add_argument("--ds-max", type=finite_float, default=None, help="largest step (default 4 x --ds)")
    g.add_argument("--max-steps", type=positive_int, default=60, help="most continuation steps (default %(default)s)")
    g.add_argument("--newton-tol", type=finite_float, default=None,
                   help="corrector tolerance on |P(y) - y| / |y| (default 1e-10 in float64, 2e-5 in float32)")
    g.add_argument("--steps-per-period", type=positive_int, default=None,
                   help="fixed steps per forcing period along the whole branch (default: the stability estimate at "
                   "the more demanding end, or from --dt)")
    g.add_argument("--k", type=positive_int, default=6, help="Floquet multipliers computed per symmetry class "
                   "(default %(default)s)")
    g.add_argument("--locate-tol", type=finite_float, default=1e-3,
                   help="bifurcation points are bracketed to this arclength (about the parameter) (default %(default)s)")
    g.add_argument("--gmres-restart", type=positive_int, default=40,
                   help="Krylov space of the bordered GMRES solves, as the floquet Newton's (default %(default)s)")
    g.add_argument("--gmres-maxiter", type=positive_int, default=4, help="GMRES restarts (default %(default)s)")
    g.add_argument("--at", type=_float_list, default=(), metavar="V1,V2,...",
                   help="also solve for the periodic state at these parameter values as the branch passes them "
                   "(to compare with a sweep or a run at the same values)")
    g.add_argument("--no-detect", action="store_true", help="record the stability but do not locate bifurcation points")
    g.add_argument("--asymmetric", action="store_true",
                   help="do not impose the mirror symmetry (multipliers of the whole zero-mass space)")
    g.add_argument("--switch", action="store_true",
                   help="at each located pitchfork or period doubling, continue the bifurcating branch (asymmetric, "
                   "or period 2) towards --stop")
    g.add_argument("--from", "--from-run", dest="from_run", default=None, metavar="FILE[:WHICH]",
                   help="start from a file instead of spinning up from rest, with that file's grid, walls, law and "
                   "parameters (the model flags are then not used; --start, if given, still sets the continued number): "
                   "a `jgran run` file (its last snapshot), a `jgran sweep` file with :VALUE (the member whose value of "
                   "--param is VALUE) or :#K (member K, as stored), or a branch file of `jgran continue` with :STATE "
                   "(a stored state's index or kind, e.g. :end; Newton from it at its steps per period, no spin-up)")
    g.add_argument("--out", default="jgran_branch.nc", help="branch file to write: netCDF (the points, the special "
                   "points and the periodic states), with the numbers also as JSON beside it (.json) "
                   "(default %(default)s)")
    g.add_argument("--save-states", default="special", metavar="special|all|every:K",
                   help="periodic states kept in the branch file: the special points and each branch's ends "
                   "(special), every point too (all), or every K-th point too (default %(default)s)")
    g.add_argument("--sweep", default=None, metavar="SWEEP.nc",
                   help="overlay this `jgran sweep` file's amplitudes (its members along --param) on the diagram")
    g.add_argument("--plot", default=None, help="PNG to write (default: --out with .png)")
    g.add_argument("--no-plot", action="store_true", help="write no picture")
    _add_second_flags(p)  # two-parameter continuation (issue 23 part A; the functions at the end of this file)
    p.set_defaults(_parser=p, _main=main)
    return p


def _float_list(text):
    import argparse

    try:
        vals = tuple(float(v) for v in str(text).split(",") if v.strip())
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r}: give comma-separated numbers, e.g. 1,2,3") from None
    if not vals or not all(math.isfinite(v) for v in vals):
        raise argparse.ArgumentTypeError(f"{text!r}: give finite numbers")
    return vals


def main(args) -> int:
    return one_line_main(_main, args)


def _check_args(args) -> None:
    """Every continuation flag, before anything is compiled (one-line ValueError)."""
    if args.start is None and args.from_run is None:
        raise ValueError("--start: give the parameter's value at the first point (or --from FILE to start at a file's)")
    if args.start is not None and args.start == args.stop:
        raise ValueError(f"--start {args.start:g} --stop {args.stop:g}: give two different values")
    for flag, v in (("--ds", args.ds), ("--ds-min", args.ds_min),
                    ("--newton-tol", 1.0 if args.newton_tol is None else args.newton_tol),
                    ("--locate-tol", args.locate_tol)):
        if v <= 0:
            raise ValueError(f"{flag} {v:g}: must be positive")
    ds_max = args.ds_max if args.ds_max is not None else 4 * args.ds
    if not args.ds_min <= args.ds <= ds_max:
        raise ValueError(f"--ds-min {args.ds_min:g} --ds {args.ds:g} --ds-max {ds_max:g}: need ds-min <= ds <= ds-max")
    if args.method == "tsit5":
        raise ValueError("--method tsit5: the period map needs a fixed-step method; give rk3, ssprk3, euler or an imex-* method")
    if args.newton_tol is not None and args.newton_tol >= 1e-2:
        raise ValueError(f"--newton-tol {args.newton_tol:g}: must be well below 1 (e.g. 1e-10)")
    if args.periods == 0 and args.from_run is None:
        raise ValueError("--periods 0: Newton from rest does not find the periodic state; give a spin-up "
                         "(e.g. --periods 200) or --from FILE to start from a stored state")
    if args.from_run is not None and not os.path.isfile(_split_from(args.from_run)[0]):
        raise ValueError(f"--from {args.from_run}: no such file")
    if os.path.splitext(args.out)[1] not in (".nc", ".json"):
        raise ValueError(f"--out {args.out}: name the branch file *.nc (its numbers go to *.json beside it)")
    from ..files.branch import parse_save_states

    args.save_every_k = parse_save_states(args.save_states)
    if args.sweep is not None and not os.path.isfile(args.sweep):
        raise ValueError(f"--sweep {args.sweep}: no such file")
    _check_second_flags(args)


def _split_from(text):
    """(path, which) of --from FILE[:WHICH] (a file whose own name holds ':' is taken whole)."""
    if os.path.isfile(text) or ":" not in text:
        return text, None
    path, which = text.rsplit(":", 1)
    return path, which


def _model(args):
    """Grid, Params, the starting state and where it came from: from the flags (spin-up from rest),
    or from --from FILE[:WHICH] (a run file's last snapshot, a sweep member's final state, a branch
    file's stored state), with that file's model."""
    from .common import make_model

    if args.from_run is None:
        grid, params, state0 = make_model(args)
        return grid, params, state0, "rest"
    import xarray as xr

    from ..files.branch import KIND as BRANCH_KIND
    from ..files.branch import read_branch
    from .common import apply_precision

    apply_precision(args)
    path, which = _split_from(args.from_run)
    try:
        with xr.open_dataset(path, engine="netcdf4") as f:
            attrs = dict(f.attrs)
    except Exception as e:  # noqa: BLE001 - not netCDF: one line
        raise ValueError(f"--from {path}: not a readable netCDF file ({type(e).__name__}: {e})") from None
    if attrs.get("file_kind") == BRANCH_KIND:
        if which is None:
            raise ValueError(f"--from {path}: a branch file; say which state, e.g. {path}:end or {path}:0")
        bs = read_branch(path, which)
        if bs.periods != 1:
            raise ValueError(f"--from {args.from_run}: a period-{bs.periods} state; continuation starts from a period-1 state")
        if args.method is None and attrs.get("method"):
            args.method = str(attrs["method"])
        args.periods = 0  # a stored periodic state: Newton from it, no spin-up
        if args.steps_per_period is None and args.dt is None and attrs.get("steps_per_period"):
            args.steps_per_period = int(attrs["steps_per_period"])  # the same discrete map as the branch's
        return bs.grid, bs.params, bs.state, f"state {which} ({bs.kind} at {bs.name} = {bs.p:.6g}) of {path}"
    if "swept" in attrs:
        return _from_sweep(args, path, which)
    if which is not None:
        raise ValueError(f"--from {args.from_run}: a run file takes no :{which} (its last snapshot is used)")
    import jax.numpy as jnp

    from ..core.state import State
    from ..files.io import grid_from_attrs, open_run, params_from_attrs

    ds = open_run(path)
    grid, params = grid_from_attrs(ds.attrs, path), params_from_attrs(ds.attrs, path)
    if "vx_face" not in ds or "vz_face" not in ds:
        raise ValueError(f"--from {path}: the file holds no staggered velocities (vx_face, vz_face)")
    state0 = State(rho=jnp.asarray(ds["rho"].values[-1]), vx=jnp.asarray(ds["vx_face"].values[-1]),
                   vz=jnp.asarray(ds["vz_face"].values[-1]))
    if args.method is None and "method" in ds.attrs and ds.attrs["method"] != "tsit5":
        args.method = str(ds.attrs["method"])
    return grid, params, state0, f"the last snapshot of {path}"


def _spinup_failure(args, grid, params, state0, method, spp) -> str:
    """Why the spin-up gave no finite state, in `jgran run`'s words: the same periods and step rerun
    as a run, whose health check names the time, the cell and the cause of the blow-up."""
    from ..integrate.health import BlowUpError
    from ..integrate.solve import simulate

    periods = max(int(args.periods), 1)
    try:
        simulate(state0, params, grid, periods=periods, method=method, dt=float(params.period) / spp,
                 save_every=1, average_periods=1)
    except BlowUpError as e:
        return f"the spin-up from rest blew up ({e})"
    except ValueError as e:
        return f"the spin-up cannot run ({e})"
    return (f"the state after the {periods}-period spin-up is not finite under the period map (a run of the same "
            "periods stays finite); try another --start or --scheme robust")


def _from_sweep(args, path, which):
    """The final state of one member of a sweep file: :#K (member K in the file's order) or :VALUE
    (the member whose value of --param is VALUE, to 1e-9 relative; the first such in file order)."""
    import numpy as np
    import xarray as xr

    from ..files.io import member_dims, member_model, member_values
    from ..integrate.health import FINISHED

    name = args.param.replace("-", "_")
    with xr.open_dataset(path, engine="netcdf4") as f:
        ds = f.load()
    dims, shape = member_dims(ds)
    n = int(np.prod(shape))
    values = [member_values(ds, np.unravel_index(k, shape)) for k in range(n)]
    if which is None:
        if n != 1:
            raise ValueError(f"--from {path}: a sweep of {n} members; say which, e.g. {path}:#0 or {path}:VALUE of {name}")
        k = 0
    elif which.startswith("#"):
        try:
            k = int(which[1:])
        except ValueError:
            k = -1
        if not 0 <= k < n:
            raise ValueError(f"--from {path}:{which}: give a member index #0..#{n - 1}")
    else:
        try:
            v = float(which)
        except ValueError:
            raise ValueError(f"--from {path}:{which}: give :#K (a member index) or a value of {name}") from None
        if name not in values[0]:
            raise ValueError(f"--from {path}:{which}: the sweep does not vary {name} (it varies "
                             f"{', '.join(values[0])}); give :#K")
        hits = [j for j, m in enumerate(values) if abs(m[name] - v) <= 1e-9 * max(1.0, abs(v))]
        if not hits:
            have = sorted({m[name] for m in values})
            raise ValueError(f"--from {path}:{which}: no member has {name} = {v:g} (the sweep has {len(have)} values, "
                             f"{have[0]:g}..{have[-1]:g}); give one of them or :#K")
        k = hits[0]
    if "status" in ds and int(np.asarray(ds["status"].values).reshape(-1)[k]) != FINISHED:
        raise ValueError(f"--from {path}: member #{k} failed in the sweep; start from another")
    grid, params, state0, method, spp, vals = member_model(ds, k, path)
    if args.method is None and method != "tsit5":
        args.method = method
    desc = ", ".join(f"{a} = {b:g}" for a, b in vals.items())
    return grid, params, state0, f"the final state of member #{k} ({desc}) of {path}"


def _main(args) -> int:
    import numpy as np

    from ..analysis.continuation import (PeriodicProblem, Settings, continue_branch, default_steps_per_period,
                                         start_periodic, switch_branch)
    from ..analysis.continuation.periodic import check_branch_values, check_steps_per_period
    from ..integrate.solve import check_run_numbers
    from ..core.params import number_path, with_number
    from ..files.branch import chosen_states, write_branch
    from ..files.io import grid_attrs, json_safe, params_attrs, write_json
    from ..integrate.solve import default_method

    _check_args(args)
    nc_path, json_path = (os.path.splitext(args.out)[0] + ext for ext in (".nc", ".json"))
    check_writable(nc_path, "--out")
    check_writable(json_path, "--out (its JSON)")
    plot_path = None if args.no_plot else (args.plot or os.path.splitext(args.out)[0] + ".png")
    if plot_path:
        check_writable(plot_path, "--plot")
    name = args.param.replace("-", "_")
    overlay = None if args.sweep is None else sweep_overlay(args.sweep, name)
    grid, params, state0, origin = _model(args)
    if args.start is None:  # --from: start where the file's state is
        args.start = float(number_path(name, params)(params))
        if args.start == args.stop:
            raise ValueError(f"--from {args.from_run} is at {name} = {args.start:g} = --stop: give another --stop")
    if args.newton_tol is None:  # what the precision can reach
        args.newton_tol = 2e-5 if str(np.asarray(grid.dx).dtype) == "float32" else 1e-10
    if args.smoothing is not None:
        if type(params.law).__name__ != "CutoffLaw" or args.smoothing <= 0:
            raise ValueError(f"--smoothing {args.smoothing:g}: a positive smoothing of the cutoff law (--law cutoff)")
        params = with_number(params, "smoothing", args.smoothing)
    number_path(name, params)  # an unknown name: the list of names, before any compile
    if args.second_param:  # the same for the second number, before the branch is computed
        number_path(args.second_param.replace("-", "_"), params)
        check_branch_values(args.second_param.replace("-", "_"), params, grid,
                            [("--second-range value", v) for v in _second_values(args.second_range)],
                            fill=float(np.mean(np.asarray(state0.rho))))
    method = args.method or default_method(grid)
    check_run_numbers(method, grid)  # the method exists and suits the scheme
    # every value the branch is asked to reach must be one `jgran run` accepts (tau > 0, gamma >= 0, slip
    # lengths only on slip walls, rho_c above the fill), and --at values must lie on the way
    fill = float(np.mean(np.asarray(state0.rho)))
    lo, hi = min(args.start, args.stop), max(args.start, args.stop)
    outside = [v for v in args.at if not lo <= v <= hi]
    if outside:
        raise ValueError(f"--at {','.join(f'{v:g}' for v in outside)}: outside the branch's range {lo:g}..{hi:g} "
                         f"(--start {args.start:g}, --stop {args.stop:g}); give values between them")
    check_branch_values(name, params, grid, [("--start", args.start), ("--stop", args.stop)]
                        + [("--at", v) for v in args.at], fill=fill)
    params = with_number(params, name, args.start)
    settings = Settings(ds=args.ds, ds_min=args.ds_min, ds_max=args.ds_max if args.ds_max is not None else 4 * args.ds,
                        max_steps=args.max_steps, tol=args.newton_tol, detect=not args.no_detect,
                        locate_tol=args.locate_tol, at=tuple(args.at))
    # one fixed step for the whole branch, stable at every planned value of it (and checked again at
    # every point the branch reaches: PeriodicProblem.step_check), never fewer than run's floor
    if args.steps_per_period is not None:
        spp, flag = args.steps_per_period, f"--steps-per-period {args.steps_per_period}"
    elif args.dt is not None:
        spp, flag = max(1, math.ceil(float(params.period) / args.dt - 1e-9)), f"--dt {args.dt:g}"
    if args.steps_per_period is not None or args.dt is not None:
        check_steps_per_period(method, params, grid, state0, name, (args.start, args.stop), spp, flag)
    else:
        spp = default_steps_per_period(method, params, grid, state0, name, (args.start, args.stop))
        if args.second_param:  # the curves move the second number too: the step must hold at each of its values
            spp = max(default_steps_per_period(method, with_number(params, args.second_param.replace("-", "_"), q),
                                               grid, state0, name, (args.start, args.stop))
                      for q in _second_values(args.second_range))
    if args.second_param and (args.steps_per_period is not None or args.dt is not None):
        for q in _second_values(args.second_range):
            check_steps_per_period(method, with_number(params, args.second_param.replace("-", "_"), q), grid, state0,
                                   name, (args.start, args.stop), spp, f"{flag} ({args.second_param} = {q:g})")
    problem = PeriodicProblem(grid, params, name, steps_per_period=spp, method=method, symmetric=not args.asymmetric,
                              k=args.k, restart=args.gmres_restart, maxiter=args.gmres_maxiter)
    head = {
        "command": "jgran continue " + " ".join(sys.argv[2:]) if sys.argv[1:2] == ["continue"] else "jgran continue",
        "parameter": name, "start": args.start, "stop": args.stop, "origin": origin,
        "grid": grid_attrs(grid), "params": params_attrs(params), "mean_density": None,
        "time_stepping": {"method": method, "steps_per_period": spp},
        "settings": {k: getattr(settings, k) for k in ("ds", "ds_min", "ds_max", "max_steps", "tol", "locate_tol")},
        "symmetry": "mirror-symmetric branch (imposed)" if problem.symmetric else "no symmetry imposed",
        "mass_mode": "excluded: multipliers on the zero-mass subspace (the neutral multiplier 1 of the mass)",
        "spinup_periods": args.periods,
    }
    branches = []
    t0 = time.perf_counter()
    p_first = params  # the Params at the first point (the branch file's attributes)

    def save(extra=None):
        # both files after every point (an interrupted run keeps everything it computed): the
        # numbers as JSON, and the netCDF with the periodic states chosen by --save-states too
        every = branches + ([extra] if extra is not None and extra not in branches else [])
        elapsed = time.perf_counter() - t0
        out = dict(head, branches=[b.to_dict() for b in every], seconds=elapsed,
                   states_file=nc_path)
        write_json(json_path, json_safe(out, drop_private=True))
        write_branch(nc_path, every, grid, p_first, name, chosen_states(every, args.save_every_k),
                     attrs={k: v for k, v in dict(head, seconds=elapsed, method=method, steps_per_period=spp).items()
                            if k not in ("grid", "params")})

    y0 = problem.pm.flatten(state0)
    print(f"jgran continue: {grid.nx} x {grid.nz} {grid.scheme}, {method} with {spp} steps/period; "
          f"the periodic state at {name} = {args.start:g} from {origin} ({args.periods} periods, then Newton)", flush=True)
    ps = start_periodic(problem, y0, args.start, spinup_periods=args.periods, tol=args.newton_tol)
    head["mean_density"] = problem.rho_bar
    head["start_state"] = ps.to_dict()
    if not ps.converged:
        if not ps.residuals:  # the spin-up (or the first period map) did not stay finite
            head["stop_reason"] = f"no periodic state at {name} = {args.start:g}: " + _spinup_failure(
                args, grid, problem.params_at(args.start), state0, method, spp)
        else:
            head["stop_reason"] = (f"no periodic state at {name} = {args.start:g}: Newton did not converge in "
                                   f"{len(ps.residuals) - 1} steps (relative residuals "
                                   f"{', '.join(f'{r:.1e}' for r in ps.residuals)}, tolerance {ps.tol_used:.1e}); "
                                   "try more --periods, another --start, or a looser --newton-tol")
        save()
        raise RuntimeError(head["stop_reason"] + f" (written to {args.out})")

    shown, first_branch = {}, [None]

    def progress(br):
        if first_branch[0] is None:
            first_branch[0] = br
        if br.points and shown.get(id(br)) != len(br.points):
            shown[id(br)] = len(br.points)
            pt = br.points[-1]
            mm = max((float(np.max(m)) for m in pt.moduli.values() if len(m)), default=float("nan"))
            iters = len(pt.newton) - 1
            if br is first_branch[0] and pt.index == 0:  # the first point: Newton from the spin-up counts
                iters += len(ps.residuals) - 1
            print(f"  {name} = {pt.p:.6g}  max|psi| = {pt.info.get('amplitude', float('nan')):.4e}  max|mu| = {mm:.6f}"
                  f"  {'stable' if pt.stable else 'unstable'}  ({iters} Newton)", flush=True)
        save(br)

    br = continue_branch(problem, ps.y, args.start, args.stop, settings=settings, on_point=progress,
                         label="primary branch")
    branches.append(br)
    save()
    if args.switch:
        for sp in list(br.special):
            if sp["kind"] not in ("pitchfork", "period doubling"):
                continue
            print(f"jgran continue: switching at the {sp['kind']} at {name} = {sp['p']:.6g}", flush=True)
            try:
                nb = switch_branch(problem, sp, args.stop, settings=settings, on_point=progress)
            except (ValueError, RuntimeError) as e:
                warn(f"branch switching at the {sp['kind']} at {name} = {sp['p']:.6g} failed: {e}")
                continue
            branches.append(nb)
            save()
    if args.second_param:  # two-parameter continuation of the primary branch's special points
        _run_second(args, problem, br, name, params)
    for b in branches:
        print(f"{b.label}: {len(b.points)} points, ended: {b.stop_reason}")
        for sp in b.special:
            mu = sp.get("multiplier")
            print(f"  {sp['kind']} at {name} = {sp['p']:.6f} (bracket {sp['p_bracket'][0]:.6f}..{sp['p_bracket'][1]:.6f}), "
                  f"{sp['symmetry_class']} class" + (f", multiplier {mu[0]:.6f}{mu[1]:+.6f}i" if mu else "")
                  + ("" if sp.get("located", True) else f"; warning: {sp['warning']}"))
    if plot_path:
        try:
            plot_branches([b.to_dict() for b in branches], name, plot_path,
                          title=f"{grid.nx} x {grid.nz} {grid.scheme}, {method} {spp} steps", sweep=overlay)
        except Exception as e:  # noqa: BLE001 - the data are written; a picture that fails is a warning
            warn(f"the picture {plot_path} could not be drawn: {e}")
            plot_path = None
    print(f"wrote {nc_path}, {json_path}" + (f", {plot_path}" if plot_path else ""))
    return 0


def sweep_overlay(path, name: str) -> dict:
    """--sweep FILE: the finished members' values of `name` and amplitudes (and the failed
    members' values), for the diagram; read before any compile, with a one-line error for a file
    that is no sweep or does not vary `name`. Members of a map: every member, along `name`."""
    import numpy as np
    import xarray as xr

    from ..files.io import member_dims, member_values
    from ..integrate.health import FINISHED

    try:
        with xr.open_dataset(path, engine="netcdf4") as f:
            ds = f.load()
    except Exception as e:  # noqa: BLE001 - not netCDF: one line
        raise ValueError(f"--sweep {path}: not a readable netCDF file ({type(e).__name__}: {e})") from None
    if "swept" not in ds.attrs or "amplitude" not in ds:
        raise ValueError(f"--sweep {path}: not a file written by `jgran sweep`")
    swept = str(ds.attrs["swept"]).split()
    if name not in swept:
        raise ValueError(f"--sweep {path}: the sweep varies {', '.join(swept)}, not {name}; overlay a sweep of {name}")
    dims, shape = member_dims(ds)
    n = int(np.prod(shape))
    p = np.array([member_values(ds, np.unravel_index(k, shape))[name] for k in range(n)])
    amp = np.asarray(ds["amplitude"].values, dtype=float).reshape(-1)
    ok = np.asarray(ds["status"].values).reshape(-1) == FINISHED
    return {"p": p, "amplitude": amp, "ok": ok, "path": os.path.basename(str(path)),
            "periods": ds.attrs.get("periods"), "nx": ds.attrs.get("nx"), "nz": ds.attrs.get("nz")}


_MARKERS = {"fold": ("s", "tab:red"), "pitchfork": ("^", "tab:purple"), "branch point": ("v", "tab:brown"),
            "period doubling": ("D", "tab:orange"), "Neimark-Sacker": ("o", "tab:green")}


def plot_branches(branches, name: str, path, title: str = "", sweep: dict | None = None) -> None:
    """The branch diagram from branch dicts (`Branch.to_dict()`, or the "branches" of a branch
    file): amplitude against the parameter, stable solid, unstable dashed, special points marked
    and labelled, an early end marked; below, the largest |multiplier| per symmetry class.
    `sweep` (`sweep_overlay`): a sweep's members drawn as points over it (failed ones as crosses
    on the axis)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import numpy as np

    from ..analysis.continuation.bifurcations import SHORT_NAMES
    from ..plots.plot import save_png

    fig, (ax, bx) = plt.subplots(2, 1, figsize=(8, 8), sharex=True, gridspec_kw={"height_ratios": [3, 2]})
    colours = plt.rcParams["axes.prop_cycle"].by_key()["color"]
    seen_kinds, top, low = set(), 1.0, 1.0
    for i, b in enumerate(branches):
        pts = b["points"]
        if not pts:
            continue
        c = colours[i % len(colours)]
        p = np.array([q["p"] for q in pts])
        a = np.array([np.nan if q.get("amplitude") is None else q["amplitude"] for q in pts])
        st = [q["stable"] for q in pts]
        marks = [(q["s_bracket"][0], q["p"], q["amplitude"]) for q in b.get("special_points", [])]
        ss = [q["s"] for q in pts]
        for j in range(len(p) - 1):
            # a segment in the style of its ends; where the stability changes, split at the special point there
            inner = [(mp, ma) for ms, mp, ma in marks if ss[j] <= ms <= ss[j + 1] and ma is not None]
            if st[j] != st[j + 1] and inner:
                xs, ys = [p[j], inner[0][0], p[j + 1]], [a[j], inner[0][1], a[j + 1]]
                ax.plot(xs[:2], ys[:2], "-" if st[j] else "--", color=c, lw=1.8, label=b["label"] if j == 0 else None)
                ax.plot(xs[1:], ys[1:], "-" if st[j + 1] else "--", color=c, lw=1.8)
            else:
                ax.plot(p[j:j + 2], a[j:j + 2], "-" if st[j] and st[j + 1] else "--", color=c, lw=1.8,
                        label=b["label"] if j == 0 else None)
        ax.plot(p, a, ".", color=c, ms=4)
        req = [j for j, q in enumerate(pts) if q.get("requested")]
        if req:
            ax.plot(p[req], a[req], "o", color=c, ms=6, mfc="white", label=f"{b['label']}: points asked for (--at)")
        reason = b.get("stop_reason") or ""
        if reason and not reason.startswith("reached the bound"):
            ax.plot([p[-1]], [a[-1]], "x", color="k", ms=9, mew=2)
            short = "leaves the model's range" if "model's range" in reason else reason.split(":")[0]
            ax.annotate(f"ends: {short}", (p[-1], a[-1]), textcoords="offset points", xytext=(-8, -16), ha="right",
                        fontsize=8)
        for cls in pts[0]["max_modulus"]:
            mm = np.array([np.nan if q["max_modulus"].get(cls) is None else q["max_modulus"][cls] for q in pts])
            if np.any(np.isfinite(mm)):
                top, low = max(top, float(np.nanmax(mm))), min(low, float(np.nanmin(mm)))
            bx.plot(p, mm, marker=".", color=c, ls={"symmetric": "-", "antisymmetric": ":", "all": "-."}.get(cls, "-"),
                    lw=1.2, label=f"{b['label']}: {cls}")
        for n_sp, sp in enumerate(b.get("special_points", [])):
            m, mc = _MARKERS.get(sp["kind"], ("x", "k"))
            ax.plot([sp["p"]], [sp["amplitude"]], m, color=mc, ms=9, mfc="none", mew=2,
                    label=sp["kind"] if sp["kind"] not in seen_kinds else None)
            seen_kinds.add(sp["kind"])
            ax.annotate(f"{SHORT_NAMES.get(sp['kind'], sp['kind'])} {sp['p']:.4g}", (sp["p"], sp["amplitude"]),
                        textcoords="offset points", xytext=(6, -12 if n_sp % 2 == 0 else 6), fontsize=7, color=mc)
            if sp.get("modulus") is not None:
                bx.plot([sp["p"]], [sp["modulus"]], m, color=mc, ms=8, mfc="none", mew=2)
    if sweep is not None:
        ok = sweep["ok"]
        what = f"sweep {sweep['path']}" + (f" ({sweep['periods']} periods from rest)" if sweep.get("periods") else "")
        ax.plot(sweep["p"][ok], sweep["amplitude"][ok], "+", ms=9, color="k", mew=1.2, zorder=5, label=what)
        if (~ok).any():
            ax.plot(sweep["p"][~ok], np.zeros(int((~ok).sum())), "x", color="tab:red", ms=6, zorder=5,
                    label=f"sweep: {int((~ok).sum())} failed members")
    ax.set_ylabel("max |ψ| of the mean flow")
    ax.set_title(f"branch of periodic states in {name}" + (f" ({title})" if title else "") +
                 "\nsolid: stable, dashed: unstable", fontsize=10)
    ax.legend(fontsize=7, loc="best")  # where the branch and the end's label leave room
    bx.axhline(1.0, color="k", lw=0.8)
    if top > 1.5:  # a strongly unstable stretch would flatten the rest
        bx.set_ylim(low - 0.05 * (1.5 - low), 1.5)
        bx.text(0.01, 0.97, f"clipped at 1.5 (largest {top:.3g})", transform=bx.transAxes, fontsize=7, va="top")
    bx.set_xlabel(name)
    bx.set_ylabel("largest |multiplier|")
    bx.legend(fontsize=7, loc="best")
    fig.tight_layout()
    save_png(fig, path)


# ---------------------------------------------------------------------------------------------------------------
# two-parameter continuation: --second-param NAME --second-range A:B[:n] (continue_special_point)
# ---------------------------------------------------------------------------------------------------------------


def _add_second_flags(p):
    g = p.add_argument_group("two-parameter continuation")
    g.add_argument("--second-param", default=None, metavar="NAME",
                   help="continue each fold and multiplier crossing located on the primary branch in this second "
                   "Params number (tau, mu, omega, beta, ...): the curve p_c(NAME), written as JSON and a PNG")
    g.add_argument("--second-range", default=None, metavar="A:B[:n]",
                   help="the values of --second-param to reach: n (default 5) values from A to B (the curve starts "
                   "at the model's own value and goes up and down from it)")
    g.add_argument("--second-tol", type=finite_float, default=1e-4,
                   help="the re-location's secant stops at this step in the continued parameter (default %(default)s)")
    g.add_argument("--second-out", default=None, metavar="FILE.json",
                   help="the curves' file (default: --out with _<NAME>.json; its picture beside it, .png)")


def _second_values(text):
    parts = str(text).split(":")
    try:
        if len(parts) not in (2, 3):
            raise ValueError
        a, b = float(parts[0]), float(parts[1])
        n = int(parts[2]) if len(parts) == 3 else 5
    except ValueError:
        raise ValueError(f"--second-range {text!r}: give A:B or A:B:n, e.g. 0.9:1.1:5") from None
    if not (math.isfinite(a) and math.isfinite(b)) or a == b or n < 1:
        raise ValueError(f"--second-range {text!r}: give two different finite values and n >= 1")
    return [a + (b - a) * i / max(n - 1, 1) for i in range(n)] if n > 1 else [b]


def _check_second_flags(args) -> None:
    if (args.second_param is None) != (args.second_range is None):
        raise ValueError("--second-param and --second-range go together: give both (e.g. --second-param tau "
                         "--second-range 0.9:1.1:5)")
    if args.second_param is None:
        return
    if args.second_param.replace("-", "_") == args.param.replace("-", "_"):
        raise ValueError(f"--second-param {args.second_param}: the second number must differ from --param")
    if args.no_detect:
        raise ValueError("--second-param needs located special points: drop --no-detect")
    if args.second_tol <= 0:
        raise ValueError(f"--second-tol {args.second_tol:g}: must be positive")
    _second_values(args.second_range)


def _run_second(args, problem, branch, name, params) -> None:
    from ..analysis.continuation import continue_special_point
    from ..core.params import number_path
    from ..files.io import write_json

    second = args.second_param.replace("-", "_")
    number_path(second, params)
    values = _second_values(args.second_range)
    out_path = args.second_out or os.path.splitext(args.out)[0] + f"_{second}.json"
    curves = []

    def save(curve=None):
        data = {"parameter": name, "second": second, "values": values,
                "curves": [c.to_dict() for c in curves] + ([curve.to_dict()] if curve is not None else [])}
        write_json(out_path, data)

    if not branch.special:
        save()
        print(f"jgran continue: the primary branch has no special point, so there is no curve to continue in "
              f"{second} (wrote {out_path} with no curves)", flush=True)
        return
    for sp in branch.special:
        print(f"jgran continue: the {sp['kind']} at {name} = {sp['p']:.6g} continued in {second}", flush=True)
        try:
            curve = continue_special_point(problem, sp, second, values, p_tol=args.second_tol, on_point=save)
        except (ValueError, RuntimeError) as e:
            warn(f"the {sp['kind']} at {name} = {sp['p']:.6g} was not continued in {second}: {e}")
            continue
        curves.append(curve)
        save()
        for pt in curve.ordered():
            print(f"  {second} = {pt['q']:.6g}: {name}_c = {pt['p']:.6f}, d{name}_c/d{second} = {pt['dp_dq']:.4g}")
        for leg, reason in curve.stop_reasons.items():
            print(f"  {leg}: {reason}")
    save()
    png = os.path.splitext(out_path)[0] + ".png"
    if curves and not args.no_plot:
        try:
            _plot_second(curves, name, second, png)
        except Exception as e:  # noqa: BLE001 - the curves are written; a picture that fails is a warning
            warn(f"the picture {png} could not be drawn: {e}")
            png = None
    print(f"wrote {out_path}" + (f", {png}" if curves and png and not args.no_plot else ""))


def _plot_second(curves, name, second, path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from ..analysis.continuation.bifurcations import SHORT_NAMES

    fig, ax = plt.subplots(figsize=(6, 4))
    for i, c in enumerate(curves):
        ax.plot(c.q, c.p, "o-", color=f"C{i}", label=f"{SHORT_NAMES.get(c.kind, c.kind)} ({c.kind})")
    ax.set_xlabel(second)
    ax.set_ylabel(f"{name} at the special point")
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)
