"""`jgran fit`: fit Params leaves (beta, rho_c, alpha, gamma, ...) to run files through the full PDE solve."""

from __future__ import annotations

import math
import os
import time
import warnings


def add_parser(subparsers):
    from .common import add_precision_flag, add_spline_flags, finite_float, one_line_errors, positive_int, scheme_choice

    p = subparsers.add_parser(
        "fit",
        help="fit V0-law parameters (or any Params leaf) to run files by gradient descent through the solve",
        description=(
            "Fit parameters to one or more netCDF files written by `jgran run`. The model of each file is "
            "rebuilt from its attributes (grid, parameters, initial state, method, step, periods); files that "
            "share a grid and solver configuration are solved in one batched call. Adam (reverse-mode "
            "gradients through diffrax) then a Levenberg-Marquardt refinement (optimistix); uncertainties and correlations "
            "from the Gauss-Newton approximation at the optimum. With --law spline --params knots the law V0(rho) "
            "itself is learned: a monotone piecewise-linear spline on --knots, with a smoothness prior whose weight "
            "GCV chooses, a band per knot and the densities the data visit (docs/fit.md, 'Learning V0(rho)')."
        ),
    )
    p.add_argument("--data", nargs="+", action="extend", required=True, metavar="FILE.nc",
                   help="run files fitted together (repeat the flag or list several)")
    p.add_argument("--params", required=True, help="fitted names, comma separated (e.g. beta,rho_c; also alpha, gamma, tau, ...; "
                   "knots: every knot of --law spline)")
    p.add_argument("--init", default=None, help="start values, e.g. beta=0.5,rho_c=0.55 (default: the first file's values)")
    p.add_argument(
        "--observables", default="rho_mean",
        help="compared quantities, comma separated: profile, rho_mean, flux, probe_rho, probe_vx, probe_vz (default %(default)s)",
    )
    p.add_argument("--weights", default=None, help="observable weights, e.g. profile=1,probe_rho=0.1 (default 1 each)")
    p.add_argument("--per-file", default=None, help="names fitted with one value per file instead of a shared one (e.g. gamma)")
    p.add_argument("--transform", default=None, help="name=log|identity overrides (default log for positive physical numbers)")
    p.add_argument("--scheme", type=scheme_choice, default=None, metavar="NAME",
                   help="the spatial scheme the files were written with (centred, upwind/robust); refused if a file differs "
                   "(default: each file's own)")
    add_precision_flag(p)
    g = p.add_argument_group("learning V0(rho) (--law spline)")
    g.add_argument("--law", choices=("files", "spline"), default="files",
                   help="files: fit the numbers of each file's own law (default); spline: replace it by a monotone "
                   "piecewise-linear V0(rho) on --knots and fit that (--params knots)")
    add_spline_flags(g, values_default="linear", fit=True)
    g.add_argument("--smoothness", default="gcv", metavar="gcv|none|LAMBDA",
                   help="spline: weight of the prior on the second differences of the knot values: gcv (chosen by "
                   "generalised cross-validation of the Gauss-Newton linearisation, refitted until it settles), none, or "
                   "a fixed number (default %(default)s)")
    p.add_argument("--probe-periods", type=positive_int, default=None, help="periods of probe series compared, at the end (default: the averaging window)")
    g = p.add_argument_group("optimiser")
    g.add_argument("--adam-steps", type=int, default=None,
                   help="at most this many Adam steps before Levenberg-Marquardt (default: LM first, and 100 Adam "
                        "steps from the start, then LM again, only where LM alone stops short of the data; with a "
                        "spline law's knots LM alone; 0 for none)")
    g.add_argument("--lr", type=finite_float, default=0.05, help="Adam learning rate in the transformed parameters (default %(default)s)")
    g.add_argument("--lm-steps", type=int, default=20, help="at most this many Levenberg-Marquardt steps (default %(default)s; 0 for none)")
    g.add_argument("--jacobian", choices=("forward", "reverse", "fd"), default="forward",
                   help="Jacobian at the accepted points (stopping tests, covariance, GCV): forward (exact, forward mode "
                   "through the solve), reverse (exact, one reverse pass per residual) or fd (central differences) "
                   "(default %(default)s)")
    g.add_argument("--checkpoints", type=positive_int, default=None, help="reverse-mode checkpoints (default: ~sqrt(2 x steps), equinox's choice)")
    g = p.add_argument_group("synthetic tests and output")
    g.add_argument("--add-noise", type=finite_float, default=0.0, metavar="REL", help="add Gaussian noise of REL x RMS to each observable (default none)")
    g.add_argument("--noise-seed", type=int, default=0, help="seed of --add-noise (default %(default)s)")
    g.add_argument("--profile", action="store_true", help="also time one forward run and one gradient at the optimum")
    g.add_argument("--quiet", action="store_true", help="no line per iteration")
    p.add_argument("--out", default="jgran_fit.json",
                   help="JSON file to write (default %(default)s); every iteration also goes to OUT's name with "
                   ".iterations.jsonl, one line each as it is taken, so a killed fit keeps its path")
    p.add_argument("--plot", default=None, help="PNG to write (default: --out with .png)")
    p.add_argument("--no-plot", action="store_true", help="write no picture")
    p.set_defaults(_parser=p, _main=main)
    one_line_errors(p)
    return p


def _names(text, flag):
    out = [t.strip() for t in str(text).split(",") if t.strip()] if text else []
    if text is not None and not out:
        raise ValueError(f"{flag} {text!r}: give comma-separated names")
    return out


def _assignments(text, flag, cast=float):
    out = {}
    for item in _names(text, flag):
        key, sep, value = item.partition("=")
        if not sep or not key.strip():
            raise ValueError(f"{flag} {text!r}: give name=value pairs separated by commas (e.g. beta=0.5,rho_c=0.55)")
        try:
            v = cast(value.strip())
        except ValueError:
            raise ValueError(f"{flag}: {value.strip()!r} is not a valid value for {key.strip()}") from None
        if cast is float and not math.isfinite(v):
            raise ValueError(f"{flag}: {key.strip()} = {v} is not finite")
        out[key.strip()] = v
    return out


def main(args) -> int:
    from .common import one_line_main

    return one_line_main(_main, args)


def _main(args) -> int:
    from ..apps.fit import FitWarning, fit, load_conditions
    from .common import apply_precision, check_writable

    observables = tuple(_names(args.observables, "--observables"))
    names = _names(args.params, "--params")
    init = _assignments(args.init, "--init")
    weights = _assignments(args.weights, "--weights") if args.weights else None
    per_file = _names(args.per_file, "--per-file")
    transforms = _assignments(args.transform, "--transform", cast=str) if args.transform else None
    for path in args.data:
        if not os.path.exists(path):
            raise ValueError(f"--data {path}: no such file")
    if len(set(map(os.path.abspath, args.data))) < len(args.data):
        raise ValueError(f"--data {' '.join(args.data)}: a file is given twice; give each run file once")
    if args.add_noise < 0:
        raise ValueError(f"--add-noise {args.add_noise}: a relative noise level must be >= 0")
    check_writable(args.out, "--out")
    log_path = iterations_path(args.out)
    check_writable(log_path, "--out (its .iterations.jsonl)")
    plot_path = args.plot or os.path.splitext(args.out)[0] + ".png"
    if not args.no_plot:
        check_writable(plot_path, "--plot")
        if os.path.abspath(plot_path) == os.path.abspath(args.out):
            raise ValueError(f"--plot {plot_path} is the --out file; give distinct names")

    smoothness = _smoothness(args.smoothness)
    if args.law != "spline" and any(n in ("knots", "law.knots") for n in names):
        raise ValueError("--params knots: learning V0 needs --law spline (with --knots A:B:K)")
    apply_precision(args)
    start = time.perf_counter()
    conditions = load_conditions(args.data, observables, args.probe_periods, args.checkpoints, scheme=args.scheme)
    law, truth = None, []
    if args.law == "spline":
        from .common import make_spline

        truth = _file_laws(conditions)
        law = make_spline(args, default_law=conditions[0].params.law)
        if law.rho_knots[0] < 0:
            raise ValueError(f"--knots {args.knots}: a knot at rho = {law.rho_knots[0]:g} < 0; densities are >= 0 (V0 is "
                             "constant below the first knot): start the knots at 0 or above")
        from ..core.params import NUMBERS as _numbers

        wrong = [n for n in names if n not in _numbers and n not in ("knots", "law.knots") and not n.startswith("knots.")]
        if wrong:
            raise ValueError(f"--params {','.join(wrong)}: with --law spline the law's numbers are its knots (--params "
                             "knots); the model's own numbers (gamma, tau, ...) may be fitted beside them")
    laws = {type(c.params.law).__name__ for c in conditions} if law is None else {type(law).__name__}
    from ..core.params import NUMBERS

    shared_law_numbers = [n for n in names if n not in per_file and n not in NUMBERS]
    if len(laws) > 1 and shared_law_numbers:
        raise ValueError(f"--params {','.join(shared_law_numbers)}: the files use different laws ({', '.join(sorted(laws))}), "
                         "where these numbers mean different things; fit them with --per-file, or fit files of one law")

    log = _IterationLog(log_path, args, names)

    def progress(phase, it, loss, values):
        log.add(phase, it, loss, values, time.perf_counter() - start)
        if not args.quiet:
            text = " ".join(f"{k}={v:.6g}" if not isinstance(v, list) else f"{k}=[{', '.join(f'{x:.6g}' for x in v)}]" for k, v in values.items())
            print(f"{phase:5s} {it:4d}  loss {loss:.6e}  {text}  ({time.perf_counter() - start:.1f} s)", flush=True)

    with warnings.catch_warnings(), log.on_failure():  # warnings printed below, once
        warnings.simplefilter("ignore", FitWarning)
        result = fit(
            conditions,
            names,
            init,
            observables=observables,
            weights=weights,
            per_condition=per_file,
            transforms=transforms,
            adam_steps=args.adam_steps,
            learning_rate=args.lr,
            lm_steps=args.lm_steps,
            jacobian=args.jacobian,
            checkpoints=args.checkpoints,
            noise=args.add_noise,
            noise_seed=args.noise_seed,
            callback=progress,
            smoothness=smoothness,
            law=law,
        )
    return _write(args, result, start, plot_path, log, truth)


def _smoothness(text):
    text = str(text).strip()
    if text in ("gcv", "none"):
        return None if text == "none" else text
    try:
        v = float(text)
    except ValueError:
        raise ValueError(f"--smoothness {text!r}: give gcv, none or a number >= 0") from None
    if not (math.isfinite(v) and v >= 0):
        raise ValueError(f"--smoothness {text!r}: a weight must be a finite number >= 0")
    return v


def _file_laws(conditions):
    """(label, law) of each distinct law the data files were written with (the truth, for synthetic data)."""
    out, seen = [], set()
    for c in conditions:
        law = c.params.law
        from ..files.io import law_attrs

        key = tuple(sorted((k, str(v)) for k, v in law_attrs(law).items()))
        if key not in seen:
            seen.add(key)
            nums = ", ".join(f"{k[4:]}={v:.3g}" for k, v in law_attrs(law).items() if k.startswith("law_") and isinstance(v, float))
            out.append((f"files' law: {type(law).__name__} {nums}", law))
    return out


def iterations_path(out) -> str:
    """Where `jgran fit --out OUT` logs its iterations: OUT's name with .iterations.jsonl."""
    return os.path.splitext(out)[0] + ".iterations.jsonl"


class _IterationLog:
    """One JSON line per iteration (phase, iteration, loss, values, seconds), written and flushed as it
    is taken: a fit killed or failed after N iterations leaves them all (results before analysis).
    The file is opened at the first iteration (a fit refused before computing leaves none)."""

    def __init__(self, path, args, names):
        import jgran

        self.path, self.n, self.f = path, 0, None
        self.header = {"jgran_fit": "iterations", "data": list(args.data), "params": names,
                       "observables": args.observables, "precision": jgran.precision()}

    def _line(self, obj):
        import json

        from ..files.io import json_safe

        if self.f is None:
            os.makedirs(os.path.dirname(os.path.abspath(self.path)), exist_ok=True)
            self.f = open(self.path, "w")
            self._line(self.header)
        self.f.write(json.dumps(json_safe(obj), allow_nan=False) + "\n")
        self.f.flush()

    def add(self, phase, it, loss, values, seconds):
        self.n += 1
        self._line({"phase": phase, "iteration": it, "loss": loss, "values": values, "seconds": seconds})

    def close(self):
        if self.f is not None and not self.f.closed:
            self.f.close()

    def on_failure(self):
        """A context in which a failure says, in its one line, where the iterations so far are."""
        import contextlib

        log = self

        @contextlib.contextmanager
        def ctx():
            try:
                yield
            except (ValueError, RuntimeError, OSError) as e:
                log.close()
                if not log.n:
                    raise
                raise type(e)(f"{e} (the {log.n} iterations taken are in {log.path})") from None
            except Exception as e:  # noqa: BLE001 - a bug, but the path so far is still named
                log.close()
                if not log.n:
                    raise
                raise RuntimeError(f"unexpected {type(e).__name__}: {e} (a bug in jgran; the {log.n} iterations taken "
                                   f"are in {log.path})") from None

        return ctx()


def _write(args, result, start, plot_path, log, truth=()) -> int:
    """The fit's JSON (strict: no NaN or Infinity), its printed summary and its picture."""
    import json

    from ..apps.fit import peak_rss_mb, plot_fit, summary_lines
    from ..files.io import json_safe
    from ..files.io import atomic_write
    from .common import warn

    log.close()
    out = result.to_dict()
    out["iterations_file"] = log.path if log.n else None
    out["add_noise"] = args.add_noise
    out["noise_seed"] = args.noise_seed
    if args.profile:
        out["cost"] = result.problem.cost(result.u)
    visited = None
    if "spline" in out:  # the densities the data visit: where the learned law is decided by the data
        import numpy as np

        from ..apps.fit.spline import visited_densities, visited_range

        visited = visited_densities(args.data)
        counts, edges = np.histogram(visited, bins=40, range=(out["spline"]["rho_knots"][0], out["spline"]["rho_knots"][-1]))
        out["spline"]["visited"] = {"range_1_99_percent": list(visited_range(visited)), "min": float(visited.min()),
                                    "max": float(visited.max()), "histogram_counts": counts.tolist(),
                                    "histogram_edges": edges.tolist()}
    out["peak_rss_mb"] = peak_rss_mb()
    out["wall_time_s"] = time.perf_counter() - start
    text = json.dumps(json_safe(out), indent=1, allow_nan=False)

    def dump(tmp):
        with open(tmp, "w") as f:
            f.write(text)

    atomic_write(args.out, dump)  # the result first: the picture below may fail alone
    for line in summary_lines(result, out["wall_time_s"], out["peak_rss_mb"]):
        print(line)
    spline = result.extra.get("spline")
    if spline is not None:
        from ..core.laws import SPLINE_FLOOR

        print(f"{'learned V0' if result.moved else 'V0 NOT LEARNED (the start; the fit did not move)'} (smoothness weight {spline['lambda']:.3g} by {spline['rule']}, {spline['trace_h']:.2f} effective "
              "parameters): " + ", ".join(f"V0({x:g}) = 0 (at its bound)" if v < SPLINE_FLOOR else f"V0({x:g}) = {v:.4g} ± {s:.2g}"
                                          for x, v, s in zip(spline["rho_knots"], spline["values"], spline["sigma"])))
    if args.profile:
        c = out["cost"]
        print(
            f"one forward run {c['forward_s'] * 1e3:.1f} ms, one gradient {c['gradient_s'] * 1e3:.1f} ms "
            f"(x{c['gradient_over_forward']:.1f} wall, x{c['gradient_over_forward_cpu']:.1f} CPU)"
        )
    for w in result.warnings:
        print(f"warning: {w}")
    print(f"wrote {args.out}" + (f" (each iteration as it came: {log.path})" if log.n else ""))
    if not args.no_plot:
        data_conditions = result.problem.conditions  # the data as fitted (noise included)
        try:
            if spline is not None:
                from ..apps.fit.spline import plot_spline_fit

                plot_spline_fit(result, plot_path, truth=list(truth), visited=visited)
            else:
                plot_fit(result, data_conditions, plot_path)
            print(f"wrote {plot_path}")
        except Exception as e:  # noqa: BLE001
            warn(f"the picture {plot_path} could not be drawn ({type(e).__name__}: {e}); the fit is in {args.out}")
    return 0
