"""Floquet multipliers of the periodic state: the leading eigenvalues of the monodromy operator
dP/dy on the zero-mass subspace (ARPACK, matrix-free), how they would cross the unit circle,
and what their modes look like."""

from __future__ import annotations

import dataclasses

import jax.numpy as jnp
import numpy as np
import scipy.sparse.linalg as spla

from ...analysis.diagnostics import convection_amplitude, find_rolls, lid_residual, streamfunction
from ...core.params import Params
from .period_map import PeriodMap


@dataclasses.dataclass
class Multipliers:
    """Leading Floquet multipliers of one symmetry class (zero-mass subspace)."""

    symmetry: str  # "symmetric", "antisymmetric" or "all"
    values: np.ndarray  # complex, sorted by decreasing modulus
    vectors: np.ndarray  # (size, k) complex eigenvectors (columns)
    matvecs: int


def floquet_multipliers(pm: PeriodMap, params: Params, y, *, k: int = 8, symmetry: str = "all",
                        ncv: int | None = None, tol: float = 1e-10, seed: int = 0) -> Multipliers:
    """The `k` largest-modulus eigenvalues of the monodromy operator dP/dy at `y`, restricted to
    the zero-mass subspace (and to one mirror-symmetry class if `symmetry` is "symmetric" or
    "antisymmetric"; `y` must then be mirror symmetric).

    ARPACK (``scipy.sparse.linalg.eigs``, which="LM") with a jitted ``jvp`` as matvec.
    """
    if symmetry not in ("all", "symmetric", "antisymmetric"):
        raise ValueError("symmetry must be 'all', 'symmetric' or 'antisymmetric'")
    yj = jnp.asarray(y)

    def matvec(u):
        if np.iscomplexobj(u):
            uu = jnp.stack([jnp.asarray(u.real), jnp.asarray(u.imag)])
            out = np.asarray(pm.monodromy_many(yj, params, uu, symmetry))
            return out[0] + 1j * out[1]
        return np.asarray(pm.monodromy(yj, params, jnp.asarray(u), symmetry))

    v0 = np.asarray(pm.project(jnp.asarray(np.random.default_rng(seed).standard_normal(pm.size)), symmetry))
    return leading_eigenvalues(matvec, v0, k, symmetry, tol=tol, ncv=ncv)


def leading_eigenvalues(matvec, v0, k: int, symmetry: str, *, tol: float, ncv: int | None = None) -> Multipliers:
    """The `k` largest-modulus eigenvalues of the linear map `matvec` (a flat real or complex vector
    in, the same out), by ARPACK (``scipy.sparse.linalg.eigs``, which="LM") started from `v0`;
    sorted by decreasing modulus, with the number of matvecs it took. `ncv`: ARPACK's basis size
    (default max(2k + 1, 30), at most the size - 1)."""
    n, count = v0.size, [0]

    def counted(u):
        count[0] += 1
        return matvec(np.asarray(u).reshape(-1))

    A = spla.LinearOperator((n, n), matvec=counted, dtype=float)
    ncv = ncv or min(n - 1, max(2 * k + 1, 30))
    vals, vecs = spla.eigs(A, k=k, which="LM", v0=v0, ncv=ncv, tol=tol, maxiter=5000)
    order = np.argsort(-np.abs(vals))
    return Multipliers(symmetry=symmetry, values=vals[order], vectors=vecs[:, order], matvecs=count[0])


def periodic_mean_flow(pm: PeriodMap, params: Params, y) -> dict:
    """Mean flow of a periodic state: the one-period mean mass flux (exactly divergence-free when
    P(y) = y), its streamfunction, amplitude max|psi| and rolls."""
    _, integ = pm.apply_integrals(jnp.asarray(y), params)
    jx = integ[1] / params.period
    psi = np.asarray(streamfunction(jx, pm.grid))
    rolls = find_rolls(psi, pm.grid)
    return {
        "amplitude": float(convection_amplitude(jnp.asarray(psi))),
        "lid_residual": float(lid_residual(jnp.asarray(psi))),
        "n_rolls": len(rolls),
        "psi": psi,
    }


def crossing_kind(mu: complex, tol: float = 1e-6) -> str:
    """How a multiplier would cross the unit circle: "+1" (real positive: steady bifurcation of the
    periodic state, e.g. a pitchfork), "-1" (real negative: period doubling) or "complex pair"."""
    if abs(mu.imag) > tol * max(abs(mu), 1e-300):
        return "complex pair"
    return "+1" if mu.real > 0 else "-1"


def mode_info(pm: PeriodMap, params: Params, y, mu: complex, vec, min_fraction: float = 0.05) -> dict:
    """Describe a Floquet mode: multiplier, how it would cross, mirror symmetry, where its
    amplitude sits, and the streamfunction of its one-period mean mass flux.

    Phase-independent numbers (fractions of |vec|^2 in rho, vx, vz; heights of the peaks of
    |d rho| and |d vx| averaged over x; sign changes of d vx along x at that height) come from
    the complex eigenvector. The flux streamfunction is that of the linearised one-period flux
    integral (``jvp``) along the real part of the phase-fixed eigenvector: it is divergence-free,
    and its rolls meaningful, only for a real multiplier near +1 (``psi_lid_residual`` small);
    for a complex pair it is reported as is, with its lid residual.
    """
    grid = pm.grid
    vec = np.asarray(vec)
    vec = vec / np.linalg.norm(vec)
    if np.iscomplexobj(vec):
        k = int(np.argmax(np.abs(vec)))  # fix the phase: the largest component real
        vec = vec * np.exp(-1j * np.angle(vec[k]))
        real = np.real(vec)
    else:
        real = vec
    real = real / np.linalg.norm(real)
    svec = np.asarray(pm.mirror_vector(jnp.asarray(real)))
    parity = float(np.dot(svec, real))
    s = pm.unflatten(jnp.asarray(real))
    n1 = pm.n_rho
    n2 = n1 + int(np.prod(grid.shapes["vx"]))
    mag = np.abs(vec)
    fr = [float(np.sum(mag[:n1] ** 2)), float(np.sum(mag[n1:n2] ** 2)), float(np.sum(mag[n2:] ** 2))]
    arho = mag[:n1].reshape(grid.shapes["rho"])
    avx = mag[n1:n2].reshape(grid.shapes["vx"])
    zc = grid.z_centres()
    j_vx = int(np.argmax(np.sqrt(np.mean(avx**2, axis=0))))
    j_rho = int(np.argmax(np.sqrt(np.mean(arho**2, axis=0))))
    row = np.asarray(s.vx)[:, j_vx]
    row = row[np.abs(row) > 1e-3 * np.max(np.abs(row))]
    sign_changes = int(np.sum(np.diff(np.sign(row)) != 0))
    _, dinteg = pm.jvp_integrals(jnp.asarray(y), params, jnp.asarray(real))
    period = float(params.period)
    djx = np.asarray(dinteg[1]) / period
    psi = np.asarray(streamfunction(jnp.asarray(djx), grid))
    rolls = find_rolls(psi, grid, min_fraction)
    amp = float(convection_amplitude(jnp.asarray(psi)))
    arg = float(np.angle(mu))
    return {
        "multiplier": [float(np.real(mu)), float(np.imag(mu))],
        "modulus": float(abs(mu)),
        "argument": arg,
        "frequency": abs(arg) * float(params.omega) / (2 * np.pi),  # angular frequency of the mode (box frame)
        "crossing": crossing_kind(mu),
        "mirror_parity": parity,
        "symmetry": "symmetric" if parity > 0.5 else ("antisymmetric" if parity < -0.5 else "mixed"),
        "fractions_rho_vx_vz": fr,
        "z_peak_vx": float(zc[j_vx]),
        "z_peak_rho": float(zc[j_rho]),
        "vx_sign_changes_along_x": sign_changes,
        "n_rolls": len(rolls),
        "rolls": [dataclasses.asdict(r) for r in rolls],
        "psi_amplitude": amp,
        "psi_lid_residual": float(lid_residual(jnp.asarray(psi))),
        "_psi": psi,
        "_state": s,
    }
