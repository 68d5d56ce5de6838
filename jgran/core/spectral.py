"""Fourier pseudo-spectral operators along x (axis 0) for the laterally periodic box.

On the staggered grid, cell centres sit at x = (i + 1/2) dx and vx faces at
x = (i + 1) dx, half a cell apart. Moving a field by s dx and differentiating
it are both diagonal in Fourier space:

    shift_s f  <->  exp(i k s dx) f_k,        d/dx shift_s f  <->  i k exp(i k s dx) f_k,

so centre -> face (s = +1/2) and face -> centre (s = -1/2) are exact for
band-limited fields. The Nyquist mode of an even nx has no real half-shift
or odd derivative and is dropped by those operators. Products are dealiased
by the 2/3 rule: modes above 2/3 of the Nyquist wavenumber are removed.
"""

from __future__ import annotations

import jax.numpy as jnp
import numpy as np


def _k(n, dx):
    return 2 * jnp.pi * jnp.fft.rfftfreq(n) / dx  # rfftfreq(n) * (1/dx) without a traced d argument


def _odd_mask(n):
    m = np.ones(n // 2 + 1)
    if n % 2 == 0:
        m[-1] = 0.0  # Nyquist
    return jnp.asarray(m)


def _apply(a, factor):
    n = a.shape[0]
    factor = factor.reshape(factor.shape + (1,) * (a.ndim - 1))  # any trailing (z, batch) axes
    return jnp.fft.irfft(jnp.fft.rfft(a, axis=0) * factor, n=n, axis=0)


def shift(a, s, dx):
    """a moved by s cells along x: its values at x + s dx."""
    n = a.shape[0]
    k = _k(n, dx)
    return _apply(a, jnp.exp(1j * k * s * dx) * _odd_mask(n))


def ddx(a, dx, s=0.0):
    """d a / dx evaluated s cells along x."""
    n = a.shape[0]
    k = _k(n, dx)
    return _apply(a, 1j * k * jnp.exp(1j * k * s * dx) * _odd_mask(n))


def d2dx2(a, dx):
    """d^2 a / dx^2 at the same points."""
    k = _k(a.shape[0], dx)
    return _apply(a, -(k**2) + 0j)


def dealias(a):
    """Remove the modes above 2/3 of the Nyquist wavenumber (the 2/3 rule for quadratic products)."""
    n = a.shape[0]
    keep = (np.arange(n // 2 + 1) <= n // 3).astype(float)
    return _apply(a, jnp.asarray(keep) + 0j)


def project(state):
    """A state with each field cut to the 2/3-rule band (what the periodic scheme evolves)."""
    return type(state)(rho=dealias(state.rho), vx=dealias(state.vx), vz=dealias(state.vz))
