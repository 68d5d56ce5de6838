"""Independent pure-NumPy reference for the discretised model-B right-hand side.

Written deliberately with explicit Python loops over cells and faces (scalar
arithmetic only), so that it shares no indexing code with the vectorised JAX
implementation in ``jgran.core.model``.  It is slow and meant for tiny grids in tests.

MAC staggered grid, arrays indexed ``[i, j]`` (i along x, j along z, j = 0 at the
plate):

* ``rho[i, j]``  cell centre  ``((i+1/2)dx, (j+1/2)dz)``,  shape ``(nx, nz)``
* ``vx[i, j]``   interior vertical face ``((i+1)dx, (j+1/2)dz)``, i = 0..nx-2,
  shape ``(nx-1, nz)``; the side walls x = 0 and x = nx*dx carry vx = 0
* ``vz[i, j]``   interior horizontal face ``((i+1/2)dx, (j+1)dz)``, j = 0..nz-2,
  shape ``(nx, nz-1)``; the plate and lid carry vz = 0

Tangential velocities beyond a wall are ghost values ``s * (adjacent interior
value)`` with s = -1 (no-slip) or s = +1 (free-slip).
"""

from __future__ import annotations

import math

import numpy as np

_SIGN = {"no-slip": -1.0, "free-slip": 1.0}


def cutoff_v0(rho_c: float = 0.501, beta: float = 2.0 / 3.0):
    """V0(rho) = (rho_c - rho)^beta for rho < rho_c, else 0 (scalar or array)."""

    def v0(rho):
        r = np.asarray(rho, dtype=float)
        d = rho_c - r
        out = np.where(d > 0.0, np.abs(d) ** beta, 0.0)
        return float(out) if out.ndim == 0 else out

    return v0


def longtail_v0(alpha: float, beta: float):
    """V0(rho) = alpha / (1 + beta rho^2) (scalar or array)."""

    def v0(rho):
        r = np.asarray(rho, dtype=float)
        out = alpha / (1.0 + beta * r * r)
        return float(out) if out.ndim == 0 else out

    return v0


def rhs_numpy(t, rho, vx, vz, *, dx, dz, gamma, omega, tau, mu, te, v0,
              x_wall="no-slip", z_wall="no-slip"):
    """Return ``(drho, dvx, dvz)``, the time derivatives on the MAC grid."""
    rho = np.asarray(rho, dtype=float)
    vx = np.asarray(vx, dtype=float)
    vz = np.asarray(vz, dtype=float)
    nx, nz = rho.shape
    assert vx.shape == (nx - 1, nz), vx.shape
    assert vz.shape == (nx, nz - 1), vz.shape
    sx = _SIGN[x_wall]  # ghost sign for vz across the side walls
    sz = _SIGN[z_wall]  # ghost sign for vx across the plate / lid
    dx = float(dx)
    dz = float(dz)

    def vx_at(i, j):
        """vx at interior x-face index i (-1 and nx-1 are the side walls), row j
        (-1 and nz are ghost rows beyond plate / lid)."""
        if i == -1 or i == nx - 1:
            return 0.0
        assert 0 <= i <= nx - 2
        if j == -1:
            return sz * float(vx[i, 0])
        if j == nz:
            return sz * float(vx[i, nz - 1])
        assert 0 <= j <= nz - 1
        return float(vx[i, j])

    def vz_at(i, j):
        """vz at interior z-face index j (-1 is the plate, nz-1 the lid), column i
        (-1 and nx are ghost columns beyond the side walls)."""
        if j == -1 or j == nz - 1:
            return 0.0
        assert 0 <= j <= nz - 2
        if i == -1:
            return sx * float(vz[0, j])
        if i == nx:
            return sx * float(vz[nx - 1, j])
        assert 0 <= i <= nx - 1
        return float(vz[i, j])

    def r(i, j):
        return float(rho[i, j])

    forcing = -1.0 + gamma * math.sin(omega * t)

    # ---- mass ------------------------------------------------------------
    def flux_x(i, j):  # through interior x-face i (between cells i, i+1)
        if i == -1 or i == nx - 1:
            return 0.0
        return 0.5 * (r(i, j) + r(i + 1, j)) * vx_at(i, j)

    def flux_z(i, j):  # through interior z-face j (between cells j, j+1)
        if j == -1 or j == nz - 1:
            return 0.0
        return 0.5 * (r(i, j) + r(i, j + 1)) * vz_at(i, j)

    drho = np.zeros((nx, nz))
    for i in range(nx):
        for j in range(nz):
            drho[i, j] = (-(flux_x(i, j) - flux_x(i - 1, j)) / dx
                          - (flux_z(i, j) - flux_z(i, j - 1)) / dz)

    # ---- x momentum on interior x-faces ------------------------------------
    dvx = np.zeros((nx - 1, nz))
    for i in range(nx - 1):
        for j in range(nz):
            u = vx_at(i, j)
            rho_f = 0.5 * (r(i, j) + r(i + 1, j))
            dudx = (vx_at(i + 1, j) - vx_at(i - 1, j)) / (2.0 * dx)
            dudz = (vx_at(i, j + 1) - vx_at(i, j - 1)) / (2.0 * dz)
            w = 0.25 * (vz_at(i, j - 1) + vz_at(i, j)
                        + vz_at(i + 1, j - 1) + vz_at(i + 1, j))
            pres = -(te / rho_f) * (r(i + 1, j) - r(i, j)) / dx
            lap = ((vx_at(i + 1, j) - 2.0 * u + vx_at(i - 1, j)) / dx ** 2
                   + (vx_at(i, j + 1) - 2.0 * u + vx_at(i, j - 1)) / dz ** 2)
            dvx[i, j] = -u * dudx - w * dudz + pres + mu * lap

    # ---- z momentum on interior z-faces ------------------------------------
    dvz = np.zeros((nx, nz - 1))
    for i in range(nx):
        for j in range(nz - 1):
            w = vz_at(i, j)
            rho_f = 0.5 * (r(i, j) + r(i, j + 1))
            dwdz = (vz_at(i, j + 1) - vz_at(i, j - 1)) / (2.0 * dz)
            dwdx = (vz_at(i + 1, j) - vz_at(i - 1, j)) / (2.0 * dx)
            u = 0.25 * (vx_at(i - 1, j) + vx_at(i, j)
                        + vx_at(i - 1, j + 1) + vx_at(i, j + 1))
            pres = -(te / rho_f) * (r(i, j + 1) - r(i, j)) / dz
            relax = (float(v0(rho_f)) * forcing - w) / tau
            lap = ((vz_at(i + 1, j) - 2.0 * w + vz_at(i - 1, j)) / dx ** 2
                   + (vz_at(i, j + 1) - 2.0 * w + vz_at(i, j - 1)) / dz ** 2)
            dvz[i, j] = -u * dwdx - w * dwdz + pres + relax + mu * lap

    return drho, dvx, dvz
