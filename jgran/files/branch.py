"""The branch file of `jgran continue` (netCDF-4, xarray): every point of every branch, the
special points with their modes, and the periodic states (rho, vx, vz) at chosen points, so that
a run or another continuation can start from one (`read_branch`).

Dimensions: `point` (all branches one after another; `point_branch` says whose), `branch`,
`symmetry_class` (the union of the branches' classes; NaN where a branch has not that class),
`multiplier` (the leading ones, by decreasing modulus), `special`, `state`, and the grid's `x`,
`z`, `x_face`, `z_face` (the staggered velocities exactly as integrated, as a run file's
`vx_face`, `vz_face`). docs/continuation.md lists the variables.
"""

from __future__ import annotations

import json
import os
from typing import NamedTuple

import numpy as np
import xarray as xr

from ..analysis.continuation.branch import INTERRUPTED
from .io import grid_attrs, grid_from_attrs, json_safe, params_attrs, params_from_attrs, write_dataset

#: the attribute that marks a branch file
KIND = "jgran branch"


def parse_save_states(text: str):
    """`--save-states`: "special" (the special points and each branch's ends), "all" (every point
    too), or "every:K" (every K-th point of each branch too). Returns 0 (special), 1 (all) or K."""
    t = str(text).strip()
    if t == "special":
        return 0
    if t == "all":
        return 1
    if t.startswith("every:"):
        try:
            k = int(t.split(":", 1)[1])
        except ValueError:
            k = 0
        if k >= 1:
            return k
    raise ValueError(f"--save-states {text}: give special, all or every:K (K a positive integer)")


def chosen_states(branches, every: int) -> list[dict]:
    """The states a branch file keeps: each branch's first and last point, its special points and
    (every = K > 0) every K-th point. Each a dict: branch, point (index in the branch, -1 for a
    special point), kind, p, periods, y."""
    out = []
    for b, br in enumerate(branches):
        periods = int(getattr(getattr(br, "problem", None), "periods", 0) or (2 if br.label.startswith("period 2") else 1))
        n = len(br.points)
        for j, pt in enumerate(br.points):
            last = "end" if br.stop_reason else "last"  # a branch without a stop reason was interrupted
            kind = "start" if j == 0 else last if j == n - 1 else "point"
            if kind != "point" or (every and j % every == 0):
                out.append({"branch": b, "point": j, "kind": kind, "p": float(pt.p), "periods": periods,
                            "y": np.asarray(pt.x)})
        for sp in br.special:
            out.append({"branch": b, "point": -1, "kind": sp["kind"], "p": float(sp["p"]), "periods": periods,
                        "y": np.asarray(sp["_x"])})
    return out


def branch_dataset(branches, grid, params, name: str, states: list[dict], attrs: dict | None = None) -> xr.Dataset:
    """The branch file's Dataset from `continue_branch`'s Branch objects (`branches`), the grid,
    the Params of the first point (`name` is the continued number) and `chosen_states`.

    Long because it is the file format itself: one line per variable, kept in one place so the
    writer reads like the format's description (the reader is `read_branch` below).
    """
    from ..analysis.floquet.period_map import unflatten_state

    points = [(b, pt) for b, br in enumerate(branches) for pt in br.points]
    classes = []
    for _, pt in points:
        classes += [c for c in pt.multipliers if c not in classes]
    classes = classes or ["all"]
    k = max([len(M.values) for _, pt in points for M in pt.multipliers.values()] + [1])
    n_pt, n_c = len(points), len(classes)
    mre, mim = np.full((n_pt, n_c, k), np.nan), np.full((n_pt, n_c, k), np.nan)
    mmax, nuns = np.full((n_pt, n_c), np.nan), np.full((n_pt, n_c), -1, dtype=np.int32)
    for i, (_, pt) in enumerate(points):
        for c, M in pt.multipliers.items():
            j, v = classes.index(c), np.asarray(M.values)
            mre[i, j, : v.size], mim[i, j, : v.size] = v.real, v.imag
            mmax[i, j] = np.max(np.abs(v)) if v.size else np.nan
            nuns[i, j] = int(np.sum(np.abs(v) > 1.0))

    def info(key, dtype=float, fill=np.nan):
        return np.asarray([pt.info.get(key, fill) if pt.info.get(key) is not None else fill for _, pt in points], dtype=dtype)

    specials = [(b, sp) for b, br in enumerate(branches) for sp in br.special]

    def sp_num(key, idx=None):
        vals = []
        for _, sp in specials:
            v = sp.get(key)
            vals.append(np.nan if v is None else float(v if idx is None else v[idx]))
        return np.asarray(vals, dtype=float)

    fields = [unflatten_state(np.asarray(s["y"]), grid) for s in states]
    sh = grid.shapes
    data = {
        "point_branch": (("point",), np.asarray([b for b, _ in points], dtype=np.int32)),
        "point_index": (("point",), np.asarray([pt.index for _, pt in points], dtype=np.int32)),
        "p": (("point",), np.asarray([pt.p for _, pt in points], dtype=float)),
        "s": (("point",), np.asarray([pt.s for _, pt in points], dtype=float)),
        "tangent_p": (("point",), np.asarray([pt.tp for _, pt in points], dtype=float)),
        "amplitude": (("point",), info("amplitude")),
        "n_rolls": (("point",), info("n_rolls", np.int32, -1)),
        "lid_residual": (("point",), info("lid_residual")),
        "rho_min": (("point",), info("rho_min")),
        "rho_max": (("point",), info("rho_max")),
        "stable": (("point",), np.asarray([pt.stable for _, pt in points], dtype=np.int8)),
        "requested": (("point",), np.asarray([pt.requested for _, pt in points], dtype=np.int8)),
        "newton_residual": (("point",), np.asarray([pt.newton[-1] if pt.newton else np.nan for _, pt in points])),
        "multiplier_real": (("point", "symmetry_class", "multiplier"), mre),
        "multiplier_imag": (("point", "symmetry_class", "multiplier"), mim),
        "max_modulus": (("point", "symmetry_class"), mmax),
        "n_unstable": (("point", "symmetry_class"), nuns),
        "branch_label": (("branch",), np.asarray([br.label for br in branches], dtype=str)),
        "branch_stop_reason": (("branch",), np.asarray([br.stop_reason or INTERRUPTED for br in branches], dtype=str)),
        "branch_periods": (("branch",), np.asarray([int(getattr(getattr(br, "problem", None), "periods", 0) or
                                                        (2 if br.label.startswith("period 2") else 1))
                                                    for br in branches], dtype=np.int32)),
        "branch_seconds": (("branch",), np.asarray([br.seconds for br in branches], dtype=float)),
        "branch_log": (("branch",), np.asarray([json.dumps(br.log) for br in branches], dtype=str)),
        "special_kind": (("special",), np.asarray([sp["kind"] for _, sp in specials], dtype=str)),
        "special_branch": (("special",), np.asarray([b for b, _ in specials], dtype=np.int32)),
        "special_p": (("special",), sp_num("p")),
        "special_p_low": (("special",), sp_num("p_bracket", 0)),
        "special_p_high": (("special",), sp_num("p_bracket", 1)),
        "special_amplitude": (("special",), sp_num("amplitude")),
        "special_symmetry_class": (("special",), np.asarray([sp.get("symmetry_class", "") for _, sp in specials], dtype=str)),
        "special_multiplier_real": (("special",), np.asarray([np.nan if sp.get("multiplier") is None else sp["multiplier"][0]
                                                              for _, sp in specials], dtype=float)),
        "special_multiplier_imag": (("special",), np.asarray([np.nan if sp.get("multiplier") is None else sp["multiplier"][1]
                                                              for _, sp in specials], dtype=float)),
        "special_modulus": (("special",), sp_num("modulus")),
        "special_mode": (("special",), np.asarray([json.dumps(json_safe(sp.get("mode", {}))) for _, sp in specials], dtype=str)),
        "special_record": (("special",), np.asarray([json.dumps(json_safe(sp, drop_private=True)) for _, sp in specials],
                                                    dtype=str)),
        "state_branch": (("state",), np.asarray([s["branch"] for s in states], dtype=np.int32)),
        "state_point": (("state",), np.asarray([s["point"] for s in states], dtype=np.int32)),
        "state_kind": (("state",), np.asarray([s["kind"] for s in states], dtype=str)),
        "state_p": (("state",), np.asarray([s["p"] for s in states], dtype=float)),
        "state_periods": (("state",), np.asarray([s["periods"] for s in states], dtype=np.int32)),
        "rho": (("state", "x", "z"), np.asarray([np.asarray(f.rho) for f in fields]).reshape(-1, *sh["rho"])),
        "vx_face": (("state", "x_face", "z"), np.asarray([np.asarray(f.vx) for f in fields]).reshape(-1, *sh["vx"])),
        "vz_face": (("state", "x", "z_face"), np.asarray([np.asarray(f.vz) for f in fields]).reshape(-1, *sh["vz"])),
    }
    coords = {"symmetry_class": np.asarray(classes, dtype=str), "x": grid.x_centres(), "z": grid.z_centres(),
              "x_face": grid.x_vx(), "z_face": grid.z_faces()[1:-1]}
    ds = xr.Dataset(data, coords=coords)
    ds["amplitude"].attrs = {"long_name": "max|psi| of the period-averaged mass flux of the periodic state"}
    ds["p"].attrs = {"long_name": f"the continued number {name}"}
    ds["stable"].attrs = {"long_name": "1: no Floquet multiplier with |mu| > 1 (on the zero-mass subspace)"}
    ds["n_rolls"].attrs = {"long_name": "rolls of the mean flow (-1: not computed)"}
    ds["special_record"].attrs = {"long_name": "the located point's whole report (JSON)"}
    ds["rho"].attrs = {"long_name": "density of the periodic state at the phase the period map starts from"}
    ds.attrs.update({"file_kind": KIND, "parameter": name, **grid_attrs(grid), **params_attrs(params)})
    for key, v in (attrs or {}).items():
        ds.attrs[key] = v if isinstance(v, (int, float, str)) else json.dumps(json_safe(v))
    return ds


def write_branch(path, branches, grid, params, name: str, states: list[dict], attrs: dict | None = None) -> None:
    """`branch_dataset` written atomically to `path` (`write_dataset`)."""
    write_dataset(branch_dataset(branches, grid, params, name, states, attrs), path)


class BranchState(NamedTuple):
    """A periodic state from a branch file: the model to run it in and where it sits."""

    grid: object
    params: object  # the branch's Params with the continued number at the state's value
    state: object  # State(rho, vx, vz) on the staggered grid
    p: float
    name: str  # the continued number
    kind: str  # start, end, point or the special point's kind
    branch: str  # its branch's label
    periods: int  # 1, or 2 on a period-2 branch (the state repeats after two periods)


def read_branch(path, point=None):
    """A branch file of `jgran continue`. Without `point`: the whole file (an xarray Dataset,
    loaded). With `point`: the `BranchState` of one stored state, chosen by its index in the
    `state` dimension (an int, or a string of digits) or by its kind ("end", "start", "fold",
    "Neimark-Sacker", ... when only one state has it). A clear ValueError otherwise, listing the
    states there are."""
    path = os.fspath(path)
    try:
        with xr.open_dataset(path, engine="netcdf4") as f:
            ds = f.load()
    except FileNotFoundError:
        raise ValueError(f"{path}: no such file") from None
    except Exception as e:  # noqa: BLE001 - corrupt or not netCDF: one line
        raise ValueError(f"{path}: not a readable netCDF file ({type(e).__name__}: {e})") from None
    if ds.attrs.get("file_kind") != KIND:
        raise ValueError(f"{path}: not a branch file of `jgran continue` (no file_kind = {KIND!r} attribute)")
    if point is None:
        return ds
    n = ds.sizes.get("state", 0)
    kinds = [str(v) for v in ds["state_kind"].values] if n else []
    listing = ", ".join(f"{i}: {k} at {ds.attrs['parameter']} = {float(ds['state_p'].values[i]):.6g}"
                        for i, k in enumerate(kinds)) or "none"
    text = str(point).strip()
    if text.lstrip("-").isdigit():
        i = int(text)
        if not 0 <= i < n:
            raise ValueError(f"{path}:{point}: there are {n} stored states ({listing})")
    else:
        hits = [i for i, k in enumerate(kinds) if k.lower() == text.lower()]
        if len(hits) != 1:
            why = "no state is" if not hits else f"{len(hits)} states are"
            raise ValueError(f"{path}:{point}: {why} of kind {text!r}; give the state's index ({listing})")
        i = hits[0]
    return _state_at(ds, i, path)


def _state_at(ds, i: int, path) -> BranchState:
    import jax.numpy as jnp

    from ..core.params import with_number
    from ..core.state import State

    grid = grid_from_attrs(ds.attrs, path)
    dtype = np.dtype(str(ds.attrs.get("precision", "float64")))
    name = str(ds.attrs["parameter"])
    p = float(ds["state_p"].values[i])
    params = with_number(params_from_attrs(ds.attrs, path), name, p)
    state = State(*(jnp.asarray(ds[v].values[i].astype(dtype)) for v in ("rho", "vx_face", "vz_face")))
    b = int(ds["state_branch"].values[i])
    return BranchState(grid=grid, params=params, state=state, p=p, name=name, kind=str(ds["state_kind"].values[i]),
                       branch=str(ds["branch_label"].values[b]), periods=int(ds["state_periods"].values[i]))
