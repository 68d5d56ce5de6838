"""Laws for the mean speed V0(rho) of eq. 4, V(rho, t) = V0(rho) (-1 + Gamma sin wt).

Each law is an `eqx.Module` whose numbers are array leaves, so that `jax.grad`
and `jax.vmap` reach them; call it as `law(rho)`.
"""

from __future__ import annotations

import dataclasses

from typing import Callable, ClassVar

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

from ..core import elementary


def _leaf(x):
    return jnp.asarray(x, dtype=float)


def _is_off(x) -> bool:
    """An optional number that is off: None, or a concrete value that is zero everywhere."""
    if x is None:
        return True
    if isinstance(x, jax.core.Tracer):
        return False
    return bool(np.all(np.asarray(x) == 0))


def optional_numbers(law) -> tuple:
    """Names of the law's numbers that may be off (stored as None), e.g. CutoffLaw's smoothing."""
    return tuple(getattr(law, "optional", ()))


def with_optional_leaves(law, names=None):
    """`law` with its optional numbers that are off (None) stored as 0.0 leaves instead.

    The values of the law do not change; the leaves can then be set with
    `eqx.tree_at`, swept, fitted or differentiated. `names` limits it to those.
    """
    off = [n for n in optional_numbers(law) if getattr(law, n) is None and (names is None or n in names)]
    if not off:
        return law
    return eqx.tree_at(lambda l: [getattr(l, n) for n in off], law, [_leaf(0.0) for _ in off],
                       is_leaf=lambda x: x is None)


class CutoffLaw(eqx.Module):
    """Eq. 6, the paper's default: V0 = (rho_c - rho)^beta theta(rho_c - rho).

    For beta < 1 the derivative is infinite at rho_c. The evaluation below keeps
    `jax.grad` finite everywhere: at and above rho_c the power is taken of a
    dummy 1 and the branch discarded (the double-`where` trick), so no
    0^(beta - 1) ever enters a cotangent.

    `smoothing` s replaces rho_c - rho by softplus_s(u) = s log(1 + exp(u / s)),
    a smooth cutoff of width s that keeps V0' finite at rho_c; it changes the
    law, so it is off by default. Off is stored as `None`, not as a leaf 0, so
    that the sharp law compiles without the exp + log1p of the smooth branch
    (they cost ~20% of a step; the values are the same either way). Sweeps,
    fits and Floquet sensitivities that vary `smoothing` turn it into a leaf
    first (`with_optional_leaves`).

    The power is evaluated as exp(beta log u), the log `jgran.core.elementary`'s:
    on the CPU XLA's float64 pow costs ~1.6x an exp plus a log, and its float64
    log is a scalar call (`elementary`); the two differ by an ulp or so.
    """

    rho_c: jnp.ndarray
    beta: jnp.ndarray
    smoothing: jnp.ndarray | None
    optional: ClassVar[tuple] = ("smoothing",)  # numbers that may be off (None)

    def __init__(self, rho_c=0.501, beta=2.0 / 3.0, smoothing=None):
        self.rho_c = _leaf(rho_c)
        self.beta = _leaf(beta)
        self.smoothing = None if _is_off(smoothing) else _leaf(smoothing)

    @property
    def cutoff(self):
        """Density above which the grains are locked (V0 = 0), or None."""
        return self.rho_c

    def __call__(self, rho):
        u = self.rho_c - rho
        if self.smoothing is not None:
            s = self.smoothing
            s_safe = jnp.where(s > 0, s, 1.0)
            u = jnp.where(s > 0, s_safe * jnp.logaddexp(0.0, u / s_safe), u)
        positive = u > 0
        u_safe = jnp.where(positive, u, 1.0)
        return jnp.where(positive, jnp.exp(self.beta * elementary.log(u_safe)), 0.0)


class LongTailLaw(eqx.Module):
    """Eq. 5: V0 = alpha / (1 + beta rho^2), no locked density."""

    alpha: jnp.ndarray
    beta: jnp.ndarray

    def __init__(self, alpha=0.5, beta=0.5):
        self.alpha = _leaf(alpha)
        self.beta = _leaf(beta)

    @property
    def cutoff(self):
        return None

    def __call__(self, rho):
        return self.alpha / (1.0 + self.beta * rho**2)


class EnskogLaw(eqx.Module):
    """Appendix A: V0 = (g/gamma) (4 - 17 rho + 8 rho^2) / (4 (1 - rho)^2).

    The paper writes V = -(g/gamma) f(rho); with the (-1 + Gamma sin wt) of
    eq. 4 carrying the sign of gravity, V0 = (g/gamma) f(rho). With
    `voids=True` rho is replaced by 1 - rho (the paper's void picture).
    """

    g_over_gamma: jnp.ndarray
    voids: bool = eqx.field(static=True)

    def __init__(self, g_over_gamma=1.0, voids=False):
        self.g_over_gamma = _leaf(g_over_gamma)
        self.voids = bool(voids)

    @property
    def cutoff(self):
        return None

    def __call__(self, rho):
        r = 1.0 - rho if self.voids else rho
        return self.g_over_gamma * (4.0 - 17.0 * r + 8.0 * r**2) / (4.0 * (1.0 - r) ** 2)


class FunctionLaw(eqx.Module):
    """Any user JAX function of rho, `V0 = fn(rho, theta)`.

    `theta` is a pytree of array leaves (differentiable and vmappable);
    `cutoff_density`, if given, is the density at and above which fn is zero.
    """

    fn: Callable = eqx.field(static=True)
    theta: object
    cutoff_density: object = None

    @property
    def cutoff(self):
        return self.cutoff_density

    def __call__(self, rho):
        return self.fn(rho, self.theta)


SPLINE_FLOOR = 1e-6
"""The smallest drop between neighbouring knot values that `SplineLaw.from_values` stores: a drop
of exactly 0 is softplus(-inf), not a finite leaf (so a flat stretch is kept flat to 1e-6)."""


def softplus(x):
    """log(1 + e^x), evaluated without overflow; its derivative (the logistic) is finite everywhere."""
    return jnp.logaddexp(0.0, x)


def inverse_softplus(y):
    """The x with softplus(x) = y > 0 (NumPy, for building a law from values)."""
    y = np.asarray(y, dtype=float)
    return np.where(y > 30.0, y, np.log(np.expm1(np.minimum(y, 30.0))))


class SplineLaw(eqx.Module):
    """A learnable V0(rho): piecewise linear through K knots rho_0 < ... < rho_{K-1}, monotone
    non-increasing and non-negative by construction.

    The leaves are K unconstrained numbers q_k (`knots`, a tuple of scalars, so that each is a
    number of its own for sweeps, batches and fits: `knots.0`, ..., `knots.{K-1}`):

        v_{K-1} = softplus(q_{K-1}),   v_k = v_{k+1} + softplus(q_k)   (k < K-1),

    so any real q gives values v_0 >= v_1 >= ... >= v_{K-1} > 0 (`values`). Between knots V0 is
    the linear interpolant; outside [rho_0, rho_{K-1}] it is constant (v_0 below, v_{K-1}
    above), which keeps it monotone and bounded wherever the solver takes rho (also below 0).

    Why piecewise linear: V0 at any rho is linear in the values (a hat basis), so its
    derivative with respect to every q is bounded and cheap, `np.interp` is an exact reference,
    and monotonicity needs no limiter (Fritsch-Carlson would); the price is a V0'(rho) that jumps
    at the knots. It is evaluated as v_{K-1} + sum_k d_k (1 - clip((rho - rho_k) / h_k, 0, 1)),
    elementwise (no gather), with d_k = softplus(q_k) the drop over interval k.

    `rho_knots` (the positions) are static: knot positions are the design, not fitted.
    Build one from values with `SplineLaw.from_values(rho_knots, values)`.
    """

    rho_knots: tuple = eqx.field(static=True)
    knots: tuple

    def __init__(self, rho_knots=None, knots=None):
        rho_knots = tuple(float(x) for x in (np.linspace(0.0, 0.6, 13) if rho_knots is None else np.ravel(rho_knots)))
        check_knot_positions(rho_knots)
        if knots is None:  # the paper's cutoff law sampled at the knots
            knots = spline_parameters(rho_knots, CutoffLaw()(jnp.asarray(rho_knots)))
        if not isinstance(knots, (tuple, list)):  # an array (maybe traced): one scalar leaf per entry
            knots = jnp.ravel(jnp.asarray(knots, dtype=float))
            knots = [knots[i] for i in range(knots.shape[0])]
        if len(knots) != len(rho_knots):
            raise ValueError(f"{len(knots)} knot parameters for {len(rho_knots)} knot positions: give one per knot")
        self.rho_knots = rho_knots
        self.knots = tuple(_leaf(q) for q in knots)

    @classmethod
    def from_values(cls, rho_knots, values, floor=SPLINE_FLOOR):
        """The spline through `values` at `rho_knots` (non-increasing, the last > 0; drops below
        `floor` are raised to it)."""
        return cls(rho_knots, spline_parameters(rho_knots, values, floor))

    @property
    def cutoff(self):
        return None

    @property
    def drops(self):
        return softplus(jnp.stack(self.knots))

    @property
    def values(self):
        """V0 at the knots, v_0 >= ... >= v_{K-1} > 0."""
        d = self.drops
        return jnp.cumsum(d[::-1])[::-1]

    def __call__(self, rho):
        x = jnp.asarray(self.rho_knots, dtype=jnp.result_type(rho, float))
        d = self.drops
        rho = jnp.asarray(rho)[..., None]
        ramp = jnp.clip((rho - x[:-1]) / (x[1:] - x[:-1]), 0.0, 1.0)
        return d[-1] + jnp.sum(d[:-1] * (1.0 - ramp), axis=-1)


def default_numbers(law_class) -> dict:
    """The numbers a law (or `Params`) takes when none is given (its constructor's defaults): the one place they
    are written."""
    import inspect

    return {k: p.default for k, p in inspect.signature(law_class.__init__).parameters.items()
            if p.default is not inspect.Parameter.empty}


def check_knot_positions(rho_knots) -> None:
    x = np.asarray(rho_knots, dtype=float)
    if x.ndim != 1 or len(x) < 2:
        raise ValueError(f"knot positions {x.tolist()}: give at least two (e.g. --knots 0:0.6:13)")
    if not np.all(np.isfinite(x)) or not np.all(np.diff(x) > 0):
        raise ValueError(f"knot positions {x.tolist()}: must be finite and strictly increasing")
    if x[0] < 0:
        raise ValueError(f"knot positions {x.tolist()}: a knot is a density, so none may be negative (the first is "
                         f"{x[0]:g}); start at 0 or above")


def spline_parameters(rho_knots, values, floor=SPLINE_FLOOR) -> np.ndarray:
    """The unconstrained q of `SplineLaw` whose values are `values` (drops below `floor` raised)."""
    v = np.asarray(values, dtype=float).ravel()
    if len(v) != len(rho_knots):
        raise ValueError(f"{len(v)} knot values for {len(rho_knots)} knots: give one per knot")
    if not np.all(np.isfinite(v)):
        raise ValueError(f"knot values {v.tolist()}: must be finite")
    if np.any(np.diff(v) > 1e-12 * max(1.0, float(np.max(np.abs(v))))) or v[-1] < 0:
        raise ValueError(f"knot values {v.tolist()}: a spline law is non-increasing and non-negative; give values that fall "
                         "(or stay) with rho and end >= 0")
    drops = np.append(-np.diff(v), v[-1])
    return inverse_softplus(np.maximum(drops, floor))


LAWS = {"cutoff": CutoffLaw, "longtail": LongTailLaw, "enskog": EnskogLaw, "spline": SplineLaw}
"""The one law registry: command-line name -> class. A law added here (`register_law`) can be
run (`jgran run --law NAME`, with its default numbers), swept and fitted by its leaves, and is
written to and read back from files by its class name (`jgran.files.io.law_from_attrs`)."""


def register_law(name: str, cls) -> None:
    """Make the law class `cls` known to jgran under `name` (its fields: array leaves or None)."""
    if not (isinstance(name, str) and name.isidentifier()):
        raise ValueError(f"law name {name!r}: give an identifier, e.g. 'toy'")
    if not dataclasses.is_dataclass(cls):
        raise ValueError(f"{cls!r} is not an equinox Module (a dataclass of array fields)")
    if name in LAWS and LAWS[name] is not cls:
        raise ValueError(f"law name {name!r} is taken by {LAWS[name].__name__}")
    LAWS[name] = cls


def law_class(class_name: str):
    """The registered law class of this class name (as files store it), or None."""
    return {cls.__name__: cls for cls in LAWS.values()}.get(class_name)

# The paper's close packing: its cutoff law locks the grains at rho_c = 0.501 (eq. 6).
CLOSE_PACKING = 0.501


def density_bound(law) -> float:
    """The densest a bed of this law can physically be: its locking density if it has one (a
    cutoff), else the paper's close packing `CLOSE_PACKING`. Model B itself has no packing bound
    (pressure T grad rho alone resists compression), so runs can exceed it; jgran warns then."""
    cutoff = getattr(law, "cutoff", None)
    if cutoff is not None and np.ndim(cutoff) == 0:
        return float(cutoff)
    return CLOSE_PACKING
