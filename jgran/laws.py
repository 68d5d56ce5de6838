"""Laws for the mean speed V0(rho) of eq. 4, V(rho, t) = V0(rho) (-1 + Gamma sin wt).

Each law is an `eqx.Module` whose numbers are array leaves, so that `jax.grad`
and `jax.vmap` reach them; call it as `law(rho)`.
"""

from __future__ import annotations

from typing import Callable

import equinox as eqx
import jax.numpy as jnp


def _leaf(x):
    return jnp.asarray(x, dtype=float)


class CutoffLaw(eqx.Module):
    """Eq. 6, the paper's default: V0 = (rho_c - rho)^beta theta(rho_c - rho).

    For beta < 1 the derivative is infinite at rho_c. The evaluation below keeps
    `jax.grad` finite everywhere: at and above rho_c the power is taken of a
    dummy 1 and the branch discarded (the double-`where` trick), so no
    0^(beta - 1) ever enters a cotangent.

    `smoothing` (default 0, the paper's law) replaces rho_c - rho by
    softplus_s(u) = s log(1 + exp(u / s)), a smooth cutoff of width s that
    keeps V0' finite at rho_c; it changes the law, so it is off by default.
    """

    rho_c: jnp.ndarray
    beta: jnp.ndarray
    smoothing: jnp.ndarray

    def __init__(self, rho_c=0.501, beta=2.0 / 3.0, smoothing=0.0):
        self.rho_c = _leaf(rho_c)
        self.beta = _leaf(beta)
        self.smoothing = _leaf(smoothing)

    @property
    def cutoff(self):
        """Density above which the grains are locked (V0 = 0), or None."""
        return self.rho_c

    def __call__(self, rho):
        u = self.rho_c - rho
        s = self.smoothing
        s_safe = jnp.where(s > 0, s, 1.0)
        u = jnp.where(s > 0, s_safe * jnp.logaddexp(0.0, u / s_safe), u)
        positive = u > 0
        u_safe = jnp.where(positive, u, 1.0)
        return jnp.where(positive, u_safe**self.beta, 0.0)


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


LAWS = {"cutoff": CutoffLaw, "longtail": LongTailLaw, "enskog": EnskogLaw}
