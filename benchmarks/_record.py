"""What every results file holds: the machine, the versions, the date, the commit, the command, the numbers.

`write(section, part, numbers, command)` puts one record into `benchmarks/results/<section>.json`
(one file per section; a section with several parts keeps one record per part, and a full run of a
part replaces that part's record). `--quick` runs call `write(..., quick=True)`, which writes
to a temporary folder instead, so the committed results only ever hold full runs.
"""
from __future__ import annotations

import datetime
import json
import os
import platform
import re
import subprocess
import sys
import tempfile
from pathlib import Path

HERE = Path(__file__).resolve().parent
ROOT = HERE.parent
RESULTS = HERE / "results"

LOADED_NOTE = ("measured on a 2-core machine shared with other work: read the ratios of side-by-side rows, "
               "not the absolute times (they are not timings to quote)")


def machine() -> dict:
    """The CPU of /proc/cpuinfo (model, family, nominal MHz, the vector flags that matter), cores, memory."""
    out = {"platform": platform.platform(), "machine": platform.machine(), "cores": len(os.sched_getaffinity(0))}
    try:
        text = Path("/proc/cpuinfo").read_text()
        flags = set(re.search(r"flags\s*:\s*(.*)", text).group(1).split())
        out.update(cpu=re.search(r"model name\s*:\s*(.*)", text).group(1).strip(),
                   cpu_family=int(re.search(r"cpu family\s*:\s*(\d+)", text).group(1)),
                   mhz=float(re.search(r"cpu MHz\s*:\s*([\d.]+)", text).group(1)),
                   flags=sorted(f for f in flags if f in {"fma", "avx", "avx2", "avx512f", "avx512dq", "avx512bw",
                                                          "avx512vl", "avx512_bf16", "sse4_2", "f16c"}))
    except (OSError, AttributeError):
        pass
    try:
        kb = int(re.search(r"MemTotal:\s*(\d+)", Path("/proc/meminfo").read_text()).group(1))
        out["memory_gib"] = round(kb / 2**20, 1)
    except (OSError, AttributeError):
        pass
    return out


def versions() -> dict:
    from importlib import metadata

    out = {"python": platform.python_version()}
    for name in ("jax", "jaxlib", "diffrax", "equinox", "numpy", "numba", "py-pde"):
        try:
            out[name] = metadata.version(name)
        except metadata.PackageNotFoundError:
            pass
    return out


def commit() -> str | None:
    try:
        sha = subprocess.run(["git", "-C", str(ROOT), "rev-parse", "--short", "HEAD"], capture_output=True,
                             text=True, check=True).stdout.strip()
        dirty = subprocess.run(["git", "-C", str(ROOT), "status", "--porcelain", "--untracked-files=no"],
                               capture_output=True, text=True).stdout.strip()
        return sha + ("+changes" if dirty else "")
    except (OSError, subprocess.CalledProcessError):
        return None


def load_average() -> list[float]:
    return [round(x, 2) for x in os.getloadavg()]


def command(section: str, argv) -> str:
    return " ".join(["python -m benchmarks", section, *argv])


def path(section: str, quick: bool = False) -> Path:
    folder = Path(tempfile.gettempdir()) / "jgran-benchmarks-quick" if quick else RESULTS
    return folder / f"{section}.json"


def read(section: str) -> dict:
    p = path(section)
    return json.loads(p.read_text()) if p.exists() else {"section": section, "records": []}


def write(section: str, part: str, numbers, argv, quick: bool = False, note: str | None = None,
          load: list | None = None) -> Path:
    """Write one record (replacing the same part's) into the section's results file; returns its path."""
    rec = {"part": part,
           "date": datetime.datetime.now(datetime.timezone.utc).isoformat(timespec="seconds"),
           "commit": commit(), "command": command(section, argv), "machine": machine(), "versions": versions(),
           "load_average": load if load is not None else load_average(), "note": note or LOADED_NOTE,
           "numbers": numbers}
    p = path(section, quick)
    p.parent.mkdir(parents=True, exist_ok=True)
    data = json.loads(p.read_text()) if p.exists() else {"section": section, "records": []}
    data["records"] = [r for r in data["records"] if r.get("part") != part] + [rec]
    p.write_text(json.dumps(data, indent=1, default=str) + "\n")
    print(f"wrote {p}" + (" (quick run: not the committed results)" if quick else ""))
    return p


def worker_cmd(module: str) -> list[str]:
    """`python -m benchmarks.<module>`: how a section starts its own subprocesses (from the repository root)."""
    return [sys.executable, "-m", f"benchmarks.{module}"]


def worker_env(**extra) -> dict:
    env = dict(os.environ, **extra)
    env["PYTHONPATH"] = os.pathsep.join([str(ROOT)] + [p for p in env.get("PYTHONPATH", "").split(os.pathsep) if p])
    return env
