"""Pseudo-arclength continuation of the roots of F(x, p) = 0 (a `Problem`): tangent predictor,
Newton corrector on the bordered system, adaptive step, stability at every point, and detection
(then location, `bifurcations.py`) of folds and multiplier crossings.

Arclength. Points X = (x, p) are measured in <a, b> = w a_x . b_x + a_p b_p with w = theta / n (the
state's mean square, so that the step is about a parameter step where the branch is flat and
the state takes over near a fold). From a point X_k with unit tangent t_k the predictor is
X_k + ds t_k and the corrector is Newton on

    F(x, p) = 0,   <t_k, X - X_k> = ds,

each step a bordered solve [[F_x, F_p], [w t_x^T, t_p]]. The tangent at the new point solves
[[F_x, F_p], [w t_k,x^T, t_k,p]] t = (0, 1) (the previous tangent borders the system, so it is
regular at a fold), normalised and oriented along t_k: its parameter component t_p changes sign at
a fold (a turning point in p).

Step control: a corrector that converged in few iterations lengthens the step (x `grow`, up to
`ds_max`), a slow one shortens it; a corrector that fails (diverges, non-finite, too many
iterations, linear solve not converged) halves the step and the reason is logged; below
`ds_min` the branch ends with that reason. A point that leaves the model's range
(`Problem.check`) ends the branch. A step that would leave [p_min, p_max] is replaced by a
Newton solve at the bound, which ends the branch there.
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np

from .problems import Problem


@dataclasses.dataclass
class Point:
    """One point of a branch: the root, its tangent, how it was found, its stability."""

    index: int
    p: float
    x: np.ndarray
    tx: np.ndarray
    tp: float
    ds: float  # the step that reached it (0 for the first)
    newton: list  # relative residuals of the corrector iterates
    linear: list  # relative residuals of its linear solves
    multipliers: dict  # class -> Multipliers
    info: dict  # Problem.describe (amplitude, ...)
    s: float = 0.0  # arclength from the start of the branch
    requested: bool = False  # solved at a parameter value asked for (Settings.at), not a continuation step

    @property
    def moduli(self) -> dict:
        return {c: np.abs(M.values) for c, M in self.multipliers.items()}

    @property
    def n_unstable(self) -> dict:
        return {c: int(np.sum(np.abs(M.values) > 1.0)) for c, M in self.multipliers.items()}

    @property
    def stable(self) -> bool:
        return all(n == 0 for n in self.n_unstable.values())

    def to_dict(self, n_report: int = 6) -> dict:
        mults = {c: [[float(v.real), float(v.imag)] for v in M.values[:n_report]] for c, M in self.multipliers.items()}
        return {
            "index": self.index, "p": float(self.p), "requested": self.requested, "s": float(self.s), "ds": float(self.ds), "tangent_p": float(self.tp),
            **{k: v for k, v in self.info.items()},
            "max_modulus": {c: float(np.max(m)) if len(m) else None for c, m in self.moduli.items()},
            "n_unstable": self.n_unstable, "stable": self.stable, "multipliers": mults,
            "newton_residuals": [float(r) for r in self.newton], "linear_residuals": [float(r) for r in self.linear],
        }


#: The stop reason written for a branch that has none yet: a file read while the branch is computed, or
#: left by a run that was killed, says so (its last stored state is then "last", not "end").
INTERRUPTED = "interrupted: the branch was still being computed (or the run was killed) after its last point"


@dataclasses.dataclass
class Branch:
    """The points of a continued branch, its special points and why it ended."""

    name: str  # the parameter's name
    points: list = dataclasses.field(default_factory=list)
    special: list = dataclasses.field(default_factory=list)  # dicts (bifurcations.locate_*)
    log: list = dataclasses.field(default_factory=list)  # step-control messages
    stop_reason: str = ""
    seconds: float = 0.0
    label: str = "branch"

    @property
    def p(self) -> np.ndarray:
        return np.array([pt.p for pt in self.points])

    @property
    def amplitude(self) -> np.ndarray:
        return np.array([pt.info.get("amplitude", np.nan) for pt in self.points])

    @property
    def stable(self) -> np.ndarray:
        return np.array([pt.stable for pt in self.points])

    def to_dict(self, n_report: int = 6) -> dict:
        return {"label": self.label, "parameter": self.name, "points": [pt.to_dict(n_report) for pt in self.points],
                "special_points": [_public(sp) for sp in self.special], "log": list(self.log),
                "stop_reason": self.stop_reason or INTERRUPTED, "seconds": self.seconds}


def _public(sp: dict) -> dict:
    return {k: v for k, v in sp.items() if not k.startswith("_")}


@dataclasses.dataclass
class Settings:
    """Continuation settings (see `continue_branch`)."""

    ds: float = 0.1
    ds_min: float = 1e-4
    ds_max: float | None = None
    max_steps: int = 100
    tol: float = 1e-10
    max_iter: int = 8
    grow: float = 1.5
    fast_iter: int = 2  # converged in at most this many corrector iterations: lengthen the step
    slow_iter: int = 5  # in at least this many: shorten it
    linear_tol: float = 1e-3  # a linear solve worse than this fails the corrector step
    detect: bool = True
    locate_tol: float = 1e-3  # arclength bracket of a located point
    max_locate: int = 40
    at: tuple = ()  # parameter values where a point is solved for too (as the branch passes them)

    def __post_init__(self):
        for name in ("ds", "ds_min", "tol", "grow", "locate_tol"):
            v = getattr(self, name)
            if not (isinstance(v, (int, float)) and math.isfinite(v) and v > 0):
                raise ValueError(f"{name} = {v!r}: must be a positive finite number")
        if self.ds_max is None:
            self.ds_max = 10 * self.ds
        if not (math.isfinite(self.ds_max) and self.ds_max >= self.ds >= self.ds_min):
            raise ValueError(f"need ds_min <= ds <= ds_max (got {self.ds_min}, {self.ds}, {self.ds_max})")
        self.at = tuple(float(v) for v in self.at)
        if not all(math.isfinite(v) for v in self.at):
            raise ValueError(f"at = {self.at}: give finite parameter values")
        for name in ("max_steps", "max_iter"):
            v = getattr(self, name)
            if isinstance(v, bool) or int(v) != v or v < 1:
                raise ValueError(f"{name} = {v!r}: must be a positive integer")


class CorrectorFailed(RuntimeError):
    """A corrector (or tangent) solve that did not converge; the message says why."""


def arclength_norm(problem: Problem, tx, tp) -> float:
    return math.sqrt(problem.weight * float(np.dot(tx, tx)) + float(tp) ** 2)


def correct(problem: Problem, x0, p0, tx, tp, ds, settings: Settings, p_fixed: float | None = None):
    """Newton from the predictor (x0, p0) + ds t on F = 0, <t, X - X0> = ds (or, with `p_fixed`,
    F = 0 at p = p_fixed). Returns (x, p, residuals, linear residuals); raises CorrectorFailed with
    the reason."""
    x0 = np.asarray(x0, dtype=float)
    tx = np.asarray(tx, dtype=float)
    if p_fixed is None:
        x, p = x0 + ds * tx, float(p0) + ds * tp
        bx, bp = tx, float(tp)
    else:
        x, p = x0.copy(), float(p_fixed)
        bx, bp = np.zeros_like(x0), 1.0
    x = np.asarray(problem.symmetrise(x))
    res, lin = [], []
    for it in range(settings.max_iter + 1):
        r = np.asarray(problem.residual(x, p))
        rel = problem.relative(r, x)
        if not math.isfinite(rel):
            raise CorrectorFailed(f"non-finite residual at iterate {it} ({problem_name(problem)} = {p:.6g})")
        res.append(rel)
        if rel < settings.tol:
            return x, p, res, lin
        if it == settings.max_iter:
            break
        if it >= 2 and rel > 10 * res[-2]:
            raise CorrectorFailed(f"Newton diverges (residual {res[-2]:.2e} -> {rel:.2e})")
        if p_fixed is None:
            h = problem.weight * float(np.dot(bx, x - x0)) + bp * (p - p0) - ds
        else:
            h = p - p_fixed
        dx, dp, lres = problem.solve_bordered(x, p, bx, bp, -r, -h)
        lin.append(lres)
        if not (math.isfinite(lres) and np.all(np.isfinite(dx)) and math.isfinite(dp)):
            raise CorrectorFailed("the bordered linear solve gave non-finite values (singular system?)")
        if lres > settings.linear_tol:
            raise CorrectorFailed(f"the bordered linear solve did not converge (relative residual {lres:.1e})")
        x, p = np.asarray(problem.symmetrise(x + dx)), p + dp
    raise CorrectorFailed(f"no convergence in {settings.max_iter} Newton iterations (residual {res[-1]:.2e}, "
                          f"tolerance {settings.tol:.1e})")


def problem_name(problem) -> str:
    return getattr(problem, "name", "p")


def tangent(problem: Problem, x, p, tx_prev, tp_prev):
    """The unit tangent at a root, bordered by (and oriented along) the previous tangent."""
    n = np.asarray(x).size
    dx, dp, lres = problem.solve_bordered(x, p, tx_prev, tp_prev, np.zeros(n), 1.0)
    dx = np.asarray(problem.symmetrise(dx)) if problem.symmetric else np.asarray(dx)
    nrm = arclength_norm(problem, dx, dp)
    if not math.isfinite(nrm) or nrm == 0:
        raise CorrectorFailed("the tangent system is singular")
    dx, dp = dx / nrm, dp / nrm
    if problem.weight * float(np.dot(dx, tx_prev)) + dp * tp_prev < 0:
        dx, dp = -dx, -dp
    return dx, float(dp), lres


def make_point(problem, index, x, p, tx, tp, ds, res, lin, s, stability=True) -> Point:
    mults = problem.multipliers(x, p) if stability else {}
    return Point(index=index, p=float(p), x=np.asarray(x), tx=np.asarray(tx), tp=float(tp), ds=float(ds),
                 newton=list(res), linear=list(lin), multipliers=mults, info=problem.describe(x, p), s=float(s))
