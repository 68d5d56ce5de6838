"""Readers of particle data into `Frames`: LAMMPS text dumps and plain tables (npz, CSV).

LAMMPS (`dump custom N FILE id type x y vx vy radius`, any order, more columns allowed): a 2-D
LAMMPS run lies in the x-y plane with gravity along -y, so `vertical="y"` (the default) reads
LAMMPS's y as the model's z and vy as vz; `vertical="z"` reads z, vz (a 3-D code's x-z slab).
The radius comes from `radius` or `diameter`, else from `radius=` (one value for all grains).
Time is TIMESTEP x `dt`. A last frame cut short (a killed run) is dropped, with a note.

Tables (one row per grain and frame): columns `t, x, z, vx, vz` and `radius` (or `r`, or
`diameter`), as arrays of an .npz or the header of a .csv.
"""

from __future__ import annotations

import os
import warnings

import numpy as np

from .coarse_grain import Frames

TABLE_COLUMNS = ("t", "x", "z", "vx", "vz")


def _radius_of(cols: dict, n, radius, source):
    if "radius" in cols:
        return np.asarray(cols["radius"], float)
    if "r" in cols:
        return np.asarray(cols["r"], float)
    if "diameter" in cols:
        return 0.5 * np.asarray(cols["diameter"], float)
    if radius is None:
        raise ValueError(f"{source}: no radius column (radius, r or diameter); give radius= for equal grains")
    return np.full(n, float(radius))


def _check_file(path):
    if os.path.isdir(path):
        raise ValueError(f"{path}: is a folder; give a file")
    if not os.path.isfile(path):
        raise ValueError(f"{path}: no such file")
    if os.path.getsize(path) == 0:
        raise ValueError(f"{path}: empty file")


def read_table(path, radius=None) -> Frames:
    """A plain table (.npz arrays or .csv with a header) of t, x, z, vx, vz[, radius] -> `Frames`."""
    path = os.fspath(path)
    _check_file(path)
    if path.endswith(".npz"):
        with np.load(path) as f:
            cols = {k: np.asarray(f[k]).ravel() for k in f.files}
    elif path.endswith(".csv") or path.endswith(".txt"):
        with open(path, encoding="utf-8") as f:
            header = f.readline().strip().lstrip("#").strip()
        names = [h.strip() for h in header.replace(";", ",").split(",")]
        with open(path, encoding="utf-8") as f:
            if not any(line.strip() for line in list(f)[1:]):
                raise ValueError(f"{path}: a header but no rows")
        try:
            data = np.loadtxt(path, delimiter=",", skiprows=1, ndmin=2)
        except ValueError as e:
            raise ValueError(f"{path}: not a table of numbers after its header ({e})") from None
        if data.size == 0:
            raise ValueError(f"{path}: a header but no rows")
        if data.shape[1] != len(names):
            raise ValueError(f"{path}: {len(names)} names in the header, {data.shape[1]} columns of numbers")
        cols = {n: data[:, i] for i, n in enumerate(names)}
    else:
        raise ValueError(f"{path}: a table must be .npz or .csv")
    missing = [c for c in TABLE_COLUMNS if c not in cols]
    if missing:
        raise ValueError(f"{path}: missing column(s) {', '.join(missing)} (need t, x, z, vx, vz and radius, r or diameter)")
    n = cols["t"].size
    r = _radius_of(cols, n, radius, path)
    return Frames.from_table(cols["t"], cols["x"], cols["z"], cols["vx"], cols["vz"], r, source=path)


def read_lammps_dump(paths, dt: float, vertical: str = "y", radius=None, t_min: float | None = None) -> Frames:
    """One or more LAMMPS text dumps (in time order) -> `Frames`; frames before `t_min` are skipped,
    and a frame whose TIMESTEP repeats an earlier one (a resumed run) is kept once."""
    if vertical not in ("y", "z"):
        raise ValueError(f"vertical = {vertical!r}: 'y' (a 2-D LAMMPS run) or 'z'")
    if not dt > 0:
        raise ValueError(f"dt = {dt}: the LAMMPS timestep must be > 0")
    if isinstance(paths, (str, os.PathLike)):
        paths = [paths]
    ts, starts, cols = [], [0], {k: [] for k in ("x", "z", "vx", "vz", "r")}
    seen = set()
    for path in paths:
        path = os.fspath(path)
        _check_file(path)
        for step, names, rows in _dump_frames(path):
            t = step * dt
            if step in seen or (t_min is not None and t < t_min - 1e-9 * dt):
                continue
            seen.add(step)
            c = {n: rows[:, i] for i, n in enumerate(names)}
            need = ["x", vertical, "vx", "v" + vertical]
            missing = [n for n in need if n not in c]
            if missing:
                raise ValueError(f"{path}: dump without column(s) {', '.join(missing)} (need x {vertical} vx v{vertical} radius: "
                                 f"dump custom N FILE id type x {vertical} vx v{vertical} radius)")
            if "id" in c:  # the grains in id order, so frames line up grain by grain
                order = np.argsort(c["id"], kind="stable")
                c = {k: v[order] for k, v in c.items()}
            ts.append(t)
            cols["x"].append(c["x"])
            cols["z"].append(c[vertical])
            cols["vx"].append(c["vx"])
            cols["vz"].append(c["v" + vertical])
            cols["r"].append(_radius_of(c, len(c["x"]), radius, path))
            starts.append(starts[-1] + len(c["x"]))
    if not ts:
        where = ", ".join(map(os.fspath, paths))
        raise ValueError(f"{where}: no complete frame" + ("" if t_min is None else f" at t >= {t_min:g}"))
    order = np.argsort(ts, kind="stable")
    if np.any(np.diff(order) != 1):
        raise ValueError("dump frames are not in time order: give the files in the order they were written")
    flat = {k: np.concatenate(v) for k, v in cols.items()}
    return Frames(np.asarray(ts), np.asarray(starts), flat["x"], flat["z"], flat["vx"], flat["vz"], flat["r"],
                  source=", ".join(map(os.fspath, paths)))


def _dump_frames(path):
    """(timestep, column names, rows) of each complete frame of a LAMMPS text dump."""
    with open(path, encoding="utf-8", errors="replace") as f:
        lines = f.read().split("\n")
    i, n = 0, len(lines)
    found = False
    while i < n:
        if not lines[i].startswith("ITEM: TIMESTEP"):
            if lines[i].strip():
                if not found:
                    raise ValueError(f"{path}: not a LAMMPS text dump (line {i + 1} is not 'ITEM: TIMESTEP')")
            i += 1
            continue
        found = True
        try:
            step = int(lines[i + 1])
            assert lines[i + 2].startswith("ITEM: NUMBER OF ATOMS")
            count = int(lines[i + 3])
            j = i + 4
            while not lines[j].startswith("ITEM: ATOMS"):
                j += 1
            names = lines[j].split()[2:]
            block = lines[j + 1: j + 1 + count]
            if len(block) < count or (count and len(block[-1].split()) < len(names)):
                raise IndexError
            rows = np.array([ln.split() for ln in block], dtype=float).reshape(count, len(names))
        except (IndexError, AssertionError, ValueError):
            warnings.warn(f"{path}: the frame at line {i + 1} is incomplete (a killed run?): read up to it", stacklevel=3)
            return
        yield step, names, rows
        i = j + 1 + count
    if not found:
        raise ValueError(f"{path}: not a LAMMPS text dump (no 'ITEM: TIMESTEP')")
