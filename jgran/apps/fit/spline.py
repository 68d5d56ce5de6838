"""Learning V0(rho): the fit of a `SplineLaw`'s knots, its smoothness prior and the rule that
weighs it, the band of the fitted law, and the densities the data visit.

The fitted numbers are the spline's unconstrained knot parameters q_k (`knots.0`, ...,
`knots.{K-1}`); its values v = U softplus(q) (U: the upper triangle of ones) are non-increasing for
any q. The prior adds the rows

    r_p = sqrt(lambda) h^2 D2 v,

h^2 D2 v the second divided differences of the knot values (h the mean knot spacing: r_p has the
units of V0), to the data's residuals r_d, so that the fit minimises |r_d|^2 + lambda |h^2 D2 v|^2.
Between densities the flow samples the data decide; outside them the prior carries the law on as
a straight line (the null space of D2), and the band grows.

The weight lambda is chosen by generalised cross-validation (Golub, Heath & Wahba 1979) of the
Gauss-Newton linearisation at the current point u, from the quantities the fit already has (the
data's residuals r_d and Jacobian J_d = dr_d/du, the prior's L = dD2v/du and c = D2 v):

    A(lambda) = J_d^T J_d + lambda L^T L,    delta = -A^-1 (J_d^T r_d + lambda L^T c),
    GCV(lambda) = N |r_d + J_d delta|^2 / (N - tr(J_d A^-1 J_d^T))^2,

minimised over a log grid of lambda (relative to tr(J_d^T J_d) / tr(L^T L), so that the grid is
dimensionless). The fit is refined at the chosen lambda and lambda chosen again at the new point,
until it changes by less than a factor sqrt(10) (at most `MAX_LAMBDA_ROUNDS` rounds).

The uncertainty is the Gauss-Newton (Laplace) posterior of the regularised problem,

    Cov_u = s^2 A^-1,   s^2 = |r_d|^2 / (N - tr H),   Cov_v = G Cov_u G^T,   G = dv/du,

and the band of V0(rho) at any rho is the hat-basis row b(rho): var = b Cov_v b^T.
"""

from __future__ import annotations

import math

import numpy as np

from ...core.laws import SplineLaw

LAMBDA_GRID = np.logspace(-10.0, 2.0, 61)
"""The relative weights GCV chooses from (times tr(J_d^T J_d) / tr(L^T L) at the point)."""
MAX_LAMBDA_ROUNDS = 4
"""At most this many refits at a newly chosen lambda."""


def knot_names(law) -> tuple:
    """The fitted names of a spline law's knot parameters: knots.0, ..., knots.{K-1}."""
    return tuple(f"knots.{i}" for i in range(len(law.knots)))


def expand_knot_names(names, law) -> tuple:
    """`names` with `knots` (or `law.knots`) replaced by every knot parameter of the spline `law`."""
    out = []
    for n in names:
        if n in ("knots", "law.knots"):
            if not isinstance(law, SplineLaw):
                raise ValueError(f"--params {n}: the law is {type(law).__name__}, which has no knots; fit a spline "
                                 "(--law spline --knots A:B:K)")
            out.extend(knot_names(law))
        else:
            out.append(n)
    return tuple(out)


def _sigmoid(q):
    return 0.5 * (1.0 + np.tanh(0.5 * q))


def second_differences(rho_knots) -> np.ndarray:
    """h^2 D2: the (K - 2) x K matrix of second divided differences of values at `rho_knots`, times the
    squared mean spacing (exactly v_{k-1} - 2 v_k + v_{k+1} on evenly spaced knots)."""
    x = np.asarray(rho_knots, dtype=float)
    k = len(x)
    h = np.diff(x)
    hm = float(np.mean(h))
    D = np.zeros((max(k - 2, 0), k))
    for i in range(1, k - 1):
        w = 2.0 / (h[i - 1] + h[i]) * hm**2
        D[i - 1, i - 1] = w / h[i - 1]
        D[i - 1, i] = -w * (1.0 / h[i - 1] + 1.0 / h[i])
        D[i - 1, i + 1] = w / h[i]
    return D


class SmoothnessPrior:
    """The prior rows sqrt(lam) h^2 D2 v(u) of a spline fit, and their Jacobian (exact, host side).

    `slots`: knot index -> position in u of the fitted knot parameters (the others stay at the
    law's values `q_fixed`). `lam`: the weight (set by `choose_lambda` under the GCV rule).
    """

    def __init__(self, law: SplineLaw, slots: dict, n_u: int, lam: float = 1.0, rule: str = "gcv"):
        self.rho_knots = tuple(law.rho_knots)
        self.q_fixed = np.asarray([float(q) for q in law.knots])
        self.slots = dict(slots)
        self.n_u = int(n_u)
        self.lam = float(lam)
        self.rule = rule
        self.D = second_differences(self.rho_knots)
        self.history = []  # (lambda, where chosen) per round

    @property
    def n_rows(self) -> int:
        """The number of residual rows the prior adds (K - 2)."""
        return self.D.shape[0]

    def q(self, u) -> np.ndarray:
        q = self.q_fixed.copy()
        for k, s in self.slots.items():
            q[k] = u[s]
        return q

    def values(self, u) -> np.ndarray:
        """The knot values v(u) (the law's own `SplineLaw.values`)."""
        return np.asarray(SplineLaw(self.rho_knots, tuple(float(x) for x in self.q(np.asarray(u, dtype=float)))).values)

    def jax_args(self) -> tuple:
        """What the fit's pure JAX residuals need for the rows sqrt(lam) h^2 D2 v(u)
        (`jgran.apps.fit.problem.prior_rows`): the fixed q, which knots u sets and from which entry,
        D, sqrt(lam), the knot positions."""
        import jax.numpy as jnp

        k = len(self.q_fixed)
        sel, idx = np.zeros(k, bool), np.zeros(k, np.int32)
        for kk, s in self.slots.items():
            sel[kk], idx[kk] = True, s
        return (jnp.asarray(self.q_fixed), jnp.asarray(sel), jnp.asarray(idx), jnp.asarray(self.D),
                jnp.asarray(math.sqrt(self.lam)), self.rho_knots)

    def dvalues_du(self, u) -> np.ndarray:
        """G = dv/du (K x len(u))."""
        k = len(self.q_fixed)
        U = np.triu(np.ones((k, k)))
        Gq = U * _sigmoid(self.q(u))[None, :]
        G = np.zeros((k, self.n_u))
        for kk, s in self.slots.items():
            G[:, s] = Gq[:, kk]
        return G

    def at_bound(self, u, slot) -> bool:
        """Whether the drop of u[slot] is at its bound 0: softplus saturated, d drop / d q < 1e-6."""
        return bool(_sigmoid(float(np.asarray(u)[slot])) < 1e-6)

    def unweighted(self, u):
        """(c, L) = (h^2 D2 v, d(h^2 D2 v)/du)."""
        u = np.asarray(u, dtype=float)
        return self.D @ self.values(u), self.D @ self.dvalues_du(u)

    def free(self, u, J_d, L):
        """J_d and L with the columns of the knots whose drop is at its bound 0 (`at_bound`) set to 0:
        such a knot is held by the bound, not a parameter of the posterior (its column is 1e-7 of the
        others', and tiny over tiny would count it as a whole effective parameter in tr H)."""
        bound = [s for s in self.slots.values() if self.at_bound(u, s)]
        J_d, L = np.array(J_d, dtype=float), np.array(L, dtype=float)
        J_d[:, bound], L[:, bound] = 0.0, 0.0
        return J_d, L

    def __call__(self, u):
        c, L = self.unweighted(u)
        w = math.sqrt(self.lam)
        return w * c, w * L


def spline_prior(problem, smoothness="gcv"):
    """The `SmoothnessPrior` of a fit whose names include a spline law's knot parameters, else None.

    `smoothness`: "gcv" (the weight chosen by generalised cross-validation), a number (a fixed
    weight lambda), or None / "none" / 0 (no prior)."""
    if smoothness is None or (isinstance(smoothness, str) and smoothness == "none"):
        return None
    law = problem.conditions[0].params.law
    if not isinstance(law, SplineLaw):
        return None
    slots = {}
    for s, lab in enumerate(problem.labels):
        if lab.startswith("knots.") and lab[len("knots."):].isdigit():
            slots[int(lab[len("knots."):])] = s
    if not slots:
        return None
    if any(n.startswith("knots.") for n in problem.per_condition):
        raise ValueError("knots fitted per file (--per-file): the smoothness prior needs one shared law; fit the knots "
                         "shared, or give --smoothness none")
    if len(law.knots) < 3:
        return None  # no second differences
    if isinstance(smoothness, str) and smoothness != "gcv":
        raise ValueError(f"smoothness {smoothness!r}: give gcv, none or a number >= 0")
    if isinstance(smoothness, str):
        return SmoothnessPrior(law, slots, len(problem.labels), lam=1.0, rule="gcv")
    lam = float(smoothness)
    if not (math.isfinite(lam) and lam >= 0):
        raise ValueError(f"smoothness {smoothness!r}: a weight must be a finite number >= 0")
    if lam == 0:
        return None
    return SmoothnessPrior(law, slots, len(problem.labels), lam=lam, rule="fixed")


def gcv_curve(J_d, r_d, L, c, lams):
    """GCV(lambda), tr H(lambda) and the predicted data misfit |r_d + J_d delta|^2 of the linearised
    regularised problem, for each lambda of `lams` (see the module)."""
    JtJ, Jtr = J_d.T @ J_d, J_d.T @ r_d
    LtL, Ltc = L.T @ L, L.T @ c
    n = len(r_d)
    gcv, tr, fit = [], [], []
    for lam in lams:
        A = JtJ + lam * LtL
        Ainv = np.linalg.pinv(A)
        delta = -Ainv @ (Jtr + lam * Ltc)
        res = r_d + J_d @ delta
        t = float(np.trace(Ainv @ JtJ))
        rr = float(res @ res)
        gcv.append(n * rr / max(n - t, 1e-12) ** 2)
        tr.append(t)
        fit.append(rr)
    return np.asarray(gcv), np.asarray(tr), np.asarray(fit)


def lambda_scale(J_d, L) -> float:
    """tr(J_d^T J_d) / tr(L^T L): the weight at which prior and data pull alike."""
    tl = float(np.sum(L * L))
    return float(np.sum(J_d * J_d)) / tl if tl > 0 else 1.0


def choose_lambda(prior: SmoothnessPrior, u, r, J, n_data):
    """The GCV-minimising weight at u, from the residuals r and Jacobian J of the regularised problem
    (data rows first). Returns (lambda, curve dict)."""
    r_d, J_d = np.asarray(r[:n_data]), np.asarray(J[:n_data])
    c, L = prior.unweighted(u)
    J_d, L = prior.free(u, J_d, L)
    scale = lambda_scale(J_d, L)
    lams = LAMBDA_GRID * scale
    g, tr, fit = gcv_curve(J_d, r_d, L, c, lams)
    i = int(np.nanargmin(g))
    return float(lams[i]), {"lambda": lams.tolist(), "gcv": g.tolist(), "trace_h": tr.tolist(), "misfit": fit.tolist(),
                            "scale": scale, "chosen": float(lams[i]), "at_grid_edge": i in (0, len(lams) - 1)}


def posterior(prior: SmoothnessPrior, u, r, J, n_data) -> dict:
    """Knot values, their Gauss-Newton covariance (see the module) and the effective number of
    parameters tr H, from the regularised problem's r and J at the fitted u."""
    r_d, J_d = np.asarray(r[:n_data]), np.asarray(J[:n_data])
    c, L = prior.unweighted(u)
    J_d, L = prior.free(u, J_d, L)
    JtJ = J_d.T @ J_d
    A = JtJ + prior.lam * L.T @ L
    Ainv = np.linalg.pinv(A)
    tr = float(np.trace(Ainv @ JtJ))
    s2 = float(r_d @ r_d) / max(n_data - tr, 1.0)
    G = prior.dvalues_du(u)
    cov_v = G @ (s2 * Ainv) @ G.T
    return {"rho_knots": list(prior.rho_knots), "values": prior.values(u).tolist(),
            "sigma": np.sqrt(np.clip(np.diag(cov_v), 0, None)).tolist(), "covariance": cov_v.tolist(),
            "lambda": prior.lam, "rule": prior.rule, "trace_h": tr, "residual_variance": s2,
            "lambda_history": list(prior.history)}


def band(post: dict, rho) -> tuple[np.ndarray, np.ndarray]:
    """V0(rho) of the fitted spline and its standard deviation (hat basis, constant outside)."""
    x = np.asarray(post["rho_knots"])
    rho = np.asarray(rho, dtype=float)
    B = np.stack([np.interp(rho, x, np.eye(len(x))[k]) for k in range(len(x))], axis=-1)
    v = B @ np.asarray(post["values"])
    var = np.einsum("...i,ij,...j->...", B, np.asarray(post["covariance"]), B)
    return v, np.sqrt(np.clip(var, 0, None))


def visited_densities(paths) -> np.ndarray:
    """The densities the data show: every cell of the stored rho snapshots in each run's averaging
    window, its period mean, and the probe series if saved (flattened, all files)."""
    from ...files.io import open_run

    out = []
    for p in paths:
        ds = open_run(p)
        try:
            if "rho" in ds:
                per = np.asarray(ds["period"].values) if "period" in ds.coords else None
                rho = np.asarray(ds["rho"].values)
                if per is not None:
                    start = int(ds.attrs.get("periods", per.max())) - int(ds.attrs.get("average_periods", 1))
                    rho = rho[per >= start] if np.any(per >= start) else rho
                out.append(rho.ravel())
            out.append(np.asarray(ds["rho_mean"].values).ravel())
            if "probe_rho" in ds:
                out.append(np.asarray(ds["probe_rho"].values).ravel())
        finally:
            ds.close()
    v = np.concatenate(out) if out else np.zeros(0)
    return v[np.isfinite(v)]


def visited_range(rho, lo=1.0, hi=99.0) -> tuple[float, float]:
    """The central 98% (percentiles `lo`, `hi`) of the visited densities."""
    return float(np.percentile(rho, lo)), float(np.percentile(rho, hi))


def misfit_per_condition(result) -> list[float]:
    """RMS misfit of each condition relative to its data's scale (the fit's observables, equal weights)."""
    out = []
    for c, m in zip(result.problem.conditions, result.model):
        num = den = 0.0
        for k in result.observables:
            d = np.asarray(c.data[k])
            num += float(np.mean((np.asarray(m[k]) - d) ** 2)) / max(float(np.mean(d**2)), 1e-300)
            den += 1.0
        out.append(math.sqrt(num / den))
    return out


def plot_spline_fit(result, path, truth=None, visited=None, title=None) -> None:
    """The fitted V0(rho) with its 2-sigma band, the visited densities shaded (and their histogram),
    the true law overlaid when known (`truth`: a callable law, or a list of (label, law)); beside it
    the misfit per file."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    post = result.extra["spline"]
    x = np.asarray(post["rho_knots"])
    rho = np.linspace(x[0], x[-1], 400)
    v, sig = band(post, rho)
    fig, (ax, bx) = plt.subplots(1, 2, figsize=(10.5, 4.0), gridspec_kw={"width_ratios": [1.6, 1]})
    if visited is not None and len(visited):
        lo, hi = visited_range(visited)
        ax.axvspan(lo, hi, color="0.88", zorder=0, label=f"visited (1-99%: {lo:.2f}-{hi:.2f})")
        h, edges = np.histogram(visited, bins=40, range=(x[0], x[-1]))
        top = float(np.max(v + 2 * sig)) if len(v) else 1.0
        ax.bar(edges[:-1], 0.25 * top * h / max(h.max(), 1), width=np.diff(edges), align="edge", color="0.7",
               zorder=1, label="histogram of rho (scaled)")
    # V0 >= 0 by construction (monotone, positive spline): the Gaussian band is cut at 0, not drawn below it
    ax.fill_between(rho, np.maximum(v - 2 * sig, 0.0), v + 2 * sig, color="C0", alpha=0.3, zorder=2,
                    label="±2σ (Gauss-Newton, cut at V0 = 0)")
    ax.plot(rho, v, "C0-", zorder=3, label="fitted spline")
    vk, sk = np.asarray(post["values"]), np.asarray(post["sigma"])
    ax.errorbar(x, vk, yerr=[np.minimum(2 * sk, vk), 2 * sk], fmt="o", color="C0", ms=3, capsize=2, zorder=3)
    for lab, law in ([("truth", truth)] if callable(truth) else (truth or [])):
        import jax.numpy as jnp

        ax.plot(rho, np.asarray(law(jnp.asarray(rho))), "k--", lw=1.2, zorder=4, label=lab)
    ax.set_xlabel(r"$\rho$")
    ax.set_ylabel(r"$V_0(\rho)$")
    ax.set_ylim(bottom=0.0, top=1.15 * float(np.max(v + 2 * sig)))
    ax.set_title(title or f"learned V0: K = {len(x)} knots, λ = {post['lambda']:.2g} ({post['rule']}), "
                 f"tr H = {post['trace_h']:.1f}", fontsize=9)
    ax.legend(fontsize=7, loc="upper right")
    mis = misfit_per_condition(result)
    names = [f"Γ={float(c.params.gamma):g}\n{str(c.name).rsplit('/', 1)[-1][:18]}" for c in result.problem.conditions]
    bx.bar(range(len(mis)), mis, color="C1")
    bx.set_xticks(range(len(mis)), names, fontsize=7)
    bx.set_ylabel("RMS misfit / RMS of data")
    bx.set_title("data misfit per file", fontsize=9)
    if result.misfit_limit == result.misfit_limit:
        bx.axhline(result.misfit_limit, color="0.5", ls=":", lw=1, label=f"converged limit {result.misfit_limit:.2g}")
        bx.legend(fontsize=7)
    fig.tight_layout()
    from ...plots.plot import save_png

    save_png(fig, path, dpi=110)
    plt.close(fig)
