"""The fit: Adam (optax, exact reverse-mode gradients) into the basin, optimistix's
Levenberg-Marquardt to finish (`lm.py`), the Gauss-Newton covariance at the optimum, and the
`FitResult` that records the path."""

from __future__ import annotations

import dataclasses
import math
import resource
import time
import warnings
from typing import Callable, Mapping, Sequence

import jax.numpy as jnp
import numpy as np

from ...files.io import json_safe
from .data import Condition, check_observables, add_noise, load_conditions
from .lm import levenberg_marquardt, linearise, linearise_counted
from .problem import FitProblem


class FitWarning(UserWarning):
    """A fit finished but something about it deserves a look (stability of the step, identifiability)."""


@dataclasses.dataclass
class FitResult:
    """Fitted values, Gauss-Newton uncertainties and correlations, and the path taken."""

    names: tuple
    labels: list
    values: dict
    uncertainties: dict
    correlation: np.ndarray
    covariance: np.ndarray
    initial: dict
    loss: float
    loss_history: list
    phase_history: list
    value_history: list
    adam_steps: int
    lm_steps: int
    n_gradient: int
    n_forward: int
    residual_variance: float
    n_residuals: int
    converged: bool
    message: str
    wall_time_s: float
    peak_rss_mb: float
    transforms: dict
    observables: tuple
    weights: dict
    conditions: list
    jacobian_condition: float
    lm_trials: int = 0
    n_jacobian: int = 0
    moved: bool = True
    model: list = dataclasses.field(default_factory=list, repr=False)
    model_initial: list = dataclasses.field(default_factory=list, repr=False)
    warnings: list = dataclasses.field(default_factory=list)
    loss_at_file_values: float = math.nan
    misfit: float = math.nan
    misfit_limit: float = math.nan
    undetermined: list = dataclasses.field(default_factory=list)
    precision: str = ""
    u: np.ndarray | None = dataclasses.field(default=None, repr=False)
    problem: object = dataclasses.field(default=None, repr=False)
    extra: dict = dataclasses.field(default_factory=dict)  # e.g. "spline": the learned law (apps.fit.spline.posterior)

    def to_dict(self) -> dict:
        """JSON-ready summary (no arrays of model fields), strict JSON by `jgran.files.io.json_safe`, the
        rule of every jgran file: a number not computed (an undetermined uncertainty, a correlation
        with it) is null, an infinite one "inf"."""
        return json_safe({
            "parameters": list(self.names),
            "labels": self.labels,
            "values": self.values,
            "uncertainties": self.uncertainties,
            "correlation": np.asarray(self.correlation).tolist(),
            "covariance": np.asarray(self.covariance).tolist(),
            "initial": self.initial,
            "loss": self.loss,
            "loss_history": self.loss_history,
            "phase_history": self.phase_history,
            "value_history": self.value_history,
            "iterations": {"adam": self.adam_steps, "levenberg_marquardt": self.lm_steps,
                           "levenberg_marquardt_trials": self.lm_trials},
            "evaluations": {"gradient": self.n_gradient, "forward": self.n_forward, "jacobian": self.n_jacobian},
            "moved_from_start": self.moved,
            "residual_variance": self.residual_variance,
            "n_residuals": self.n_residuals,
            "converged": self.converged,
            "message": self.message,
            "wall_time_s": self.wall_time_s,
            "peak_rss_mb": self.peak_rss_mb,
            "transforms": self.transforms,
            "observables": list(self.observables),
            "weights": self.weights,
            "conditions": self.conditions,
            "jacobian_condition_number": self.jacobian_condition,
            "warnings": self.warnings,
            "loss_at_file_values": self.loss_at_file_values,
            "misfit": self.misfit,
            "misfit_limit": self.misfit_limit,
            "undetermined": list(self.undetermined),
            "precision": self.precision,
            **{k: v for k, v in self.extra.items()},
        })


MISFIT_FLOOR = 1e-3
"""A converged fit explains the data: its RMS misfit, relative to the data's scale, is at most this
(run files are noise-free model output: the truth fits them to rounding), or 3 times the data's
relative noise where that is larger (`jgran fit --add-noise`)."""


def peak_rss_mb() -> float:
    """Peak resident memory of this process so far (MB; Linux reports kB)."""
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0


#: Adam steps of `fit(adam_steps=None)`'s fallback, where Levenberg-Marquardt alone stops short of the data.
DEFAULT_ADAM_STEPS = 100


def fit(
    data,
    params: Sequence[str],
    init: Mapping | None = None,
    *,
    observables: Sequence[str] = ("rho_mean",),
    weights: Mapping | None = None,
    per_condition: Sequence[str] = (),
    transforms: Mapping | None = None,
    scales: Mapping | None = None,
    adam_steps: int | None = None,
    learning_rate: float = 0.05,
    adam_patience: int = 5,
    adam_rtol: float = 1e-2,
    lm_steps: int = 20,
    lm_tol: float = 1e-2,
    jacobian: str = "forward",
    checkpoints: int | None = None,
    probe_periods: int | None = None,
    noise: float = 0.0,
    noise_seed: int = 0,
    data_noise: float | None = None,
    callback: Callable | None = None,
    law=None,
    smoothness="gcv",
) -> FitResult:
    """Fit Params leaves to observed runs through the full PDE solve.

    **Arguments:**

    - `data`: run files (paths) or `Condition`s, fitted together (batched per shared grid/config).
    - `params`: names of the fitted leaves (`fittable`), e.g. `("beta", "rho_c")`.
    - `init`: starting values, name -> number (default: the values stored in the first file).
    - `observables`: what the loss compares (`OBSERVABLES`); `weights`: observable -> w_k.
    - `per_condition`: names fitted with one value per condition.
    - `transforms`: name -> "log" | "identity" (default log for positive physical numbers).
    - `adam_steps`, `learning_rate` (in u, i.e. relative for log parameters), `adam_patience`,
      `adam_rtol`: Adam stops when the best loss has not fallen by `adam_rtol` (relative) in
      `adam_patience` steps. None (default): Levenberg-Marquardt from the start, and only where it stops
      short of the data (its misfit above the noise's limit, `MISFIT_FLOOR`) `DEFAULT_ADAM_STEPS` of Adam
      from the start, then LM again, keeping the better end; with a spline law's knots LM alone, as the
      recovery studies ran. A number: that many Adam steps first, then LM (the order of earlier versions).
    - `lm_steps`, `lm_tol`: Levenberg-Marquardt refinement (optimistix), at most `lm_steps` trial
      points; stops when the loss is at rounding level, or an accepted step moves every parameter
      by less than `lm_tol` of its standard error, or lowers the loss by less than `lm_tol`^2
      residual variances (both statistically negligible); see `jgran.apps.fit.lm`.
    - `jacobian`: the Jacobian at the accepted points (stopping tests, covariance, GCV): "forward"
      (exact, forward mode through the solve: p tangents in one compiled program), "reverse" (exact,
      one reverse pass per residual, N / p times dearer) or "fd" (central differences, a reference).
      optimistix's own steps always take the forward-mode Jacobian.
    - `checkpoints`: reverse-mode checkpoints (diffrax `RecursiveCheckpointAdjoint`; None:
      the default, about sqrt(2 n) for n steps; memory grows with it, see docs/fit.md).
    - `noise`, `noise_seed`: add Gaussian noise (relative to each observable's RMS) to the
      data, for synthetic tests.
    - `data_noise`: the data's relative noise level, if they carry noise of their own (default:
      `noise`). A fit counts as converged only where its RMS misfit (relative to the data's scale)
      is at most max(`MISFIT_FLOOR`, 3 `data_noise`): a step test alone also passes at a local
      minimum far from the data.
    - `callback(phase, iteration, loss, values)`: called after each iteration.
    - `law`: a V0 law that replaces the files' own (e.g. a `SplineLaw` to learn V0 itself; its
      numbers are the start values). `params` may then name `knots` for all its knot parameters.
    - `smoothness`: the prior of a fitted spline law (`jgran.apps.fit.spline`): "gcv" (its weight
      chosen by generalised cross-validation), a fixed weight, or None (no prior).

    **Returns:** a `FitResult`.
    """
    start = time.perf_counter()
    if isinstance(observables, str):
        observables = (observables,)
    check_observables(observables)
    conditions = _conditions(data, observables, probe_periods, checkpoints, noise, noise_seed)
    file_conditions = conditions  # with the files' own laws: for the loss at the files' values
    if law is not None:
        import equinox as eqx

        conditions = [dataclasses.replace(c, params=eqx.tree_at(lambda p: p.law, c.params, law)) for c in conditions]
    from .spline import expand_knot_names, spline_prior

    params = expand_knot_names(params, conditions[0].params.law)
    # adam_steps None: Levenberg-Marquardt first, and Adam (then LM again) only where LM alone stops short of the
    # data; a spline law's knots never fall back (their misfit is the spline's, which Adam does not lower)
    fallback = adam_steps is None and not any(n.startswith("knots.") for n in params)
    if adam_steps is None:
        adam_steps = 0
    problem = FitProblem(conditions, params, weights, per_condition, transforms, scales)
    prior = spline_prior(problem, smoothness)
    problem.set_prior(prior)
    start_values = _start_values(problem, init)
    for k, v in (("adam_steps", adam_steps), ("lm_steps", lm_steps)):
        if not isinstance(v, (int, np.integer)) or v < 0:
            raise ValueError(f"{k} = {v!r}: must be a non-negative integer")
    if not learning_rate > 0:
        raise ValueError(f"learning_rate = {learning_rate}: must be positive")
    for n, v in start_values.items():
        if not np.all(np.isfinite(np.asarray(v, dtype=float))):
            where = "given by --init" if n in dict(init or {}) else f"in {problem.conditions[0].name}"
            raise ValueError(f"{n} = {v} {where}: a fit cannot start from a value that is not finite (slip=inf is "
                             f"free-slip, where the loss no longer changes with the length); give a finite start, "
                             f"e.g. --init {n}=10")
    u = problem.to_u(start_values)
    warn = problem.stability_warnings(u)
    path = _Path(problem, callback)
    # the start's residuals, Jacobian and model, in the refinement's compiled step (the fit's one program of the solve)
    r0, J0, ok0, model_initial = linearise_counted(problem, u, jacobian)
    if prior is not None and prior.rule == "gcv":  # the first weight: GCV of the linearisation at the start
        from .spline import choose_lambda

        if not ok0:
            raise ValueError(f"the model fails at the initial values {problem.values(u)}: choose other --init values")
        prior.lam, _ = choose_lambda(prior, u, r0, J0, problem.n_data)
        prior.history.append({"lambda": prior.lam, "at": "start"})
        problem.set_prior(prior)  # the model's rows at the new weight
        r0[problem.n_data:], J0[problem.n_data:] = prior(u)  # the same, without another solve
    u0 = u
    u, n_adam = _adam(problem, u, path, adam_steps, learning_rate, adam_patience, adam_rtol)
    at_u0 = (r0, J0, model_initial) if np.array_equal(u, u0) else (None, None, None)
    lm = levenberg_marquardt(problem, u, method=jacobian, max_trials=lm_steps, tol=lm_tol, record=path.record,
                             record_start=not path.history, r=at_u0[0], J=at_u0[1], obs=at_u0[2])
    lm_accepted, lm_trials, lm_rounds, curve = lm.accepted, lm.trials, 1, None
    limit = max(MISFIT_FLOOR, 3.0 * float(noise if data_noise is None else data_noise))
    if fallback and not _misfit(problem, lm.r, conditions) <= limit:
        # LM alone stopped short of the data (a far start, a narrow valley): Adam from the start, then LM again,
        # and the better of the two ends
        u_adam, n_adam = _adam(problem, u0, path, DEFAULT_ADAM_STEPS, learning_rate, adam_patience, adam_rtol)
        lm2 = levenberg_marquardt(problem, u_adam, method=jacobian, max_trials=lm_steps, tol=lm_tol, record=path.record)
        lm_accepted, lm_trials, lm_rounds = lm_accepted + lm2.accepted, lm_trials + lm2.trials, lm_rounds + 1
        if lm2.loss <= lm.loss or not np.isfinite(lm.loss):
            lm = lm2
    if prior is not None and prior.rule == "gcv":
        from .spline import MAX_LAMBDA_ROUNDS, choose_lambda

        for _ in range(MAX_LAMBDA_ROUNDS):  # refit at the weight GCV chooses at the fitted point, until it settles
            lam, curve = choose_lambda(prior, lm.u, lm.r, lm.J, problem.n_data)
            prior.history.append({"lambda": lam, "at": "fit"})
            if abs(math.log10(lam / prior.lam)) <= 0.5:
                break
            prior.lam = lam
            problem.set_prior(prior)
            r1, J1 = lm.r.copy(), lm.J.copy()
            r1[problem.n_data:], J1[problem.n_data:] = prior(lm.u)
            lm = levenberg_marquardt(problem, lm.u, method=jacobian, max_trials=lm_steps, tol=lm_tol, record=path.record,
                                     r=r1, J=J1, obs=lm.obs)
            lm_accepted, lm_trials, lm_rounds = lm_accepted + lm.accepted, lm_trials + lm.trials, lm_rounds + 1
        else:
            warn.append(f"the GCV weight of the smoothness prior did not settle in {MAX_LAMBDA_ROUNDS} rounds "
                        f"(last {prior.lam:.3g}); the fit is at that weight")
        if curve is not None and curve["at_grid_edge"]:
            warn.append(f"GCV chose the smoothness weight at the edge of its grid ({curve['chosen']:.3g}): the data "
                        "ask for (almost) no smoothing there (noise-free data) or for a straight line")
    u = lm.u
    gn = _gauss_newton(problem, u, lm.r, lm.J, warn)
    if prior is not None:  # a knot whose drop is at its bound 0 (softplus saturated) is constrained, not undetermined
        at_bound = [lab for s, lab in enumerate(problem.labels)
                    if lab in gn["undetermined"] and lab.startswith("knots.") and prior.at_bound(u, s)]
        if at_bound:
            gn["undetermined"] = [lab for lab in gn["undetermined"] if lab not in at_bound]
            for lab in at_bound:
                gn["uncertainties"][lab] = 0.0
            warn[:] = [w for w in warn if not w.startswith("J^T J is near singular")]
            warn.append(f"{', '.join(at_bound)}: the drop of V0 there is at its bound 0 (the data ask for V0 to stay flat); "
                        "its knot value is fixed by its neighbours")
    file_loss = _loss_at_file_values(problem, file_conditions, law)
    warn.extend(problem.stability_warnings(u))
    misfit = _misfit(problem, lm.r, conditions)
    converged, message = lm.converged, lm.message
    moved = not np.array_equal(u, u0)
    if not moved and lm_trials > 0:  # a result that is its start is not a fit (issue 35 item 4)
        if not converged:
            message = (f"not moved: the result is the start (no step accepted in {lm_trials} Levenberg-Marquardt "
                       f"trials); {lm.message}")
        warn.append(f"the fit did not move from its start: the values printed are the start values, not fitted ones "
                    f"(no step of {lm_trials} lowered the loss); try more --lm-steps, Adam steps or another start")
    if gn["undetermined"]:
        converged = False
        message = (f"not converged: {', '.join(gn['undetermined'])} undetermined by these data (the loss does not change "
                   f"with it at the fitted values; {lm.message})")
        warn.append(f"{', '.join(gn['undetermined'])}: undetermined by these data (dr/du = 0): no uncertainty can be given")
    elif converged and not misfit <= limit:
        converged = False
        why = lm.message.removeprefix("converged (").removesuffix(")")
        message = (f"not converged: the fit stopped ({why}) where the model misses the data by {misfit:.3g} RMS of "
                   f"their scale, more than the {limit:.2g} their noise allows (a local minimum, or a model that cannot fit "
                   "these data): start elsewhere (--init)")
    for w in warn:
        warnings.warn(w, FitWarning, stacklevel=2)
    extra = {}
    if prior is not None:
        from .spline import posterior

        extra["spline"] = posterior(prior, u, lm.r, lm.J, problem.n_data)
        extra["spline"]["gcv_curve"] = curve
    return FitResult(
        names=problem.names, labels=problem.labels, values=problem.values(u), uncertainties=gn["uncertainties"],
        correlation=gn["correlation"], covariance=gn["covariance"], initial={k: start_values[k] for k in problem.names},
        loss=lm.loss, loss_history=path.history, phase_history=path.phases, value_history=path.values,
        adam_steps=n_adam, lm_steps=lm_accepted, lm_trials=lm_trials, n_gradient=problem.n_gradient,
        n_jacobian=problem.n_jacobian + lm_trials + lm_rounds, moved=moved,
        n_forward=problem.n_forward, residual_variance=gn["s2"], n_residuals=len(lm.r), converged=converged,
        message=message, wall_time_s=time.perf_counter() - start, peak_rss_mb=peak_rss_mb(),
        transforms=problem.transforms, observables=problem.observables, weights=problem.weights,
        conditions=[c.name for c in conditions], jacobian_condition=gn["condition"],
        model=_by_condition(problem, lm.obs), model_initial=_by_condition(problem, model_initial),
        warnings=warn, loss_at_file_values=file_loss, u=u, problem=problem, misfit=misfit, misfit_limit=limit,
        undetermined=gn["undetermined"], precision=str(jnp.zeros(()).dtype), extra=extra,
    )


def _misfit(problem, r, conditions) -> float:
    """RMS misfit of the residuals' data rows (without a prior's), relative to the data's scale."""
    weight = sum(problem.weights[k] for k in problem.observables) * len(conditions)  # the loss is a sum over both
    data_loss = float(r[:problem.n_data] @ r[:problem.n_data])
    return math.sqrt(data_loss / weight) if weight > 0 and math.isfinite(data_loss) else math.nan


def _loss_at_file_values(problem, file_conditions, law) -> float:
    """The loss of the files' own laws at the numbers stored in them (for synthetic data: the loss at
    the truth). Where `law` replaced the files' laws, that is the data's part of the loss (the
    smoothness prior has no meaning for another law), from one more solve of the files' models."""
    try:
        if law is None:  # in the refinement's compiled step, as every evaluation of this problem
            r, _, ok, _ = linearise(problem, problem.to_u(problem.initial_values()))
            problem.n_forward += 1  # its residuals alone are used
            return float(r @ r) if ok else math.inf
        own = FitProblem(file_conditions, ("gamma",), problem.weights, per_condition=("gamma",), scales=problem.scales)
        return own.loss(own.to_u(own.initial_values()))
    except ValueError:  # a stored value outside the transform's domain (e.g. smoothing = 0 under log)
        return math.nan


def _conditions(data, observables, probe_periods, checkpoints, noise, noise_seed) -> list[Condition]:
    """The fit's conditions: `Condition`s as given, run files loaded; checkpoints and noise applied."""
    conditions = []
    for d in ([data] if isinstance(data, (str, Condition)) or hasattr(data, "__fspath__") else data):
        if isinstance(d, Condition):
            conditions.append(d)
        else:
            conditions.extend(load_conditions([d], tuple(observables), probe_periods, checkpoints))
    if checkpoints is not None:
        conditions = [dataclasses.replace(c, config=dataclasses.replace(c.config, checkpoints=checkpoints)) for c in conditions]
    if noise:
        conditions = add_noise(conditions, noise, noise_seed)
    return conditions


def _start_values(problem, init) -> dict:
    values = problem.initial_values()
    for k, v in dict(init or {}).items():
        if k not in problem.names:
            raise ValueError(f"--init {k}: not a fitted parameter ({', '.join(problem.names)})")
        values[k] = v
    return values


class _Path:
    """The loss and values after each iteration (Adam steps, accepted LM steps), and the callback."""

    def __init__(self, problem, callback):
        self.problem, self.callback = problem, callback
        self.history, self.phases, self.values = [], [], []

    def record(self, phase, it, loss, u):
        self.history.append(float(loss))
        self.phases.append(phase)
        self.values.append(self.problem.values(u))
        if self.callback is not None:
            self.callback(phase, it, float(loss), self.problem.values(u))


def _adam(problem, u, path, steps, learning_rate, patience, rtol):
    """Adam from u, robust far from the optimum (one reverse pass per step): stops when the best loss
    has not fallen by `rtol` (relative) in `patience` steps; where a solve fails it goes back to the
    best point with half the learning rate. Returns (best u, steps taken)."""
    if steps == 0:  # (optax's import and state alone cost 40 ms and a few small compiles)
        return u, 0
    import optax

    opt = optax.inject_hyperparams(optax.adam)(learning_rate=learning_rate)
    state = opt.init(jnp.asarray(u))
    best_u, best_loss, best_at, n = u.copy(), math.inf, 0, 0
    lr = learning_rate
    for it in range(steps):
        loss, g, ok = problem.value_and_grad(u)
        n += 1
        if not ok:
            if not np.isfinite(best_loss):
                raise ValueError(f"the model fails at the initial values {problem.values(u)}: choose other --init values")
            lr *= 0.5
            u = best_u.copy()
            state = opt.init(jnp.asarray(u))
            state.hyperparams["learning_rate"] = jnp.asarray(lr)
            continue
        path.record("adam", it, loss, u)
        if loss < best_loss * (1 - rtol):
            best_at = it
        if loss < best_loss:
            best_u, best_loss = u.copy(), loss
        if it - best_at >= patience:
            break
        upd, state = opt.update(jnp.asarray(g), state, jnp.asarray(u))
        u = np.asarray(optax.apply_updates(jnp.asarray(u), upd))
    return (best_u if n else u), n


def _gauss_newton(problem, u, r, J, warn) -> dict:
    """Cov_u = s^2 (J^T J)^-1 with s^2 = r.r / (N - p), mapped to theta by D = dtheta/du; appends a
    warning to `warn` where J^T J is near singular."""
    n, p = len(r), len(u)
    s2 = float(r @ r) / max(n - p, 1)
    A = J.T @ J
    cond = float(np.linalg.cond(A)) if np.all(np.isfinite(A)) else math.inf
    if cond > 1e14:
        warn.append(f"J^T J is near singular (condition {cond:.2g}): some parameters are not determined by these data")
    D = problem.dtheta_du(u)
    col = np.sqrt(np.sum(J * J, axis=0)) if np.all(np.isfinite(J)) else np.full(p, np.nan)
    # a column of J that is zero to rounding: the residuals do not change with that parameter
    flat = ~(col > np.sqrt(np.finfo(float).eps) * max(float(np.nanmax(col, initial=0.0)), 1e-300)) | (col == 0)
    cov = s2 * np.linalg.pinv(A) * np.outer(D, D)
    sig = np.sqrt(np.clip(np.diag(cov), 0, None))
    sig = np.where(flat | ~np.isfinite(sig), np.nan, sig)
    with np.errstate(invalid="ignore", divide="ignore"):
        corr = cov / np.outer(sig, sig)
    undetermined = [lab for lab, f in zip(problem.labels, flat) if f]
    unc = {lab: (None if lab in undetermined else float(s)) for lab, s in zip(problem.labels, sig)}
    return {"s2": s2, "condition": cond, "covariance": cov, "correlation": corr, "uncertainties": unc,
            "undetermined": undetermined}


def _by_condition(problem, obs_groups):
    """Model observables per condition (in the order of `problem.conditions`)."""
    out = [None] * len(problem.conditions)
    for g, obs in zip(problem.groups, obs_groups):
        for b, ci in enumerate(g.members):
            out[ci] = {k: v[b] for k, v in obs.items()}
    return out
