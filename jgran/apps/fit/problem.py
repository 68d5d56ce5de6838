"""The problem of a fit: the weighted residuals of the conditions as one pure JAX function of the
unconstrained vector u (`FitProblem.model`), with its gradient (reverse mode) and Jacobian (forward
mode).

The conditions that share a grid and a solver configuration are one group, solved in one batched
call of `jgran.integrate.solve.solve_batch`. The compiled pieces are module-level functions of the
model, so that problems of one structure share the compile; which names are fitted is data (which
entry of u each leaf takes), so any choice of them with the same number p of entries shares it too.
"""

from __future__ import annotations

import dataclasses
import math
import time
from typing import Mapping

import diffrax
import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

from ...analysis.diagnostics import window_mean
from ...core.boundaries import centre_vx, centre_vz
from ...core.grid import Grid
from ...core.laws import with_optional_leaves
from ...core.params import NUMBERS, SLIP_LENGTHS, Params
from ...core.state import State
from ...integrate.solve import SolverConfig, choose_steps_per_period, solve_batch
from .data import rms, fittable

TOP_LEVEL = NUMBERS  # the model's own numbers (jgran.core.params); law leaves come from the law
POSITIVE = {"gamma", "omega", "tau", "mu", "te", "rho_c", "beta", "alpha", "smoothing", "g_over_gamma"}
TRANSFORMS = ("log", "identity")


# ----------------------------------------------------------------------------------------------
# Compiled pieces (module level, so that problems of one structure share the compile)
# ----------------------------------------------------------------------------------------------


@dataclasses.dataclass(frozen=True)
class _Spec:
    """Static description of the observables of a group."""

    observables: tuple
    n_probe: int


def _observe(sol, grid, spec: _Spec) -> dict:
    mean = window_mean(sol, 0, 1)
    out = {}
    for k in spec.observables:
        if k == "profile":
            out[k] = jnp.mean(mean.rho, axis=-2)
        elif k == "rho_mean":
            out[k] = mean.rho
        elif k == "flux":
            out[k] = jnp.stack([centre_vx(mean.jx, grid), centre_vz(mean.jz)], axis=1)  # as `jgran run` stores them
        else:
            out[k] = sol.probe[k[len("probe_"):]][:, -spec.n_probe:]
    return out


def _residuals(params_b, state0_b, grid, config, t0, spec, data, fac):
    """The weighted residuals of one group at `params_b` (one batched solve), its success and the
    model's observables."""
    sol = solve_batch(state0_b, params_b, grid, config, t0)
    obs = _observe(sol, grid, spec)
    parts = []
    for k in spec.observables:
        d = obs[k] - data[k]
        parts.append((d * fac[k].reshape((-1,) + (1,) * (d.ndim - 1))).reshape(-1))
    r = jnp.concatenate(parts)
    ok = jnp.all(sol.result == diffrax.RESULTS.successful) & jnp.all(jnp.isfinite(r))
    return r, (ok, obs)


def _place(params_b, theta, where, xp=jnp):
    """`params_b` with the fitted numbers put in: each floating leaf x becomes theta[idx] where `sel`,
    and stays x elsewhere (`where`: one (sel, idx) pair of x's shape per leaf, None for other leaves).
    Which names are fitted is data here, not structure: one compile serves any choice of them
    (with the same number p of entries of u). `xp=np`: the same on the host."""
    leaves, tree = jax.tree_util.tree_flatten(params_b)
    out = [x if w is None else xp.where(w[0], theta[w[1]], x) for x, w in zip(leaves, where)]
    return jax.tree_util.tree_unflatten(tree, out)


class _Model(eqx.Module):
    """The residuals of a fit as one pure JAX function of u (`__call__`): the transforms
    theta = exp(u) (log) or u (identity), the per-file slots, one batched solve per group, and the
    smoothness prior's rows; a failed solve gives infinite residuals. Autodiff does the chain rule:
    `jax.jacfwd` of it is the exact Jacobian (p tangents, diffrax `ForwardMode`), `jax.grad` of r.r
    the gradient (reverse mode, `RecursiveCheckpointAdjoint`)."""

    log: jax.Array  # (p,) bool: which entries of u are log-transformed
    groups: tuple  # per group: (params_b, where, state0_b, grid, config, t0, spec, data, fac)
    prior: object  # None, or (q_fixed, sel, idx, D, sqrt_lam, rho_knots) of the spline's smoothness prior

    def theta(self, u):
        return jnp.where(self.log, jnp.exp(u), u)

    def __call__(self, u):
        theta = self.theta(u)
        rs, ok, obs = [], jnp.array(True), []
        for params_b, where, state0_b, grid, config, t0, spec, data, fac in self.groups:
            r, (ok_g, o) = _residuals(_place(params_b, theta, where), state0_b, grid, config, t0, spec, data, fac)
            rs.append(r)
            ok = ok & ok_g
            obs.append(o)
        if self.prior is not None:
            rs.append(prior_rows(u, *self.prior))
        r = jnp.concatenate(rs)
        ok = ok & jnp.all(jnp.isfinite(r))
        return jnp.where(ok, r, jnp.inf), (ok, obs)


def prior_rows(u, q_fixed, sel, idx, D, sqrt_lam, rho_knots):
    """sqrt(lambda) h^2 D2 v(u): the smoothness prior's rows (see `jgran.apps.fit.spline`), in JAX."""
    from ...core.laws import SplineLaw

    q = jnp.where(sel, u[idx], q_fixed)
    v = SplineLaw(rho_knots, tuple(q[i] for i in range(len(rho_knots)))).values
    return sqrt_lam * (D @ v)


@eqx.filter_jit
def evaluate(model, u):
    """`model(u)` as one jitted call: its trace is kept, so that the programs built on it (the
    forward-mode Jacobian, optimistix's linearisation, vmaps) transform that one trace of the solve
    instead of tracing diffrax again."""
    return model(u)


@eqx.filter_jit
def _forward(model, u):
    r, (ok, obs) = evaluate(model, u)
    return r, ok, obs


@eqx.filter_jit
def _value_and_grad(model, u):
    """r.r and its gradient in u, one reverse pass (the model's configs use the checkpointed adjoint)."""

    def loss(u):
        r, (ok, _) = evaluate(model, u)
        return r @ r, ok

    (val, ok), g = jax.value_and_grad(loss, has_aux=True)(u)
    return val, g, ok


EPS64 = float(np.finfo(np.float64).eps)  # the reference the tolerances are scaled from (working_eps / EPS64)


def working_eps(dtype=None) -> float:
    """Machine epsilon of the precision the solves run in (`jnp.zeros(()).dtype` by default)."""
    return float(jnp.finfo(jnp.zeros(()).dtype if dtype is None else dtype).eps)


@eqx.filter_jit
def jacobian_forward(model, u):
    """(r, J = dr/du, ok, model observables) by forward mode: p tangents in one program (the model's
    configs use diffrax's `ForwardMode`)."""
    J, (r, (ok, obs)) = jax.jacfwd(lambda v: (lambda r, aux: (r, (r, aux)))(*evaluate(model, v)), has_aux=True)(u)
    return r, jnp.where(ok, J, 0.0), ok, obs


@eqx.filter_jit
def _jacobian_rev(model, u):
    """(r, J, ok) by reverse mode: one pass per residual (a test reference; N / p times dearer)."""
    J, (r, ok) = jax.jacrev(lambda v: (lambda r, aux: (r, (r, aux[0])))(*evaluate(model, v)), has_aux=True)(u)
    return r, jnp.where(ok, J, 0.0), ok


# ----------------------------------------------------------------------------------------------
# The problem: conditions, fitted names, transforms, weights
# ----------------------------------------------------------------------------------------------


@dataclasses.dataclass
class _Group:
    members: list
    grid: Grid
    config: SolverConfig
    t0: float
    spec: _Spec
    params_b: Params
    state0_b: State
    data: dict
    fac: dict
    n_res: int


def _stack(trees, keep=()):
    """Stack scalar leaves along a new batch axis; a leaf equal in every tree stays a shared scalar
    unless its getter is in `keep` (`solve_batch` then broadcasts it, and can carry the batch as
    the innermost array axis when omega is shared). On the host (numpy), then moved to the device
    once: eager JAX would compile a small program per shape."""
    stacked = jax.tree_util.tree_map(lambda *xs: np.stack([np.asarray(x) for x in xs]), *trees)
    forced = {id(x) for x in (get(stacked) for get in keep)}

    def shrink(x):
        if id(x) not in forced and x.ndim == 1 and bool(np.all(x == x[0])):
            return jax.device_put(x[0])
        return jax.device_put(x)

    return jax.tree_util.tree_map(shrink, stacked)


_WALL_WORDS = {"x_boundary": ("side walls", "--x-boundary"), "z_boundary": ("plate", "--z-boundary"),
               "lid_boundary": ("lid", "--lid-boundary")}


def check_determinable(conditions, names) -> None:
    """Refuse, before any solve, a fitted slip length whose wall is not a slip wall in some run: the
    model does not depend on it there, so no data can determine it (the fit would report ± 0)."""
    for n in names:
        attr = SLIP_LENGTHS.get(n)
        if attr is None:
            continue
        for c in conditions:
            kind = getattr(c.grid, attr)
            if kind != "slip":
                where, flag = _WALL_WORDS[attr]
                raise ValueError(f"{c.name}: {n}: the {where} of this run are {kind}, so the model does not depend on a "
                                 f"slip length there and these data cannot determine it; fit {n} to runs written with "
                                 f"{flag} slip=B (B finite)")


class FitProblem:
    """The loss of a fit as a function of the unconstrained vector u, and its derivatives.

    **Arguments:**

    - `conditions`: the observed runs (`load_conditions`).
    - `names`: fitted leaves (see `fittable`), e.g. `("beta", "rho_c")`.
    - `weights`: observable -> w_k (default 1 for each observable the conditions carry).
    - `per_condition`: names that get one value per condition instead of one shared value.
    - `transforms`: name -> `"log"` (theta = exp u; default for positive physical numbers)
      or `"identity"` (default for FunctionLaw leaves).
    - `scales`: observable -> s_k, overriding the RMS of each condition's data.
    - `prior`: extra residual rows that do not need a solve, e.g. the smoothness prior of a spline
      law (`jgran.apps.fit.spline.SmoothnessPrior`): a callable u -> (r_p, dr_p/du), appended after
      the data's residuals (`n_data` of them) in `residuals`, the gradient, `vjp` and `jacobian`.
    """

    def __init__(self, conditions, names, weights=None, per_condition=(), transforms=None, scales=None, prior=None):
        conditions = list(conditions)
        if not conditions:
            raise ValueError("no conditions to fit")
        self.names = tuple(names)
        if not self.names:
            raise ValueError("no parameters to fit: name at least one (e.g. beta,rho_c)")
        # an optional law number that is off (None, e.g. smoothing) becomes a 0.0 leaf to fit
        bases = [n.removeprefix("law.") for n in self.names]
        conditions = [dataclasses.replace(c, params=eqx.tree_at(lambda p: p.law, c.params, with_optional_leaves(c.params.law, bases)))
                      for c in conditions]
        self.conditions = conditions
        if len(set(self.names)) != len(self.names):
            raise ValueError(f"parameters {self.names}: a name is repeated")
        check_determinable(conditions, self.names)
        self.per_condition = tuple(per_condition)
        for n in self.per_condition:
            if n not in self.names:
                raise ValueError(f"per-condition parameter {n!r} is not among the fitted names {self.names}")
        obs = tuple(conditions[0].data)
        for c in conditions:
            if tuple(c.data) != obs:
                raise ValueError(f"{c.name}: observables {tuple(c.data)} differ from {conditions[0].name}'s {obs}")
        self.observables = obs
        weights = {k: 1.0 for k in obs} if weights is None else dict(weights)
        for k, w in weights.items():
            if k not in obs:
                raise ValueError(f"weight for {k!r}, which is not observed (observed: {', '.join(obs)})")
            if not (np.isfinite(w) and w >= 0):
                raise ValueError(f"weight {k} = {w}: must be a non-negative number")
        self.weights = {k: float(weights.get(k, 0.0)) for k in obs}
        if not any(self.weights.values()):
            raise ValueError("all weights are zero")
        self.getters = []
        for n in self.names:
            for c in conditions:
                table = fittable(c.params)
                if n not in table:
                    known = ", ".join(k for k in table if not k.startswith("law."))
                    raise ValueError(f"{c.name}: {n!r} is not a leaf of these parameters ({type(c.params.law).__name__}); choose from {known}")
            self.getters.append(fittable(conditions[0].params)[n])
        transforms = dict(transforms or {})
        self.transforms = {}
        for n in self.names:
            base = n.split(".", 1)[1] if n.startswith("law.") else n
            t = transforms.pop(n, "log" if base in POSITIVE else "identity")
            if t not in TRANSFORMS:
                raise ValueError(f"transform {n}={t!r}: choose one of {', '.join(TRANSFORMS)}")
            self.transforms[n] = t
        if transforms:
            raise ValueError(f"transforms given for parameters not fitted: {', '.join(transforms)}")
        # u layout: one entry per shared name, one per condition for per-condition names
        self.labels, self._slots = [], []
        for j, n in enumerate(self.names):
            if n in self.per_condition:
                for ci, c in enumerate(conditions):
                    self._slots.append((j, ci))
                    self.labels.append(f"{n}[{c.name}]")
            else:
                self._slots.append((j, None))
                self.labels.append(n)
        self.scales = dict(scales or {})
        self.groups = self._make_groups()
        self.n_data = sum(g.n_res for g in self.groups)
        self._wheres = [self._where(g) for g in self.groups]
        self._models = {}
        self.set_prior(prior)
        self.n_forward = 0
        self.n_gradient = 0
        self.n_jacobian = 0

    def set_prior(self, prior) -> None:
        """Attach (or, with None, drop) the extra residual rows `prior` (see the class)."""
        self.prior = prior
        self.n_residuals = self.n_data + (0 if prior is None else prior.n_rows)
        self._models = {}

    # --- layout -------------------------------------------------------------------------------

    def _make_groups(self):
        keyed = {}
        for ci, c in enumerate(self.conditions):
            g = c.grid
            key = (
                g.nx, g.nz, float(g.dx), float(g.dz), g.x_boundary, g.z_boundary, c.config, float(c.t0),
                jax.tree_util.tree_structure(c.params), tuple(np.shape(v) for v in c.data.values()),
            )
            keyed.setdefault(key, []).append(ci)
        groups = []
        per_getters = [get for n, get in zip(self.names, self.getters) if n in self.per_condition]
        for members in keyed.values():
            cs = [self.conditions[i] for i in members]
            c0 = cs[0]
            fac, data, n_res = {}, {}, 0
            for k in self.observables:
                data[k] = jax.device_put(np.stack([c.data[k] for c in cs]))
                n_k = int(np.prod(c0.data[k].shape))
                s = [float(self.scales[k]) if k in self.scales else rms(c.data[k]) for c in cs]
                fac[k] = jax.device_put(np.array([math.sqrt(self.weights[k] / n_k) / si for si in s]))
                n_res += n_k * len(cs)
            groups.append(
                _Group(
                    members=members,
                    grid=c0.grid,
                    config=c0.config,
                    t0=c0.t0,
                    spec=_Spec(self.observables, c0.probe_periods),
                    params_b=_stack([c.params for c in cs], keep=per_getters),
                    state0_b=_stack([c.state0 for c in cs]),
                    data=data,
                    fac=fac,
                    n_res=n_res,
                )
            )
        return groups

    def to_u(self, values: Mapping) -> np.ndarray:
        """Unconstrained vector from physical values (name -> number, or name -> list for per-condition names)."""
        u = []
        for j, ci in self._slots:
            n = self.names[j]
            v = values[n]
            v = float(v[ci]) if ci is not None and np.ndim(v) else float(v)
            if self.transforms[n] == "log":
                if not v > 0:
                    raise ValueError(f"{n} = {v}: a log-transformed parameter needs a positive value")
                v = math.log(v)
            u.append(v)
        return np.asarray(u, dtype=float)

    def physical(self, u) -> np.ndarray:
        """theta(u), entry by entry (same layout as u)."""
        u = np.asarray(u, dtype=float)
        return np.array([math.exp(x) if self.transforms[self.names[j]] == "log" else x for x, (j, _) in zip(u, self._slots)])

    def dtheta_du(self, u) -> np.ndarray:
        u = np.asarray(u, dtype=float)
        return np.array([math.exp(x) if self.transforms[self.names[j]] == "log" else 1.0 for x, (j, _) in zip(u, self._slots)])

    def values(self, u) -> dict:
        """name -> value (a list for per-condition names)."""
        theta = self.physical(u)
        out = {}
        for x, (j, ci) in zip(theta, self._slots):
            n = self.names[j]
            if ci is None:
                out[n] = float(x)
            else:
                out.setdefault(n, []).append(float(x))
        return out

    def initial_values(self) -> dict:
        """The values stored in the files (the first file for shared names)."""
        out = {}
        for n, get in zip(self.names, self.getters):
            vals = [float(np.asarray(get(c.params))) for c in self.conditions]
            out[n] = vals if n in self.per_condition else vals[0]
        return out

    def _where(self, group):
        """Per leaf of the group's params_b: (sel, idx) of its shape (which entries of u it takes), or
        None for a leaf that is not a floating array (see `_place`)."""
        leaves = jax.tree_util.tree_leaves(group.params_b)
        where = [None if not jnp.issubdtype(jnp.asarray(x).dtype, jnp.floating) else
                 (np.zeros(np.shape(x), bool), np.zeros(np.shape(x), np.int32)) for x in leaves]
        for s, (j, ci) in enumerate(self._slots):
            leaf = self.getters[j](group.params_b)
            i = next(k for k, x in enumerate(leaves) if x is leaf)
            sel, idx = where[i]
            if ci is None:
                sel[...], idx[...] = True, s
            elif ci in group.members:
                b = group.members.index(ci)
                sel[b], idx[b] = True, s
        return tuple(w if w is None else (jax.device_put(w[0]), jax.device_put(w[1])) for w in where)

    def model(self, adjoint: str = "checkpoint") -> _Model:
        """The residuals as a pure JAX function of u (`_Model`); `adjoint`: the solves' diffrax
        adjoint ("checkpoint" for reverse mode, "forward" for jvp / jacfwd)."""
        key = (adjoint, None if self.prior is None else self.prior.lam)
        if self._models.get(adjoint, (None, None))[0] != key:
            groups = tuple((g.params_b, self._wheres[gi], g.state0_b, g.grid, dataclasses.replace(g.config, adjoint=adjoint),
                            g.t0, g.spec, g.data, g.fac) for gi, g in enumerate(self.groups))
            log = jax.device_put(np.array([self.transforms[self.names[j]] == "log" for j, _ in self._slots]))
            prior = None if self.prior is None else self.prior.jax_args()
            self._models[adjoint] = (key, _Model(log, groups, prior))
        return self._models[adjoint][1]

    def _params_b(self, group, theta):
        """The group's batched Params with the fitted values `theta` put in: `_place` on the host (numpy:
        eager JAX would compile a small program per operation)."""
        where = [w if w is None else (np.asarray(w[0]), np.asarray(w[1])) for w in self._wheres[self.groups.index(group)]]
        return jax.tree_util.tree_map(jax.device_put, _place(group.params_b, np.asarray(theta), where, xp=np))

    # --- evaluations --------------------------------------------------------------------------

    def residuals(self, u):
        """(r, ok, model observables per group): one batched forward solve per group."""
        r, ok, obs = _forward(self.model("forward"), jnp.asarray(u, dtype=float))  # the trace the Jacobian shares
        self.n_forward += 1
        obs = [{k: np.asarray(v) for k, v in o.items()} for o in obs]
        return np.asarray(r), bool(ok), obs

    def loss(self, u) -> float:
        """r . r (inf where a solve failed)."""
        r, ok, _ = self.residuals(u)
        return float(r @ r) if ok else math.inf

    def value_and_grad(self, u):
        """(loss, dloss/du, ok): one reverse pass (all groups, the prior included)."""
        val, g, ok = _value_and_grad(self.model(), jnp.asarray(u, dtype=float))
        self.n_gradient += 1
        val, g = float(val), np.asarray(g)
        if not (bool(ok) and np.isfinite(val) and np.all(np.isfinite(g))):
            return math.inf, g, False
        return val, g, True

    def jacobian(self, u, method: str = "forward"):
        """(r, J = dr/du, ok). `forward` (default): exact, by forward mode through the solve (p tangents
        in one compiled program); `reverse`: exact, one reverse pass per residual (N of them, a
        reference); `fd`: central differences along each of the p directions (2 p forward solves, a
        test reference)."""
        u = jnp.asarray(u, dtype=float)
        if method == "fd":
            return self._jacobian_fd(np.asarray(u))
        if method == "forward":
            r, J, ok, _ = jacobian_forward(self.model("forward"), u)
            self.n_jacobian += 1
        elif method == "reverse":
            r, J, ok = _jacobian_rev(self.model(), u)
            self.n_gradient += self.n_residuals
        else:
            raise ValueError(f"jacobian method {method!r}: choose forward, reverse or fd")
        return np.array(r), np.array(J), bool(ok)

    def _jacobian_fd(self, u, h=None):
        """Central differences with the step h = 1e-5 in float64, scaled as eps^(1/3) (the balance of
        truncation and rounding) in float32: 8e-3 there, where 1e-5 would leave 1% rounding error."""
        if h is None:

            h = 1e-5 * (working_eps() / EPS64) ** (1.0 / 3.0)
        u = np.asarray(u, dtype=float)
        r0, ok, _ = self.residuals(u)
        cols = []
        for s in range(len(u)):
            e = np.zeros(len(u))
            e[s] = h * max(1.0, abs(u[s]))
            rp, okp, _ = self.residuals(u + e)
            rm, okm, _ = self.residuals(u - e)
            ok = ok and okp and okm
            cols.append((rp - rm) / (2 * e[s]))
        return r0, np.stack(cols, axis=1), ok

    def cost(self, u, repeats: int = 3) -> dict:
        """Wall and CPU seconds of one forward loss, one gradient and one forward-mode Jacobian
        (compiled), their ratios, and the compiled temporary memory of each (XLA's memory analysis)."""
        u = jnp.asarray(u, dtype=float)
        out = {}
        for key, fn, model in (("forward", _forward, self.model()), ("gradient", _value_and_grad, self.model()),
                               ("jacobian", jacobian_forward, self.model("forward"))):
            jax.block_until_ready(fn(model, u))  # compile
            walls, cpus = [], []
            for _ in range(repeats):
                w0, c0 = time.perf_counter(), time.process_time()
                jax.block_until_ready(fn(model, u))
                walls.append(time.perf_counter() - w0)
                cpus.append(time.process_time() - c0)
            out[f"{key}_s"], out[f"{key}_cpu_s"] = min(walls), min(cpus)
            try:
                out[f"{key}_temp_bytes"] = int(fn.lower(model, u).compile().compiled.memory_analysis().temp_size_in_bytes)
            except Exception:  # memory analysis is backend dependent
                out[f"{key}_temp_bytes"] = None
        out["gradient_over_forward"] = out["gradient_s"] / out["forward_s"]
        out["gradient_over_forward_cpu"] = out["gradient_cpu_s"] / max(out["forward_cpu_s"], 1e-12)
        out["jacobian_over_forward"] = out["jacobian_s"] / out["forward_s"]
        return out

    def stability_warnings(self, u) -> list[str]:
        """Conditions whose fixed step is unstable (by `jgran.integrate.timestep`'s estimate) at these values."""
        theta = self.physical(u)
        msgs = []
        for g in self.groups:
            if g.config.steps_per_period == 0:
                continue
            p = self._params_b(g, theta)
            for b, ci in enumerate(g.members):
                pb = jax.tree_util.tree_map(lambda x: x[b] if jnp.ndim(x) else x, p)
                c = self.conditions[ci]
                try:
                    need, _ = choose_steps_per_period(g.config.method, pb, g.grid, c.state0)
                except ValueError as e:
                    msgs.append(f"{c.name}: {e}")
                    continue
                if need > g.config.steps_per_period:
                    msgs.append(
                        f"{c.name}: the file's {g.config.steps_per_period} steps per period may be unstable at these "
                        f"values (the estimate asks for {need}); rerun the data with a smaller --dt"
                    )
        return msgs


