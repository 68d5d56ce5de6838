"""What a sweep returns: `SweepResult` (one entry per member) and `subset`."""

from __future__ import annotations

import dataclasses

import equinox as eqx
import jax
import numpy as np

from ...core.grid import Grid
from ...core.params import Params
from ...core.state import State
from ...integrate.health import (
    FAILED,
    FINISHED,
    STATUS_MEANINGS,
)
from ...integrate.solve import SolverConfig

# --------------------------------------------------------------------------------------------------
# what a sweep returns
# --------------------------------------------------------------------------------------------------


@dataclasses.dataclass
class SweepResult:
    """Per-member results of a sweep; every array has the flat member axis first.

    `shape` is the sweep's own shape (`(n,)`, or `(n1, n2)` for a product);
    `reshape(a)` folds a member axis into it. Members are ordered as
    `np.meshgrid(..., indexing="ij")` orders a product.

    **Fields:**

    - `names`, `axes`: the swept names and, for each, its values along its own
      axis (for a zipped sweep, the member values).
    - `values`: name -> (members,) value of every member.
    - `amplitude`: max |psi| of the mean mass flux over the last
      `average_periods` periods (NaN for failed members).
    - `n_rolls`: number of rolls (`jgran.analysis.diagnostics.count_rolls`; -1 if failed);
      `n_main_rolls`: of those, the main ones (at least `MAIN_FRACTION` of max |psi|).
    - `status`: `FINISHED` (0) or `FAILED` (1); `failed_time` (the first step
      at which the state was bad), `failed_after` (the last time it was known
      good), `failed_cell` (i, j), `reason`.
    - `lid_residual`: periodicity of the averaging window (0 if exactly periodic).
    - `history`: (members, segments) amplitude of each segment's last window;
      `history_periods` the period at which each segment ends.
    - `rho_mean` (members, nx, nz), `jx_mean` (members,) + grid.shapes["vx"], `jz_mean`
      (members, nx, nz-1) on the staggered grid, `psi` (members, nx+1, nz+1).
    - `final_state`: the State at the end, batched (NaN for failed members; their fields and
      amplitude too, while `history` keeps the segments before the failure).
    - `grid`, `params` (every leaf batched), `config` (the segment's; of the finest-stepped
      group where members run in groups of their own step), `dt` and `steps_per_period`
      (members,), `periods`, `average_periods`, `wall_time`, `devices`.
    """

    names: tuple
    axes: dict
    values: dict
    shape: tuple
    amplitude: np.ndarray
    n_rolls: np.ndarray
    status: np.ndarray
    failed_time: np.ndarray
    failed_after: np.ndarray
    failed_cell: np.ndarray
    reason: np.ndarray
    lid_residual: np.ndarray
    history: np.ndarray
    history_periods: np.ndarray
    rho_mean: np.ndarray
    jx_mean: np.ndarray
    jz_mean: np.ndarray
    psi: np.ndarray
    final_state: State
    grid: Grid
    params: Params
    config: SolverConfig
    dt: np.ndarray
    periods: int
    average_periods: int
    wall_time: float
    devices: int
    product: bool = True
    steps_per_period: np.ndarray | None = None
    n_main_rolls: np.ndarray | None = None

    #: The fields with the flat member axis first, named (never guessed from an array's length: a
    #: sweep of 5 members over 5 segments has `history_periods` of length 5 too, which is not per member).
    MEMBER_FIELDS = ("amplitude", "n_rolls", "n_main_rolls", "status", "failed_time", "failed_after", "failed_cell",
                     "reason", "lid_residual", "history", "rho_mean", "jx_mean", "jz_mean", "psi", "dt",
                     "steps_per_period")
    #: The fields along the segment axis (the second axis of `history`).
    SEGMENT_FIELDS = ("history_periods",)

    @property
    def size(self) -> int:
        return int(self.amplitude.shape[0])

    @property
    def ok(self) -> np.ndarray:
        """True for members that finished."""
        return self.status == FINISHED

    def reshape(self, a):
        """Fold the leading member axis of `a` into the sweep's shape."""
        a = np.asarray(a)
        return a.reshape(tuple(self.shape) + a.shape[1:])

    def shape_errors(self) -> list[str]:
        """What disagrees with the named dimensions (member, segment); empty when the result is consistent."""
        errors = []
        for name in self.MEMBER_FIELDS:
            a = getattr(self, name)
            if a is not None and np.shape(a)[:1] != (self.size,):
                errors.append(f"{name} has shape {np.shape(a)}, not {self.size} members first")
        for leaf in jax.tree_util.tree_leaves(self.final_state):
            if np.shape(leaf)[:1] != (self.size,):
                errors.append(f"final_state has a leaf of shape {np.shape(leaf)}, not {self.size} members first")
        n_seg = np.shape(self.history_periods)
        if np.ndim(self.history) != 2 or np.shape(self.history)[1:] != n_seg:
            errors.append(f"history has shape {np.shape(self.history)}, not (members, {n_seg[0] if n_seg else '?'} segments)")
        if int(np.prod(self.shape)) != self.size:
            errors.append(f"shape {self.shape} does not hold {self.size} members")
        return errors

    def save_npz(self, path) -> None:
        """Every per-member array, the swept values and the segment ends in one NumPy .npz file (the
        rescue copy when a sweep file cannot be written)."""
        arrays = {f"value_{n}": np.asarray(v) for n, v in self.values.items()}
        arrays.update({n: np.asarray(getattr(self, n)) for n in self.MEMBER_FIELDS + self.SEGMENT_FIELDS
                       if getattr(self, n) is not None})
        arrays["reason"] = np.asarray([str(r) for r in self.reason])
        arrays.update({f"final_{f}": np.asarray(getattr(self.final_state, f)) for f in ("rho", "vx", "vz")})
        np.savez(path, shape=np.asarray(self.shape), **arrays)

    def member(self, k: int) -> dict:
        """The scalar results of member k, as a dict (values, amplitude, rolls, status...)."""
        out = {name: float(v[k]) for name, v in self.values.items()}
        out.update(
            amplitude=float(self.amplitude[k]),
            n_rolls=int(self.n_rolls[k]),
            status=STATUS_MEANINGS[int(self.status[k])],
            lid_residual=float(self.lid_residual[k]),
        )
        if self.status[k] == FAILED:
            out.update(
                failed_time=float(self.failed_time[k]),
                failed_after=float(self.failed_after[k]),
                failed_cell=tuple(int(c) for c in self.failed_cell[k]),
                reason=str(self.reason[k]),
            )
        return out

    def failures(self) -> list[str]:
        """One line per failed member: values, time, cell, reason."""
        lines = []
        for k in np.nonzero(self.status == FAILED)[0]:
            vals = ", ".join(f"{n} = {float(v[k]):g}" for n, v in self.values.items())
            i, j = self.failed_cell[k]
            lines.append(
                f"member {k} ({vals}) failed at t = {self.failed_time[k]:.6g} (good until t = {self.failed_after[k]:.6g}), "
                f"cell (i, j) = ({i}, {j}): {self.reason[k]}"
            )
        return lines




def subset(result: SweepResult, index) -> SweepResult:
    """The members `index` (indices or a boolean mask) of a sweep, as a one-axis sweep of their own."""
    idx = np.arange(result.size)[np.asarray(index)]
    take = lambda a: np.asarray(a)[idx]  # noqa: E731
    values = {n: take(v) for n, v in result.values.items()}
    fields = {name: take(getattr(result, name)) for name in result.MEMBER_FIELDS if getattr(result, name) is not None}
    return dataclasses.replace(
        result,
        values=values,
        axes=dict(values),
        shape=(idx.size,),
        product=len(values) == 1,
        final_state=jax.tree_util.tree_map(take, result.final_state),
        params=jax.tree_util.tree_map(lambda a: take(a) if eqx.is_array(a) else a, result.params),
        **fields,
    )


def split_value(result: SweepResult, name: str, value: float) -> tuple[SweepResult, SweepResult]:
    """(the sweep without its members at `name` == `value`, those members as a one-axis sweep).

    The rest keeps the sweep's own shape less that value along `name`'s axis (a product stays a
    product), e.g. the Γ = 0 floor members that the CLI adds and takes out again."""
    axis = result.names.index(name)
    along = np.asarray(result.axes[name])
    if not (result.product or len(result.names) == 1):
        raise ValueError("split_value needs a product sweep (a zipped sweep has no axis per name)")
    index = np.arange(result.size).reshape(result.shape)
    keep = np.take(index, np.nonzero(along != value)[0], axis=axis)
    drop = np.take(index, np.nonzero(along == value)[0], axis=axis)
    rest = subset(result, keep.ravel())
    axes = dict(result.axes)
    axes[name] = along[along != value]
    rest = dataclasses.replace(rest, shape=keep.shape, axes=axes, product=result.product)
    return rest, subset(result, drop.ravel())
