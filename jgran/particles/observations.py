"""The observation file: coarse-grained particle fields in the model's units, as a netCDF file that
`jgran fit --data FILE` reads as it reads a run file (`jgran.files.io.open_run`,
`jgran.apps.fit.data.condition_from_dataset`).

Units (docs/particles.md, "Units and mapping"): one model cell is `cell` grain diameters across
(dx = dz = 1 in the file); the model's forcing phase is the grains' (model time t_m = t omega_dem /
omega_model); the model's density is `density_scale` times the area fraction. Hence

    rho      = density_scale * phi
    J_model  = density_scale * J_dem / (cell * d * omega_dem / omega_model)

The model's numbers tau, mu, te and the law in the file are the fit's starting point, not
measurements; gamma is the grains' Gamma; `mean_density` is the data's, so that the model's mass
equals the grains' exactly.
"""

from __future__ import annotations

import math

import numpy as np
import xarray as xr

from .coarse_grain import CoarseFields

DEFAULT_DENSITY_SCALE = 0.501 / 0.82
"""rho_c of the paper's cutoff law over 0.82, about the area fraction of a settled polydisperse bed
of discs (random close packing in 2-D: 0.82-0.84): the locked bed's density is the model's rho_c."""


def face_flux_x(jx_c):
    """Centred x flux -> interior x faces (nx - 1, nz): the mean of the two cells beside each face."""
    return 0.5 * (jx_c[1:] + jx_c[:-1])


def observation_dataset(fields: CoarseFields, *, gamma: float, omega_dem: float, diameter: float = 1.0,
                        density_scale: float = DEFAULT_DENSITY_SCALE, omega_model: float = 1.0,
                        model: dict | None = None, x_boundary: str = "no-slip", experiment: dict | None = None,
                        fit_periods: int = 40, average_periods: int = 4, method: str = "rk3") -> xr.Dataset:
    """An xarray Dataset that `jgran fit --data` reads: the coarse-grained `fields` in model units.

    **Arguments:** `gamma` (the grains' Gamma), `omega_dem` (the plate's angular frequency, grain
    units), `diameter` (the length unit of `fields`: the mean grain diameter), `density_scale`,
    `omega_model` (the model's omega, default 1), `model`: the model's starting numbers (tau, mu,
    te, rho_c, beta; the paper's defaults), `x_boundary` of the model's side walls, `experiment`:
    attributes describing the particle run (stored with a `dem_` prefix), `fit_periods` and
    `average_periods`: how long the fit integrates the model and over how many periods it averages.
    """
    from ..analysis.diagnostics import find_rolls, streamfunction
    from ..core.grid import Grid
    from ..core.laws import CutoffLaw, default_numbers
    from ..core.params import Params
    from ..core.state import initial_state
    from ..files.io import grid_attrs, params_attrs
    from ..integrate.solve import choose_steps_per_period

    if not gamma >= 0:
        raise ValueError(f"gamma = {gamma}: must be >= 0")
    if not (omega_dem > 0 and density_scale > 0 and omega_model > 0 and diameter > 0):
        raise ValueError("omega_dem, omega_model, density_scale and diameter must be > 0")
    if not 1 <= average_periods <= fit_periods:
        raise ValueError(f"average_periods = {average_periods}: between 1 and fit_periods = {fit_periods}")
    g = fields.grid
    if abs(g.dx - g.dz) > 1e-12 * g.dx:
        raise ValueError(f"cells {g.dx} x {g.dz} grain lengths: the observation file needs square cells")
    m = {k: v for k, v in default_numbers(Params).items() if k in ("tau", "mu", "te")}  # the paper's defaults
    m.update({k: v for k, v in default_numbers(CutoffLaw).items() if k in ("rho_c", "beta")})
    m.update(model or {})
    cell = g.dx / diameter  # cell size in grain diameters
    speed_unit = cell * diameter * omega_dem / omega_model  # one model speed unit in grain units
    s = density_scale
    rho = s * fields.phi
    jx, jz = s * fields.jx / speed_unit, s * fields.jz / speed_unit
    grid = Grid(nx=g.nx, nz=g.nz, dx=1.0, x_boundary=x_boundary)
    params = Params(gamma=float(gamma), omega=float(omega_model), tau=m["tau"], mu=m["mu"], te=m["te"],
                    law=CutoffLaw(rho_c=m["rho_c"], beta=m["beta"]))
    state0 = initial_state(grid, float(rho.mean()), 1e-3, 0)
    spp, _ = choose_steps_per_period(method, params, grid, state0)
    psi = np.asarray(streamfunction(face_flux_x(jx), grid))
    rolls = find_rolls(psi, grid)
    K = fields.phi_phase.shape[0]
    phase_c = 0.5 * (fields.phase_edges[1:] + fields.phase_edges[:-1])
    coords = {
        "x": ("x", grid.x_centres()), "z": ("z", grid.z_centres()),
        "x_corner": ("x_corner", grid.x_faces()), "z_corner": ("z_corner", grid.z_faces()),
        "t": ("t", phase_c / omega_model), "phase": ("t", phase_c),
    }
    data = {
        "rho_mean": (("x", "z"), rho),
        "jx_mean": (("x", "z"), jx),
        "jz_mean": (("x", "z"), jz),
        "psi": (("x_corner", "z_corner"), psi),
        # the phase-resolved fields in float32 (7 digits, far below their sampling noise): half the file
        "rho": (("t", "x", "z"), (s * fields.phi_phase).astype(np.float32)),
        "jx_phase": (("t", "x", "z"), (s * fields.jx_phase / speed_unit).astype(np.float32)),
        "jz_phase": (("t", "x", "z"), (s * fields.jz_phase / speed_unit).astype(np.float32)),
        "frames_phase": (("t",), fields.frames_phase),
        "phi_mean": (("x", "z"), fields.phi),
        "temperature": (("x", "z"), fields.temperature / speed_unit**2),
        "temperature_grains": (("x", "z"), fields.temperature),
    }
    ds = xr.Dataset(data, coords=coords)
    ds["rho_mean"].attrs = {"long_name": "density_scale x area fraction, mean over the particle frames"}
    ds["jx_mean"].attrs = {"long_name": "x mass flux (model units), mean over the particle frames, cell centres"}
    ds["rho"].attrs = {"long_name": f"phase-resolved density: {K} bins of the forcing phase over one period (t = phase / omega)"}
    ds["psi"].attrs = {"long_name": "streamfunction of the mean mass flux from the plate up (jx averaged to x faces)",
                       "convention": "Jx = dpsi/dz, Jz = -dpsi/dx"}
    ds["phi_mean"].attrs = {"long_name": "area fraction of grains (exact disc-cell overlaps)"}
    ds["temperature"].attrs = {"long_name": "granular temperature per degree of freedom about the phase-resolved mean flow, model units"}
    ds["temperature_grains"].attrs = {"long_name": "granular temperature, grain units (d g)"}
    ds.attrs.update(params_attrs(params))
    ds.attrs.update(grid_attrs(grid))
    ds.attrs.update({
        "method": method, "dt": 2 * math.pi / omega_model / spp, "periods": int(fit_periods),
        "average_periods": int(average_periods), "mean_density": float(rho.mean()), "noise": 1e-3, "seed": 0,
        "amplitude": float(np.max(np.abs(psi))), "n_rolls": len(rolls),
        "lid_residual": float(np.max(np.abs(psi[:, -1])) / max(float(np.max(np.abs(psi))), 1e-300)),
        "probe_cell": "none", "software": "jgran particles (coarse-grained DEM)",
        "kernel": "exact disc-cell overlap area (each grain's area shared over the cells it covers; outer cells reach to infinity)",
        "frame": "box frame (plate at z = 0), model phase = omega (t - t0) - pi/2",
        "density_scale": float(s), "cell_diameters": float(cell), "omega_dem": float(omega_dem),
        "speed_unit_dem": float(speed_unit), "time_unit_dem": float(omega_model / omega_dem),
        "frames": int(fields.n_frames), "t_first_dem": fields.t_first, "t_last_dem": fields.t_last,
        "grain_area": float(fields.grain_area), "model_numbers": "tau, mu, te and the law are the fit's starting point, not measured",
    })
    for k, v in (experiment or {}).items():
        ds.attrs[f"dem_{k}"] = v if isinstance(v, (int, float, str)) else str(v)
    return ds


def write_observation(ds: xr.Dataset, path) -> None:
    """Write the observation file atomically (`jgran.files.io.write_dataset`)."""
    from ..files.io import write_dataset

    write_dataset(ds, path)
