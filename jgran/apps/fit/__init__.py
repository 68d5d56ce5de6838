"""Gradient fits of model-B parameters (the V0 law's beta, rho_c, alpha, ... or any `Params` leaf)
through the full PDE solve.

Each observed run (a *condition*: one file written by `jgran run`) is rebuilt
from its attributes: grid, parameters, initial state, method, step and
periods, so that the model is integrated exactly as the data were. The
conditions that share a grid and a solver configuration are solved together
in one batched call of `jgran.integrate.solve.solve_batch` (the batched solve that the
sweep uses). Leaves that differ between the files, or are fitted one per
file, carry the batch axis; the others stay shared scalars. Which names are
fitted is data (which entry of u each leaf takes), so one compiled function
serves any choice of them with the same number of entries.

The loss is a weighted sum of squares,

    L(theta) = sum_c sum_k  w_k / (N_ck s_ck^2)  sum_i (m_cki(theta) - d_cki)^2  =  r . r,

over conditions c and observables k (`OBSERVABLES`) with N_ck values, user
weights w_k and scales s_ck (the RMS of the data, so that w_k is
dimensionless). The fitted numbers are moved to an unconstrained vector u by
a transform per parameter (`log` for the positive physical numbers: theta =
exp(u)); Adam (optax, exact reverse-mode gradients) brings u into the basin,
and optimistix's Levenberg-Marquardt refinement finishes (quadratic convergence where
Adam would oscillate in the narrow beta-rho_c valley) and gives the
Gauss-Newton covariance

    Cov_u = s^2 (J^T J)^-1,   s^2 = r.r / (N - p),   Cov_theta = D Cov_u D,  D = d theta / d u.

The residuals are one pure JAX function of u (`FitProblem.model`: transforms, per-file slots,
batched solves, the prior's rows): Adam's gradient is reverse mode through diffrax's
`RecursiveCheckpointAdjoint` (`SolverConfig.checkpoints`); the Jacobian J = dr/du of the refinement
and the covariance is forward mode (`jax.jacfwd` through diffrax's `ForwardMode`: p tangents in one
compiled program), exact, and optimistix's LM runs on the function itself. See docs/fit.md.

The package, by concern:

- `data`: `Condition`, `condition_from_dataset`, `load_conditions`, `add_noise`, `OBSERVABLES`, `fittable`;
- `problem`: `FitProblem` (the residuals as a JAX function, gradient, Jacobian, cost);
- `lm`: the Levenberg-Marquardt refinement (optimistix on the JAX residuals, stepped through its public API);
- `optimise`: `fit`, `FitResult`, Adam, the Gauss-Newton covariance;
- `report`: `plot_fit` and the text summary;
- `spline`: learning V0(rho) with a `SplineLaw`: the smoothness prior, its GCV weight, the band per
  knot, the densities visited, `plot_spline_fit`.
"""

from __future__ import annotations

from ...files.io import grid_from_attrs, law_from_attrs  # noqa: F401  (also jgran.apps.fit's, as before)
from .data import OBSERVABLES, Condition, add_noise, condition_from_dataset, fittable, load_conditions
from .lm import LMOutcome, levenberg_marquardt
from .optimise import FitResult, FitWarning, fit, peak_rss_mb
from .problem import POSITIVE, TOP_LEVEL, TRANSFORMS, FitProblem
from .report import plot_fit, summary_lines, value_of

__all__ = [
    "OBSERVABLES", "POSITIVE", "TOP_LEVEL", "TRANSFORMS",
    "Condition", "condition_from_dataset", "load_conditions", "add_noise", "fittable",
    "FitProblem", "FitResult", "FitWarning", "LMOutcome", "fit", "levenberg_marquardt", "peak_rss_mb",
    "plot_fit", "summary_lines", "value_of", "grid_from_attrs", "law_from_attrs",
]
