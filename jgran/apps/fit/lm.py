"""The Levenberg-Marquardt refinement of a fit: optimistix's `LevenbergMarquardt` (damped
Gauss-Newton steps solved by lineax's QR, trust-region acceptance) on the fit's residuals, a pure
JAX function of u (`FitProblem.model`), its Jacobian by forward mode (optimistix's `jac="fwd"`:
p tangents through diffrax's `ForwardMode`, in the one compiled step).

The solver is stepped through its public interface (`init`, `step`, `terminate`, each jitted once
per problem size), one trial at a time, so that each accepted step is logged and the fit's own
statistical stopping tests apply. A failed solve gives infinite residuals, and optimistix's trust
region rejects the step.

The compiled step is also the fit's one program of the solve: the start and the files' values are
evaluated in it too (`linearise`: the aux of a first step from there), so that a fit traces and
compiles the solve once (a forward program and a Jacobian program beside it took 2-5 s of compile
each, more than all the fit's solves).
"""

from __future__ import annotations

import dataclasses
import math

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import optimistix as optx

from .problem import EPS64, jacobian_forward, working_eps

INITIAL_DAMPING = 1e-3
"""The first damping, relative to diag(J^T J) at the start (Marquardt's scaling of the variables)."""

ROUNDING = 1e4
"""A loss below ROUNDING N eps^2 (residuals of 100 eps of the data's scale each; eps of the working
dtype, float32 or float64) is rounding: the model matches the data (noise-free data at the truth),
and no step can lower it any more."""



COLUMN_FLOOR = 1e-2
"""Marquardt's scaling divides each parameter by its column norm |dr/du_j|; a column below COLUMN_FLOOR
times the largest is scaled as if it were that large. Without the floor a nearly flat direction (a knot
whose softplus is saturated, a knot few cells see) got its trial steps amplified by the inverse of a
1e-6 column: a first step of 1e5 in u, rejected, and ten trials were not enough to shrink the trust
region back (issue 35 item 4). The floor is the minimum of the damping matrix of Transtrum and Sethna
(2012) for sloppy models."""

MAX_REJECTIONS = 17
"""Trials rejected in a row after which no step lowers the loss: optimistix's trust region shrinks by
4 at each (`ClassicalTrustRegion`), so 17 take it below 1e-10 of its size at the last accepted step."""

@dataclasses.dataclass
class LMOutcome:
    """Where the refinement stopped: u, residuals, Jacobian, model observables (per group) and loss
    there, accepted steps (the ones logged) and trials (residual + Jacobian evaluations after the
    start), and why it stopped."""

    u: np.ndarray
    r: np.ndarray
    J: np.ndarray
    obs: list
    loss: float
    accepted: int
    trials: int
    converged: bool
    message: str


_SOLVER = optx.LevenbergMarquardt(rtol=1e-12, atol=1e-12)
_OPTIONS = {"jac": "fwd"}


@eqx.filter_custom_jvp
def _exact(y, args):
    """(r, dr/dy, model observables) at the scaled variables y = u / scale, from one forward-mode
    program through the solve (`jacobian_forward`)."""
    model, scale = args
    r, J, _, obs = jacobian_forward(model, y * scale)
    return r, J * scale, obs


@_exact.def_jvp
def _exact_jvp(primals, tangents):
    """The residuals' tangent map is their exact Jacobian, already computed: optimistix's linearisation
    then costs no second pass through the solve."""
    y, args = primals
    r, Jy, obs = _exact(y, args)
    t_y = tangents[0]
    return (r, Jy, obs), (None if t_y is None else Jy @ t_y, None, jax.tree_util.tree_map(jnp.zeros_like, obs))


def _residuals(y, args):
    """The residuals as optimistix takes them; aux: (y, r, dr/dy, model observables) there, so that the
    host reads the Jacobian and the model of an accepted point without evaluating them again."""
    r, Jy, obs = _exact(y, args)
    return r, (y, r, Jy, obs)


@eqx.filter_jit
def _init(args, y):
    f_struct, aux_struct = jax.eval_shape(lambda: _residuals(y, args))
    return _SOLVER.init(_residuals, y, args, _OPTIONS, f_struct, aux_struct, frozenset())


@eqx.filter_jit
def _step(args, y, state):
    y, state, aux = _SOLVER.step(_residuals, y, args, _OPTIONS, state, frozenset())
    done, result = _SOLVER.terminate(_residuals, y, args, _OPTIONS, state, frozenset())
    return y, state, aux, done, result


def _at(args, y):
    """The aux (y, r, dr/dy, model observables) at y, from the compiled step: a first step evaluates at
    the point it starts from."""
    return _step(args, y, _init(args, y))[2]


def linearise(problem, u):
    """(r, J = dr/du, ok, model observables per group) at u, by forward mode, in the refinement's
    compiled step (`_at`, unscaled). The caller counts it: a Jacobian evaluation where J is used,
    a forward run where only r is."""
    dtype = jnp.zeros(()).dtype
    y = jax.device_put(np.asarray(u, dtype))
    _, r, J, obs = _at((problem.model("forward"), jax.device_put(np.ones(len(u), dtype))), y)
    r = np.array(r, dtype=float)
    return r, np.array(J, dtype=float), bool(np.all(np.isfinite(r))), [{k: np.asarray(v) for k, v in o.items()} for o in obs]


def linearise_counted(problem, u, method="forward"):
    """`linearise` at u, counted: a Jacobian evaluation where its J is used (`method` "forward"), else a
    forward run, J then by `method` (`FitProblem.jacobian`: reverse or fd)."""
    r, J, ok, obs = linearise(problem, u)
    if method == "forward":
        problem.n_jacobian += 1
    else:  # the model alone is used; the Jacobian by the method asked for
        problem.n_forward += 1
        r, J, ok = problem.jacobian(u, method)
    return r, J, ok, obs


def levenberg_marquardt(problem, u, *, method="forward", max_trials=20, tol=1e-2, record=None, record_start=False, r=None, J=None, obs=None) -> LMOutcome:
    """Refine u by optimistix's Levenberg-Marquardt; at most `max_trials` trial points.

    Stops, converged, where the loss is at rounding level (noise-free data at the truth:
    `ROUNDING` N eps^2), where an accepted step moves every parameter by less than `tol` of its
    standard error or lowers the loss by less than `tol`^2 residual variances (or 1e-14 of
    itself), where optimistix's own Cauchy test (rtol = atol = 1e-12) holds, or where
    `MAX_REJECTIONS` trials in a row were rejected (no step lowers the loss).
    `record("lm", it, loss, u)` is called after each accepted step (and `record("start", 0, loss, u)`
    first if `record_start`). Raises ValueError where the model fails at u itself. `r`, `J`, `obs`:
    the residuals, Jacobian and model observables at u (`linearise`), if the caller has them.
    `method`: how the Jacobian at each accepted point (for the stopping tests, the covariance and
    GCV) is computed (`FitProblem.jacobian`: forward, reverse or fd); optimistix's own steps always
    use forward mode.

    The first damping is `INITIAL_DAMPING` times diag(J^T J) (Marquardt's scaling, by a fixed
    change of variables y = u / scale); optimistix then adapts it by its trust-region ratio.
    """
    u = np.asarray(u, dtype=float)
    ok = True
    if r is None or J is None or obs is None:
        r, J, ok, obs = linearise_counted(problem, u, method)
    if not (ok and np.all(np.isfinite(r)) and np.all(np.isfinite(J))):
        raise ValueError(f"the model fails at {problem.values(u)}: choose other --init values")
    # Marquardt's scaling, fixed at the start: y = u / scale gives J_y^T J_y the diagonal 1 / INITIAL_DAMPING,
    # so that optimistix's first damping (1) is INITIAL_DAMPING times diag(J^T J) in u
    col = np.sqrt(np.sum(J * J, axis=0))
    col = np.maximum(col, COLUMN_FLOOR * np.max(col, initial=0.0))
    scale = 1.0 / (np.sqrt(INITIAL_DAMPING) * np.where(col > 0, col, 1.0))
    dtype = jnp.zeros(()).dtype
    args = (problem.model("forward"), jax.device_put(np.asarray(scale, dtype)))
    y = jax.device_put(np.asarray(u / scale, dtype))
    state = _init(args, y)
    y, state, _, _, _ = _step(args, y, state)  # takes the start (always accepted), proposes a step
    out = LMOutcome(u, r, J, obs, float(r @ r), 0, 0, False, "iteration limit reached")
    n_res, p = len(r), len(u)
    if record is not None and record_start:
        record("start", 0, out.loss, u)
    eps = working_eps(dtype)  # the solves' precision: float32's rounding is 5e8 times float64's
    rounding_loss = ROUNDING * n_res * eps**2  # residuals are relative to the data's scale

    def accept(y_new, aux, done) -> bool:
        """Take an accepted point (logged) with its aux; whether the refinement stops there."""
        u_new = np.asarray(y_new, dtype=float) * scale
        r_new, J_new = np.array(aux[1], dtype=float), np.asarray(aux[2], dtype=float) / scale
        if method != "forward":
            r_new, J_new = problem.jacobian(u_new, method)[:2]
        loss_new = float(r_new @ r_new)
        small = _negligible(u_new - out.u, out.J, out.loss, loss_new, n_res, p, tol, eps)
        out.u, out.r, out.J, out.loss, out.accepted = u_new, r_new, J_new, loss_new, out.accepted + 1
        out.obs = [{k: np.asarray(v) for k, v in o.items()} for o in aux[3]]
        if record is not None:
            record("lm", out.accepted, loss_new, u_new)
        if out.loss <= rounding_loss:
            out.converged, out.message = True, "converged (the model matches the data to rounding)"
        elif small:
            out.converged, out.message = True, "converged (Levenberg-Marquardt step below tolerance)"
        elif done:
            out.converged, out.message = True, "converged (optimistix's Cauchy test: step and residual change at rounding)"
        return out.converged

    # optimistix's step returns the aux of the point it started from: r and J of an accepted point come
    # with the next trial, so each acceptance is taken one trial late (`pending`), at no extra solve
    rejected, pending = 0, None
    while True:
        if out.loss <= rounding_loss:  # at the start (an accepted point at rounding stops in `accept`)
            out.converged, out.message = True, "converged (the model matches the data to rounding)"
            break
        if out.trials >= max_trials or rejected >= MAX_REJECTIONS:
            if pending is not None:  # its r and J by one more evaluation (no trial)
                problem.n_jacobian += 1
                if accept(pending[0], _at(args, pending[0]), pending[1]):
                    break
                pending = None
                continue
            if rejected >= MAX_REJECTIONS:
                out.converged, out.message = True, "converged (no step lowers the loss)"
            break
        y_before = y
        y, state, aux, done, _ = _step(args, y, state)
        out.trials += 1
        if pending is not None:  # aux is at the pending point (where this step started)
            if accept(pending[0], aux, pending[1]):
                break
            pending = None
        if np.array_equal(y, y_before):
            rejected += 1  # optimistix shrank the trust region
        else:
            rejected, pending = 0, (y, bool(done))
    if max_trials == 0:
        out.message = "no Levenberg-Marquardt refinement asked for"
    return out


def _negligible(step, J, loss, loss_new, n_res, p, tol, eps=EPS64) -> bool:
    """Whether an accepted step is statistically negligible: every parameter moves by less than
    `tol` standard errors (Gauss-Newton, at the previous point), or the loss falls by less than
    `tol`^2 residual variances, or by less than 1e-14 of itself in float64 (noise-free data:
    rounding; scaled by eps / eps_float64 in float32)."""
    s2 = loss_new / max(n_res - p, 1)
    sig_u = np.sqrt(np.clip(np.diag(s2 * np.linalg.pinv(J.T @ J)), 0, None))
    drop = loss - loss_new
    rounding = 1e-14 * (eps / EPS64)
    return bool(np.all(np.abs(step) <= tol * sig_u) or drop <= tol**2 * s2 or drop <= rounding * loss or not math.isfinite(drop))
