"""Flags shared by the commands that build a model (run, sweep, fit), and TOML config files."""

from __future__ import annotations

from ..files.io import check_writable  # noqa: F401  (an output path is the file layer's; used by every subcommand)

import argparse
import math
import os
import re
import sys
import tomllib

import numpy as np

from ..core.grid import Grid
from ..core.laws import CutoffLaw, LongTailLaw, default_numbers
from ..core.params import Params, check_number
from ..core.state import initial_state

from ..core.laws import LAWS



def scheme_choice(text):
    """A --scheme value, aliases resolved (argparse error listing the choices otherwise)."""
    from ..core.grid import scheme_name

    try:
        return scheme_name(text)
    except ValueError as e:
        raise argparse.ArgumentTypeError(str(e).replace("scheme = ", "")) from None


def boundary_spec(allowed):
    """The type of a wall flag: one of `allowed`, or slip=B (Navier slip length B >= 0, inf = free-slip)."""

    def parse(text):
        kind, b = split_boundary(text)
        if kind not in allowed and kind != "slip":
            raise argparse.ArgumentTypeError(f"{text!r}: choose one of {', '.join(allowed)} or slip=B (B the slip length)")
        return text if kind != "slip" else f"slip={b:g}"

    return parse


def split_boundary(text) -> tuple[str, float]:
    """'no-slip' -> ('no-slip', 0.0); 'slip=2.5' -> ('slip', 2.5). Bad lengths: argparse errors."""
    text = str(text).strip()
    if not text.startswith("slip"):
        return text, 0.0
    name, sep, value = text.partition("=")
    if name != "slip" or not sep:
        raise argparse.ArgumentTypeError(f"{text!r}: give slip=B with B the slip length (e.g. slip=2, slip=inf)")
    try:
        b = float(value)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r}: the slip length {value!r} is not a number") from None
    if math.isnan(b) or b == -math.inf:
        raise argparse.ArgumentTypeError(f"{text!r}: the slip length must be a number (negative only on the side walls) or inf (free-slip)")
    return "slip", b


def _int_at_least(least: int, rule: str):
    """An argparse type: an integer >= `least`; `rule` words the refusal."""

    def parse(text):
        try:
            v = int(text)
        except (TypeError, ValueError):
            raise argparse.ArgumentTypeError(f"{text!r} is not an integer") from None
        if v < least:
            raise argparse.ArgumentTypeError(f"{v} must be {rule}")
        return v

    return parse


positive_int = _int_at_least(1, "at least 1")
non_negative_int = _int_at_least(0, "0 or more")


def finite_float(text):
    try:
        v = float(text)
    except (TypeError, ValueError):
        raise argparse.ArgumentTypeError(f"{text!r} is not a number") from None
    if not math.isfinite(v):
        raise argparse.ArgumentTypeError(f"{text!r} is not a finite number")
    return v


#: A value that argparse would read as an unknown option ('expected one argument'): a negative number,
#: or a comma list that starts with one (-1e308, -inf, -5e-324, -0.2,0.3).
NEGATIVE_VALUE = re.compile(r"^-((\d+\.?\d*|\.\d+)(e[-+]?\d+)?|inf|infinity|nan)(,.*)?$", re.IGNORECASE)


def join_negative_values(argv) -> list:
    """`--flag -1.5` -> `--flag=-1.5` (also for lists: `--knots -0.2,0.3`), so that argparse takes a
    negative value as the flag's value and not as an option."""
    out, words, i = [], list(argv), 0
    while i < len(words):
        w = words[i]
        if w.startswith("--") and "=" not in w and i + 1 < len(words) and NEGATIVE_VALUE.match(words[i + 1]):
            out.append(f"{w}={words[i + 1]}")
            i += 2
            continue
        out.append(w)
        i += 1
    return out


class _RecordingGroup:
    """An argument group that records the actions added to it in its parser's `flags`."""

    def __init__(self, group, flags: dict):
        self._group, self._flags = group, flags

    def add_argument(self, *args, **kwargs):
        action = self._group.add_argument(*args, **kwargs)
        self._flags[action.dest] = action
        return action

    def __getattr__(self, name):
        return getattr(self._group, name)


class JgranParser(argparse.ArgumentParser):
    """argparse's parser with jgran's conventions, through its public interface only: an error is one
    line, '<prog>: error: <message> (see <prog> --help)', exit 2 (argparse prints its usage first; jgran's
    errors are one line on stderr, for scripts and logs); a negative number after a flag is its value
    (`join_negative_values`); `flags` maps each argument's dest to its Action."""

    @property
    def flags(self) -> dict:
        return self.__dict__.setdefault("_jgran_flags", {})

    def add_argument(self, *args, **kwargs):
        action = super().add_argument(*args, **kwargs)
        self.flags[action.dest] = action
        return action

    def add_argument_group(self, *args, **kwargs):
        return _RecordingGroup(super().add_argument_group(*args, **kwargs), self.flags)

    def error(self, message):
        message = " ".join(str(message).split())
        self.exit(2, f"{self.prog}: error: {message} (see {self.prog} --help)\n")

    def parse_known_args(self, args=None, namespace=None):
        args = sys.argv[1:] if args is None else list(args)
        return super().parse_known_args(join_negative_values(args), namespace)


def one_line_errors(parser: argparse.ArgumentParser) -> argparse.ArgumentParser:
    """The parser with one-line errors: a `JgranParser` (what `jgran.cli.build_parser` builds) has them; a
    plain ArgumentParser (a subcommand added to a caller's own parser) gets JgranParser's `error`."""
    if not isinstance(parser, JgranParser):
        parser.error = lambda message: JgranParser.error(parser, message)
    return parser


def add_model_flags(p: argparse.ArgumentParser, spinup: bool = False) -> None:
    """The model flags of `jgran run`; `spinup`: --periods is a spin-up before Newton (0 allowed, continue)."""
    one_line_errors(p)
    g = p.add_argument_group("physics (paper defaults; Gamma = 2.25 is Fig. 3)")
    physics = default_numbers(Params)  # Params' own defaults, written once (its constructor)
    g.add_argument("--gamma", type=finite_float, default=physics["gamma"],
                   help="vibration strength Γ = Aω²/g (default %(default)s)")
    g.add_argument("--omega", type=finite_float, default=physics["omega"], help="vibration frequency ω (default %(default)s)")
    g.add_argument("--tau", type=finite_float, default=physics["tau"], help="relaxation time τ (default %(default)s)")
    g.add_argument("--mu", type=finite_float, default=physics["mu"], help="viscosity μ (default %(default)s)")
    g.add_argument("--te", type=finite_float, default=physics["te"],
                   help="T = c0², squared sound speed (default %(default)s)")
    g.add_argument("--law", choices=tuple(LAWS), default="cutoff", help="mean-speed law V0(ρ) (default %(default)s)")
    cutoff, longtail = default_numbers(CutoffLaw), default_numbers(LongTailLaw)
    g.add_argument("--rho-c", type=finite_float, default=None,
                   help=f"cutoff law: locking density ρ_c (default {cutoff['rho_c']:g})")
    g.add_argument("--beta", type=finite_float, default=None,
                   help=f"cutoff: exponent β (default {cutoff['beta']:.4g}); longtail: β (default {longtail['beta']:g})")
    g.add_argument("--alpha", type=finite_float, default=None, help=f"longtail law: α (default {longtail['alpha']:g})")
    g.add_argument("--smoothing", type=finite_float, default=None, metavar="S",
                   help="cutoff law: smooth the locking edge over S (CutoffLaw(smoothing=S), docs/floquet.md: makes "
                   "|multiplier|(Gamma) smooth) (default: off, the paper's sharp law)")
    add_spline_flags(g)
    g = p.add_argument_group("box and initial state")
    g.add_argument("--nx", type=positive_int, default=32, help="cells along x (default %(default)s)")
    g.add_argument("--nz", type=positive_int, default=32, help="cells along z (default %(default)s)")
    g.add_argument("--dx", type=finite_float, default=1.0, help="grid spacing, both directions (default %(default)s)")
    g.add_argument("--x-boundary", type=boundary_spec(("no-slip", "free-slip", "periodic")), default="no-slip", metavar="KIND",
                   help="side walls: no-slip, free-slip, periodic, or slip=B (Navier slip, u = B du/dn; B = 0 no-slip, inf "
                   "free-slip; B < 0 only below -sqrt(mu tau) coth(Lx/2 sqrt(mu tau)), see docs/regimes.md) (default %(default)s)")
    g.add_argument("--z-boundary", type=boundary_spec(("no-slip", "free-slip")), default="no-slip", metavar="KIND",
                   help="plate and lid: no-slip, free-slip or slip=B (B >= 0) (default %(default)s)")
    g.add_argument("--lid-boundary", type=boundary_spec(("no-slip", "free-slip")), default=None, metavar="KIND",
                   help="the lid alone, when it differs from the plate: no-slip, free-slip or slip=B (default: as --z-boundary)")
    # default None (= centred), so that an explicit --scheme is told apart from the default (--resume refuses a change)
    g.add_argument("--scheme", type=scheme_choice, default=None, metavar="NAME",
                   help="spatial scheme: centred (the paper's centred differences) or upwind (alias robust: well-balanced, "
                   "positivity-preserving, for strong shaking, steep profiles and vacuum; docs/schemes.md) (default centred)")
    g.add_argument("--flux-limit", type=finite_float, default=None, metavar="KAPPA", help="centred scheme: limit the mass flux's face density to KAPPA x the upwind cell (>= 1) to keep rho > 0 at extreme settings (default: off, the paper's centred flux)")
    g.add_argument("--mean-density", type=finite_float, default=0.35, help="fill: mean of ρ over the box (default %(default)s)")
    g.add_argument("--mass", type=finite_float, default=None, metavar="M",
                   help="amount of grains, the integral of ρ over the box (per unit depth); sets the fill to M / (Lx Lz), "
                   "so that boxes of other heights (--nz) hold the same bed, e.g. to move the lid (overrides --mean-density)")
    g.add_argument("--noise", type=finite_float, default=1e-3, help="relative amplitude of the initial noise (default %(default)s)")
    g.add_argument("--seed", type=int, default=0, help="seed of the initial noise (default %(default)s)")
    g = p.add_argument_group("integration")
    if spinup:
        g.add_argument("--periods", type=non_negative_int, default=200,
                       help="spin-up: forcing periods integrated before the first Newton solve (0 with --from: Newton "
                       "from the file's state itself) (default %(default)s)")
    else:
        g.add_argument("--periods", type=positive_int, default=200, help="forcing periods to integrate (default %(default)s)")
    g.add_argument("--average-periods", type=positive_int, default=4, help="periods averaged for the mean flow, at the end (default %(default)s)")
    g.add_argument("--method", choices=("euler", "rk3", "ssprk3", "tsit5", "imex-ssp3", "imex-ars232", "imex-ark324", "imex-ars443"), default=None,
                   help="euler (1st order), rk3 (3rd, Bogacki-Shampine), ssprk3 (3rd, strong-stability-preserving), tsit5 "
                   "(adaptive); imex-ssp3 (3rd, SSP, either scheme), imex-ars232 (2nd, centred, the cheapest step), "
                   "imex-ark324 and imex-ars443 (3rd, centred): viscosity and drag "
                   "implicit, steps at the sound/advection limit, for fine grids (docs/schemes.md) "
                   "(default: rk3 with the centred scheme, ssprk3 with the upwind one)")
    add_precision_flag(g)
    g.add_argument("--dt", type=finite_float, default=None, help="fixed time step (default: from the stability estimate, "
                   "and at least 16 steps per forcing period so that sin(ωt) is resolved; a --dt giving fewer is refused)")
    g.add_argument("--config", default=None, metavar="FILE.toml", help="read any of these flags from a TOML file (keys as flag names)")


def add_precision_flag(p) -> None:
    """--precision: float64 (jgran's default) or float32 (docs/precision.md says what it costs)."""
    p.add_argument("--precision", choices=("float64", "float32"), default=None,
                   help="floating-point precision of the computation (default float64; JGRAN_FLOAT32=1 in the "
                   "environment makes float32 the default); recorded in every output file")


def apply_precision(args) -> str:
    """Switch JAX to the precision the flags ask for, before any array is made; returns it."""
    import jgran

    name = getattr(args, "precision", None)
    return jgran.set_precision(name) if name else jgran.precision()


def add_spline_flags(g, values_default="cutoff", fit=False) -> None:
    """--knots and --knot-values: the positions and values of the spline law (`SplineLaw`)."""
    g.add_argument("--knots", default="0:0.6:13", metavar="A:B:K|R0,R1,...",
                   help="spline law: knot positions, K evenly spaced from A to B, or a comma list (default %(default)s)")
    sampled = ("the paper's cutoff or longtail law (their default numbers)" if fit
               else "the cutoff or longtail law of --rho-c/--beta/--alpha")
    top = "the first file's V0(0)" if fit else "the cutoff law's V0(0)"
    g.add_argument("--knot-values", default=values_default, metavar="cutoff|longtail|linear|V0,V1,...",
                   help=f"spline law: V0 at the knots, non-increasing and >= 0: a comma list, or sampled from {sampled}, "
                   f"or linear ({top} falling to 0 at the last knot) (default %(default)s)")


def parse_knots(text) -> tuple:
    """Knot positions from `A:B:K` (K evenly spaced, A and B included) or `R0,R1,...`."""
    from ..core.laws import check_knot_positions

    text = str(text).strip()
    try:
        if ":" in text:
            a, b, k = text.split(":")
            if int(k) < 2:
                raise ValueError
            x = tuple(float(v) for v in np.linspace(float(a), float(b), int(k)))
        else:
            x = tuple(float(v) for v in text.split(","))
    except ValueError:
        raise ValueError(f"--knots {text!r}: give A:B:K (K >= 2 evenly spaced knots from A to B, e.g. 0:0.6:13) "
                         "or a comma list of increasing densities") from None
    try:
        check_knot_positions(x)
    except ValueError as e:
        raise ValueError(f"--knots {text!r}: {e}") from None
    return x


def knot_values(args, rho_knots, default_law=None) -> np.ndarray:
    """V0 at the knots that --knot-values asks for (`default_law`: what `cutoff`/`longtail` sample
    when the flags of those laws are absent, e.g. a fit's file law)."""
    import jax.numpy as jnp

    text = str(args.knot_values).strip()
    x = jnp.asarray(rho_knots)
    if text in ("cutoff", "longtail"):
        cls = CutoffLaw if text == "cutoff" else LongTailLaw
        return np.asarray(cls(**given_law_numbers(args, cls))(x))
    if text == "linear":
        top = float(np.asarray((default_law or CutoffLaw())(jnp.asarray(0.0))))
        return top * (1.0 - (np.asarray(rho_knots) - rho_knots[0]) / (rho_knots[-1] - rho_knots[0]))
    try:
        v = np.asarray([float(t) for t in text.split(",")])
    except ValueError:
        raise ValueError(f"--knot-values {text!r}: give cutoff, longtail, linear or a comma list of numbers") from None
    if len(v) != len(rho_knots):
        raise ValueError(f"--knot-values: {len(v)} values for {len(rho_knots)} knots (--knots); give one per knot")
    return v


def make_spline(args, default_law=None):
    """The `SplineLaw` of --knots and --knot-values (one line for a bad value, before any compile)."""
    from ..core.laws import SplineLaw

    x = parse_knots(args.knots)
    v = knot_values(args, x, default_law)
    try:
        return SplineLaw.from_values(x, v)
    except ValueError as e:
        raise ValueError(f"--knot-values {args.knot_values!r}: {e}") from None


def given_law_numbers(args, law_class) -> dict:
    """The law numbers given on the command line (--rho-c, --beta, --alpha) that `law_class` takes; the
    others keep the law's own defaults (`jgran.core.laws.default_numbers`)."""
    names = [k for k in ("rho_c", "beta", "alpha") if k in default_numbers(law_class)]
    return {k: getattr(args, k) for k in names if getattr(args, k, None) is not None}


def make_law(args):
    if args.law == "spline":
        return make_spline(args)
    smoothing = getattr(args, "smoothing", None)
    if smoothing is not None and (args.law != "cutoff" or smoothing <= 0):
        raise ValueError(f"--smoothing {smoothing:g}: a positive smoothing of the cutoff law (--law cutoff)")
    if args.law == "cutoff":
        return CutoffLaw(**given_law_numbers(args, CutoffLaw), smoothing=smoothing)
    if args.law == "longtail":
        return LongTailLaw(**given_law_numbers(args, LongTailLaw))
    return LAWS[args.law]()  # the Enskog law, or a registered one: its default numbers


def make_model(args):
    """Grid, Params and initial State from parsed flags (validated before any compile)."""
    apply_precision(args)
    check_flag_numbers(args)
    if getattr(args, "mass", None) is not None:
        if args.mass <= 0:
            raise ValueError(f"--mass {args.mass}: must be positive")
        args.mean_density = args.mass / (args.nx * args.nz * args.dx**2)  # recorded as the run's fill
        check_number("mean_density", args.mean_density, flag="--mass / (Lx Lz), the fill,")
    if args.mean_density <= 0:
        raise ValueError(f"--mean-density {args.mean_density}: must be positive")
    if args.law == "enskog" and args.mean_density >= 1:
        raise ValueError(f"--mean-density {args.mean_density}: the Enskog law is singular at rho = 1; give a fill below 1")
    if args.noise < 0 or args.noise >= 1:
        raise ValueError(f"--noise {args.noise}: must be in [0, 1)")
    if isinstance(args.seed, bool) or not isinstance(args.seed, int) or not -(2**63) <= args.seed < 2**63:
        raise ValueError(f"--seed {args.seed!r}: must be an integer between -2**63 and 2**63 - 1")
    if args.nx * args.nz > 4096 * 4096:
        raise ValueError(f"--nx {args.nx} --nz {args.nz}: {args.nx * args.nz} cells is more than this tool will allocate")
    (xb, side), (zb, plate) = split_boundary(args.x_boundary), split_boundary(args.z_boundary)
    lb, lid = (zb, plate) if getattr(args, "lid_boundary", None) is None else split_boundary(args.lid_boundary)
    grid = Grid(args.nx, args.nz, dx=args.dx, x_boundary=xb, z_boundary=zb, lid_boundary=lb,
                flux_limit=getattr(args, "flux_limit", None), scheme=getattr(args, "scheme", None) or "centred")
    params = Params(gamma=args.gamma, omega=args.omega, tau=args.tau, mu=args.mu, te=args.te, law=make_law(args),
                    side_slip=side, plate_slip=plate, lid_slip=lid)
    from ..core.params import check_walls

    check_walls(params, grid)  # a negative slip length: one line, before any compile
    state0 = initial_state(grid, args.mean_density, args.noise, args.seed)
    return grid, params, state0


#: the model's number flags, each checked as its concept is (`jgran.core.params.check_number`)
NUMBER_FLAGS = {"gamma": "gamma", "omega": "omega", "tau": "tau", "mu": "mu", "te": "te", "rho_c": "rho_c",
                "beta": "beta", "alpha": "alpha", "dx": "dx", "mean_density": "mean_density", "mass": "mass",
                "noise": "noise", "dt": "dx"}  # dt: like a spacing, positive and a divisor


def check_flag_numbers(args) -> None:
    """Every number flag within what the working precision computes with (one line naming the flag)."""
    for dest, concept in NUMBER_FLAGS.items():
        v = getattr(args, dest, None)
        if v is not None:
            check_number(concept, v, flag="--" + dest.replace("_", "-"))


def parse_with_config(parser: argparse.ArgumentParser, argv):
    """Parse argv; values from --config FILE become defaults that explicit flags override."""
    one_line_errors(parser)
    args = parser.parse_args(argv)
    sub = getattr(args, "_parser", parser)
    if getattr(args, "config", None):
        fail = sub.error  # errors in the file are the subcommand's: 'jgran run: error: --config ...'
        try:
            with open(args.config, "rb") as f:
                cfg = tomllib.load(f)
        except FileNotFoundError:
            fail(f"--config {args.config}: no such file")
        except IsADirectoryError:
            fail(f"--config {args.config}: is a directory, not a TOML file")
        except OSError as e:
            fail(f"--config {args.config}: cannot be read ({e.strerror or e})")
        except UnicodeDecodeError as e:  # (Python's own text says 'unexpected end of data', which reads like a bug)
            fail(f"--config {args.config}: not valid TOML (not UTF-8 text: byte {e.object[e.start]:#04x} at position {e.start})")
        except tomllib.TOMLDecodeError as e:
            fail(f"--config {args.config}: not valid TOML ({e})")
        actions = sub.flags
        defaults = {}
        for key, value in cfg.items():
            dest = key.replace("-", "_")
            if dest not in actions or dest in ("help", "config", "_parser", "command"):
                known = sorted(k.replace("_", "-") for k in actions if k not in ("help", "config", "_parser", "command"))
                fail(f"--config {args.config}: unknown key {key!r} (known keys: {', '.join(known)})")
            action = actions[dest]
            if isinstance(value, (dict, list)) and action.nargs is None:
                fail(f"--config {args.config}: key {key!r} must be a single value")
            flag = action.nargs == 0  # a switch (store_true / store_false): true or false
            try:
                if flag:
                    if not isinstance(value, bool):
                        raise argparse.ArgumentTypeError(f"{value!r} is not true/false")
                elif isinstance(value, bool):
                    raise argparse.ArgumentTypeError(f"{str(value).lower()} is not a {'string' if action.type is None else 'number'}")
                elif action.type is not None:
                    value = action.type(str(value))
                elif action.choices is None and not isinstance(value, str):
                    raise argparse.ArgumentTypeError(f"{value!r} is not a string (quote it)")
            except (argparse.ArgumentTypeError, ValueError, TypeError, OverflowError) as e:
                fail(f"--config {args.config}: key {key!r}: {e}")
            if action.choices is not None and value not in action.choices:
                fail(f"--config {args.config}: key {key!r}: {value!r} is not one of {', '.join(map(str, action.choices))}")
            defaults[dest] = value
        sub.set_defaults(**defaults)
        args = parser.parse_args(argv)
    return args


# --- outputs and errors, shared by the subcommands ---------------------------------------------


def one_line(e) -> str:
    text = str(e)
    jax_advice = "An error occurred during the runtime of your JAX program"
    if jax_advice in text:  # equinox/diffrax runtime checks add the stack and pages of debugging advice
        text = text.split(jax_advice)[0].rstrip(" -\n").rsplit("EquinoxRuntimeError: ", 1)[-1]
        text += " (an internal check of the solver failed: a bug in jgran)"
    return " ".join(text.split())


def one_line_main(fn, args) -> int:
    """`fn(args)`; every failure leaves as one exception with a one-line message (JGRAN_DEBUG=1: the original)."""
    try:
        return fn(args)
    except (ValueError, RuntimeError, OSError) as e:
        if os.environ.get("JGRAN_DEBUG"):
            raise
        kind = ValueError if isinstance(e, ValueError) else OSError if isinstance(e, OSError) else RuntimeError
        raise kind(one_line(e)) from None
    except Exception as e:  # noqa: BLE001 - anything else is a bug, but still one line, not a traceback
        if os.environ.get("JGRAN_DEBUG"):
            raise
        raise RuntimeError(
            f"unexpected {type(e).__name__}: {one_line(e)} (a bug in jgran; JGRAN_DEBUG=1 shows the traceback)"
        ) from None


def warn(message: str) -> None:
    """One line on stderr for an analysis or picture that failed after the data were written."""
    print(f"jgran: warning: {' '.join(str(message).split())}", file=sys.stderr)
