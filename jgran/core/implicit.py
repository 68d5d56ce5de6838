"""The stiff linear part of model B, applied and inverted exactly (for IMEX time stepping).

    L(vx) = mu lap vx,        L(vz) = mu lap vz - vz / tau,

the operator of `jgran.core.linear` (its one definition, which both schemes' right-hand
sides add to their nonlinear part), here inverted. V(rho, t)/tau and everything else
stays explicit. L is separable: on each field it is mu (A_x / dx^2 (x) I + I (x) A_z / dz^2)
(minus 1/tau for vz), with A_x, A_z symmetric 1-D matrices:

    vx: x  Dirichlet at the wall faces (or periodic);   z  cell-centred, ghost factors (plate, lid)
    vz: x  cell-centred, ghost factors (side, side) (or periodic);   z  Dirichlet at plate and lid faces

`solve` inverts (I - c L) u = r (c = a dt, a stage's diagonal weight). A 1-D matrix that
holds no traced number (walls no-slip / free-slip, Dirichlet, periodic) is diagonalised
once in NumPy at trace time (A = Q diag(lam) Q^T, Q orthogonal): up to `DENSE_MAX` points its
direction costs two dense products with constant matrices, beyond that the sine / cosine /
Fourier transforms through jnp.fft that diagonalise the standard walls; a direction with a Navier slip wall, whose
ghost factor s is an array leaf (swept, fitted, different per member), is solved as a
tridiagonal system per mode of the other direction (`jax.lax.linalg.tridiagonal_solve`,
diagonally dominant, so no pivoting is needed). Both are exact to rounding and go
through vmap, jax.grad and jax.jvp; mu, tau and dt only scale the diagonal, so members
that differ in them share every matrix. Trailing batch axes (the "lanes" layout) are
carried along, parameters broadcasting against them from the right as in `jgran.core.model`.
"""

from __future__ import annotations

import functools

import jax.numpy as jnp
import numpy as np
from jax.lax.linalg import tridiagonal_solve

from ..core.boundaries import plate_lid_factors, side_factors


# ------------------------------------------------------------------------- the 1-D matrices (unit spacing)


def dirichlet_matrix(m: int) -> np.ndarray:
    """(u[k+1] - 2u[k] + u[k-1]) on m interior nodes, zero at both wall nodes."""
    return np.diag(-2.0 * np.ones(m)) + np.diag(np.ones(m - 1), 1) + np.diag(np.ones(m - 1), -1)


def ghost_matrix(m: int, lo: float, hi: float) -> np.ndarray:
    """The same on m cell centres, the ghost beyond each wall = factor x the first interior value."""
    a = dirichlet_matrix(m)
    a[0, 0] += lo
    a[-1, -1] += hi
    return a


def periodic_matrix(m: int, spectral_x: bool) -> np.ndarray:
    """Periodic d^2/dx^2 on m points: the Fourier one (`jgran.core.spectral.d2dx2`) or the 3-point one."""
    if not spectral_x:
        a = dirichlet_matrix(m)
        a[0, -1] += 1.0
        a[-1, 0] += 1.0
        return a
    k = 2 * np.pi * np.fft.rfftfreq(m)
    return np.fft.irfft(-(k**2)[:, None] * np.fft.rfft(np.eye(m), axis=0), n=m, axis=0)


def constant_matrix(kind: str, m: int, lo: float = 0.0, hi: float = 0.0, spectral_x: bool = False) -> np.ndarray:
    """The symmetric 1-D matrix of a direction without a traced number: `kind` dirichlet, ghost or periodic."""
    if kind == "dirichlet":
        a = dirichlet_matrix(m)
    elif kind == "ghost":
        a = ghost_matrix(m, lo, hi)
    else:
        a = periodic_matrix(m, spectral_x)
    return 0.5 * (a + a.T)


@functools.lru_cache(maxsize=64)
def eigenbasis(kind: str, m: int, lo: float = 0.0, hi: float = 0.0, spectral_x: bool = False):
    """(lam, Q) of a constant 1-D matrix, A = Q diag(lam) Q^T (NumPy, float64, cached)."""
    lam, q = np.linalg.eigh(constant_matrix(kind, m, lo, hi, spectral_x))
    return lam, q


@functools.lru_cache(maxsize=64)
def split_eigenbasis(kind: str, m: int, lo: float = 0.0, hi: float = 0.0, spectral_x: bool = False):
    """The eigenbasis of a persymmetric constant 1-D matrix (J A J = A, J the reversal) in halves.

    A commutes with J, so its eigenvectors can be taken even (v = J v) or odd (v = -J v): with
    p = m // 2, Q_even = [X; x_mid; J X] and Q_odd = [Y; 0; -J Y], X (p x n_even) and x_mid the
    middle row (odd m only), Y (p x n_odd). Then Q^T u = (X'^T [u_top + J u_bot; u_mid],
    Y^T (u_top - J u_bot)): two products with half-size matrices, half the FLOPs of one full one.
    Returns (lam_even ++ lam_odd, X' (X with x_mid appended), Y), NumPy float64, cached.
    """
    a = constant_matrix(kind, m, lo, hi, spectral_x)
    p = m // 2
    eye, flip = np.eye(m), np.eye(m)[::-1]
    pe = (eye[:, :p] + flip[:, :p]) / np.sqrt(2.0)  # orthonormal bases of the even and odd vectors
    if m % 2:
        pe = np.concatenate([pe, eye[:, p:p + 1]], axis=1)
    po = (eye[:, :p] - flip[:, :p]) / np.sqrt(2.0)
    lam_e, w_e = np.linalg.eigh(pe.T @ a @ pe)
    lam_o, w_o = np.linalg.eigh(po.T @ a @ po)
    q_e, q_o = pe @ w_e, po @ w_o
    return np.concatenate([lam_e, lam_o]), q_e[:m - p], q_o[:p]


def _persymmetric(kind, lo, hi) -> bool:
    return kind != "ghost" or lo == hi


def _is_constant(f) -> bool:
    return isinstance(f, (int, float))


#: Up to this many points a constant direction is inverted by its dense eigenbasis, beyond it by
#: the fast transforms (measured, interleaved, min of 7 x 10 calls of the whole solve: fast / dense
#: 0.40 / 0.15 ms at 64^2, 1.22 / 0.85 at 128^2, 2.88 / 2.73 at 192^2, 3.67 / 5.80 at 256^2).
DENSE_MAX = 256


def _direction(kind, m, lo=0.0, hi=0.0, spectral_x=False, dense=None, split=True):
    """How one direction of one field is inverted: (tag, lam, Q or None), or ("tri", lo, hi).

    tag "dst1" (Dirichlet nodes), "dst2" (no-slip ghosts on both ends), "dct2" (free-slip on
    both), "rfft" (periodic): fast transforms through jnp.fft, lam their eigenvalues (unit
    spacing, in the transforms' order); "eig": a dense constant eigenbasis (any other constant
    wall pair, or every direction with `dense`); "tri": a tridiagonal solve (slip walls).
    """
    if kind == "ghost" and not (_is_constant(lo) and _is_constant(hi)):
        return ("tri", lo, hi)
    if dense is None:
        dense = m <= DENSE_MAX
    if dense:
        if split and _persymmetric(kind, lo, hi):
            return ("split",) + split_eigenbasis(kind, m, float(lo), float(hi), spectral_x)
        return ("eig",) + eigenbasis(kind, m, float(lo), float(hi), spectral_x)
    if kind == "dirichlet":
        k = np.arange(1, m + 1)
        return ("dst1", -4 * np.sin(np.pi * k / (2 * (m + 1))) ** 2, None)
    if kind == "periodic":
        k = np.arange(m // 2 + 1)
        lam = -(2 * np.pi * k / m) ** 2 if spectral_x else -4 * np.sin(np.pi * k / m) ** 2
        return ("rfft", lam, None)
    if (lo, hi) == (-1.0, -1.0):
        k = np.arange(1, m + 1)
        return ("dst2", -4 * np.sin(np.pi * k / (2 * m)) ** 2, None)
    if (lo, hi) == (1.0, 1.0):
        k = np.arange(m)
        return ("dct2", -4 * np.sin(np.pi * k / (2 * m)) ** 2, None)
    return ("eig",) + eigenbasis(kind, m, float(lo), float(hi), spectral_x)


def _axes(params, grid, dense=None, split=True):
    """Per field (vx, vz), its two directions (x, z) as `_direction` gives them."""
    m_vx, m_vz = grid.shapes["vx"], grid.shapes["vz"]
    kw = dict(dense=dense, split=split)
    if grid.periodic:
        vx_x = vz_x = _direction("periodic", grid.nx, spectral_x=grid.spectral_x, **kw)
    else:
        s, _ = side_factors(grid, params)
        vx_x = _direction("dirichlet", m_vx[0], **kw)
        vz_x = _direction("ghost", m_vz[0], s, s, **kw)
    lo, hi = plate_lid_factors(grid, params)
    vx_z = _direction("ghost", m_vx[1], lo, hi, **kw)
    vz_z = _direction("dirichlet", m_vz[1], **kw)
    return (vx_x, vx_z), (vz_x, vz_z)


# ------------------------------------------------------------------------- inverting I - c L


def _along(a, axis: int, ndim: int):
    """A 1-D array shaped to broadcast along `axis` of a field with `ndim` axes (x, z, batch...)."""
    shape = [1] * ndim
    shape[axis] = a.shape[0]
    return a.reshape(shape)


def _dense(u, q, axis: int, inverse: bool):
    """u -> Q^T u (or Q u) along `axis` (0 or 1) of an (x, z, batch...) field; q a NumPy matrix.

    Every product is written as a plain row-major one (Q^T is handed over as its own contiguous
    constant): XLA's CPU dot with the constant's leading axis contracted ran 2x slower here
    (64 x 64 times 64 x 128, float64: 0.40 against 0.18 ms for two)."""
    if axis == 0:
        m = q if inverse else np.ascontiguousarray(q.T)
        return jnp.einsum("ik,kj...->ij...", jnp.asarray(m, u.dtype), u)
    return jnp.einsum("ik...,jk->ij...", u, jnp.asarray(q, u.dtype)) if inverse else \
        jnp.einsum("ij...,jk->ik...", u, jnp.asarray(q, u.dtype))


def _split(u, xe, yo, axis: int, inverse: bool):
    """u -> Q^T u (or Q u) along `axis` with the even / odd halves of `split_eigenbasis`."""
    m, p = u.shape[axis], yo.shape[0]
    ne = xe.shape[1]
    if not inverse:
        top, bot = _slice(u, axis, 0, p), _flip(_slice(u, axis, m - p, m), axis)
        even = top + bot
        if m % 2:
            even = jnp.concatenate([even, _slice(u, axis, p, p + 1)], axis=axis)
        return jnp.concatenate([_dense(even, xe, axis, False), _dense(top - bot, yo, axis, False)], axis=axis)
    e, o = _dense(_slice(u, axis, 0, ne), xe, axis, True), _dense(_slice(u, axis, ne, m), yo, axis, True)
    top, mid = _slice(e, axis, 0, p) + o, _slice(e, axis, p, m - p)
    bot = _flip(_slice(e, axis, 0, p) - o, axis)
    return jnp.concatenate([top, mid, bot], axis=axis)


def _flip(u, axis):
    return jnp.flip(u, axis)


def _slice(u, axis, start, stop):
    return u[start:stop] if axis == 0 else u[:, start:stop]


def _twiddle(m, axis, nd, sign, dtype):
    """exp(sign i pi k / (2m)), k = 0..m, shaped along `axis`."""
    k = np.arange(m + 1)
    return _along(jnp.asarray(np.exp(sign * 1j * np.pi * k / (2 * m))), axis, nd).astype(jnp.result_type(dtype, 1j))


def _fast(u, tag, axis: int, inverse: bool):
    """The sine / cosine transforms of `_direction` through jnp.fft along `axis` (real in, real out).

    dst1: U_k = sum_i u_i sin(pi k i/(m+1)), k = 1..m (inverse: the same times 2/(m+1));
    dst2: S_k = sum_i u_i sin(pi k (i+1/2)/m), k = 1..m; dct2: C_k = sum_i u_i cos(pi k (i+1/2)/m),
    k = 0..m-1; inverses DST-III, DCT-III. Symmetric extensions of length 2(m+1) or 2m.
    """
    nd, m = u.ndim, u.shape[axis]
    zero = jnp.zeros_like(_slice(u, axis, 0, 1))
    if tag == "dst1":
        w = jnp.concatenate([zero, u, zero, -_flip(u, axis)], axis=axis)
        out = -_slice(jnp.fft.rfft(w, axis=axis).imag, axis, 1, m + 1) / 2
        return out * (2.0 / (m + 1)) if inverse else out
    if not inverse:
        sign = -1.0 if tag == "dst2" else 1.0
        y = jnp.fft.rfft(jnp.concatenate([u, sign * _flip(u, axis)], axis=axis), axis=axis)
        y = y * _twiddle(m, axis, nd, -1.0, u.dtype)
        return -_slice(y.imag, axis, 1, m + 1) / 2 if tag == "dst2" else _slice(y.real, axis, 0, m) / 2
    tw = _twiddle(m, axis, nd, 1.0, u.dtype)
    if tag == "dst2":  # Z_0 = 0, Z_k = -i S_k e^{i pi k/2m}, k = 1..m
        z = -1j * jnp.concatenate([zero, u], axis=axis) * tw
    else:  # Z_k = C_k e^{i pi k/2m}, k = 0..m-1, Z_m = 0
        z = jnp.concatenate([u, zero], axis=axis) * tw
    return 2 * _slice(jnp.fft.irfft(z, n=2 * m, axis=axis), axis, 0, m)


def _solve_field(r, c, mu, drag, axes, spacings, multipliers=None):
    """(I - c (mu (A_x/dx^2 + A_z/dz^2) - drag)) u = r for one field (drag 0 for vx, 1/tau for vz).

    Real transforms first, then a periodic direction's rfft (so that every transform but that
    one sees real data), then the diagonal division or the tridiagonal solve, then back.
    `multipliers` (constant directions only): a function of the diagonal d giving a list of
    per-mode factors; one field comes back for each, u_i = Q (factor_i Q^T r) (None: [1 / d], the solve).
    """
    dtype, nd = r.dtype, r.ndim
    u, diag, tri, rfft_axis = r, 1.0 + c * drag, None, None
    for axis, (ax, h) in enumerate(zip(axes, spacings)):
        tag = ax[0]
        if tag == "tri":
            tri = (axis, ax[1], ax[2], h)
            continue
        diag = diag - c * mu * _along(jnp.asarray(ax[1], dtype), axis, nd) / h**2
        if tag == "eig":
            u = _dense(u, ax[2], axis, inverse=False)
        elif tag == "split":
            u = _split(u, ax[2], ax[3], axis, inverse=False)
        elif tag == "rfft":
            rfft_axis = axis
        else:
            u = _fast(u, tag, axis, inverse=False)
    n_rfft = u.shape[rfft_axis] if rfft_axis is not None else None
    if rfft_axis is not None:
        u = jnp.fft.rfft(u, axis=rfft_axis)
    if tri is None:
        modes = [u / diag] if multipliers is None else [u * f for f in multipliers(diag)]
    else:
        if multipliers is not None:
            raise ValueError("multipliers need every direction constant (no slip wall)")
        modes = [_tridiagonal(u, diag, c, mu, tri)]
    return [_back(v, axes, rfft_axis, n_rfft) for v in modes]


def _tridiagonal(u, diag, c, mu, tri):
    """The slip direction's tridiagonal solve, per mode of the other direction (`_solve_field`)."""
    dtype, nd = u.real.dtype, u.ndim
    axis, lo, hi, h = tri
    m = u.shape[axis]
    first, last = (_along(jnp.asarray(np.eye(m)[i], dtype), axis, nd) for i in (0, -1))
    t_diag = -2.0 + lo * first + hi * last  # the ghost matrix's diagonal, along the slip direction
    shape = jnp.broadcast_shapes(u.shape, jnp.shape(diag), jnp.shape(t_diag))
    d = jnp.broadcast_to(diag - c * mu * t_diag / h**2, shape)
    off = jnp.broadcast_to(-c * mu / h**2 * jnp.ones_like(d), shape)
    d, off, b = (jnp.moveaxis(jnp.broadcast_to(a, shape), axis, -1) for a in (d, off, u))
    dl, du = off.at[..., 0].set(0.0), off.at[..., -1].set(0.0)
    if jnp.iscomplexobj(b):  # after a periodic direction's rfft: real and imaginary parts as two columns
        x = tridiagonal_solve(dl, d, du, jnp.stack([b.real, b.imag], axis=-1))
        x = x[..., 0] + 1j * x[..., 1]
    else:
        x = tridiagonal_solve(dl, d, du, b[..., None])[..., 0]
    return jnp.moveaxis(x, -1, axis)


def _back(u, axes, rfft_axis, n_rfft):
    """From the modes back to the field: the inverse transforms of `_solve_field`."""
    if rfft_axis is not None:
        u = jnp.fft.irfft(u, n=n_rfft, axis=rfft_axis)
    for axis, ax in enumerate(axes):
        if ax[0] == "eig":
            u = _dense(u, ax[2], axis, inverse=True)
        elif ax[0] == "split":
            u = _split(u, ax[2], ax[3], axis, inverse=True)
        elif ax[0] in ("dst1", "dst2", "dct2"):
            u = _fast(u, ax[0], axis, inverse=True)
    return u


def solve(rx, rz, c, params, grid, dense=None, split=True):
    """(vx, vz) with (I - c L)(vx, vz) = (rx, rz), exact to rounding (module docstring).
    `dense`: True / False: every constant direction by its dense eigenbasis / its fast
    transform; None: dense up to `DENSE_MAX` points, fast beyond (the faster one, measured)."""
    (ax_vx, ax_vz), h = _axes(params, grid, dense, split), (grid.dx, grid.dz)
    (vx,) = _solve_field(rx, c, params.mu, 0.0, ax_vx, h)
    (vz,) = _solve_field(rz, c, params.mu, 1.0 / params.tau, ax_vz, h)
    return vx, vz


def solve_chain(rx, rz, c, weights, params, grid, dense=None, split=True):
    """The leading stages of a DIRK that see no explicit part, all with the same diagonal c:

        Y_0 = (I - c L)^{-1} r,    Y_i = (I - c L)^{-1} (r + sum_{j<i} weights[i][j] c L Y_j),

    each a function of r alone: per mode (I - c L = d), c L = 1 - d and Y_i = m_i r with
    m_0 = 1/d, m_i = (1 + sum_j weights[i][j] (1 - d) m_j) / d. So one forward transform of r
    serves every stage (one inverse each), where `solve` would transform each stage's input again.
    Walls with a traced slip (tridiagonal directions) take the stages one `solve` after another.
    Returns [(vx_i, vz_i)] for i = 0 .. len(weights) - 1 (weights[0] is empty)."""
    (ax_vx, ax_vz), h = _axes(params, grid, dense, split), (grid.dx, grid.dz)
    if any(ax[0] == "tri" for ax in ax_vx + ax_vz):
        stages, cly = [], []
        for w in weights:
            ry, rzz = rx, rz
            for wj, (lx, lz) in zip(w, cly):
                ry, rzz = ry + wj * lx, rzz + wj * lz
            vx, vz = solve(ry, rzz, c, params, grid, dense, split)
            stages.append((vx, vz))
            cly.append((vx - ry, vz - rzz))  # c L Y = Y - R
        return stages

    def multipliers(d):
        inv, ms = 1.0 / d, []
        for w in weights:
            m = 1.0
            for wj, mj in zip(w, ms):
                m = m + wj * (1.0 - d) * mj
            ms.append(m * inv)
        return ms

    vxs = _solve_field(rx, c, params.mu, 0.0, ax_vx, h, multipliers)
    vzs = _solve_field(rz, c, params.mu, 1.0 / params.tau, ax_vz, h, multipliers)
    return list(zip(vxs, vzs))
