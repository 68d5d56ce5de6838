"""A LAMMPS particle simulation of the paper's vibrated bed: 2-D discs in a box that moves with the plate.

Grain units (LAMMPS `units lj`): the mean diameter d = 1, g = 1, the mean grain's mass 1 (discs of
areal density 4/pi), so time is in sqrt(d/g) and speed in sqrt(g d). The box (plate, side walls and
lid) moves as one rigid body, z_p(t) = A (1 - cos(omega t)) (LAMMPS's `wiggle`), A = Gamma g / omega^2;
each wall has its own friction (frictionless walls: friction 0). Contacts: `gran/hooke/history`,
normal damping set from the restitution coefficient e (grain-grain with the reduced mass of two mean
grains, grain-wall with one grain's mass), tangential stiffness 2/7 of the normal one.

A run is a series of chunks of whole periods, each with its own dump file and a restart file at its
end: a killed run keeps every chunk it finished (and the frames of the one it was in), and
`run_dem(..., resume=True)` continues from the last restart. The plate is at rest at its lowest point
at every whole period, so a resumed wiggle has the same phase.
"""

from __future__ import annotations

import dataclasses
import glob
import json
import math
import os
import re
import shutil
import subprocess
import sys

import numpy as np

INSTALL_HINT = "no LAMMPS found: pip install 'jgran[dem]' (the lammps and mpich wheels) or apt-get install lammps (the lmp command)"


@dataclasses.dataclass
class DemConfig:
    """Everything a particle run depends on (grain units). `grains` 0: `layers` x grains per row."""

    gamma: float = 2.25
    period: float = 5.0  # forcing period, sqrt(d/g)
    width: float = 40.0  # box width, d
    height: float = 40.0  # plate to lid, d (at rest)
    layers: float = 20.0
    grains: int = 0
    restitution: float = 0.9
    friction: float = 0.5
    wall_friction: float = 0.5
    plate_friction: float = 0.5
    polydispersity: float = 0.1  # radii uniform in [1 - p, 1 + p] x d/2
    seed: int = 1
    periods: int = 200  # vibrated periods recorded
    spinup: int = 20  # vibrated periods before recording
    settle: float = 20.0  # time to settle under gravity before shaking, sqrt(d/g)
    kn: float = 1.0e4  # normal stiffness, m g / d
    dt: float = 1.0e-3
    frames_per_period: int = 20
    chunk_periods: int = 10

    @property
    def omega(self) -> float:
        return 2 * math.pi / self.period

    @property
    def amplitude(self) -> float:
        return self.gamma / self.omega**2

    @property
    def n_grains(self) -> int:
        return int(self.grains) if self.grains else int(round(self.layers * math.floor(self.width)))

    @property
    def steps_per_period(self) -> int:
        return int(round(self.period / self.dt))

    def check(self):
        """Refuse, in one line each, what cannot run."""
        if not (math.isfinite(self.gamma) and self.gamma >= 0):
            raise ValueError(f"--gamma {self.gamma}: Gamma must be >= 0")
        if not (math.isfinite(self.period) and self.period > 0):
            raise ValueError(f"--period {self.period}: the forcing period must be > 0")
        if not 0 < self.restitution <= 1:
            raise ValueError(f"--restitution {self.restitution}: must lie in (0, 1]")
        for name in ("friction", "wall_friction", "plate_friction"):
            v = getattr(self, name)
            if not (math.isfinite(v) and v >= 0):
                raise ValueError(f"--{name.replace('_', '-')} {v}: a friction coefficient must be >= 0")
        if not 0 <= self.polydispersity < 0.5:
            raise ValueError(f"--polydispersity {self.polydispersity}: must lie in [0, 0.5)")
        if self.width < 3:
            raise ValueError(f"--width {self.width}: the box needs at least 3 grain diameters")
        if self.grains < 0 or self.layers < 0:
            raise ValueError("--grains and --layers must be >= 0")
        if self.n_grains < 1:
            raise ValueError("no grains: give --layers or --grains > 0")
        if self.periods < 1 or self.spinup < 0:
            raise ValueError(f"--periods {self.periods}, --spinup {self.spinup}: need periods >= 1, spinup >= 0")
        if self.frames_per_period < 1 or self.steps_per_period % self.frames_per_period:
            raise ValueError(f"frames per period {self.frames_per_period}: must divide the {self.steps_per_period} steps per period")
        if abs(self.steps_per_period * self.dt - self.period) > 1e-9 * self.period:
            raise ValueError(f"dt {self.dt}: a whole number of steps must make one period ({self.period})")
        t_contact = math.pi / math.sqrt(2 * self.kn)
        if self.dt > t_contact / 10:
            raise ValueError(f"dt {self.dt}: above a tenth of the contact time {t_contact:.4g} (stiffness {self.kn:g}); lower dt")
        bed = self.n_grains * math.pi / 4 * (1 + self.polydispersity**2 / 3) / (0.82 * self.width)
        if bed > self.height - 1:
            raise ValueError(f"fill deeper than the box: {self.n_grains} grains settle about {bed:.1f} d deep, the lid is at {self.height:g} d")
        rows = math.ceil(self.n_grains / self.per_row)
        if rows * self.spacing + 1 > self.height:
            raise ValueError(f"{self.n_grains} grains do not fit loosely below the lid at {self.height:g} d to settle; raise --height")

    @property
    def spacing(self) -> float:
        return 1.05 * (1 + self.polydispersity)

    @property
    def per_row(self) -> int:
        return max(1, int(math.floor((self.width - 0.1) / self.spacing)))

    def restitution_damping(self, m_eff):
        """gamma_n (1/time) of a Hooke contact of reduced mass m_eff with restitution e."""
        ln_e = math.log(self.restitution)
        return -2 * ln_e * math.sqrt(self.kn / m_eff) / math.sqrt(math.pi**2 + ln_e**2)

    def meta(self) -> dict:
        out = dataclasses.asdict(self)
        out.update(omega=self.omega, amplitude=self.amplitude, n_grains=self.n_grains, steps_per_period=self.steps_per_period,
                   gamma_n_grain=self.restitution_damping(0.5), gamma_n_wall=self.restitution_damping(1.0),
                   units="lj: d = 1, g = 1, mean grain mass 1 (areal density 4/pi)",
                   plate="z_p(t) = A (1 - cos(omega t)), t = step * dt from the first shaken step")
        return out


def grains(cfg: DemConfig):
    """(x, y, diameter) of the loose starting lattice (seeded radii, rows a little jittered)."""
    rng = np.random.default_rng(cfg.seed)
    n = cfg.n_grains
    d = 1.0 + cfg.polydispersity * rng.uniform(-1, 1, n)
    s, per = cfg.spacing, cfg.per_row
    k = np.arange(n)
    row, col = k // per, k % per
    x0 = 0.5 * (cfg.width - (per - 1) * s)
    x = x0 + col * s + 0.5 * s * (row % 2) * (col < per - 1) + rng.uniform(-0.02, 0.02, n)
    y = 0.5 * s + row * s
    return x, y, d


def data_file(cfg: DemConfig) -> str:
    """A LAMMPS data file (atom_style sphere: id type diameter density x y z) of the starting grains."""
    x, y, d = grains(cfg)
    top = cfg.height + 2 * cfg.amplitude + 2
    lines = ["jgran dem: starting grains", "", f"{cfg.n_grains} atoms", "1 atom types", "",
             f"0 {cfg.width:.10g} xlo xhi", f"-1 {top:.10g} ylo yhi", "-0.5 0.5 zlo zhi", "", "Atoms # sphere", ""]
    lines += [f"{i + 1} 1 {d[i]:.10g} {4 / math.pi:.10g} {x[i]:.10g} {y[i]:.10g} 0" for i in range(cfg.n_grains)]
    return "\n".join(lines) + "\n"


SETUP = """# jgran dem: the vibrated bed of Hong & Yue as 2-D discs (grain units: d = g = 1)
units           lj
dimension       2
atom_style      sphere
boundary        f f p
newton          off
comm_modify     vel yes
{start}
set             type 1 density/disc {areal_density}
neighbor        0.3 bin
neigh_modify    delay 0 every 1 check yes
pair_style      gran/hooke/history {kn} NULL {gn_grain} NULL {friction} 1
pair_coeff      * *
timestep        {dt}
fix             integrate all nve/sphere disc
fix             gravity all gravity 1.0 vector 0 -1 0
fix             plane all enforce2d
"""

SETTLE = """# settle under gravity in the resting box
fix             plate all wall/gran hooke/history {kn} NULL {gn_wall} NULL {plate_friction} 1 yplane 0.0 NULL
fix             sides all wall/gran hooke/history {kn} NULL {gn_wall} NULL {wall_friction} 1 xplane 0.0 {width}
fix             lid all wall/gran hooke/history {kn} NULL {gn_wall} NULL {wall_friction} 1 yplane NULL {height}
run             {settle_steps}
unfix           plate
unfix           sides
unfix           lid
velocity        all set 0.0 0.0 0.0
reset_timestep  0
"""

SHAKE = """# the box (plate, side walls, lid) moves as one: y = A (1 - cos(omega t)), A = {amplitude} (Gamma {gamma}), period {period}
fix             plate all wall/gran hooke/history {kn} NULL {gn_wall} NULL {plate_friction} 1 yplane 0.0 NULL wiggle y {amplitude} {period}
fix             sides all wall/gran hooke/history {kn} NULL {gn_wall} NULL {wall_friction} 1 xplane 0.0 {width} wiggle y {amplitude} {period}
fix             lid all wall/gran hooke/history {kn} NULL {gn_wall} NULL {wall_friction} 1 yplane NULL {height} wiggle y {amplitude} {period}
thermo          {steps_per_period}
thermo_style    custom step time atoms ke
"""

CHUNK_DUMP = """dump            grains all custom {dump_every} {dump} id type x y vx vy radius
dump_modify     grains sort id format float %.6g
run             {steps}
undump          grains
write_restart   {restart}
"""

CHUNK_NODUMP = """run             {steps}
write_restart   {restart}
"""


def template_values(cfg: DemConfig) -> dict:
    return dict(
        kn=f"{cfg.kn:.10g}", gn_grain=f"{cfg.restitution_damping(0.5):.10g}", gn_wall=f"{cfg.restitution_damping(1.0):.10g}",
        friction=f"{cfg.friction:.10g}", wall_friction=f"{cfg.wall_friction:.10g}", plate_friction=f"{cfg.plate_friction:.10g}",
        dt=f"{cfg.dt:.10g}", width=f"{cfg.width:.10g}", height=f"{cfg.height:.10g}", amplitude=f"{cfg.amplitude:.10g}",
        period=f"{cfg.period:.10g}", gamma=f"{cfg.gamma:.10g}", steps_per_period=cfg.steps_per_period,
        settle_steps=int(round(cfg.settle / cfg.dt)), areal_density=f"{4 / math.pi:.10g}",
    )


def chunks(cfg: DemConfig):
    """(index, periods, recorded) of each chunk: spin-up chunks first (not dumped), then recorded ones."""
    out, k = [], 0
    for total, rec in ((cfg.spinup, False), (cfg.periods, True)):
        left = total
        while left > 0:
            n = min(cfg.chunk_periods, left)
            out.append((k, n, rec))
            k += 1
            left -= n
    return out


def chunk_commands(cfg: DemConfig, out: str, k: int, n: int, recorded: bool) -> str:
    steps = n * cfg.steps_per_period
    restart = os.path.join(out, f"restart.{k:04d}")
    if recorded:
        return CHUNK_DUMP.format(dump_every=cfg.steps_per_period // cfg.frames_per_period, steps=steps, restart=restart,
                                 dump=os.path.join(out, f"dump.{k:04d}.txt"))
    return CHUNK_NODUMP.format(steps=steps, restart=restart)


def setup_commands(cfg: DemConfig, out: str, restart: str | None = None) -> str:
    v = template_values(cfg)
    start = f"read_restart    {restart}" if restart else f"read_data       {os.path.join(out, 'grains.data')}"
    text = SETUP.format(start=start, **v)
    if restart is None:
        text += SETTLE.format(**v)
    return text + SHAKE.format(**v)


def find_engine():
    """('python', module) for the lammps wheel, ('lmp', path) for a system binary, or (None, None)."""
    try:
        _preload_mpi()
        import lammps  # noqa: F401

        return "python", lammps
    except (ImportError, OSError):
        pass
    for name in ("lmp", "lmp_serial", "lmp_mpi"):
        path = shutil.which(name)
        if path:
            return "lmp", path
    return None, None


def _preload_mpi():
    """The lammps wheel needs libmpi.so.12, which the mpich wheel puts in <prefix>/lib: load it first."""
    import ctypes

    for base in (sys.prefix, os.path.dirname(os.path.dirname(sys.executable))):
        lib = os.path.join(base, "lib", "libmpi.so.12")
        if os.path.exists(lib):
            ctypes.CDLL(lib, mode=ctypes.RTLD_GLOBAL)
            return


def done_chunks(out: str) -> int:
    """How many chunks finished (their restart file exists)."""
    ks = [int(m.group(1)) for f in glob.glob(os.path.join(out, "restart.*")) if (m := re.search(r"restart\.(\d{4})$", f))]
    return max(ks) + 1 if ks else 0


def dump_files(out: str) -> list[str]:
    return sorted(glob.glob(os.path.join(out, "dump.*.txt")))


def write_inputs(cfg: DemConfig, out: str):
    os.makedirs(out, exist_ok=True)
    with open(os.path.join(out, "grains.data"), "w", encoding="utf-8") as f:
        f.write(data_file(cfg))
    script = setup_commands(cfg, out) + "".join(chunk_commands(cfg, out, k, n, r) for k, n, r in chunks(cfg))
    with open(os.path.join(out, "in.lammps"), "w", encoding="utf-8") as f:
        f.write(script)
    with open(os.path.join(out, "meta.json"), "w", encoding="utf-8") as f:
        json.dump(cfg.meta(), f, indent=1)
    return script


def read_meta(out: str) -> DemConfig:
    path = os.path.join(out, "meta.json")
    if not os.path.isfile(path):
        raise ValueError(f"{out}: no meta.json: not a folder written by jgran dem")
    with open(path, encoding="utf-8") as f:
        m = json.load(f)
    return DemConfig(**{f.name: m[f.name] for f in dataclasses.fields(DemConfig) if f.name in m})


def run_dem(cfg: DemConfig, out: str, resume: bool = False, progress: bool = True, engine=None) -> dict:
    """Run (or resume) the particle simulation into folder `out`; returns {engine, seconds, chunks}.

    Refuses bad input and a missing engine before anything runs.
    """
    import time

    from tqdm import tqdm

    cfg.check()
    kind, eng = engine if engine is not None else find_engine()
    if kind is None:
        raise ValueError(INSTALL_HINT)
    plan = chunks(cfg)
    first = done_chunks(out) if resume else 0
    if not resume and os.path.isdir(out) and (dump_files(out) or done_chunks(out)):
        raise ValueError(f"--out {out}: holds a run already; --resume {out} continues it, or choose another folder")
    if resume and first >= len(plan):
        return {"engine": kind, "seconds": 0.0, "chunks": 0}
    if not resume:
        write_inputs(cfg, out)
    restart = os.path.join(out, f"restart.{first - 1:04d}") if first else None
    t0 = time.perf_counter()
    bar = tqdm(total=sum(n for _, n, _ in plan), initial=sum(n for _, n, _ in plan[:first]), unit="period",
               disable=not progress, desc=f"jgran dem ({kind})")
    log = os.path.join(out, "log.lammps" if not first else f"log.{first:04d}.lammps")
    if kind == "python":
        lmp = eng.lammps(cmdargs=["-log", log, "-screen", "none", "-nocite"])
        try:
            lmp.commands_string(setup_commands(cfg, out, restart))
            for k, n, rec in plan[first:]:
                lmp.commands_string(chunk_commands(cfg, out, k, n, rec))
                bar.update(n)
        finally:
            lmp.close()
    else:
        script = setup_commands(cfg, out, restart) + "".join(
            chunk_commands(cfg, out, k, n, r) + f'print "JGRAN_CHUNK {k} {n}"\n' for k, n, r in plan[first:])
        path = os.path.join(out, "in.resume.lammps" if first else "in.lammps")
        with open(path, "w", encoding="utf-8") as f:
            f.write(script)
        proc = subprocess.Popen([eng, "-in", path, "-log", log, "-nocite"], stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
        tail = []
        for line in proc.stdout:
            tail = (tail + [line])[-20:]
            if line.startswith("JGRAN_CHUNK"):
                bar.update(int(line.split()[2]))
        if proc.wait():
            raise RuntimeError(f"lmp failed (exit {proc.returncode}): {''.join(tail[-5:]).strip()}")
    bar.close()
    return {"engine": f"{kind}: {getattr(eng, '__file__', eng)}", "seconds": time.perf_counter() - t0, "chunks": len(plan) - first}


def load_frames(out: str, cfg: DemConfig | None = None, skip_periods: int = 0):
    """The recorded frames of a run folder (every dump it wrote, a cut-short last frame dropped),
    from `skip_periods` recorded periods on; and the plate's motion."""
    from .coarse_grain import Plate
    from .readers import read_lammps_dump

    cfg = cfg or read_meta(out)
    files = dump_files(out)
    if not files:
        raise ValueError(f"{out}: no dump files (dump.NNNN.txt): nothing recorded yet")
    t_min = (cfg.spinup + skip_periods) * cfg.period
    frames = read_lammps_dump(files, cfg.dt, vertical="y", t_min=t_min)
    t_end = (cfg.spinup + cfg.periods) * cfg.period  # the last frame is the first phase again: left out
    frames = frames.select(frames.t < t_end - 0.5 * cfg.dt)
    if frames.n_frames == 0:
        raise ValueError(f"{out}: no recorded frame after the first {skip_periods} recorded periods")
    return frames, Plate(cfg.amplitude, cfg.omega)
