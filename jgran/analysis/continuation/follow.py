"""Following a branch: `continue_branch` (the pseudo-arclength loop of `branch.py`'s predictor and
corrector, with detection and location of bifurcation points by `bifurcations.py` between points)
and `switch_branch` (onto the branch that leaves a located pitchfork or period doubling).

These two sit above both `branch.py` and `bifurcations.py` (each calls into both), so that neither
of those imports the other in a circle.
"""

from __future__ import annotations

import math
import time
from typing import Callable

import numpy as np

from .bifurcations import SHORT_NAMES, detect_and_locate
from .branch import (
    Branch,
    CorrectorFailed,
    Settings,
    arclength_norm,
    correct,
    make_point,
    problem_name,
    tangent,
)
from .problems import Problem


#: A step that ends closer to the bound than this fraction of its own length goes on to the bound
#: (rather than leaving a last point a sliver from it, e.g. tau = 1.39903 and then 1.4).
NEAR_BOUND = 0.25


def continue_branch(problem: Problem, x0, p0: float, stop: float, *, settings: Settings | None = None,
                    p_bounds: tuple | None = None, first_tangent: tuple | None = None,
                    on_point: Callable | None = None, label: str = "branch", **kw) -> Branch:
    """Continue the branch of roots of `problem` from (x0, p0) towards p = `stop`.

    `x0` need not be a root: it is first corrected at p = p0 (Newton at fixed p), unless
    `first_tangent` = (tx, tp) is given (branch switching: x0 is then the bifurcation point and
    the first step goes along that direction). The branch ends at a parameter bound
    (`p_bounds`, by default [min(p0, stop), max(p0, stop)]), after `settings.max_steps` steps,
    when the step falls below `ds_min` (the corrector's reason is given), or when a point leaves
    the model's range. `on_point(branch)` is called after every point and every special point
    (write the file there: nothing computed is lost). Keyword arguments build the `Settings`.

    Returns a `Branch`; `branch.special` lists the located bifurcation points.
    """
    if settings is None:
        settings = Settings(**kw)
    elif kw:
        raise TypeError("give either settings or keyword settings, not both")
    if not math.isfinite(p0) or not math.isfinite(stop) or stop == p0:
        raise ValueError(f"start {p0} and stop {stop}: give two different finite values")
    lo, hi = p_bounds if p_bounds is not None else (min(p0, stop), max(p0, stop))
    branch = Branch(name=problem_name(problem), label=label)
    t_start = time.perf_counter()

    def emit():
        branch.seconds = time.perf_counter() - t_start
        if on_point is not None:
            on_point(branch)

    direction = 1.0 if stop > p0 else -1.0
    n = np.asarray(x0).size
    try:
        if first_tangent is None:
            x, p, res, lin = correct(problem, x0, p0, np.zeros(n), 1.0, 0.0, settings, p_fixed=p0)
            tx, tp, tl = tangent(problem, x, p, np.zeros(n), direction)
        else:
            x, p = np.asarray(x0, dtype=float), float(p0)
            res, lin = [problem.relative_residual(x, p)], []
            tx, tp = np.asarray(first_tangent[0], dtype=float), float(first_tangent[1])
            nrm = arclength_norm(problem, tx, tp)
            tx, tp, tl = tx / nrm, tp / nrm, 0.0
    except CorrectorFailed as e:
        branch.stop_reason = f"no root at the start ({problem_name(problem)} = {p0:g}): {e}"
        emit()
        return branch
    reason = problem.check(x, p)
    if reason:
        branch.stop_reason = f"the start is outside the model's range: {reason}"
        emit()
        return branch
    reason = problem.step_check(x, p)
    if reason:
        branch.stop_reason = f"the start is not computable with this step: {reason}"
        emit()
        return branch
    branch.points.append(make_point(problem, 0, x, p, tx, tp, 0.0, res, lin + [tl], 0.0))
    emit()
    ds = settings.ds
    steps = 0

    def halve(note: str, stop_reason: str) -> bool:
        """Halve the step after a failure (logged); True, with the branch's stop reason set, below ds_min."""
        nonlocal ds
        ds /= 2
        branch.log.append(f"{note}; step halved to {ds:.3g}")
        if ds < settings.ds_min:
            branch.stop_reason = stop_reason
            return True
        return False

    while True:
        if steps >= settings.max_steps:
            branch.stop_reason = f"max_steps = {settings.max_steps} reached"
            break
        A = branch.points[-1]
        try:
            x, p, res, lin = correct(problem, A.x, A.p, A.tx, A.tp, ds, settings)
        except CorrectorFailed as e:
            msg = f"step {steps + 1} at {branch.name} = {A.p:.6g}, ds = {ds:.3g}: corrector failed ({e})"
            ds /= 2
            if ds < settings.ds_min:
                branch.log.append(msg + "; step below ds_min")
                branch.stop_reason = f"the step fell below ds_min = {settings.ds_min:g} at {branch.name} = {A.p:.6g}: {e}"
                break
            branch.log.append(msg + f"; step halved to {ds:.3g}")
            continue
        at_bound = None
        ahead = hi if p > A.p else lo  # the bound the step moves towards
        # past a bound, or so close to it that the next point would nearly repeat it: land on the bound
        near = ahead != A.p and abs(ahead - p) < NEAR_BOUND * abs(p - A.p)
        if p > hi or p < lo or near:
            at_bound = hi if p > hi else lo if p < lo else ahead
            try:
                x, p, res, lin = correct(problem, x, p, A.tx, A.tp, 0.0, settings, p_fixed=at_bound)
            except CorrectorFailed as e:
                if halve(f"Newton at the bound {at_bound:g} failed ({e})",
                         f"the step fell below ds_min at the bound {at_bound:g}: {e}"):
                    break
                continue
        reason = problem.check(x, p)
        if reason:
            branch.stop_reason = f"the branch leaves the model's range: {reason}"
            break
        reason = problem.step_check(x, p)  # the fixed step must be stable at every point of the branch
        if reason:
            branch.stop_reason = reason
            break
        try:
            tx, tp, tl = tangent(problem, x, p, A.tx, A.tp)
        except CorrectorFailed as e:
            if halve(f"tangent at {branch.name} = {p:.6g} failed ({e})", f"the step fell below ds_min: {e}"):
                break
            continue
        # the step along A's tangent (= ds, or less where the point was moved onto a bound)
        s_step = ds if at_bound is None else problem.weight * float(np.dot(A.tx, x - A.x)) + A.tp * (p - A.p)
        B = make_point(problem, len(branch.points), x, p, tx, tp, s_step, res, lin + [tl], A.s + s_step)
        steps += 1
        iters = len(res) - 1
        # (after a branch switch the first point is the bifurcation itself, with |mu| = 1: no test there)
        if settings.detect and s_step > 0 and not (first_tangent is not None and A.index == 0):
            found = detect_and_locate(problem, A, B, s_step, settings)
            branch.special.extend(found)
        for v in sorted((v for v in settings.at if min(A.p, B.p) < v < max(A.p, B.p)), reverse=B.p < A.p):
            try:  # Newton at p = v from the secant's guess; its tangent bordered by A's
                w = (v - A.p) / (B.p - A.p)
                xv, pv, rv, lv = correct(problem, (1 - w) * A.x + w * B.x, v, A.tx, A.tp, 0.0, settings, p_fixed=v)
                tvx, tvp, tvl = tangent(problem, xv, pv, A.tx, A.tp)
            except CorrectorFailed as e:
                branch.log.append(f"the point at {branch.name} = {v:g} was not found ({e})")
                continue
            pv_point = make_point(problem, len(branch.points), xv, pv, tvx, tvp, 0.0, rv, lv + [tvl],
                                  A.s + w * s_step)
            pv_point.requested = True
            branch.points.append(pv_point)
            emit()
        B.index = len(branch.points)
        branch.points.append(B)
        emit()
        if at_bound is not None:
            branch.stop_reason = f"reached the bound {branch.name} = {at_bound:g}"
            break
        if iters <= settings.fast_iter:
            ds = min(ds * settings.grow, settings.ds_max)
        elif iters >= settings.slow_iter:
            ds = max(ds / settings.grow, settings.ds_min)
    emit()
    return branch


def switch_branch(problem: Problem, special: dict, stop: float, *, ds: float | None = None,
                  settings: Settings | None = None, label: str | None = None, p_bounds: tuple | None = None,
                  on_point=None, **kw):
    """Continue the branch that bifurcates at a located pitchfork (the asymmetric branch, without
    the mirror symmetry) or period doubling (the period-2 branch: shooting over two periods),
    starting from the point along its critical mode.

    The new branch starts at the bifurcation point and its first step goes along the mode
    (tangent (v, 0)); `p_bounds` default to [min(p, stop), max(p, stop)] (give wider ones for a
    subcritical branch, which turns back). Returns the new `Branch`; its problem is
    `branch.problem`.
    """
    kind = special["kind"]
    if kind not in ("pitchfork", "period doubling", "branch point"):
        raise ValueError(f"cannot switch branches at a {kind}: only at a pitchfork, a period doubling or a +1 branch point")
    if "_vector" not in special:
        raise ValueError("the special point has no critical mode (multipliers were not computed)")
    cls = special["symmetry_class"]
    keep_symmetry = problem.symmetric and cls == "symmetric"
    new = problem.variant(symmetric=keep_symmetry, periods=problem.periods * (2 if kind == "period doubling" else 1))
    v = np.real(np.asarray(special["_vector"]))
    v = v / math.sqrt(new.weight * float(np.dot(v, v)))
    settings = settings or Settings(**({"ds": ds} if ds is not None else {}), **kw)
    x0, p0 = np.asarray(special["_x"]), float(special["p"])
    br = continue_branch(new, x0, p0, stop, settings=settings, first_tangent=(v, 0.0),
                         p_bounds=p_bounds, on_point=on_point,
                         label=label or f"{'period 2' if kind == 'period doubling' else 'asymmetric'} from the "
                         f"{SHORT_NAMES[kind]} at {p0:.5g}")
    br.problem = new
    return br
