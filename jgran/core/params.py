"""Physical parameters of model B: every number an array leaf."""

from __future__ import annotations

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

import dataclasses
import functools
from collections.abc import Callable, Mapping

from ..core.laws import CutoffLaw, LongTailLaw, optional_numbers, with_optional_leaves

#: The model's own numbers (the fields of Params besides the law), in the order files list them:
#: the one list that sweeps, fits, Floquet and the files resolve top-level names from.
NUMBERS = ("gamma", "omega", "tau", "mu", "te", "side_slip", "plate_slip", "lid_slip")
#: Navier slip lengths, and the wall each belongs to (used where the Grid's wall kind is "slip").
SLIP_LENGTHS = {"side_slip": "x_boundary", "plate_slip": "z_boundary", "lid_slip": "lid_boundary"}


class Params(eqx.Module):
    """Parameters of eqs. 1-4 (dimensionless, as in the paper).

    **Arguments:**

    - `gamma`: vibration strength Gamma = A w^2 / g.
    - `omega`: vibration frequency w.
    - `tau`: relaxation time of v_z towards V(rho, t).
    - `mu`: viscosity.
    - `te`: T (c0^2, T_e in the paper), the squared sound speed.
    - `law`: the mean-speed law V0(rho) (`CutoffLaw`, `LongTailLaw`, ...).
    - `side_slip`, `plate_slip`, `lid_slip`: Navier slip lengths b of the side walls,
      the plate and the lid (u_t = b du_t/dn at the wall, n into the bed), used where
      the Grid's wall kind is `"slip"`: b = 0 is no-slip, b = inf free-slip.
      Default 0; a nonzero value for a wall of another kind is refused by `check_walls`.

    Defaults are the paper's "for pure numerical reasons" values with the
    Fig. 3 vibration strength Gamma = 2.25.
    """

    gamma: jnp.ndarray
    omega: jnp.ndarray
    tau: jnp.ndarray
    mu: jnp.ndarray
    te: jnp.ndarray
    law: eqx.Module
    side_slip: jnp.ndarray
    plate_slip: jnp.ndarray
    lid_slip: jnp.ndarray

    def __init__(self, gamma=2.25, omega=1.0, tau=1.0, mu=1.0, te=2.0, law=None, side_slip=0.0, plate_slip=0.0,
                 lid_slip=0.0):
        with np.errstate(over="ignore"):  # a number beyond float32 is inf there, refused by check_params with the reason
            self._set(gamma, omega, tau, mu, te, law, side_slip, plate_slip, lid_slip)

    def _set(self, gamma, omega, tau, mu, te, law, side_slip, plate_slip, lid_slip):
        self.gamma = jnp.asarray(gamma, dtype=float)
        self.omega = jnp.asarray(omega, dtype=float)
        self.tau = jnp.asarray(tau, dtype=float)
        self.mu = jnp.asarray(mu, dtype=float)
        self.te = jnp.asarray(te, dtype=float)
        self.law = CutoffLaw() if law is None else law
        self.side_slip = slip_leaf(side_slip)
        self.plate_slip = slip_leaf(plate_slip)
        self.lid_slip = slip_leaf(lid_slip)

    @property
    def period(self):
        """One forcing period 2 pi / w."""
        return 2 * jnp.pi / self.omega

    def forcing(self, t):
        """The factor (-1 + Gamma sin wt) of eq. 4: effective gravity in the box frame."""
        return -1.0 + self.gamma * jnp.sin(self.omega * t)


# ----------------------------------------------------------------------------------------------
# names -> leaves: the one resolver of sweeps, fits, Floquet and the command line
# ----------------------------------------------------------------------------------------------


def _get(obj, k):
    if isinstance(obj, tuple):  # a tuple of numbers (SplineLaw's knots): `knots.3`
        return obj[int(k)]
    return obj[k] if isinstance(obj, Mapping) else getattr(obj, k)


def law_paths(law) -> dict[str, tuple]:
    """name -> path (inside the law) of each number of a law: its array fields, the keys of
    dict-valued fields (`theta.a`), the entries of tuple-valued fields (`knots.0`), and optional
    numbers that are off (None, settable)."""
    out = {}
    for f in dataclasses.fields(law):
        v = getattr(law, f.name)
        if isinstance(v, Mapping):
            for key in v:
                if eqx.is_array_like(v[key]):
                    out[f"{f.name}.{key}"] = (f.name, key)
        elif isinstance(v, tuple) and not f.metadata.get("static", False):
            for i, x in enumerate(v):
                if eqx.is_array(x):
                    out[f"{f.name}.{i}"] = (f.name, i)
        elif eqx.is_array(v) or (v is None and f.name in optional_numbers(law)):
            out[f.name] = (f.name,)
    return out


def numbers(params: Params) -> dict[str, Callable]:
    """Every name a sweep, fit or Floquet scan can set, each with its getter (`p -> leaf`):
    the model's own numbers (`NUMBERS`) and the law's (`rho_c`, `beta`, `alpha`, `theta.a`, ...),
    the latter also as `law.<name>`."""
    out = {k: (lambda p, k=k: getattr(p, k)) for k in NUMBERS}
    for name, path in law_paths(params.law).items():
        get = (lambda p, path=path: functools.reduce(_get, path, p.law))
        out.setdefault(name, get)
        out[f"law.{name}"] = get
    return out


def number_path(name: str, params: Params, scalar: bool = True) -> Callable:
    """The getter (`where` of `eqx.tree_at`) of a named number of `params`, or a ValueError
    listing the names there are. Dashes are read as underscores; a dotted path
    (`law.theta.a`) reaches into a law's Module or dict fields."""
    key = name.replace("-", "_")
    table = numbers(params)
    get = table.get(key)
    if get is None:
        path = key[4:].split(".") if key.startswith("law.") else key.split(".")
        try:
            functools.reduce(_get, path, params.law)
            get = lambda p: functools.reduce(_get, path, p.law)  # noqa: E731  (a nested Module's leaf)
        except (AttributeError, KeyError, TypeError):
            get = None
    value = None if get is None else get(params)
    is_off = get is not None and value is None and key.split(".")[-1] in optional_numbers(params.law)
    if get is None or (not is_off and not (eqx.is_array(value) and (not scalar or np.ndim(value) == 0))):
        known = [n for n in table if not n.startswith("law.")]
        raise ValueError(f"{name!r} is not a {'scalar ' if scalar else ''}number of this model (law "
                         f"{type(params.law).__name__}); choose one of {', '.join(known)}")
    return get


def with_number(params: Params, name: str, value) -> Params:
    """`params` with one named number set (an optional law number that is off is switched on)."""
    get = number_path(name, params)
    if get(params) is None:
        params = eqx.tree_at(lambda p: p.law, params, with_optional_leaves(params.law, [name.split(".")[-1]]))
    if name.replace("-", "_") in SLIP_LENGTHS:
        return eqx.tree_at(get, params, slip_leaf(value))
    with np.errstate(over="ignore"):  # beyond float32: inf, which check_params refuses with the reason
        return eqx.tree_at(get, params, jnp.asarray(value, dtype=float))


def concrete(x):
    """A leaf as a float array, or None where it is traced (cannot be checked before the compile)."""
    try:
        return np.asarray(x, dtype=float)
    except Exception:  # traced: cannot check here
        return None


def negative_slip_limit(mu, tau, length, h=0.0):
    """The least |b| of a stable negative slip length on walls a distance `length` apart, where the
    tangential velocity relaxes at rate 1/tau (the side walls' vz), on a grid of spacing `h`.

    With b < 0 the wall condition w = b dw/dn lets the viscous operator grow a wall mode. In
    the continuum, w = cosh(k (x - L/2)) grows at mu k^2 - 1/tau with k the root of
    |b| k = coth(k L/2): it decays iff |b| >= sqrt(mu tau) coth(L / (2 sqrt(mu tau))). On the
    grid (ghost factor s = (2b - h)/(2b + h) > 1), the wall mode w_k = s^-k grows at
    mu / (b^2 - h^2/4) - 1/tau: it decays iff |b| >= sqrt(mu tau + h^2/4). The bound is the
    larger of the two. Without relaxation (vx at the plate and lid) some mode grows for every b < 0.
    """
    ell = np.sqrt(np.asarray(mu, dtype=float) * np.asarray(tau, dtype=float))
    with np.errstate(divide="ignore", over="ignore"):
        continuum = ell / np.tanh(np.asarray(length, dtype=float) / (2 * ell))
    return np.maximum(continuum, np.sqrt(ell**2 + np.asarray(h, dtype=float) ** 2 / 4))


def check_walls(params: Params, grid) -> None:
    """Raise ValueError for slip lengths the grid's walls cannot use: nonzero on a wall of another
    kind, negative on the plate or lid, or negative and unstable (`negative_slip_limit`) on the side walls."""

    flags = {"x_boundary": "--x-boundary", "z_boundary": "--z-boundary", "lid_boundary": "--lid-boundary"}
    walls = {"x_boundary": "side walls", "z_boundary": "plate", "lid_boundary": "lid"}
    verbs = {"x_boundary": "are", "z_boundary": "is", "lid_boundary": "is"}
    for name, attr in SLIP_LENGTHS.items():
        b = concrete(getattr(params, name))
        if b is None:
            continue
        kind = getattr(grid, attr)
        if kind != "slip":
            if np.any(b != 0):
                raise ValueError(f"{name} = {b}: the {walls[attr]} {verbs[attr]} {kind}, so a slip length has no meaning there; "
                                 f"make {'them slip walls' if verbs[attr] == 'are' else 'it a slip wall'} ({attr}='slip', CLI {flags[attr]} slip=B) or drop {name}")
            continue
        if not np.any(b < 0):
            continue
        if name != "side_slip":
            raise ValueError(f"{name} = {b}: a negative slip length on the {walls[attr]} is unstable (vx has no relaxation "
                             "there, so a wall mode grows for every b < 0); use b >= 0")
        limit = negative_slip_limit(concrete(params.mu), concrete(params.tau), float(grid.lx), float(grid.dx))
        bad = (b < 0) & (-b < limit)
        if np.any(bad):
            raise ValueError(f"side_slip = {b[bad] if b.ndim else b}: a negative side-wall slip length must have |b| >= "
                             f"max(sqrt(mu tau) coth(Lx / (2 sqrt(mu tau))), sqrt(mu tau + dx^2/4)) = {np.min(limit):.4g} "
                             "here, else a wall mode of the viscous term grows faster than vz relaxes "
                             "(docs/regimes.md); "
                             "use b >= 0 or b <= -that")


#: What each number may be, besides finite: "positive" (a divisor or a scale: tiny values refused too),
#: "non-negative" (0 allowed; a value below the dtype's range computes as 0, its limit), "number" (any sign),
#: "slip" (any sign or inf; |b| beyond the range computes as free-slip, its limit).
RULES = {"gamma": "non-negative", "omega": "positive", "tau": "positive", "mu": "non-negative", "te": "positive",
         "side_slip": "slip", "plate_slip": "slip", "lid_slip": "slip", "rho_c": "positive", "alpha": "number",
         "g_over_gamma": "number", "smoothing": "number", "dx": "positive", "dz": "positive",
         "mean_density": "positive", "noise": "non-negative", "mass": "positive"}


def number_range(dtype=None) -> tuple[float, float]:
    """(small, big): the magnitudes a model number may have in `dtype` (default: the working precision).

    big = (largest float)^(1/4), small = 1 / big: a product or quotient of four such numbers (the
    scheme's terms, e.g. T / rho * d_z rho / dx, or mu dt / dx^2) stays finite and normal. float64:
    8.6e-78 .. 1.2e77; float32: 2.3e-10 .. 4.3e9.
    """
    dtype = jax.dtypes.canonicalize_dtype(float) if dtype is None else np.dtype(dtype)  # no device op
    big = float(np.finfo(dtype).max) ** 0.25
    return 1.0 / big, big


def check_number(name: str, value, dtype=None, rule=None, flag=None) -> None:
    """Raise a one-line ValueError if a (concrete, possibly batched) number cannot be computed with in
    `dtype` (default: the working precision): NaN; inf (but for a slip length); the wrong sign for its
    rule (`RULES`); a magnitude beyond `number_range`, or, for a "positive" one, below it. `flag`: the
    command line's name for it (e.g. '--gamma'). The one range check of each number, for runs, sweeps, fits."""
    v = np.asarray(value, dtype=float)
    rule = rule or RULES.get(name.split(".")[-1], "number")
    dtype = jax.dtypes.canonicalize_dtype(float) if dtype is None else np.dtype(dtype)  # no device op
    small, big = number_range(dtype)

    def fail(mask, why):
        x = v[mask].flat[0] if v.ndim else v  # the first offending value
        raise ValueError(f"{flag} {x:g}: {why}" if flag else f"{name} = {x:g}: {why}")

    if np.any(np.isnan(v)):
        fail(np.isnan(v), "give a number")
    if rule == "slip":
        if np.any(v == -np.inf):
            fail(v == -np.inf, "a slip length must be a number (negative only on the side walls) or inf (free-slip)")
        return  # |b| beyond the range: free-slip to every digit (`jgran.core.boundaries.ghost_factor`)
    if np.any(np.isinf(v)):
        beyond = f" (in {dtype} every number beyond {float(np.finfo(dtype).max):.2g} is inf)" if dtype != np.float64 else ""
        fail(np.isinf(v), f"must be finite{beyond}")
    if rule == "positive" and np.any(v <= 0):
        fail(v <= 0, "must be positive")
    if rule == "non-negative" and np.any(v < 0):
        fail(v < 0, "must be non-negative")
    if np.any(np.abs(v) > big):
        fail(np.abs(v) > big, f"too large to compute with in {dtype} (at most {big:.2g}, so that the scheme's "
                              "products of such numbers stay finite)")
    if rule == "positive" and np.any(v < small):
        fail(v < small, f"too small to compute with in {dtype} (at least {small:.2g}: it divides other numbers "
                        "of the scheme, which would overflow)")


def slip_leaf(b):
    """A slip length as a leaf: b beyond what the working precision holds is inf (free-slip, its limit), and
    b below minus that the most negative float (free-slip too, still refused on the plate and lid), not an
    overflow warning and a cast to -inf."""
    dtype = jnp.asarray(0.0, dtype=float).dtype
    if isinstance(b, (int, float, np.integer, np.floating, np.ndarray)) and not isinstance(b, bool):
        arr, top = np.asarray(b, dtype=np.float64), float(np.finfo(dtype).max)
        b = np.where(arr > top, np.inf, np.where((arr < -top) & np.isfinite(arr), -top, arr))
    return jnp.asarray(b, dtype=float)


def _dtype(leaf):
    """The precision a leaf is computed in: a JAX array's own, else (NumPy, Python) the working one."""
    import jax

    if isinstance(leaf, jax.Array) and jnp.issubdtype(leaf.dtype, jnp.floating):
        return leaf.dtype
    return None


def check_params(params: Params, grid=None) -> None:
    """Raise ValueError for values no run can use (works on concrete, possibly batched, leaves);
    with the `grid`, also the slip lengths against its walls (`check_walls`)."""
    if grid is not None:
        check_walls(params, grid)

    for name in NUMBERS:  # finite, in the working precision's range, of the sign the model needs
        leaf = getattr(params, name)
        v = concrete(leaf)
        if v is not None:
            check_number(name, v, _dtype(leaf))
    law = params.law
    for leaf_name in ("rho_c", "beta", "alpha", "g_over_gamma", "smoothing"):
        leaf = getattr(law, leaf_name, None)
        v = None if leaf is None else concrete(leaf)
        if v is not None:
            check_number(leaf_name, v, _dtype(leaf))
    if hasattr(law, "rho_c"):
        v = concrete(law.rho_c)
        if v is not None and np.any(v <= 0):
            raise ValueError(f"rho_c = {v}: the locking density must be positive")
    if isinstance(law, LongTailLaw):
        v = concrete(law.beta)
        if v is not None and np.any(v < 0):
            raise ValueError(f"beta = {v}: the long-tail law needs beta >= 0 (beta < 0 makes V0 = alpha / (1 + beta rho^2) "
                             f"infinite at rho = 1/sqrt(-beta) = {1 / np.sqrt(-np.min(v)):.3g})")
    if hasattr(law, "beta") and isinstance(law, CutoffLaw):
        v = concrete(law.beta)
        if v is not None and np.any(v <= 0):
            raise ValueError(f"beta = {v}: the cutoff exponent must be positive")
