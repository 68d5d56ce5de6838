"""`jgran reproduce`: regenerate the paper's Figs. 1-9 and a claim-by-claim report."""

from __future__ import annotations


def add_parser(subparsers):
    from .common import add_precision_flag, one_line_errors, scheme_choice

    p = subparsers.add_parser(
        "reproduce",
        help="regenerate Figs. 1-9 of the paper as PNGs plus report.md (claims table)",
        description=(
            "Run every simulation of the paper's section II (Figs. 1-9) and write the figures, report.md (the paper's "
            "claims against this run's numbers: agree / differ and why) and numbers.json into --out. The full run takes "
            "several minutes on a laptop CPU; --fast (coarse grids, short runs) a minute or so, for checking."
        ),
    )
    p.add_argument("--out", required=True, metavar="DIR", help="folder to write into (created if missing)")
    p.add_argument("--fast", action="store_true", help="16x16 cells and short runs: checks that everything runs, numbers not for comparison")
    p.add_argument("--quiet", action="store_true", help="print only the final line")
    add_precision_flag(p)
    p.add_argument("--scheme", type=scheme_choice, default="centred", metavar="NAME",
                   help="spatial scheme of every run: centred (the paper's) or upwind (alias robust) (default %(default)s)")
    p.set_defaults(_parser=p, _main=main)
    one_line_errors(p)  # argparse's usage + message would be two lines
    return p


def main(args) -> int:
    from .common import one_line_main

    return one_line_main(_main, args)


def _main(args) -> int:
    import os

    from ..apps.reproduce import reproduce

    if os.path.exists(args.out) and not os.path.isdir(args.out):
        raise ValueError(f"--out {args.out}: exists and is not a folder; give a folder to write the figures into")
    log = (lambda *a, **k: None) if args.quiet else (lambda *a, **k: print(*a, flush=True, **k))
    from .common import apply_precision

    apply_precision(args)
    res = reproduce(args.out, fast=args.fast, log=log, scheme=args.scheme)
    tally = {}
    for r in res["rows"]:
        tally[r["verdict"]] = tally.get(r["verdict"], 0) + 1
    print(f"jgran reproduce: {len(res['files'])} figures and report.md in {args.out} ({res['wall_s']:.0f} s, "
          f"{res['settings'].scheme} scheme, {res['numbers']['precision']}); claims: " + ", ".join(f"{v} {k}" for k, v in tally.items()))
    if res["figure_errors"]:
        from .common import warn

        warn(f"{len(res['figure_errors'])} figure(s) not drawn ({'; '.join(res['figure_errors'])}); their numbers are in "
             f"{args.out}/numbers.json")
    return 0
