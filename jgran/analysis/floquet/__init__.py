"""Exact onset of the discretised model: Floquet multipliers of the period map.

docs/paper-notes.md item 7 and "Beyond the paper". The paper finds Gamma_c ~ 1.5 by watching
simulations and Gamma_c = 2.27 from an averaged, approximate analysis. Here the
onset of the *discretised* PDE (the staggered grid of `jgran.core.model` and the
fixed-step time integrator of `jgran.integrate.solve`) is computed exactly:

1. The period map ``P(y)``: the state after one forcing period 2 pi / w from
   the state ``y`` at t = 0 (phase 0 of the forcing): ``jgran.integrate.solve.solve`` over
   one period with ``steps_per_period`` fixed steps of a fixed-step method (``"rk3"``,
   ``"ssprk3"``, ``"euler"`` or an IMEX one), the very steps of a run, with
   ``SolverConfig(adjoint="direct")`` so that ``jax.jvp`` (forward mode) goes through it. The
   state is flattened to one vector (rho, vx, vz raveled: ``ravel_pytree``'s order).
2. The time-periodic state: a long integration, then Newton-shooting on
   ``P(y) - y = 0`` with matrix-free GMRES (``jax.scipy.sparse.linalg.gmres``,
   matrix-vector products by ``jax.jvp`` of ``P``).
3. The Floquet multipliers: eigenvalues of the monodromy operator ``dP/dy`` at
   the periodic state, matrix-free by implicitly restarted Arnoldi
   (``scipy.sparse.linalg.eigs`` on a ``LinearOperator`` whose matvec is a
   jitted ``jvp``).

Mass. The scheme conserves the total mass exactly, so ``dP/dy`` has a neutral
direction: changing the mass moves the periodic state along a family, with
multiplier exactly 1 (left eigenvector: the mass functional m = sum rho). The
zero-mass subspace ``m . dy = 0`` is invariant under ``dP/dy`` and carries every
other multiplier, so all computations are restricted to it: the operator whose
eigenvalues are computed is ``Pi M Pi`` with ``Pi`` the orthogonal projection
onto ``m . dy = 0`` (the neutral 1 becomes a 0 there and is never reported), and
Newton solves ``(Pi (M - I) Pi + m m^T / |m|^2) dy = -r`` (non-singular unless
a multiplier of the zero-mass subspace is exactly 1; the mass is held fixed).

Symmetry. The box is mirror symmetric (x -> Lx - x). A periodic state reached
from a symmetric start is symmetric, and the monodromy operator then commutes
with the mirror ``S``: its eigenvectors are either symmetric (``S v = v``) or
antisymmetric (``S v = -v``). The multipliers are computed in each class
separately (projections ``(1 +- S)/2``), which resolves them better and says
at once which symmetry a critical mode has.

The package, by concern: `period_map` (PeriodMap, integrate_periods, flatten/unflatten,
mirror, band), `periodic` (find_periodic_state: spin-up and Newton-Krylov), `multipliers`
(floquet_multipliers, crossing_kind, mode_info, periodic_mean_flow), `onset` (onset scan
and bisection, onset_sensitivity). Every public name is re-exported here (``jgran.analysis.floquet``
is this package).
"""

from .multipliers import Multipliers, crossing_kind, floquet_multipliers, mode_info, periodic_mean_flow
from .onset import onset, onset_sensitivity
from .period_map import METHODS, PeriodMap, band, flatten_state, integrate_periods, mirror, unflatten_state
from .periodic import PeriodicState, find_periodic_state

__all__ = [
    "METHODS", "PeriodMap", "band", "flatten_state", "integrate_periods", "mirror", "unflatten_state",
    "PeriodicState", "find_periodic_state",
    "Multipliers", "crossing_kind", "floquet_multipliers", "mode_info", "periodic_mean_flow",
    "onset", "onset_sensitivity",
]
