"""netCDF-4 files of runs (xarray): fields, period averages, probes, every parameter."""

from __future__ import annotations

import os
import tempfile

import jax
import numpy as np
import xarray as xr

from .boundaries import centre_vx, centre_vz
from .diagnostics import centred_fluxes, find_rolls, mean_fields, streamfunction, convection_amplitude, lid_residual


def law_attrs(law) -> dict:
    """The law's name and numbers, flat, for file attributes."""
    name = type(law).__name__
    out = {"law": name}
    for k, v in vars(law).items():
        if isinstance(v, (bool, str)):
            out[f"law_{k}"] = str(v)
        elif np.ndim(v) == 0 and not callable(v):
            try:
                out[f"law_{k}"] = float(v)
            except (TypeError, ValueError):
                pass
    return out


def law_from_attrs(attrs, name="file"):
    """The V0 law stored in a file's attributes (`law`: its class name, `law_<leaf>`: its numbers),
    for any law of the registry `jgran.laws.LAWS`."""
    import dataclasses

    from .laws import LAWS, law_class

    kind = str(attrs.get("law", ""))
    cls = law_class(kind)
    if cls is None:
        raise ValueError(
            f"{name}: law {kind!r} cannot be rebuilt from the file (known: {', '.join(c.__name__ for c in LAWS.values())}; "
            "jgran.laws.register_law adds one); for a FunctionLaw build the Condition with condition_from_dataset(ds, law=...)"
        )
    kwargs = {}
    for f in dataclasses.fields(cls):
        if f"law_{f.name}" in attrs:
            v = attrs[f"law_{f.name}"]
            kwargs[f.name] = (str(v) == "True") if isinstance(f.default, bool) or f.name == "voids" else v
    return cls(**kwargs)


def grid_attrs(grid) -> dict:
    """The grid's shape, spacing, walls, flux limit and scheme, flat, for file attributes."""
    return {
        "nx": grid.nx,
        "nz": grid.nz,
        "dx": float(grid.dx),
        "dz": float(grid.dz),
        "x_boundary": grid.x_boundary,
        "z_boundary": grid.z_boundary,
        "lid_boundary": grid.lid_boundary,
        "flux_limit": "none" if grid.flux_limit is None else grid.flux_limit,
        "scheme": grid.scheme,
        "precision": str(np.asarray(grid.dx).dtype),  # the dtype every array of the run was made in
    }


def grid_from_attrs(a, name="file", scheme=None):
    """The Grid a file's attributes describe (`grid_attrs`; files from before the upwind scheme
    and the slip walls get their defaults: centred, lid as the plate). `scheme` overrides the
    file's (the caller checks that it may)."""
    from .grid import Grid

    for key in ("nx", "nz", "dx"):
        if key not in a:
            raise ValueError(f"{name}: attribute {key!r} missing: not a file written by jgran")
    fl = str(a.get("flux_limit", "none"))
    zb = str(a.get("z_boundary", "no-slip"))
    return Grid(int(a["nx"]), int(a["nz"]), dx=float(a["dx"]), dz=float(a.get("dz", a["dx"])),
                x_boundary=str(a.get("x_boundary", "no-slip")), z_boundary=zb, lid_boundary=str(a.get("lid_boundary", zb)),
                flux_limit=None if fl == "none" else float(fl), scheme=scheme or str(a.get("scheme", "centred")))


def params_attrs(params) -> dict:
    from .params import NUMBERS

    out = {k: float(getattr(params, k)) for k in NUMBERS}
    out.update(law_attrs(params.law))
    return out


def run_dataset(run, average_periods: int = 4, attrs: dict | None = None) -> xr.Dataset:
    """Everything a run computed, as an xarray Dataset.

    Snapshots `rho`, `vx`, `vz` (velocities averaged to cell centres) on
    (t, x, z); the staggered velocities exactly as integrated, `vx_face` on
    (t, x_face, z) and `vz_face` on (t, x, z_face), so a run can be continued;
    period averages `rho_mean`, `jx_mean`, `jz_mean` on (x, z) and the
    streamfunction `psi` on cell corners (x_corner, z_corner).
    """
    grid, sol = run.grid, run.solution
    st = jax.tree_util.tree_map(np.asarray, sol.state)
    vx_c = np.asarray(centre_vx(st.vx, grid))
    vz_c = np.asarray(centre_vz(st.vz))
    mean = mean_fields(run, average_periods)
    psi = streamfunction(mean.jx, grid)
    jx_c, jz_c = centred_fluxes(mean, grid)
    rolls = find_rolls(psi, grid)
    coords = {
        "t": ("t", np.asarray(sol.t)),
        "x": ("x", grid.x_centres()),
        "z": ("z", grid.z_centres()),
        "x_face": ("x_face", grid.x_vx()),
        "z_face": ("z_face", grid.z_faces()[1:-1]),
        "x_corner": ("x_corner", grid.x_faces()),
        "z_corner": ("z_corner", grid.z_faces()),
        "period": ("t", np.asarray(run.config.save_periods)),
    }
    data = {
        "rho": (("t", "x", "z"), st.rho),
        "vx": (("t", "x", "z"), vx_c),
        "vz": (("t", "x", "z"), vz_c),
        "vx_face": (("t", "x_face", "z"), st.vx),
        "vz_face": (("t", "x", "z_face"), st.vz),
        "rho_mean": (("x", "z"), np.asarray(mean.rho)),
        "jx_mean": (("x", "z"), np.asarray(jx_c)),
        "jz_mean": (("x", "z"), np.asarray(jz_c)),
        "psi": (("x_corner", "z_corner"), np.asarray(psi)),
    }
    if run.config.probe is not None:
        coords["probe_t"] = ("probe_t", np.asarray(sol.probe_t))
        for k, v in sol.probe.items():
            data[f"probe_{k}"] = (("probe_t",), np.asarray(v))
    ds = xr.Dataset(data, coords=coords)
    ds["rho"].attrs = {"long_name": "density", "location": "cell centres"}
    ds["psi"].attrs = {"long_name": "streamfunction of the period-averaged mass flux", "convention": "Jx = dpsi/dz, Jz = -dpsi/dx"}
    ds["jx_mean"].attrs = {"long_name": f"x mass flux averaged over the last {average_periods} periods"}
    ds.attrs.update(params_attrs(run.params))
    ds.attrs.update(
        {
            **grid_attrs(grid),
            "method": run.config.method,
            "dt": float(run.dt) if run.dt is not None else "adaptive",
            "periods": run.config.periods,
            "average_periods": average_periods,
            "amplitude": float(convection_amplitude(psi)),
            "n_rolls": len(rolls),
            "lid_residual": float(lid_residual(psi)),
            "probe_cell": "none" if run.config.probe is None else f"{run.config.probe[0]},{run.config.probe[1]}",
            "software": "jgran",
        }
    )
    for k, v in (attrs or {}).items():
        ds.attrs[k] = v if isinstance(v, (int, float, str)) else str(v)
    return ds


def file_mode() -> int:
    """The mode a new file gets from this process's umask (mkstemp's temporary files are 0600)."""
    mask = os.umask(0)
    os.umask(mask)
    return 0o666 & ~mask


def atomic_write(path, write, suffix=".part") -> None:
    """`write(tmp)` to a temporary file beside `path` (folders created), given the umask's mode,
    then renamed onto `path`: a reader never sees half a file, and a failure leaves none."""
    path = os.fspath(path)
    folder = os.path.dirname(os.path.abspath(path))
    os.makedirs(folder, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=os.path.basename(path) + ".", suffix=suffix, dir=folder)
    os.close(fd)
    try:
        write(tmp)
        os.chmod(tmp, file_mode())
        os.replace(tmp, path)
    except BaseException:
        if os.path.exists(tmp):
            os.remove(tmp)
        raise


def write_dataset(ds: xr.Dataset, path) -> None:
    """Write atomically: to a temporary file beside `path`, then rename."""
    atomic_write(path, lambda tmp: ds.to_netcdf(tmp, engine="netcdf4", format="NETCDF4"), suffix=".nc.part")


def write_json(path, obj) -> None:
    """`obj` as indented JSON at `path`, atomically (a temporary file renamed), folders created."""
    import json

    def write(tmp):
        with open(tmp, "w") as f:
            json.dump(obj, f, indent=1)

    atomic_write(path, write)


def open_run(path) -> xr.Dataset:
    """Open a file written by `jgran run` (a clear error if it is not one)."""
    try:
        ds = xr.open_dataset(path, engine="netcdf4")
    except FileNotFoundError:
        raise
    except Exception as e:  # corrupt or not netCDF
        raise ValueError(f"{path}: not a readable netCDF file ({type(e).__name__}: {e})") from None
    missing = [v for v in ("rho", "rho_mean", "psi") if v not in ds]
    if missing:
        raise ValueError(f"{path}: not a jgran run file (missing {', '.join(missing)})")
    return ds
