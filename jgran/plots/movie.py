"""Movies of a bouncing bed: a few forcing periods re-integrated from a saved state, drawn frame by frame.

A run keeps its snapshots at whole periods only (`jgran.integrate.solve.solve` saves at
period ends). A movie needs many frames a period, so `movie_frames` integrates
the periods again from a period-start snapshot, with the run's own method and
steps: the same step times `period_times(0, T, k, steps_per_period)` as the
run, the same solver (`jgran.integrate.solve.SOLVERS`) and the same right-hand side,
so the state at the end of the movie's periods is the run's snapshot there to
rounding. The frames, `frames_per_period` evenly spaced times a period (also
from `period_times`), come from the solver's dense output between steps.

`write_movie` draws them: the density rho as colour (one colour range for the
whole movie), the mass flux rho v as arrows, and the box frame at the plate's
position, to a GIF (Pillow) or an MP4 (ffmpeg), written atomically.
"""

from __future__ import annotations

import dataclasses
import math
import os
import shutil

import diffrax
import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

from ..core import spectral
from ..core.boundaries import centre_vx, centre_vz
from ..core.grid import Grid
from ..core.model import face_fluxes
from ..core.params import Params, check_params
from ..integrate.stepper import diffeqsolve, state_term
from ..integrate.solve import SOLVERS, check_run_numbers, is_batched, period_times, planned_steps
from ..core.state import State, check_state

SUFFIXES = (".gif", ".mp4")
MAX_FRAMES = 20_000  # a movie of more frames is a mistake (and hours of drawing)
ARROWS = 16  # at most this many arrows along each side of the box


def plate_position(params: Params, t):
    """The plate's height z_p(t) in the lab frame (the box frame's offset), in the paper's units (g = 1).

    The model is written in the frame of the plate, where grains feel the effective gravity
    g (-1 + Gamma sin wt) (`Params.forcing`). In that accelerating frame the plate's acceleration
    a_p = d^2 z_p / dt^2 adds an inertial force: -g - a_p = g (-1 + Gamma sin wt), so
    d^2 z_p / dt^2 = -Gamma g sin wt, and its periodic solution with zero mean is

        z_p(t) = (Gamma g / w^2) sin wt = A sin wt,     Gamma = A w^2 / g.

    (The plate is at its highest at wt = pi/2, where it accelerates downward hardest and the
    effective gravity -1 + Gamma points up: that is when a bed with Gamma > 1 takes off.)
    """
    gamma, omega = float(params.gamma), float(params.omega)
    return gamma / omega**2 * np.sin(omega * np.asarray(t, dtype=float))


@dataclasses.dataclass
class MovieFrames:
    """What a movie shows, frame by frame (numpy arrays with the frame axis first).

    **Fields:**

    - `t`: (frames,) times, `frames_per_period` a period from `t0`, the end excluded.
    - `state`: the `State` at each frame (rho, and vx, vz on their faces).
    - `jx`, `jz`: the mass flux rho v at the cell centres (frames, nx, nz).
    - `end`: the `State` at `t0 + periods T`, integrated to the end of the last period
      (the next period start, where the run saved its next snapshot).
    - `start_period`, `periods`, `frames_per_period`, `period`: where the movie sits on the run's clock.
    - `method`, `steps_per_period`: the integration (0 steps: adaptive).
    """

    t: np.ndarray
    state: State
    jx: np.ndarray
    jz: np.ndarray
    end: State
    start_period: int
    periods: int
    frames_per_period: int
    period: float
    method: str
    steps_per_period: int

    @property
    def n_frames(self) -> int:
        return int(self.t.shape[0])


def _count(name, v, least):
    if isinstance(v, bool) or not isinstance(v, (int, np.integer)) or v < least:
        raise ValueError(f"{name} = {v!r}: must be an integer >= {least}")
    return int(v)


def check_movie(path, periods: int = 2, frames_per_period: int = 24, what: str = "movie") -> str:
    """Refuse, before anything is integrated, a movie that cannot be made; returns its suffix.

    The suffix must be `.gif` (Pillow) or `.mp4` (needs `ffmpeg` on PATH);
    `frames_per_period` >= 2 (one frame a period shows the same phase every
    time); `periods` >= 1; the folder must be writable. Raises ValueError (one line,
    naming the file as `what`, e.g. a command's flag).
    """
    from ..files.io import check_writable

    periods = _count("periods", periods, 1)
    fpp = _count("frames_per_period", frames_per_period, 2)
    if periods * fpp > MAX_FRAMES:
        raise ValueError(f"{periods} periods x {fpp} frames is {periods * fpp} frames, more than the {MAX_FRAMES} "
                         "this tool draws: show fewer periods or frames per period")
    suffix = os.path.splitext(os.fspath(path))[1].lower()
    if suffix not in SUFFIXES:
        raise ValueError(f"{what} {path}: unknown format {suffix or '(no suffix)'!r}: name it *.gif or *.mp4")
    if suffix == ".mp4" and shutil.which("ffmpeg") is None:
        raise ValueError(f"{what} {path}: an .mp4 needs ffmpeg on PATH, which is not there: use .gif (written with Pillow)")
    check_writable(path, what)
    return suffix


@eqx.filter_jit
def _integrate(state0, params, grid, method, spp, fpp, periods, start, rtol, atol):
    """Frame times and states, the mass flux at the frames (centres), the end state and diffrax's result."""
    period = params.period
    zero = jnp.zeros((), state0.rho.dtype)  # the run's clock starts at 0; `start` counts its periods
    if grid.spectral_x:  # as `solve`: the periodic spectral scheme evolves the dealiased band
        state0 = spectral.project(state0)
    frame_ts = period_times(zero, period, start * fpp + jnp.arange(periods * fpp), fpp)
    saveat = diffrax.SaveAt(subs=[diffrax.SubSaveAt(ts=frame_ts), diffrax.SubSaveAt(t1=True)])
    if spp > 0:  # the run's own step times, so its steps are taken again
        step_ts = period_times(zero, period, start * spp + jnp.arange(periods * spp + 1), spp)
        args = (params, grid, period / spp)
        t0, t1, dt0 = step_ts[0], step_ts[-1], None
        controller, max_steps = diffrax.StepTo(ts=step_ts), periods * spp
    else:
        args = (params, grid)
        t0, t1, dt0 = period * start, period * (start + periods), period / 64
        controller, max_steps = diffrax.PIDController(rtol=rtol, atol=atol), 1_000_000
    sol = diffeqsolve(
        state_term(method), SOLVERS[method](), t0, t1, dt0, state0, args=args, saveat=saveat,
        stepsize_controller=controller, max_steps=max_steps, throw=False,
    )
    frames = sol.ys[0]
    end = jax.tree_util.tree_map(lambda a: a[-1], sol.ys[1])
    dt = args[2] if len(args) > 2 else None
    jx, jz = jax.vmap(lambda s: face_fluxes(s, grid, dt))(frames)
    return sol.ts[0], frames, centre_vx(jx, grid), centre_vz(jz), end, sol.result


def movie_frames(
    state0: State,
    params: Params,
    grid: Grid,
    t0: float,
    periods: int = 2,
    frames_per_period: int = 24,
    *,
    method: str | None = None,
    steps_per_period: int | None = None,
    rtol: float = 1e-6,
    atol: float = 1e-9,
) -> MovieFrames:
    """Integrate `periods` forcing periods from `state0` at time `t0`, keeping `frames_per_period` frames a period.

    **Arguments:**

    - `state0`, `params`, `grid`: the state at `t0` (a run's snapshot), scalar parameters, the grid.
    - `t0`: the start, a whole number of periods T = 2 pi / w on the run's clock (which starts at 0).
    - `periods`, `frames_per_period`: how many periods to show, and frames in each (>= 2).
    - `method`, `steps_per_period`: the run's (`run.config.method`, `run.config.steps_per_period`;
      a file's `method` attribute and T / `dt`): then the run's steps are taken again and
      `end` equals the run's snapshot at `t0 + periods T` to rounding. `steps_per_period`
      None: chosen afresh from the stability estimate; 0 or method `tsit5`: adaptive steps
      (with `rtol`, `atol`; `end` then agrees with the run to the tolerance only).

    **Returns:** `MovieFrames`. Raises ValueError for bad input (before compiling) and
    RuntimeError if the state goes bad on the way.
    """
    periods = _count("periods", periods, 1)
    fpp = _count("frames_per_period", frames_per_period, 2)
    if is_batched(params):
        raise ValueError("a movie shows one member: give Params with scalar leaves (pick the member first)")
    check_params(params, grid)
    check_state(state0, grid)
    method = check_run_numbers(method, grid)  # the scheme's default when None; a known method the scheme supports
    period = float(2 * np.pi / float(params.omega))
    start = float(t0) / period
    if not (math.isfinite(start) and abs(start - round(start)) <= 1e-9 * max(1.0, abs(start))) or round(start) < 0:
        raise ValueError(f"t0 = {t0!r} is not a whole number of forcing periods (T = {period:.6g}): a movie starts at a "
                         "period's start, where runs save their snapshots")
    start = int(round(start))
    if method == "tsit5":
        if steps_per_period:
            raise ValueError("method tsit5 chooses its own steps; give steps_per_period only with euler, rk3 or ssprk3")
        spp = 0
    elif steps_per_period is None:
        spp, _ = planned_steps(method, params, grid, state0, None, periods)
    else:
        spp = _count("steps_per_period", steps_per_period, 1)
    t, frames, jx, jz, end, result = _integrate(state0, params, grid, method, spp, fpp, periods, jnp.asarray(start),
                                                float(rtol), float(atol))
    host = lambda tree: jax.tree_util.tree_map(np.asarray, tree)  # noqa: E731
    frames, end = host(frames), host(end)
    rho = np.concatenate([frames.rho.ravel(), end.rho.ravel()])
    if not bool(result == diffrax.RESULTS.successful) or not np.all(np.isfinite(rho)) or np.any(rho <= 0):
        raise RuntimeError(f"the movie's re-integration from t = {t0:.6g} went bad (non-finite state, rho <= 0 or the "
                           "solver stopped): the snapshot does not continue with these steps")
    return MovieFrames(t=np.asarray(t), state=frames, jx=np.asarray(jx), jz=np.asarray(jz), end=end, start_period=start,
                       periods=periods, frames_per_period=fpp, period=period, method=method, steps_per_period=spp)


def write_movie(
    path,
    state0: State,
    params: Params,
    grid: Grid,
    t0: float,
    periods: int = 2,
    frames_per_period: int = 24,
    *,
    method: str | None = None,
    steps_per_period: int | None = None,
    fps: float | None = None,
    dpi: int = 80,
    label: str | None = None,
    rtol: float = 1e-6,
    atol: float = 1e-9,
) -> int:
    """Integrate `periods` periods from `state0` at `t0` (`movie_frames`) and write them as a movie at `path`.

    `path` ends in `.gif` (Pillow) or `.mp4` (ffmpeg, which must be on PATH); it is
    checked (`check_movie`) before anything is integrated, and written atomically
    (`jgran.files.io.atomic_write`: a temporary file beside it, renamed). `fps`: frames
    a second (default `frames_per_period`: one forcing period a second). `label`:
    a first title line (default the parameters). The other arguments are
    `movie_frames`'s.

    **Returns:** the number of frames written, `periods * frames_per_period`.
    """
    suffix = check_movie(path, periods, frames_per_period)
    if fps is not None and not (isinstance(fps, (int, float)) and math.isfinite(fps) and fps > 0):
        raise ValueError(f"fps = {fps!r}: must be a positive number")
    frames = movie_frames(state0, params, grid, t0, periods, frames_per_period, method=method,
                          steps_per_period=steps_per_period, rtol=rtol, atol=atol)
    if os.path.isfile(path):  # an older movie of this name would pass for this one if the drawing fails
        os.remove(path)
    try:
        draw_movie(path, frames, params, grid, fps=fps, dpi=dpi, label=label, suffix=suffix)
    except Exception as e:  # noqa: BLE001 - the integrated frames are the result: keep them
        kept = frames_path(path)
        try:
            write_frames(kept, frames, grid)
        except Exception:  # noqa: BLE001
            raise e from None
        raise RuntimeError(f"the movie {path} could not be drawn ({type(e).__name__}: {' '.join(str(e).split())}); "
                           f"its {frames.n_frames} integrated frames are in {kept}") from None
    return frames.n_frames


def frames_path(path) -> str:
    """Where `write_movie` keeps the frames of a movie it could not draw: beside it, `.frames.nc`."""
    return os.path.splitext(os.fspath(path))[0] + ".frames.nc"


def write_frames(path, frames: MovieFrames, grid: Grid) -> None:
    """The frames of a movie as a netCDF file (rho, and the mass flux at the cell centres, on (t, x, z))."""
    import xarray as xr

    from ..files.io import write_dataset

    ds = xr.Dataset(
        {"rho": (("t", "x", "z"), np.asarray(frames.state.rho)), "jx": (("t", "x", "z"), np.asarray(frames.jx)),
         "jz": (("t", "x", "z"), np.asarray(frames.jz))},
        coords={"t": ("t", np.asarray(frames.t)), "x": ("x", grid.x_centres()), "z": ("z", grid.z_centres())},
        attrs={"start_period": frames.start_period, "periods": frames.periods, "frames_per_period": frames.frames_per_period,
               "method": frames.method, "steps_per_period": frames.steps_per_period, "software": "jgran"},
    )
    write_dataset(ds, path)


def draw_movie(path, frames: MovieFrames, params: Params, grid: Grid, *, fps=None, dpi: int = 80, label=None,
               suffix=None) -> None:
    """Draw `frames` to the movie file `path` (.gif or .mp4), atomically. See `write_movie`.

    Long because it builds one animation: the figure, its two panels, the per-frame update and
    the atomic write, which share the artists they update.
    """
    from matplotlib import animation
    from matplotlib.figure import Figure  # not pyplot: no backend is switched, no global figure kept
    from matplotlib.patches import Rectangle

    from ..files.io import atomic_write

    suffix = suffix or os.path.splitext(os.fspath(path))[1].lower()
    fps = frames.frames_per_period if fps is None else fps
    rho = frames.state.rho
    n = frames.n_frames
    lx, lz = float(grid.lx), float(grid.lz)
    amp = float(params.gamma) / float(params.omega) ** 2  # plate amplitude A = Gamma g / w^2
    zp = plate_position(params, frames.t)
    # one colour range and one arrow scale for the whole movie, so that frames compare
    vmin, vmax = float(np.min(rho)), float(np.max(rho))
    if not vmax > vmin:
        vmax = vmin + 1e-9 * max(1.0, abs(vmin))
    speed = np.hypot(frames.jx, frames.jz)
    jmax = float(np.max(speed)) if speed.size else 0.0
    sub = max(1, math.ceil(max(grid.nx, grid.nz) / ARROWS))
    xc, zc = grid.x_centres(), grid.z_centres()
    X, Z = np.meshgrid(xc[sub // 2::sub], zc[sub // 2::sub], indexing="ij")
    pick = (slice(sub // 2, None, sub), slice(sub // 2, None, sub))
    spacing = sub * float(min(grid.dx, grid.dz))
    scale = jmax / (0.9 * spacing) if jmax > 0 else 1.0  # the largest arrow: 0.9 of the arrow spacing

    margin = 0.04 * lz
    y_range = lz + 2 * amp + 2 * margin
    ratio = min(max(1.1 * lx / y_range, 0.3), 4.0)  # the main axes' width over height, at equal aspect
    # the layout in inches, fixed once (no layout engine: each frame is drawn once, and does not jitter)
    main_w = min(4.4 * ratio, 7.0)  # a wide box gets a lower figure, not a wider one
    main_h = main_w / ratio
    fig_w, fig_h = 3.05 + main_w, 1.45 + main_h
    fig = Figure(figsize=(fig_w, fig_h))

    def axes(x, w):  # an axes beside the main one, x and w in inches
        return fig.add_axes((x / fig_w, 0.75 / fig_h, w / fig_w, main_h / fig_h))

    ag, ax, ac = axes(0.8, 0.2), axes(1.8, main_w), axes(1.95 + main_w, 0.2)
    im = ax.imshow(rho[0].T, origin="lower", extent=(0, lx, zp[0], lz + zp[0]), vmin=vmin, vmax=vmax, cmap="viridis",
                   interpolation="nearest", aspect="equal")
    box = Rectangle((0, zp[0]), lx, lz, fill=False, ec="k", lw=1.5)
    ax.add_patch(box)
    (plate,) = ax.plot([-0.03 * lx, 1.03 * lx], [zp[0], zp[0]], color="0.25", lw=4, solid_capstyle="butt")
    ax.axhline(0.0, color="0.5", ls=":", lw=0.8)  # the plate's mean height
    q = ax.quiver(X, Z + zp[0], frames.jx[0][pick], frames.jz[0][pick], angles="xy", scale_units="xy", scale=scale,
                  units="xy", width=0.08 * spacing, color="w", edgecolor="k", linewidth=0.4,  # seen on light and dark
                  pivot="middle")
    ax.set_xlim(-0.05 * lx, 1.05 * lx)
    ax.set_ylim(-amp - margin, lz + amp + margin)
    ax.set_xlabel("x")
    ax.set_ylabel("z (lab frame: the box moves with the plate)", fontsize=9)
    cb = fig.colorbar(im, cax=ac)
    cb.set_label("density ρ (one range for all frames)", fontsize=9)
    # the plate gauge: z_p on its own scale, readable when the amplitude is small beside the box
    ag.plot([0, 0], [-amp, amp], color="0.6", lw=2)
    (dot,) = ag.plot([0], [zp[0]], "o", color="k", ms=7)
    ag.set_xlim(-1, 1)
    ag.set_ylim(-1.25 * amp - 1e-12, 1.25 * amp + 1e-12)
    ag.set_xticks([])
    ag.set_yticks([-amp, 0, amp] if amp > 0 else [0])
    ag.tick_params(labelsize=7)
    ag.set_ylabel(f"plate z_p = A sin ωt,  A = Γ/ω² = {amp:.3g}", fontsize=8)
    head = label or f"Γ = {float(params.gamma):g}, ω = {float(params.omega):g}, {grid.nx} × {grid.nz} cells"
    title = fig.suptitle("", fontsize=10, y=1 - 0.1 / fig_h, va="top")
    arrows = "mass flux ρv (arrows" + (f", one per {sub} × {sub} cells" if sub > 1 else "") + ")"
    fig.text(0.5, 0.1 / fig_h, arrows + (f": the longest is |ρv| = {jmax:.2g}" if jmax > 0 else ": zero"), ha="center",
             va="bottom", fontsize=8)

    def show(k):
        z0 = zp[k]
        im.set_data(rho[k].T)
        im.set_extent((0, lx, z0, lz + z0))
        box.set_y(z0)
        plate.set_ydata([z0, z0])
        q.set_offsets(np.column_stack([X.ravel(), (Z + z0).ravel()]))
        q.set_UVC(frames.jx[k][pick], frames.jz[k][pick])
        dot.set_ydata([z0])
        kf = frames.start_period * frames.frames_per_period + k
        p, r = divmod(kf, frames.frames_per_period)
        # the exact phase r/fpp makes every frame's title differ (Pillow merges identical frames)
        title.set_text(f"{head}\nt = {frames.t[k] / frames.period:.3f} T   (period {p}, phase ωt/2π = "
                       f"{r}/{frames.frames_per_period})")

    if suffix == ".gif":
        writer = animation.PillowWriter(fps=fps)
    else:
        writer = animation.FFMpegWriter(fps=fps, codec="h264")

    def write(tmp):
        with writer.saving(fig, tmp, dpi):
            for k in range(n):
                show(k)
                writer.grab_frame()

    atomic_write(path, write, suffix=".part" + suffix)  # the writers read the format from the suffix: keep it
