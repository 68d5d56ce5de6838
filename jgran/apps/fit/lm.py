"""The Levenberg-Marquardt refinement of a fit: optimistix's `LevenbergMarquardt` (damped
Gauss-Newton steps solved by lineax's QR, trust-region acceptance), stepped one iteration at a
time from the host so that each accepted step is logged and the fit's own stopping tests apply.

The residuals and their Jacobian stay the problem's host-side evaluations (one batched solve per
group; the Jacobian by central differences or by reverse passes, `FitProblem.jacobian`): they
reach optimistix through a `jax.pure_callback` under a `jax.custom_jvp` whose tangent map is
J @ t, so optimistix's linearisation of the residuals costs one host call, and no forward-mode
derivative ever goes through diffrax's checkpointed adjoint (which has no JVP).
"""

from __future__ import annotations

import dataclasses
import math

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import optimistix as optx

INITIAL_DAMPING = 1e-3
"""The first damping, relative to diag(J^T J) at the start (Marquardt's scaling of the variables)."""

ROUNDING = 1e4
"""A loss below ROUNDING N eps^2 (residuals of 100 eps of the data's scale each; eps of the working
dtype, float32 or float64) is rounding: the model matches the data (noise-free data at the truth),
and no step can lower it any more."""

EPS64 = float(np.finfo(np.float64).eps)  # the reference the tolerances are scaled from (working_eps / EPS64)


def working_eps(dtype=None) -> float:
    """Machine epsilon of the precision the solves run in (`jnp.zeros(()).dtype` by default)."""
    return float(jnp.finfo(jnp.zeros(()).dtype if dtype is None else dtype).eps)

MIN_STEP_SIZE = 1e-10
"""The trust region (optimistix's step size, 1/damping) below which no step lowers the loss."""


@dataclasses.dataclass
class LMOutcome:
    """Where the refinement stopped: u, residuals, Jacobian and loss there, accepted steps (the ones
    logged) and trials (residual + Jacobian evaluations after the start), and why it stopped."""

    u: np.ndarray
    r: np.ndarray
    J: np.ndarray
    loss: float
    accepted: int
    trials: int
    converged: bool
    message: str


class _HostResiduals:
    """The problem's residuals r and Jacobian dr/du at the scaled variables y = u / scale (host side).

    Failed solves give infinite residuals (optimistix's trust region rejects the step). Every
    evaluation is kept by the bytes of y, so the refinement reads u, r and dr/du at an accepted
    point back without evaluating them again.
    """

    def __init__(self, problem, method, scale, dtype):
        self.problem, self.method, self.scale = problem, method, np.asarray(scale, dtype=float)
        self.dtype = dtype
        self.seen = {}

    def __call__(self, y):
        """(r, dr/dy) as optimistix gets them."""
        u, r, J, ok = self.at(y)
        if not ok:
            return np.full(r.shape, np.inf, self.dtype), np.zeros(J.shape, self.dtype)
        return r.astype(self.dtype), (J * self.scale).astype(self.dtype)

    def at(self, y):
        """(u, r, dr/du, ok) at y (evaluated once)."""
        y = np.asarray(y, dtype=float)
        key = y.tobytes()
        if key not in self.seen:
            u = y * self.scale
            r, J, ok = self.problem.jacobian(u, self.method)
            ok = bool(ok) and bool(np.all(np.isfinite(r))) and bool(np.all(np.isfinite(J)))
            self.seen[key] = (u, r, J, ok)
        return self.seen[key]


_ACTIVE: list = [None]  # the _HostResiduals of the refinement under way (one at a time per process)


def _active_host(y):
    return _ACTIVE[0](y)


@dataclasses.dataclass(frozen=True)
class _Residuals:
    """The residuals as a JAX function of y for optimistix: a `pure_callback` to the active host,
    under a `custom_jvp` whose tangent map is J @ t. Equal for equal shapes, so that every
    refinement of one problem size shares one compiled optimistix step."""

    n_res: int
    p: int
    dtype: str

    def __call__(self, y, args):
        shapes = (jax.ShapeDtypeStruct((self.n_res,), self.dtype), jax.ShapeDtypeStruct((self.n_res, self.p), self.dtype))

        @jax.custom_jvp
        def residual(y):
            return jax.pure_callback(_active_host, shapes, y)[0]

        @residual.defjvp
        def _jvp(primals, tangents):
            r, J = jax.pure_callback(_active_host, shapes, primals[0])
            return r, J @ tangents[0]

        return residual(y), None


_SOLVER = optx.LevenbergMarquardt(rtol=1e-12, atol=1e-12)


_INITIAL_STATES: dict = {}


def _initial_state(fn, y):
    """optimistix's initial state at y; the first one of each problem size is kept and reused
    (with y put in), because its static part (a traced linear operator, compared by identity)
    would otherwise make `_step` compile again for every refinement."""
    f_struct = jax.ShapeDtypeStruct((fn.n_res,), fn.dtype)
    if fn not in _INITIAL_STATES:
        _INITIAL_STATES[fn] = _SOLVER.init(fn, y, None, {}, f_struct, None, frozenset())
    if not hasattr(_INITIAL_STATES[fn], "y_eval"):  # another optimistix's state: a fresh one (and a compile)
        return _SOLVER.init(fn, y, None, {}, f_struct, None, frozenset())
    return eqx.tree_at(lambda s: s.y_eval, _INITIAL_STATES[fn], y)


@eqx.filter_jit
def _step(fn, y, state):
    return _SOLVER.step(fn, y, None, {}, state, frozenset())


def levenberg_marquardt(problem, u, *, method="fd", max_trials=20, tol=1e-2, record=None, record_start=False) -> LMOutcome:
    """Refine u by optimistix's Levenberg-Marquardt; at most `max_trials` trial points.

    Stops, converged, where the loss is at rounding level (noise-free data at the truth:
    `ROUNDING` N eps^2), where an accepted step moves every parameter by less than `tol` of its
    standard error or lowers the loss by less than `tol`^2 residual variances (or 1e-14 of
    itself), where optimistix's own Cauchy test (rtol = atol = 1e-12) holds, or where the trust
    region has shrunk below `MIN_STEP_SIZE` (no step lowers the loss). `record("lm", it, loss, u)`
    is called after each accepted step (and `record("start", 0, loss, u)` first if `record_start`).
    Raises ValueError where the model fails at u itself.

    The first damping is `INITIAL_DAMPING` times diag(J^T J) (Marquardt's scaling, by a fixed
    change of variables y = u / scale); optimistix then adapts it by its trust-region ratio.
    """
    u = np.asarray(u, dtype=float)
    r, J, ok = problem.jacobian(u, method)
    if not (ok and np.all(np.isfinite(r)) and np.all(np.isfinite(J))):
        raise ValueError(f"the model fails at {problem.values(u)}: choose other --init values")
    # Marquardt's scaling, fixed at the start: y = u / scale gives J_y^T J_y the diagonal 1 / INITIAL_DAMPING,
    # so that optimistix's first damping (1) is INITIAL_DAMPING times diag(J^T J) in u
    col = np.sqrt(np.sum(J * J, axis=0))
    scale = 1.0 / (np.sqrt(INITIAL_DAMPING) * np.where(col > 0, col, 1.0))
    host = _HostResiduals(problem, method, scale, jnp.asarray(u).dtype)
    y = jnp.asarray(u / scale)
    host.seen[np.asarray(y, dtype=float).tobytes()] = (u, r, J, True)  # evaluated above: optimistix's first call reads it
    fn = _Residuals(problem.n_residuals, len(u), str(y.dtype))
    state = _initial_state(fn, y)
    _ACTIVE[0] = host
    try:
        return _iterate(host, fn, y, state, u, r, J, max_trials, tol, record, record_start)
    finally:
        _ACTIVE[0] = None


def _iterate(host, fn, y, state, u, r, J, max_trials, tol, record, record_start) -> LMOutcome:
    """The refinement's loop (see `levenberg_marquardt`)."""
    y, state, _ = _step(fn, y, state)  # takes the start (always accepted), proposes a step
    out = LMOutcome(u, r, J, float(r @ r), 0, 0, False, "iteration limit reached")
    n_res, p = len(r), len(u)
    if record is not None and record_start:
        record("start", 0, out.loss, u)
    eps = working_eps(host.dtype)  # the solves' precision: float32's rounding is 5e8 times float64's
    rounding_loss = ROUNDING * n_res * eps**2  # residuals are relative to the data's scale
    while True:
        if out.loss <= rounding_loss:
            out.converged, out.message = True, "converged (the model matches the data to rounding)"
            break
        if out.trials >= max_trials:
            break
        if float(state.search_state.step_size) < MIN_STEP_SIZE:
            out.converged, out.message = True, "converged (no step lowers the loss)"
            break
        y, state, _ = _step(fn, y, state)
        out.trials += 1
        if int(state.num_accepted_steps) - 1 == out.accepted:
            continue  # rejected: optimistix shrank the trust region
        u_new, r_new, J_new, _ = host.at(y)
        loss_new = float(r_new @ r_new)
        small = _negligible(u_new - out.u, out.J, out.loss, loss_new, n_res, p, tol, eps)
        out.u, out.r, out.J, out.loss, out.accepted = u_new, r_new, J_new, loss_new, out.accepted + 1
        if record is not None:
            record("lm", out.accepted, loss_new, u_new)
        if small and out.loss > rounding_loss:
            out.converged, out.message = True, "converged (Levenberg-Marquardt step below tolerance)"
            break
        if bool(state.terminate) and out.loss > rounding_loss:
            out.converged, out.message = True, "converged (optimistix's Cauchy test: step and residual change at rounding)"
            break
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
