"""Physical parameters of model B: every number an array leaf."""

from __future__ import annotations

import equinox as eqx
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
        self.gamma = jnp.asarray(gamma, dtype=float)
        self.omega = jnp.asarray(omega, dtype=float)
        self.tau = jnp.asarray(tau, dtype=float)
        self.mu = jnp.asarray(mu, dtype=float)
        self.te = jnp.asarray(te, dtype=float)
        self.law = CutoffLaw() if law is None else law
        self.side_slip = jnp.asarray(side_slip, dtype=float)
        self.plate_slip = jnp.asarray(plate_slip, dtype=float)
        self.lid_slip = jnp.asarray(lid_slip, dtype=float)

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
    return obj[k] if isinstance(obj, Mapping) else getattr(obj, k)


def law_paths(law) -> dict[str, tuple]:
    """name -> path (inside the law) of each number of a law: its array fields, the keys of
    dict-valued fields (`theta.a`), and optional numbers that are off (None, settable)."""
    out = {}
    for f in dataclasses.fields(law):
        v = getattr(law, f.name)
        if isinstance(v, Mapping):
            for key in v:
                if eqx.is_array_like(v[key]):
                    out[f"{f.name}.{key}"] = (f.name, key)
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


def check_params(params: Params, grid=None) -> None:
    """Raise ValueError for values no run can use (works on concrete, possibly batched, leaves);
    with the `grid`, also the slip lengths against its walls (`check_walls`)."""
    if grid is not None:
        check_walls(params, grid)

    for name in NUMBERS:
        v = concrete(getattr(params, name))
        if v is None:
            continue
        if name in SLIP_LENGTHS:  # inf is free-slip
            if np.any(np.isnan(v)) or np.any(v == -np.inf):
                raise ValueError(f"{name} = {v}: a slip length must be a number (negative only on the side walls) or inf (free-slip)")
        elif not np.all(np.isfinite(v)):
            raise ValueError(f"{name} = {v}: must be finite")
    rules = {"omega": "positive", "tau": "positive", "te": "positive", "mu": "non-negative", "gamma": "non-negative"}
    for name, rule in rules.items():
        v = concrete(getattr(params, name))
        if v is None:
            continue
        bad = (v <= 0) if rule == "positive" else (v < 0)
        if np.any(bad):
            raise ValueError(f"{name} = {v}: must be {rule} (got {v[bad] if v.ndim else v})")
    law = params.law
    for leaf_name in ("rho_c", "beta", "alpha", "g_over_gamma"):
        if hasattr(law, leaf_name):
            v = concrete(getattr(law, leaf_name))
            if v is not None and not np.all(np.isfinite(v)):
                raise ValueError(f"law.{leaf_name} = {v}: must be finite")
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
