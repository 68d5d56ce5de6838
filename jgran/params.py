"""Physical parameters of model B: every number an array leaf."""

from __future__ import annotations

import equinox as eqx
import jax.numpy as jnp
import numpy as np

from .laws import CutoffLaw, LongTailLaw


class Params(eqx.Module):
    """Parameters of eqs. 1-4 (dimensionless, as in the paper).

    **Arguments:**

    - `gamma`: vibration strength Gamma = A w^2 / g.
    - `omega`: vibration frequency w.
    - `tau`: relaxation time of v_z towards V(rho, t).
    - `mu`: viscosity.
    - `te`: T (c0^2, T_e in the paper), the squared sound speed.
    - `law`: the mean-speed law V0(rho) (`CutoffLaw`, `LongTailLaw`, ...).

    Defaults are the paper's "for pure numerical reasons" values with the
    Fig. 3 vibration strength Gamma = 2.25.
    """

    gamma: jnp.ndarray
    omega: jnp.ndarray
    tau: jnp.ndarray
    mu: jnp.ndarray
    te: jnp.ndarray
    law: eqx.Module

    def __init__(self, gamma=2.25, omega=1.0, tau=1.0, mu=1.0, te=2.0, law=None):
        self.gamma = jnp.asarray(gamma, dtype=float)
        self.omega = jnp.asarray(omega, dtype=float)
        self.tau = jnp.asarray(tau, dtype=float)
        self.mu = jnp.asarray(mu, dtype=float)
        self.te = jnp.asarray(te, dtype=float)
        self.law = CutoffLaw() if law is None else law

    @property
    def period(self):
        """One forcing period 2 pi / w."""
        return 2 * jnp.pi / self.omega

    def forcing(self, t):
        """The factor (-1 + Gamma sin wt) of eq. 4: effective gravity in the box frame."""
        return -1.0 + self.gamma * jnp.sin(self.omega * t)


def check_params(params: Params) -> None:
    """Raise ValueError for values no run can use (works on concrete, possibly batched, leaves)."""

    def concrete(x):
        try:
            return np.asarray(x, dtype=float)
        except Exception:  # traced: cannot check here
            return None

    for name in ("gamma", "omega", "tau", "mu", "te"):
        v = concrete(getattr(params, name))
        if v is None:
            continue
        if not np.all(np.isfinite(v)):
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
