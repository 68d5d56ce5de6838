"""The staggered (MAC) grid of the box 0 <= x <= Lx, 0 <= z <= Lz.

Where each field sits (i along x, j along z, z up, j = 0 at the plate)::

    +-----vz[i,j]-----+          rho[i, j]  cell centre   x=(i+1/2)dx, z=(j+1/2)dz
    |                 |          vx[i, j]   vertical face  x=(i+1)dx,   z=(j+1/2)dz
    |    rho[i,j]   vx[i,j]      vz[i, j]   horizontal face x=(i+1/2)dx, z=(j+1)dz
    |                 |
    +-----vz[i,j-1]---+

Only interior faces are stored: a wall's normal velocity is zero by the boundary
condition, so vx has shape (nx - 1, nz) and vz has shape (nx, nz - 1). The
staggering is what lets the pressure term see a density that alternates from
cell to cell (a collocated centred scheme cannot, and settles into a spurious
checkerboard at Gamma = 0).
"""

from __future__ import annotations

import equinox as eqx
import jax.numpy as jnp
import numpy as np

# "slip": Navier partial slip, its length b the Params leaf side_slip / plate_slip / lid_slip
WALLS = ("no-slip", "free-slip", "slip")
X_BOUNDARIES = WALLS + ("periodic",)
# Spatial schemes (jgran.core.model for "centred", jgran.core.upwind for "upwind"); "robust" names the upwind one.
SCHEMES = ("centred", "upwind")
SCHEME_ALIASES = {"robust": "upwind", "centered": "centred"}


def scheme_name(name) -> str:
    """The real name of a scheme (aliases resolved), or a ValueError listing the choices."""
    real = SCHEME_ALIASES.get(name, name) if isinstance(name, str) else name
    if real not in SCHEMES:
        choices = ", ".join(SCHEMES + tuple(f"{a} (= {b})" for a, b in SCHEME_ALIASES.items() if a != "centered"))
        raise ValueError(f"scheme = {name!r}: choose one of {choices}")
    return real


class Grid(eqx.Module):
    """Cells of the box and the kind of its walls.

    **Arguments:**

    - `nx`, `nz`: number of cells along x and z (static; at least 3 each).
    - `dx`, `dz`: grid spacing (array leaves; `dz` defaults to `dx`).
    - `x_boundary`: the side walls, `"no-slip"` (the paper's) or `"free-slip"`;
      or `"periodic"`: no side walls, x derivatives Fourier pseudo-spectral.
    - `z_boundary`: the plate and the rigid lid, `"no-slip"`, `"free-slip"` or `"slip"`.
      `"slip"` (also on the side walls): Navier partial slip u_t = b du_t/dn, the
      slip length b being the Params leaf `side_slip` / `plate_slip` / `lid_slip`.
    - `lid_boundary`: the lid alone, when it differs from the plate (default: `z_boundary`).
    - `flux_limit`: None (default: the centred mass flux of the paper's scheme) or a
      number kappa >= 1: the face density of the mass flux becomes
      min(mean of the two cells, kappa * upwind cell), so a nearly empty cell cannot
      be emptied below zero; mass stays exact (see `jgran.core.model.face_density`).
      Only for the centred scheme (the upwind scheme keeps rho > 0 by itself).
    - `scheme`: `"centred"` (default: the paper's centred differences, `jgran.core.model`)
      or `"upwind"` (alias `"robust"`: well-balanced, positivity-preserving,
      `jgran.core.upwind`).
    """

    nx: int = eqx.field(static=True)
    nz: int = eqx.field(static=True)
    dx: jnp.ndarray
    dz: jnp.ndarray
    x_boundary: str = eqx.field(static=True)
    z_boundary: str = eqx.field(static=True)
    flux_limit: float | None = eqx.field(static=True)
    scheme: str = eqx.field(static=True)
    lid_boundary: str = eqx.field(static=True)

    def __init__(self, nx: int, nz: int, dx=1.0, dz=None, x_boundary="no-slip", z_boundary="no-slip", flux_limit=None,
                 scheme="centred", lid_boundary=None):
        for name, n in (("nx", nx), ("nz", nz)):
            if isinstance(n, bool) or not isinstance(n, (int, np.integer)):
                raise ValueError(f"{name} must be an integer number of cells, got {n!r}")
            if n < 3:
                raise ValueError(f"{name} = {n}: the grid needs at least 3 cells in each direction")
        dz = dx if dz is None else dz
        for name, h in (("dx", dx), ("dz", dz)):
            if isinstance(h, (int, float, np.floating, np.integer)) and not (np.isfinite(h) and h > 0):
                raise ValueError(f"{name} = {h}: the grid spacing must be a positive finite number")
            if isinstance(h, (int, float, np.floating, np.integer)):  # and within what the precision computes with
                from ..core.params import check_number

                check_number(name, h)
        lid_boundary = z_boundary if lid_boundary is None else lid_boundary
        for name, b, allowed in (("x_boundary", x_boundary, X_BOUNDARIES), ("z_boundary", z_boundary, WALLS),
                                 ("lid_boundary", lid_boundary, WALLS)):
            if b not in allowed:
                raise ValueError(f"{name} = {b!r}: choose one of {', '.join(allowed)}")
        if flux_limit is not None:
            if isinstance(flux_limit, bool) or not isinstance(flux_limit, (int, float, np.integer, np.floating)):
                raise ValueError(f"flux_limit = {flux_limit!r}: give a number >= 1, or leave it out for the paper's centred flux")
            if not (np.isfinite(flux_limit) and flux_limit >= 1):
                raise ValueError(f"flux_limit = {flux_limit}: must be a finite number >= 1 (leave it out for the paper's centred flux)")
            flux_limit = float(flux_limit)
        scheme = scheme_name(scheme)
        if scheme != "centred" and flux_limit is not None:
            raise ValueError(f"flux_limit = {flux_limit}: only for the centred scheme (the {scheme} scheme limits its own fluxes); drop it")
        self.flux_limit = flux_limit
        self.scheme = scheme
        self.nx = int(nx)
        self.nz = int(nz)
        self.dx = jnp.asarray(dx, dtype=float)
        self.dz = jnp.asarray(dz, dtype=float)
        self.x_boundary = x_boundary
        self.z_boundary = z_boundary
        self.lid_boundary = lid_boundary

    @property
    def lx(self):
        """Width of the box."""
        return self.nx * self.dx

    @property
    def lz(self):
        """Height of the box."""
        return self.nz * self.dz

    @property
    def aspect_ratio(self) -> float:
        """Width over height, Nx/Nz in the paper (for equal spacings)."""
        return float(self.lx / self.lz)

    @property
    def periodic(self) -> bool:
        """Laterally periodic (no side walls)?"""
        return self.x_boundary == "periodic"

    @property
    def spectral_x(self) -> bool:
        """x derivatives Fourier pseudo-spectral (the centred scheme in a periodic box), the state
        kept in the 2/3-rule band? The upwind scheme uses finite volumes in x there too."""
        return self.periodic and self.scheme == "centred"

    @property
    def shapes(self) -> dict[str, tuple[int, int]]:
        """Array shapes of the fields rho, vx, vz (periodic in x: nx vertical faces, the last at x = Lx = 0)."""
        nvx = self.nx if self.periodic else self.nx - 1
        return {"rho": (self.nx, self.nz), "vx": (nvx, self.nz), "vz": (self.nx, self.nz - 1)}

    def x_vx(self):
        """x of the stored vx faces."""
        return self.x_faces()[1:] if self.periodic else self.x_faces()[1:-1]

    def x_centres(self):
        return (np.arange(self.nx) + 0.5) * float(self.dx)

    def z_centres(self):
        return (np.arange(self.nz) + 0.5) * float(self.dz)

    def x_faces(self):
        """x of every vertical face, walls included (nx + 1 values)."""
        return np.arange(self.nx + 1) * float(self.dx)

    def z_faces(self):
        """z of every horizontal face, plate and lid included (nz + 1 values)."""
        return np.arange(self.nz + 1) * float(self.dz)

    def cell_index(self, x: float, z: float) -> tuple[int, int]:
        """Index (i, j) of the cell that holds the point (x, z)."""
        i = int(np.clip(np.floor(x / float(self.dx)), 0, self.nx - 1))
        j = int(np.clip(np.floor(z / float(self.dz)), 0, self.nz - 1))
        return i, j
