"""Gradient fits of model-B parameters (the V0 law's beta, rho_c, alpha, ... or any `Params` leaf)
through the full PDE solve.

Each observed run (a *condition*: one file written by `jgran run`) is rebuilt
from its attributes: grid, parameters, initial state, method, step and
periods, so that the model is integrated exactly as the data were. The
conditions that share a grid and a solver configuration are solved together
in one batched call of `jgran.solve.solve_batch` (the batched solve that the
sweep uses). Leaves that differ between the files, or are fitted one per
file, carry the batch axis; the others stay shared scalars. The fitted names
only decide where the host puts the values, so one compiled function serves
any choice of them.

The loss is a weighted sum of squares,

    L(theta) = sum_c sum_k  w_k / (N_ck s_ck^2)  sum_i (m_cki(theta) - d_cki)^2  =  r . r,

over conditions c and observables k (`OBSERVABLES`) with N_ck values, user
weights w_k and scales s_ck (the RMS of the data, so that w_k is
dimensionless). The fitted numbers are moved to an unconstrained vector u by
a transform per parameter (`log` for the positive physical numbers: theta =
exp(u)); Adam (optax, exact reverse-mode gradients) brings u into the basin,
and a Levenberg-Marquardt refinement finishes (quadratic convergence where
Adam would oscillate in the narrow beta-rho_c valley) and gives the
Gauss-Newton covariance

    Cov_u = s^2 (J^T J)^-1,   s^2 = r.r / (N - p),   Cov_theta = D Cov_u D,  D = d theta / d u.

Gradients are reverse mode through diffrax's `RecursiveCheckpointAdjoint`
(`SolverConfig.checkpoints`). The Jacobian J = dr/du of the refinement is by
default central differences along the p directions of u (2 p forward solves);
the exact one costs a reverse pass per residual (N of them), because forward
mode cannot pass the adjoint's custom_vjp. See docs/fit.md.
"""

from __future__ import annotations

import dataclasses
import math
import resource
import time
import warnings
from typing import Callable, Mapping, Sequence

import diffrax
import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import optax

from ..core.boundaries import centre_vx, centre_vz
from ..analysis.diagnostics import window_mean
from ..core.grid import Grid, scheme_name
from ..core.laws import with_optional_leaves
from ..files.io import grid_from_attrs, law_from_attrs  # noqa: F401  (law_from_attrs: also jgran.fit's, as before)
from ..core.params import NUMBERS, SLIP_LENGTHS, Params, numbers
from ..integrate.solve import SolverConfig, choose_steps_per_period, solve_batch
from ..core.state import State, initial_state

OBSERVABLES = ("profile", "rho_mean", "flux", "probe_rho", "probe_vx", "probe_vz")
"""What a loss can compare:

- `profile`: the period-averaged density profile rho_bar(z), the x-mean of `rho_mean` (nz values);
- `rho_mean`: the whole period-averaged density field (nx * nz values);
- `flux`: the period-averaged mass flux (jx_mean, jz_mean) at cell centres (2 nx nz values);
- `probe_rho`, `probe_vx`, `probe_vz`: the time series at the probe cell over the last
  `probe_periods` periods (default: the averaging window).
"""

TOP_LEVEL = NUMBERS  # the model's own numbers (jgran.params); law leaves come from the law
POSITIVE = {"gamma", "omega", "tau", "mu", "te", "rho_c", "beta", "alpha", "smoothing", "g_over_gamma"}
TRANSFORMS = ("log", "identity")


class FitWarning(UserWarning):
    """A fit finished but something about it deserves a look (stability of the step, identifiability)."""


# ----------------------------------------------------------------------------------------------
# Conditions: one observed run each, rebuilt from its file
# ----------------------------------------------------------------------------------------------


@dataclasses.dataclass
class Condition:
    """One observed run and everything needed to integrate the model exactly as it was.

    `params` has scalar leaves; `data` maps observable names to numpy arrays;
    `config` saves only the averaging window (and the probe, if observed).
    """

    name: str
    grid: Grid
    params: Params
    state0: State
    config: SolverConfig
    data: dict
    t0: float = 0.0
    probe_periods: int = 0
    file_values: dict = dataclasses.field(default_factory=dict)


def _attr(attrs, key, name, cast=float):
    if key not in attrs:
        raise ValueError(f"{name}: attribute {key!r} missing: not a file written by `jgran run` (rebuild the Condition in Python)")
    return cast(attrs[key])


def condition_from_dataset(
    ds,
    name: str = "file",
    observables: Sequence[str] = ("rho_mean",),
    probe_periods: int | None = None,
    checkpoints: int | None = None,
    law=None,
    steps_per_period: int | None = None,
    scheme: str | None = None,
) -> Condition:
    """Rebuild the model of one run file (an xarray Dataset from `jgran.io.open_run`).

    Grid, Params (`law` overrides the stored one), method, step (`dt` gives the
    steps per period), periods and averaging window come from the attributes.
    The initial state is the stored snapshot at period 0 (the exact state the
    run started from); without one it is rebuilt from `mean_density`, `noise`
    and `seed`. `steps_per_period` overrides the file's step (the model then no
    longer integrates exactly as the data were). The scheme (and flux limit) is the
    file's; a `scheme` that differs from it is refused.
    """
    a = ds.attrs
    _check_observables(observables)
    file_scheme = scheme_name(str(a.get("scheme", "centred")))  # files from before the upwind scheme: centred
    if scheme is not None and scheme_name(scheme) != file_scheme:
        raise ValueError(f"{name}: written with the {file_scheme} scheme; fitting it with the {scheme_name(scheme)} scheme "
                         "would fit a different model to its data: drop --scheme or use a file written with that scheme")
    grid = grid_from_attrs(a, name, scheme=file_scheme)
    params = Params(
        gamma=_attr(a, "gamma", name),
        omega=_attr(a, "omega", name),
        tau=_attr(a, "tau", name),
        mu=_attr(a, "mu", name),
        te=_attr(a, "te", name),
        **{k: float(a.get(k, 0.0)) for k in SLIP_LENGTHS},  # files from before slip walls: 0
        law=law_from_attrs(a, name) if law is None else law,
    )
    periods = _attr(a, "periods", name, int)
    average = _attr(a, "average_periods", name, int)
    method = str(a.get("method", "rk3"))
    period = 2 * math.pi / float(params.omega)
    if steps_per_period is not None:
        spp = int(steps_per_period)
    elif method == "tsit5" or str(a.get("dt")) == "adaptive":
        spp = 0
    else:
        spp = int(round(period / _attr(a, "dt", name)))

    state0, t0 = _initial_state_of(ds, grid, name)

    probe, ppp, n_probe = None, 32, 0
    if any(k.startswith("probe_") for k in observables):
        cell = str(a.get("probe_cell", "none"))
        if cell == "none" or "probe_t" not in ds:
            raise ValueError(f"{name}: a probe observable was asked for but the run saved no probe (run with --probe i,j)")
        probe = tuple(int(v) for v in cell.split(","))
        n_t = ds.sizes["probe_t"]
        if n_t % periods:
            raise ValueError(f"{name}: {n_t} probe samples is not a whole number per period over {periods} periods")
        ppp = n_t // periods
        probe_periods = average if probe_periods is None else int(probe_periods)
        if not 1 <= probe_periods <= periods:
            raise ValueError(f"probe_periods = {probe_periods}: must be between 1 and the run's {periods} periods")
        n_probe = probe_periods * ppp
    config = SolverConfig(
        method=method,
        periods=periods,
        steps_per_period=spp,
        save_periods=(periods - average, periods),
        probe=probe,
        probe_per_period=ppp,
        checkpoints=checkpoints,
    )

    data = {}
    for k in observables:
        if k == "profile":
            data[k] = np.asarray(ds["rho_mean"].values).mean(axis=0)
        elif k == "rho_mean":
            data[k] = np.asarray(ds["rho_mean"].values)
        elif k == "flux":
            data[k] = np.stack([np.asarray(ds["jx_mean"].values), np.asarray(ds["jz_mean"].values)])
        else:
            data[k] = np.asarray(ds[k].values)[-n_probe:]
        bad = np.count_nonzero(~np.isfinite(data[k]))
        if bad:
            raise ValueError(f"{name}: the observable {k} holds {bad} non-finite values (NaN or inf): a run that went bad "
                             "cannot be fitted; rerun it (or fit other observables)")
    values = {n: float(v) for n, v in zip(*_leaf_table(params))}
    return Condition(name, grid, params, state0, config, data, t0=t0, probe_periods=n_probe, file_values=values)


def _initial_state_of(ds, grid, name):
    if "period" in ds.coords and 0 in np.asarray(ds["period"].values) and "vx_face" in ds and "vz_face" in ds:
        k = int(np.flatnonzero(np.asarray(ds["period"].values) == 0)[0])
        state0 = State(
            rho=jnp.asarray(ds["rho"].values[k]),
            vx=jnp.asarray(ds["vx_face"].values[k]),
            vz=jnp.asarray(ds["vz_face"].values[k]),
        )
        return state0, float(ds["t"].values[k])
    a = ds.attrs
    return initial_state(grid, _attr(a, "mean_density", name), _attr(a, "noise", name), _attr(a, "seed", name, int)), 0.0


def load_conditions(paths: Sequence, observables=("rho_mean",), probe_periods=None, checkpoints=None, law=None,
                    scheme=None) -> list[Condition]:
    """One `Condition` per run file (see `condition_from_dataset`; `scheme`, if given, must be every file's)."""
    from ..files.io import open_run

    out = []
    for p in paths:
        ds = open_run(p)
        try:
            out.append(condition_from_dataset(ds, str(p), observables, probe_periods, checkpoints, law, scheme=scheme))
        finally:
            ds.close()
    return out


def add_noise(conditions: Sequence[Condition], rel: float, seed: int = 0) -> list[Condition]:
    """Copies of `conditions` whose data carry Gaussian noise of standard deviation `rel` times
    each observable's RMS (homoscedastic, as the Gauss-Newton uncertainty assumes)."""
    rng = np.random.default_rng(seed)
    out = []
    for c in conditions:
        data = {k: v + rel * _rms(v) * rng.standard_normal(v.shape) for k, v in c.data.items()}
        out.append(dataclasses.replace(c, data=data))
    return out


def _rms(v):
    return float(np.sqrt(np.mean(np.square(v)))) or 1.0


def _check_observables(observables):
    if not observables:
        raise ValueError("no observables: choose from " + ", ".join(OBSERVABLES))
    for k in observables:
        if k not in OBSERVABLES:
            raise ValueError(f"observable {k!r}: choose from {', '.join(OBSERVABLES)}")


# ----------------------------------------------------------------------------------------------
# Names of fittable leaves
# ----------------------------------------------------------------------------------------------


def fittable(params: Params) -> dict[str, Callable]:
    """Names a fit may choose for these Params, each with its getter (`p -> leaf`): the names
    of `jgran.params.numbers` (the model's numbers, the law's leaves, also as `law.<name>`)."""
    return numbers(params)


def _leaf_table(params):
    table = fittable(params)
    names = [n for n in table if not n.startswith("law.")]
    return names, [0.0 if table[n](params) is None else float(np.asarray(table[n](params))) for n in names]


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


def _lanes(params_b):
    """`solve_batch`'s layout: its default, except `lanes=False` where a batched Params leaf follows
    a scalar one (the core's `_batch_size` misaligns leaves and axes there, docs/reliability.md
    item 4; remove once fixed)."""
    batched = [jnp.ndim(x) > 0 for x in jax.tree_util.tree_leaves(params_b)]
    return None if batched == sorted(batched, reverse=True) else False


def _residuals(params_b, state0_b, grid, config, t0, spec, data, fac):
    sol = solve_batch(state0_b, params_b, grid, config, t0, lanes=_lanes(params_b))
    obs = _observe(sol, grid, spec)
    parts = []
    for k in spec.observables:
        d = obs[k] - data[k]
        parts.append((d * fac[k].reshape((-1,) + (1,) * (d.ndim - 1))).reshape(-1))
    r = jnp.concatenate(parts)
    ok = jnp.all(sol.result == diffrax.RESULTS.successful) & jnp.all(jnp.isfinite(r))
    return r, (ok, obs)


@eqx.filter_jit
def _forward(params_b, state0_b, grid, config, t0, spec, data, fac):
    r, (ok, obs) = _residuals(params_b, state0_b, grid, config, t0, spec, data, fac)
    return r, ok, obs


_ONE, _ZERO = np.float64(1.0), np.float64(0.0)  # arrays, not Python floats: filter_jit keeps those static


@eqx.filter_jit
def _pullback(params_b, state0_b, grid, config, t0, spec, data, fac, cot, a):
    """Residuals r and the vector-Jacobian product (cot + 2 a r)^T dr/dparams in one reverse pass.

    a = 1, cot = 0 gives the gradient of r.r; a = 0, cot = e_i one row of the
    Jacobian: one compiled function for both, whatever leaves are fitted.
    """
    fn = lambda p: _residuals(p, state0_b, grid, config, t0, spec, data, fac)  # noqa: E731
    r, vjp, (ok, _) = jax.vjp(fn, params_b, has_aux=True)
    (g,) = vjp(cot + 2.0 * a * r)
    return r, ok, g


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
    the innermost array axis when omega is shared)."""
    stacked = jax.tree_util.tree_map(lambda *xs: jnp.stack([jnp.asarray(x) for x in xs]), *trees)
    forced = {id(x) for x in (get(stacked) for get in keep)}

    def shrink(x):
        if id(x) not in forced and x.ndim == 1 and bool(jnp.all(x == x[0])):
            return x[0]
        return x

    return jax.tree_util.tree_map(shrink, stacked)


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
    """

    def __init__(self, conditions, names, weights=None, per_condition=(), transforms=None, scales=None):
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
        self.n_residuals = sum(g.n_res for g in self.groups)
        self.n_forward = 0
        self.n_gradient = 0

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
                data[k] = jnp.asarray(np.stack([c.data[k] for c in cs]))
                n_k = int(np.prod(c0.data[k].shape))
                s = [float(self.scales[k]) if k in self.scales else _rms(c.data[k]) for c in cs]
                fac[k] = jnp.asarray([math.sqrt(self.weights[k] / n_k) / si for si in s])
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

    def _params_b(self, group, theta):
        p = group.params_b
        for j, get in enumerate(self.getters):
            col = np.asarray(get(p), dtype=float).copy()
            for x, (jj, ci) in zip(theta, self._slots):
                if jj != j:
                    continue
                if ci is None:
                    col[...] = x
                elif ci in group.members:
                    col[group.members.index(ci)] = x
            p = eqx.tree_at(get, p, jnp.asarray(col))
        return p

    def _args(self, group, theta):
        return (self._params_b(group, theta), group.state0_b, group.grid, group.config, group.t0, group.spec, group.data, group.fac)

    def _to_u_grad(self, group, g_params, u):
        """Chain rule on the host: d/du from a Params-shaped cotangent with the batch axis."""
        out = np.zeros(len(self._slots))
        for s, (j, ci) in enumerate(self._slots):
            col = np.asarray(self.getters[j](g_params), dtype=float)
            if ci is None:
                out[s] = col.sum()
            elif ci in group.members:
                out[s] = col[group.members.index(ci)]
        return out * self.dtheta_du(u)

    # --- evaluations --------------------------------------------------------------------------

    def residuals(self, u):
        """(r, ok, model observables per group): one batched forward solve per group."""
        theta = self.physical(u)
        rs, oks, obs = [], True, []
        for g in self.groups:
            r, ok, o = _forward(*self._args(g, theta))
            rs.append(np.asarray(r))
            oks = oks and bool(ok)
            obs.append({k: np.asarray(v) for k, v in o.items()})
        self.n_forward += 1
        return np.concatenate(rs), oks, obs

    def loss(self, u) -> float:
        """r . r (inf where a solve failed)."""
        r, ok, _ = self.residuals(u)
        return float(r @ r) if ok else math.inf

    def value_and_grad(self, u):
        """(loss, dloss/du, ok): one reverse pass per group."""
        theta = self.physical(u)
        total, grad, oks = 0.0, np.zeros(len(self._slots)), True
        for g in self.groups:
            cot = jnp.zeros(g.n_res)
            r, ok, gp = _pullback(*self._args(g, theta), cot, _ONE)
            r = np.asarray(r)
            total += float(r @ r)
            grad += self._to_u_grad(g, gp, u)
            oks = oks and bool(ok)
        self.n_gradient += 1
        if not (oks and np.isfinite(total) and np.all(np.isfinite(grad))):
            return math.inf, grad, False
        return total, grad, True

    def vjp(self, u, cot):
        """(r, cot^T dr/du): one reverse pass per group (`cot` in the layout of the residuals)."""
        theta = self.physical(u)
        cot = np.asarray(cot, dtype=float)
        out, rs, at = np.zeros(len(self._slots)), [], 0
        for g in self.groups:
            r, _, gp = _pullback(*self._args(g, theta), jnp.asarray(cot[at:at + g.n_res]), _ZERO)
            out += self._to_u_grad(g, gp, u)
            rs.append(np.asarray(r))
            at += g.n_res
        self.n_gradient += 1
        return np.concatenate(rs), out

    def jacobian(self, u, method: str = "fd"):
        """(r, J = dr/du, ok). `reverse`: one reverse pass per residual (exact);
        `fd`: central differences along each of the p directions (2 p forward solves)."""
        if method == "fd":
            return self._jacobian_fd(u)
        if method != "reverse":
            raise ValueError(f"jacobian method {method!r}: choose reverse or fd")
        theta = self.physical(u)
        rows, rs, oks = [], [], True
        for g in self.groups:
            args = self._args(g, theta)
            for i in range(g.n_res):
                cot = jnp.zeros(g.n_res).at[i].set(1.0)
                r, ok, gp = _pullback(*args, cot, _ZERO)
                rows.append(self._to_u_grad(g, gp, u))
                oks = oks and bool(ok)
            rs.append(np.asarray(r))
            self.n_gradient += g.n_res
        return np.concatenate(rs), np.asarray(rows), oks

    def _jacobian_fd(self, u, h=1e-5):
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
        """Wall and CPU seconds of one forward loss and one gradient (compiled), their ratio, and the
        compiled temporary memory of each (XLA's memory analysis, all groups summed)."""
        theta = self.physical(u)
        out = {"forward_s": 0.0, "gradient_s": 0.0, "forward_cpu_s": 0.0, "gradient_cpu_s": 0.0,
               "forward_temp_bytes": 0, "gradient_temp_bytes": 0}
        for g in self.groups:
            args = self._args(g, theta)
            cot = jnp.zeros(g.n_res)
            for key, fn, extra in (("forward", _forward, ()), ("gradient", _pullback, (cot, _ONE))):
                jax.block_until_ready(fn(*args, *extra))  # compile
                walls, cpus = [], []
                for _ in range(repeats):
                    w0, c0 = time.perf_counter(), time.process_time()
                    jax.block_until_ready(fn(*args, *extra))
                    walls.append(time.perf_counter() - w0)
                    cpus.append(time.process_time() - c0)
                out[f"{key}_s"] += min(walls)
                out[f"{key}_cpu_s"] += min(cpus)
                try:
                    ma = fn.lower(*args, *extra).compile().compiled.memory_analysis()
                    out[f"{key}_temp_bytes"] += int(ma.temp_size_in_bytes)
                except Exception:  # memory analysis is backend dependent
                    out[f"{key}_temp_bytes"] = None
        out["gradient_over_forward"] = out["gradient_s"] / out["forward_s"]
        out["gradient_over_forward_cpu"] = out["gradient_cpu_s"] / max(out["forward_cpu_s"], 1e-12)
        return out

    def stability_warnings(self, u) -> list[str]:
        """Conditions whose fixed step is unstable (by `jgran.timestep`'s estimate) at these values."""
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


# ----------------------------------------------------------------------------------------------
# The fit
# ----------------------------------------------------------------------------------------------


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
    model: list = dataclasses.field(default_factory=list, repr=False)
    model_initial: list = dataclasses.field(default_factory=list, repr=False)
    warnings: list = dataclasses.field(default_factory=list)
    loss_at_file_values: float = math.nan
    u: np.ndarray | None = dataclasses.field(default=None, repr=False)
    problem: object = dataclasses.field(default=None, repr=False)

    def to_dict(self) -> dict:
        """JSON-ready summary (no arrays of model fields)."""
        return {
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
            "iterations": {"adam": self.adam_steps, "levenberg_marquardt": self.lm_steps},
            "evaluations": {"gradient": self.n_gradient, "forward": self.n_forward},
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
        }


def peak_rss_mb() -> float:
    """Peak resident memory of this process so far (MB; Linux reports kB)."""
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0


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
    adam_steps: int = 100,
    learning_rate: float = 0.05,
    adam_patience: int = 5,
    adam_rtol: float = 1e-2,
    lm_steps: int = 20,
    lm_tol: float = 1e-2,
    jacobian: str = "fd",
    checkpoints: int | None = None,
    probe_periods: int | None = None,
    noise: float = 0.0,
    noise_seed: int = 0,
    callback: Callable | None = None,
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
      `adam_patience` steps.
    - `lm_steps`, `lm_tol`: Levenberg-Marquardt refinement; stops when an accepted step moves
      every parameter by less than `lm_tol` of its standard error, or lowers the loss by less
      than `lm_tol`^2 residual variances (both statistically negligible).
    - `jacobian`: for the refinement and the covariance, "fd" (central differences along the p
      directions of u: 2 p forward solves, relative accuracy ~1e-6) or "reverse" (exact, one
      reverse pass per residual: N / p times dearer, see docs/fit.md).
    - `checkpoints`: reverse-mode checkpoints (diffrax `RecursiveCheckpointAdjoint`; None:
      the default, about sqrt(2 n) for n steps; memory grows with it, see docs/fit.md).
    - `noise`, `noise_seed`: add Gaussian noise (relative to each observable's RMS) to the
      data, for synthetic tests.
    - `callback(phase, iteration, loss, values)`: called after each iteration.

    **Returns:** a `FitResult`.
    """
    start = time.perf_counter()
    if isinstance(observables, str):
        observables = (observables,)
    _check_observables(observables)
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
    problem = FitProblem(conditions, params, weights, per_condition, transforms, scales)
    start_values = problem.initial_values()
    for k, v in dict(init or {}).items():
        if k not in problem.names:
            raise ValueError(f"--init {k}: not a fitted parameter ({', '.join(problem.names)})")
        start_values[k] = v
    for k in ("adam_steps", "lm_steps"):
        v = locals()[k]
        if not isinstance(v, (int, np.integer)) or v < 0:
            raise ValueError(f"{k} = {v!r}: must be a non-negative integer")
    if not learning_rate > 0:
        raise ValueError(f"learning_rate = {learning_rate}: must be positive")
    u = problem.to_u(start_values)
    warn = problem.stability_warnings(u)

    history, phases, vals = [], [], []

    def record(phase, it, loss, uu):
        history.append(float(loss))
        phases.append(phase)
        vals.append(problem.values(uu))
        if callback is not None:
            callback(phase, it, float(loss), problem.values(uu))

    # --- Adam: robust far from the optimum, one reverse pass per step ---
    _, ok0, model_initial = problem.residuals(u)
    opt = optax.inject_hyperparams(optax.adam)(learning_rate=learning_rate)
    state = opt.init(jnp.asarray(u))
    best_u, best_loss, best_at, n_adam = u.copy(), math.inf, 0, 0
    lr = learning_rate
    for it in range(adam_steps):
        loss, g, ok = problem.value_and_grad(u)
        n_adam += 1
        if not ok:  # blow-up or failed solve: back to the best point with half the step
            if not np.isfinite(best_loss):
                raise ValueError(f"the model fails at the initial values {problem.values(u)}: choose other --init values")
            lr *= 0.5
            u = best_u.copy()
            state = opt.init(jnp.asarray(u))
            state.hyperparams["learning_rate"] = jnp.asarray(lr)
            continue
        record("adam", it, loss, u)
        if loss < best_loss * (1 - adam_rtol):
            best_at = it
        if loss < best_loss:
            best_u, best_loss = u.copy(), loss
        if it - best_at >= adam_patience:
            break
        upd, state = opt.update(jnp.asarray(g), state, jnp.asarray(u))
        u = np.asarray(optax.apply_updates(jnp.asarray(u), upd))
    if n_adam:
        u = best_u

    # --- Levenberg-Marquardt: quadratic convergence near the optimum; J also gives the covariance ---
    r, J, ok = problem.jacobian(u, jacobian)
    if not ok:
        raise ValueError(f"the model fails at {problem.values(u)}: choose other --init values")
    loss = float(r @ r)
    if not history:
        record("start", 0, loss, u)
    lam, n_lm, n_try, converged, message = 1e-3, 0, 0, False, "iteration limit reached"
    n_res, n_par = len(r), len(u)
    # residuals are relative to each observable's scale, so a loss at this level is rounding: a
    # perfect fit (noise-free data at the truth), where no step can lower the loss any more
    rounding_loss = n_res * (1e3 * np.finfo(float).eps) ** 2
    while n_try < lm_steps:
        if loss <= rounding_loss:
            converged, message = True, "converged (the model matches the data to rounding)"
            break
        n_try += 1
        A, b = J.T @ J, J.T @ r
        d = np.maximum(np.diag(A), 1e-12 * max(np.max(np.diag(A)), 1e-300))
        try:
            step = -np.linalg.solve(A + lam * np.diag(d), b)
        except np.linalg.LinAlgError:
            lam *= 10
            continue
        u_new = u + step
        r_new, ok_new, _ = problem.residuals(u_new)
        loss_new = float(r_new @ r_new) if ok_new else math.inf
        if loss_new < loss:
            s2 = loss_new / max(n_res - n_par, 1)
            sig_u = np.sqrt(np.clip(np.diag(s2 * np.linalg.pinv(A)), 0, None))
            small = (
                np.all(np.abs(step) <= lm_tol * sig_u)
                or (loss - loss_new) <= lm_tol**2 * s2
                or (loss - loss_new) <= 1e-14 * loss  # noise-free data: rounding level
            )
            u, lam = u_new, max(lam / 3, 1e-12)
            n_lm += 1  # accepted steps: the ones logged
            r, J, ok = problem.jacobian(u, jacobian)
            loss = float(r @ r)
            record("lm", n_lm, loss, u)
            if small:
                converged, message = True, "converged (Levenberg-Marquardt step below tolerance)"
                break
        else:
            lam *= 4
            if lam > 1e10:
                converged, message = True, "converged (no step lowers the loss)"
                break
    if lm_steps == 0:
        message = "no Levenberg-Marquardt refinement asked for"

    # --- Gauss-Newton covariance at the optimum ---
    n, p = len(r), len(u)
    s2 = loss / max(n - p, 1)
    A = J.T @ J
    cond = float(np.linalg.cond(A)) if np.all(np.isfinite(A)) else math.inf
    if cond > 1e14:
        warn.append(f"J^T J is near singular (condition {cond:.2g}): some parameters are not determined by these data")
    cov_u = s2 * np.linalg.pinv(A)
    D = problem.dtheta_du(u)
    cov = cov_u * np.outer(D, D)
    sig = np.sqrt(np.clip(np.diag(cov), 0, None))
    with np.errstate(invalid="ignore", divide="ignore"):
        corr = cov / np.outer(sig, sig)
    unc = {}
    for lab, s in zip(problem.labels, sig):
        unc[lab] = float(s)
    values = problem.values(u)
    _, _, model = problem.residuals(u)
    try:  # for synthetic data: the loss at the truth
        file_loss = problem.loss(problem.to_u(problem.initial_values()))
    except ValueError:  # a stored value outside the transform's domain (e.g. smoothing = 0 under log)
        file_loss = math.nan
    warn.extend(problem.stability_warnings(u))
    for w in warn:
        warnings.warn(w, FitWarning, stacklevel=2)
    return FitResult(
        names=problem.names,
        labels=problem.labels,
        values=values,
        uncertainties=unc,
        correlation=corr,
        covariance=cov,
        initial={k: start_values[k] for k in problem.names},
        loss=loss,
        loss_history=history,
        phase_history=phases,
        value_history=vals,
        adam_steps=n_adam,
        lm_steps=n_lm,
        n_gradient=problem.n_gradient,
        n_forward=problem.n_forward,
        residual_variance=float(s2),
        n_residuals=n,
        converged=converged,
        message=message,
        wall_time_s=time.perf_counter() - start,
        peak_rss_mb=peak_rss_mb(),
        transforms=problem.transforms,
        observables=problem.observables,
        weights=problem.weights,
        conditions=[c.name for c in conditions],
        jacobian_condition=cond,
        model=_by_condition(problem, model),
        model_initial=_by_condition(problem, model_initial),
        warnings=warn,
        loss_at_file_values=file_loss,
        u=u,
        problem=problem,
    )


def _by_condition(problem, obs_groups):
    """Model observables per condition (in the order of `problem.conditions`)."""
    out = [None] * len(problem.conditions)
    for g, obs in zip(problem.groups, obs_groups):
        for b, ci in enumerate(g.members):
            out[ci] = {k: v[b] for k, v in obs.items()}
    return out


def plot_fit(result: FitResult, conditions: Sequence[Condition], path) -> None:
    """Data against the initial and the fitted model (profile or first observable), and the loss history."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    nc = len(conditions)
    ncol = min(nc, 4) + 1
    fig, axes = plt.subplots(1, ncol, figsize=(3.6 * ncol, 3.6), squeeze=False)
    axes = axes[0]
    obs = result.observables
    k = next((o for o in ("profile", "rho_mean") if o in obs), obs[0])
    for ax, c, m, m0 in zip(axes[:-1], conditions, result.model, result.model_initial):
        if k in ("profile", "rho_mean"):  # the field is drawn as its x-mean profile
            prof = (lambda a: a) if k == "profile" else (lambda a: np.mean(a, axis=0))
            z = c.grid.z_centres()
            ax.plot(prof(c.data[k]), z, "o", ms=3, label="data")
            ax.plot(prof(m0[k]), z, ":", label="initial model")
            ax.plot(prof(m[k]), z, "-", label="fitted model")
            ax.set_xlabel(r"$\bar\rho(z)$" + (" (x-mean of rho_mean)" if k == "rho_mean" else ""))
            ax.set_ylabel("z")
        else:
            ax.plot(np.ravel(c.data[k]), ".", ms=3, label="data")
            ax.plot(np.ravel(m0[k]), ":", label="initial model")
            ax.plot(np.ravel(m[k]), "-", label="fitted model")
            ax.set_xlabel(f"{k} (sample)")
        title = str(c.name).rsplit("/", 1)[-1]
        ax.set_title(f"{title}\nGamma = {float(c.params.gamma):g}", fontsize=9)
        ax.legend(fontsize=7)
    ax = axes[-1]
    ax.semilogy(np.arange(len(result.loss_history)), result.loss_history, ".-")
    n_adam = sum(ph == "adam" for ph in result.phase_history)
    if 0 < n_adam < len(result.loss_history):
        ax.axvline(n_adam - 0.5, color="0.6", lw=0.8, ls="--")
        ax.text(n_adam - 0.4, max(result.loss_history), "LM", fontsize=7, va="top")
    ax.set_xlabel("iteration (Adam, then LM)")
    ax.set_ylabel("loss")
    ax.set_title("\n".join(f"{lab}: {_fmt(result, lab)}" for lab in result.labels), fontsize=8)
    fig.tight_layout()
    from ..plots.plot import save_png

    try:
        save_png(fig, path, dpi=110)
    finally:
        plt.close(fig)


def _fmt(result, label):
    name = label.split("[", 1)[0]
    v = result.values[name]
    if isinstance(v, list):  # per-condition: position among this name's labels
        v = v[[lab for lab in result.labels if lab.startswith(name + "[")].index(label)]
    return f"{v:.5g} ± {result.uncertainties[label]:.2g}"
