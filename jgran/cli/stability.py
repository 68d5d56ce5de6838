"""`jgran stability`: the analytic linear stability of section III (eqs. 8-28).

Writes DIR/fig10.png (bouncing block), DIR/fig11.png (sigma_eff(q)) and
DIR/stability.json (Gamma_c and q_c per method and criterion, the
bouncing-block table, the existence criterion, the fixed-bed check).

Extension hook: ``build_report(...)`` returns the JSON dict; ``REPORT_HOOKS``
is a list of callables ``hook(report, args)`` run by ``main`` after it, before
the file is written, and ``PARSER_HOOKS`` a list of ``hook(parser)`` run by
``add_parser``. A ``--floquet`` option belongs there: append a parser hook
adding the flag and a report hook filling ``report["floquet"]``.
"""

from __future__ import annotations

import argparse
import math
import os

PARSER_HOOKS: list = []
REPORT_HOOKS: list = []

PAPER = {"gamma_c": 2.27, "q_c": 0.95, "q_c_at_2.32": 1.11, "band_at_2.2": False}


def _float_list(text):
    try:
        vals = [float(v) for v in str(text).split(",") if v.strip()]
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r}: give comma-separated numbers, e.g. 2.2,2.27,2.32") from None
    if not vals or not all(math.isfinite(v) and v > 0 for v in vals):
        raise argparse.ArgumentTypeError(f"{text!r}: give positive finite numbers")
    return vals


def _q_grid(text):
    try:
        a, b, n = str(text).split(":")
        a, b, n = float(a), float(b), int(n)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r}: give START:STOP:COUNT, e.g. 0:2:401") from None
    if not (math.isfinite(a) and math.isfinite(b) and 0 <= a < b and n >= 2):
        raise argparse.ArgumentTypeError(f"{text!r}: need 0 <= START < STOP and COUNT >= 2")
    return a, b, n


def _names(allowed):
    def parse(text):
        vals = [v.strip() for v in str(text).split(",") if v.strip()]
        bad = [v for v in vals if v not in allowed]
        if not vals or bad:
            raise argparse.ArgumentTypeError(f"{text!r}: choose from {', '.join(allowed)}")
        return vals

    return parse


def add_parser(subparsers):
    from ..theory.stability import CRITERIA, FIG11, METHODS

    p = subparsers.add_parser(
        "stability",
        help="analytic linear stability of the bouncing bed (paper section III, Figs. 10-11)",
        description=(
            "Fixed-bed dispersion relation, bouncing block (t0, t1, T_f), and the flight-averaged growth rate "
            "sigma_eff(q) of eq. 28 from the printed eqs. 20-21 and from a re-derivation; writes fig10.png, "
            "fig11.png and stability.json to --out."
        ),
    )
    p.add_argument("--gamma", type=_float_list, default=[2.2, 2.27, 2.32],
                   help="comma-separated Γ values for Fig. 11 and the argmax table (default 2.2,2.27,2.32)")
    p.add_argument("--q", type=_q_grid, default=(0.0, 2.0, 401), metavar="START:STOP:COUNT",
                   help="q grid of the Fig. 11 curves (default 0:2:401)")
    for name, help_ in (("omega", "frequency ω"), ("tau", "relaxation time τ"), ("mu", "viscosity μ"),
                        ("te", "T_e, squared sound speed"), ("rho0", "density ρ0 of the block"),
                        ("v0", "V0(ρ0), a free number (docs/paper-notes.md item 6)"), ("dv0", "V0'(ρ0), a free number"),
                        ("L", "box size L (pihat = π/L)")):
        p.add_argument(f"--{name}", type=float, default=getattr(FIG11, name),
                       help=f"{help_} (default %(default)s, Fig. 11)")
    p.add_argument("--m", type=int, default=FIG11.m, help="lateral mode number m (default %(default)s)")
    p.add_argument("--epsilon", type=float, default=FIG11.epsilon,
                   help="launch offset ε of eq. 12: w0(t0) = ε V0 (default %(default)s: launch at the zero crossing)")
    p.add_argument("--methods", type=_names(METHODS), default=["printed", "rederived"],
                   help=f"coefficient sets, comma-separated from {','.join(METHODS)} (default printed,rederived)")
    p.add_argument("--criteria", type=_names(CRITERIA), default=list(CRITERIA),
                   help="criteria for Γ_c: eq28 (as printed, the headline), exact (sign of Re σ+), "
                        "growth (period-mean Re σ+) (default all)")
    p.add_argument("--gamma-max", type=float, default=6.0, help="end of the Γ scan for Γ_c (default %(default)s)")
    p.add_argument("--dgamma", type=float, default=0.01, help="step of the Γ scan before brentq (default %(default)s)")
    p.add_argument("--q-max", type=float, default=4.0, help="max_q sigma_eff is taken over [1e-3, Q_MAX] (default %(default)s)")
    p.add_argument("--fig10-gamma", type=float, default=2.0, help="Γ of the Fig. 10 bouncing-block plot (default %(default)s)")
    p.add_argument("--out", default="jgran_stability", help="output directory (default %(default)s)")
    p.add_argument("--config", default=None, help="TOML file of flag values (explicit flags win)")
    for hook in PARSER_HOOKS:
        hook(p)
    p.set_defaults(_parser=p, _main=main)
    from .common import one_line_errors

    one_line_errors(p)
    return p


def params_from_args(args):
    from ..theory.stability import Fig11Params

    return Fig11Params(omega=args.omega, tau=args.tau, mu=args.mu, te=args.te, rho0=args.rho0, v0=args.v0,
                       dv0=args.dv0, L=args.L, m=args.m, epsilon=args.epsilon)


def build_report(p, *, gammas=(2.2, 2.27, 2.32), methods=("printed", "rederived"),
                 criteria=("eq28", "exact", "growth"), gamma_max=6.0, dgamma=0.01, q_max=4.0):
    """The stability.json content for parameters p (a jgran.theory.stability.Fig11Params).

    report["methods"][method] holds the headline Γ_c / q_c (criterion eq28, as
    printed; or the first of `criteria`), report["methods"][method]["criteria"][c]
    every criterion, each with max/argmax of sigma_eff at every Γ in `gammas`.
    """
    import numpy as np

    from ..files.io import json_safe
    from ..theory import stability as st

    q_range = (1e-3, q_max)
    report = {
        "params": p.asdict(),
        "paper": dict(PAPER),
        "q_range_for_max": list(q_range),
        "gammas": list(gammas),
        "methods": {},
    }
    for meth in methods:
        per = {}
        for crit in criteria:
            g_launch = st.launch_threshold(p.omega, p.tau, p.epsilon)
            r = st.critical_gamma(meth, p, crit, gamma_range=(g_launch, gamma_max), q_range=q_range, dgamma=dgamma)
            at = {}
            for g in gammas:
                mx, qa = st.max_sigma_eff(g, meth, p, crit, q_range)
                at[f"{g:g}"] = {"max_sigma_eff": mx, "q_argmax": qa, "band": bool(mx > 0)}
            r["at_gamma"] = at
            per[crit] = r
        head = per["eq28"] if "eq28" in per else per[criteria[0]]
        report["methods"][meth] = {
            "gamma_c": head["gamma_c"],
            "q_c": head["q_c"],
            "kind": head["kind"],
            "criterion": head["criterion"],
            "q_c_at_gamma": {k: v["q_argmax"] for k, v in head["at_gamma"].items()},
            "criteria": per,
        }
    report["bouncing_block"] = st.bouncing_block_table(omega=1.0, tau=1.0, v0=0.5, epsilon=p.epsilon)
    report["bouncing_block_note"] = "paper values at mu = omega = tau = 1, V0 = 0.5 (text after eq. 14)"
    report["existence"] = st.bouncing_existence(p.mu, p.tau, p.te, p.L, p.m)
    k2 = (math.pi * np.arange(1, 33) / p.L)[:, None] ** 2 + np.linspace(0, 4, 81)[None, :] ** 2
    sp_, sm_ = st.fixed_bed_growth_rates(k2, p.mu, p.tau, p.te)
    report["fixed_bed"] = {"stable": st.fixed_bed_is_stable(k2, p.mu, p.tau, p.te),
                           "max_re_sigma": float(max(sp_.real.max(), sm_.real.max())),
                           "modes": "m = 1..32, q in [0, 4]"}
    return json_safe(report)


# the rule each number obeys: name -> (rule, why)
_RULES = {
    "omega": ("positive", "the forcing frequency"), "tau": ("positive", "the relaxation time"),
    "te": ("positive", "the squared sound speed T_e"), "mu": ("non-negative", "the viscosity"),
    "rho0": ("positive", "the block's density"), "L": ("positive", "the box size (pihat = pi/L)"),
    "gamma_max": ("positive", "the end of the Gamma scan"), "dgamma": ("positive", "the step of the Gamma scan"),
    "q_max": ("positive", "the top of the q range"), "fig10_gamma": ("positive", "Gamma of Fig. 10"),
    "v0": ("finite", "V0(rho0)"), "dv0": ("finite", "V0'(rho0)"), "epsilon": ("non-negative", "the launch offset"),
}
GAMMA_LIMIT = 1e6  # beyond this the bouncing block's flight time overflows; no physical case comes near


def check_args(args) -> None:
    """Every number of `jgran stability`, before anything is computed (one-line ValueError)."""
    for name, (rule, what) in _RULES.items():
        v = getattr(args, name)
        flag = "--" + name.replace("_", "-")
        if not math.isfinite(v):
            raise ValueError(f"{flag} {v}: {what} must be a finite number")
        if (rule == "positive" and v <= 0) or (rule == "non-negative" and v < 0):
            raise ValueError(f"{flag} {v}: {what} must be {rule}")
    if args.m < 1:
        raise ValueError(f"--m {args.m}: the lateral mode number must be at least 1")
    from ..theory.stability import launch_threshold

    g_launch = launch_threshold(args.omega, args.tau, args.epsilon)  # where the scan for Gamma_c starts
    if not math.isfinite(g_launch):
        raise ValueError(f"--omega {args.omega} --tau {args.tau} --epsilon {args.epsilon}: the block never launches (eq. 13)")
    span = args.gamma_max - g_launch
    if span <= 0:
        raise ValueError(f"--gamma-max {args.gamma_max}: the scan for Gamma_c starts at the launch threshold "
                         f"{g_launch:.6g} of eq. 13; give a larger end")
    if args.dgamma >= span:
        raise ValueError(f"--dgamma {args.dgamma}: larger than the scanned range {g_launch:.6g}..{args.gamma_max}; give a smaller step")
    if span / args.dgamma > 10**6:
        raise ValueError(f"--dgamma {args.dgamma}: {span / args.dgamma:.3g} scan points; give a step of at least {span / 10**6:.3g}")
    for flag, values in (("--gamma", args.gamma), ("--fig10-gamma", [args.fig10_gamma]),
                         ("--gamma-max", [args.gamma_max]), ("--floquet-gamma", getattr(args, "floquet_gamma", []))):
        if max(values, default=0.0) > GAMMA_LIMIT:
            raise ValueError(f"{flag} {max(values):g}: more than {GAMMA_LIMIT:g}, far outside any bouncing bed")
    if getattr(args, "floquet", False):
        check_floquet_args(args)


FLOQUET_NX_MAX = 128  # 3 x 128^2 unknowns: Newton-Krylov and Arnoldi on the period map take hours beyond this


def check_floquet_args(args) -> None:
    """Every --floquet flag, before the analytic part runs (one-line ValueError)."""
    from ..core.params import Params, check_params

    n = args.floquet_nx
    if n < 3:
        raise ValueError(f"--floquet-nx {n}: the PDE box needs at least 3 cells along x and z")
    if n > FLOQUET_NX_MAX:
        raise ValueError(f"--floquet-nx {n}: more than {FLOQUET_NX_MAX} cells a side; the Floquet computation "
                         f"(3 x {n}^2 unknowns) would take days; give at most {FLOQUET_NX_MAX}")
    mu = args.floquet_mu
    if not math.isfinite(mu) or mu < 0:  # as --mu here and in `jgran run` (jgran.core.params.check_params)
        raise ValueError(f"--floquet-mu {mu}: the viscosity must be {'a finite number' if not math.isfinite(mu) else 'non-negative'}")
    check_params(Params(mu=mu))
    g = list(args.floquet_gamma)
    for v in g:  # each scanned value must be one `jgran run` accepts
        try:
            check_params(Params(gamma=v, mu=mu))
        except ValueError as e:
            raise ValueError(f"--floquet-gamma {v:g}: {e}") from None
    if any(b <= a for a, b in zip(g, g[1:])):
        raise ValueError(f"--floquet-gamma {','.join(f'{v:g}' for v in g)}: give the Γ values in ascending order, each once "
                         "(the scan continues each periodic state from the previous one)")


def main(args) -> int:
    from .common import one_line_main

    return one_line_main(_main, args)


def _main(args) -> int:
    import numpy as np

    from ..plots import stability as figures
    from ..theory import stability as st

    check_args(args)
    from .common import apply_precision

    apply_precision(args)
    p = params_from_args(args)
    if not st.launch_exists(args.fig10_gamma, p.omega, p.tau, p.epsilon):
        raise ValueError(f"--fig10-gamma {args.fig10_gamma}: below the launch threshold "
                         f"{st.launch_threshold(p.omega, p.tau, p.epsilon):.6g} of eq. 13")
    os.makedirs(args.out, exist_ok=True)
    a, b, n = args.q
    q = np.linspace(a, b, n)
    figures.plot_fig10(os.path.join(args.out, "fig10.png"), args.fig10_gamma, omega=p.omega, tau=p.tau, v0=p.v0,
                  epsilon=p.epsilon)
    rows = [c for c in ("eq28", "exact") if c in args.criteria] or [args.criteria[0]]
    figures.plot_fig11(os.path.join(args.out, "fig11.png"), tuple(args.gamma), q, p, tuple(args.methods), tuple(rows))
    report = build_report(p, gammas=tuple(args.gamma), methods=tuple(args.methods), criteria=tuple(args.criteria),
                          gamma_max=args.gamma_max, dgamma=args.dgamma, q_max=args.q_max)
    from ..files.io import write_json

    path = os.path.join(args.out, "stability.json")
    args._save_report = lambda: write_json(path, report)  # hooks save what they have computed so far
    args._save_report()  # the analytic part, before any (slow) hook runs
    for meth, r in report["methods"].items():
        print(f"{meth:10s} Γ_c = {r['gamma_c']}  q_c = {r['q_c']}  ({r['kind']}, criterion {r['criterion']})", flush=True)
    for hook in REPORT_HOOKS:
        hook(report, args)
    args._save_report()
    print(f"wrote {args.out}/fig10.png, fig11.png, stability.json")
    return 0


# --- the exact onset of the discretised PDE (jgran.analysis.floquet), behind --floquet -------------------------
def _floquet_flags(p):
    from .common import add_precision_flag, scheme_choice

    g = p.add_argument_group("exact Floquet onset of the discretised PDE (--floquet; slow)")
    g.add_argument("--floquet", action="store_true", help="also compute the exact onset of the PDE (jgran.analysis.floquet)")
    g.add_argument("--floquet-gamma", type=_float_list, default=[0.5, 2.0, 3.5], help="Γ values scanned for a crossing (default 0.5,2,3.5)")
    g.add_argument("--floquet-nx", type=int, default=16, help="cells along x and z of the PDE box of side 32 (default %(default)s)")
    g.add_argument("--floquet-mu", type=float, default=1.0, help="viscosity of the PDE model (default %(default)s)")
    add_precision_flag(g)
    g.add_argument("--scheme", type=scheme_choice, default="centred", metavar="NAME",
                   help="spatial scheme of the PDE model: centred or upwind (alias robust) (default %(default)s)")


def _floquet_report(report, args):
    """report["floquet"]: the exact onset (`jgran.analysis.floquet.onset`); each Γ is saved to stability.json
    as it finishes (report["floquet"]["scan"], with the reason where no periodic state was found)."""
    if not getattr(args, "floquet", False):
        return
    from ..analysis.floquet import onset
    from ..core.grid import Grid
    from ..core.params import Params

    check_floquet_args(args)  # (main checked them already, before the analytic part)
    n = int(args.floquet_nx)
    grid = Grid(n, n, dx=32.0 / n, scheme=args.scheme)
    save = getattr(args, "_save_report", lambda: None)
    gammas = list(args.floquet_gamma)
    part = report["floquet"] = {"status": "running", "scan_gammas": gammas, "scan": []}
    save()

    def progress(entry):
        part["scan"].append(entry)
        part["status"] = f"running: {len(part['scan'])} of {len(gammas)} Γ done"
        save()
        if "error" in entry:
            print(f"floquet Γ = {entry['gamma']:g}: {entry['error']}", flush=True)
        else:
            print(f"floquet Γ = {entry['gamma']:g}: largest |multiplier| {entry['max_modulus']:.6f} ({entry['max_class']})",
                  flush=True)

    try:
        rep = onset(grid, Params(mu=args.floquet_mu), gammas, progress=progress)
    except Exception as e:  # noqa: BLE001 - the Γ done so far are on disk: say so in the one line
        part["status"] = f"failed: {type(e).__name__}: {' '.join(str(e).split())[:300]}"
        save()
        raise RuntimeError(f"the Floquet computation failed after {len(part['scan'])} of {len(gammas)} Γ "
                           f"({type(e).__name__}: {e}); what was computed is in {args.out}/stability.json") from None
    report["floquet"] = dict(rep, status="complete", scan_gammas=gammas)
    print(f"floquet ({grid.scheme}, {n} x {n}, {rep['grid']['precision']}): {_floquet_summary(rep)}")


def _floquet_summary(rep) -> str:
    """The summary line: the report's own `result` (so the line and stability.json say the same)."""
    if rep.get("gamma_c") is not None:
        mode = rep.get("critical_mode", {})
        return (f"Γ_c = {rep['gamma_c']:.6g} (bracket {rep.get('gamma_c_bracket')}), {mode.get('crossing', '?')} of a "
                f"{mode.get('symmetry', '?')} mode; {rep['result']}")
    return rep["result"]


PARSER_HOOKS.append(_floquet_flags)
REPORT_HOOKS.append(_floquet_report)
