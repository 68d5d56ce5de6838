"""`jgran sweep --distributed` on one machine: two processes of two CPU devices each (a 4-device
mesh over 2 processes, CPU collectives by gloo, coordinator on localhost) against one process of
four CPU devices running the same members. Process 0 writes the files; they are bitwise the
single-process ones (statuses, failure times and cells of a failing member included); process 1
writes nothing. Run with `pytest -m slow tests/test_distributed.py` (three processes, each compiling).
"""

import json
import os
import socket
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

ROOT = Path(__file__).resolve().parents[1]
TIMEOUT = 300  # s, for all three processes together

# 4 Gammas + the Gamma = 0 floor member: 5 members, padded over 4 devices; Gamma = 40 fails on 8 x 8
SWEEP = ["sweep", "--gamma", "0.5,1.5,2.5,40", "--nx", "8", "--nz", "8", "--periods", "4", "--average-periods", "2",
         "--segments", "2", "--no-progress", "--no-plot", "--out", "sweep.nc"]


def _env(devices):
    env = {k: v for k, v in os.environ.items()
           if not k.startswith(("SLURM_", "OMPI_", "PMI_", "JAX_COORDINATOR", "JAX_LOCAL_DEVICE"))}
    env["PYTHONPATH"] = os.pathsep.join([str(ROOT)] + ([env["PYTHONPATH"]] if env.get("PYTHONPATH") else []))
    env["JAX_PLATFORMS"] = "cpu"
    env["JGRAN_CPU_DEVICES"] = str(devices)
    flags = [f for f in env.get("XLA_FLAGS", "").split() if "xla_force_host_platform_device_count" not in f]
    env["XLA_FLAGS"] = " ".join(flags)  # an XLA_FLAGS device count would override JGRAN_CPU_DEVICES
    no_proxy = ",".join(x for x in (env.get("no_proxy", ""), "localhost,127.0.0.1") if x)
    env["no_proxy"] = env["NO_PROXY"] = no_proxy  # gRPC to the coordinator must not go through a proxy
    env["MPLBACKEND"] = "Agg"
    return env


def _free_port():
    with socket.socket() as s:
        s.bind(("localhost", 0))
        return s.getsockname()[1]


def _start(argv, cwd, devices):
    cwd.mkdir()
    out, err = open(cwd.parent / f"{cwd.name}.out", "w"), open(cwd.parent / f"{cwd.name}.err", "w")
    p = subprocess.Popen([sys.executable, "-m", "jgran.cli", *argv], cwd=cwd, env=_env(devices),
                         stdout=out, stderr=err, stdin=subprocess.DEVNULL)
    out.close(), err.close()
    return p


def _text(tmp_path, name):
    return (tmp_path / f"{name}.out").read_text(), (tmp_path / f"{name}.err").read_text()


@pytest.mark.slow  # 41-58 s at load 4-6 on 2 cores, over a minute under heavier load; needs a free port
def test_two_process_sweep_equals_single_process(tmp_path):
    import xarray as xr

    coordinator = f"localhost:{_free_port()}"
    dist = [*SWEEP, "--distributed", "--coordinator", coordinator, "--num-processes", "2"]
    procs = {}
    try:
        procs["p0"] = _start([*dist, "--process-id", "0"], tmp_path / "p0", 2)
        procs["p1"] = _start([*dist, "--process-id", "1"], tmp_path / "p1", 2)
        procs["single"] = _start(SWEEP, tmp_path / "single", 4)
        deadline = time.monotonic() + TIMEOUT
        codes = {}
        for name, p in procs.items():
            try:
                codes[name] = p.wait(timeout=max(deadline - time.monotonic(), 1))
            except subprocess.TimeoutExpired:
                pytest.fail(f"{name} still running after {TIMEOUT} s: {_text(tmp_path, name)}")
    finally:
        for p in procs.values():  # never leave a process behind (one waits on the other forever)
            if p.poll() is None:
                p.kill()
                p.wait(timeout=30)
    for name, code in codes.items():
        assert code == 0, f"{name} exited {code}: {_text(tmp_path, name)}"

    assert sorted(os.listdir(tmp_path / "p1")) == [], "process 1 wrote files"
    assert "wrote" not in _text(tmp_path, "p1")[0]
    assert sorted(os.listdir(tmp_path / "p0")) == ["sweep.json", "sweep.nc"]
    out0 = _text(tmp_path, "p0")[0]
    assert "on 4 device(s)" in out0 and "1 failed" in out0, out0  # one mesh over both processes' devices

    with xr.open_dataset(tmp_path / "p0" / "sweep.nc") as d, xr.open_dataset(tmp_path / "single" / "sweep.nc") as s:
        d, s = d.load(), s.load()
    assert set(d.variables) == set(s.variables)
    for v in d.variables:  # bitwise: every member, NaNs of the failed one in the same places
        np.testing.assert_array_equal(d[v].values, s[v].values, err_msg=v)
    np.testing.assert_array_equal(d["status"].values, [0, 0, 0, 1])
    assert np.isfinite(d["failed_time"].values[3]) and d["failed_cell_i"].values[3] >= 0
    assert "vacuum" in str(d["failure_reason"].values[3]) or "non-finite" in str(d["failure_reason"].values[3])
    assert _same_attrs(d.attrs, s.attrs)  # settings, floor amplitude, onset analysis

    jd, js = (json.loads((tmp_path / n / "sweep.json").read_text()) for n in ("p0", "single"))
    jd.pop("wall_time_s"), js.pop("wall_time_s")
    assert jd == js
    assert jd["devices"] == 4


def _same_attrs(a, b):
    """Attributes equal but for the wall time (numpy arrays compared by value)."""
    keys = (set(a) | set(b)) - {"wall_time_s"}
    return all(np.array_equal(np.asarray(a.get(k)), np.asarray(b.get(k))) for k in keys)
