"""Reference outputs of the whole pipeline, to compare across a refactor (issue 14's table):

    python docs/scripts/fold_reference.py record OUT_DIR     # on the old commit, then on the new one
    python docs/scripts/fold_reference.py compare OLD_DIR NEW_DIR

Items (each a set of arrays in OUT_DIR/reference.npz):
  run       the default `jgran run` (the paper's Fig. 3 case, 200 periods, 32^2)
  sweep     a small sweep with one member that blows up (8x8, gamma 1,2,40)
  fit       a two-file fit of beta and rho_c (8x8, started off the truth)
  resume    a 6-period run killed after 3 periods' checkpoint and resumed, against one straight run
  floquet   the leading Floquet multipliers at gamma 1.0 and 1.5 (8x8 of size 4)
  reproduce the numbers of `jgran reproduce --fast`

`compare` prints, per item and array, whether it is bitwise equal, else the largest
relative difference.
"""
from __future__ import annotations

import json
import os
import subprocess
import sys

import numpy as np

PY = sys.executable
JG = [PY, "-m", "jgran"]


def sh(args, cwd, check=True):
    r = subprocess.run(args, cwd=cwd, capture_output=True, text=True)
    if check and r.returncode != 0:
        raise SystemExit(f"{' '.join(args)} failed:\n{r.stdout}\n{r.stderr}")
    return r


def nc_arrays(path, prefix, names=None):
    import xarray as xr

    out = {}
    with xr.open_dataset(path) as ds:
        for k in names or ds.data_vars:
            if k in ds and np.issubdtype(ds[k].dtype, np.number):
                out[f"{prefix}/{k}"] = np.asarray(ds[k].values)
    return out


def flat_json(d, prefix):
    out = {}

    def walk(x, key):
        if isinstance(x, dict):
            for k, v in x.items():
                walk(v, f"{key}.{k}")
        elif isinstance(x, (list, tuple)) and x and all(isinstance(v, (int, float)) and not isinstance(v, bool) for v in x):
            out[key] = np.asarray(x, dtype=float)
        elif isinstance(x, (list, tuple)):
            for i, v in enumerate(x):
                walk(v, f"{key}[{i}]")
        elif isinstance(x, (int, float)) and not isinstance(x, bool):
            out[key] = np.asarray(float(x))

    walk(d, prefix)
    return out


def record(out_dir):
    os.makedirs(out_dir, exist_ok=True)
    d = os.path.abspath(out_dir)
    arrays = {}
    # run: the README's main command
    sh(JG + ["run", "--out", "run.nc", "--no-plot"], d)
    arrays.update(nc_arrays(os.path.join(d, "run.nc"), "run"))
    # sweep with a failing member
    sh(JG + ["sweep", "--nx", "8", "--nz", "8", "--gamma", "1,2,40", "--periods", "6", "--average-periods", "2",
             "--out", "sweep.nc", "--no-plot", "--json", "sweep.json"], d)
    arrays.update(nc_arrays(os.path.join(d, "sweep.nc"), "sweep"))
    # fit: two files at the truth beta = 2/3, rho_c = 0.501; started at 0.6, 0.52
    for g in ("1.5", "2.5"):
        sh(JG + ["run", "--nx", "8", "--nz", "8", "--gamma", g, "--periods", "4", "--average-periods", "2",
                 "--out", f"fit_{g}.nc", "--no-plot", "--probe", "none"], d)
    sh(JG + ["fit", "--data", "fit_1.5.nc", "fit_2.5.nc", "--params", "beta,rho_c", "--init", "beta=0.6,rho_c=0.52",
             "--out", "fit.json", "--no-plot", "--quiet"], d)
    with open(os.path.join(d, "fit.json")) as f:
        fitted = json.load(f)
    arrays.update(flat_json({k: fitted[k] for k in ("values", "loss") if k in fitted}, "fit"))
    # checkpoint / resume: a 3-period run leaves a checkpoint, resumed to 6; against a straight 6-period run
    common = ["--nx", "10", "--nz", "10", "--gamma", "2.0", "--average-periods", "1", "--no-plot", "--probe", "none"]
    sh(JG + ["run", *common, "--periods", "6", "--out", "straight.nc"], d)
    kill = (
        "import sys\nfrom jgran import checkpoint as ckm\nfrom jgran.cli import main\nwrite = ckm.write_checkpoint\n"
        "def write_then_stop(path, c):\n    write(path, c)\n    raise KeyboardInterrupt  # as a kill after the first checkpoint\n"
        "ckm.write_checkpoint = write_then_stop\nsys.exit(main(sys.argv[1:]))\n"
    )
    r = sh([PY, "-c", kill, "run", *common, "--periods", "6", "--checkpoint-every", "3", "--out", "pieces.nc"], d, check=False)
    assert os.path.exists(os.path.join(d, "pieces.ckpt.nc")) and not os.path.exists(os.path.join(d, "pieces.nc")), r.stderr
    sh(JG + ["run", "--resume", "pieces.ckpt.nc"], d)
    arrays.update(nc_arrays(os.path.join(d, "straight.nc"), "resume_straight", ["rho", "vx", "vz", "rho_mean", "jx_mean"]))
    arrays.update(nc_arrays(os.path.join(d, "pieces.nc"), "resume_pieces", ["rho", "vx", "vz", "rho_mean", "jx_mean"]))
    # Floquet at two gammas
    code = (
        "import json, numpy as np, jgran\n"
        "from jgran import Grid, Params, initial_state\n"
        "from jgran.analysis.floquet import PeriodMap, find_periodic_state, floquet_multipliers\n"
        "g = Grid(8, 8, dx=4.0); pm = PeriodMap(g, 8); out = {}\n"
        "for G in (1.0, 1.5):\n"
        "    p = Params(gamma=G); y0 = pm.flatten(initial_state(g, noise=0.0))\n"
        "    ps = find_periodic_state(pm, p, y0, spinup_periods=100, symmetrise=True)\n"
        "    m = floquet_multipliers(pm, p, ps.y, k=4, symmetry='all')\n"
        "    mu = np.asarray(m.values)\n"
        "    out[str(G)] = {'abs': sorted(np.abs(mu).tolist())[::-1], 'y': np.asarray(ps.y).tolist()}\n"
        "print(json.dumps(out))\n"
    )
    fl = json.loads(sh([PY, "-c", code], d).stdout.strip().splitlines()[-1])
    for G, v in fl.items():
        arrays[f"floquet/{G}/abs_mu"] = np.asarray(v["abs"])
        arrays[f"floquet/{G}/y"] = np.asarray(v["y"])
    # reproduce --fast numbers
    sh(JG + ["reproduce", "--fast", "--out", "repro"], d)
    with open(os.path.join(d, "repro", "numbers.json")) as f:
        arrays.update(flat_json(json.load(f), "reproduce"))
    np.savez(os.path.join(d, "reference.npz"), **arrays)
    print(f"{len(arrays)} arrays in {os.path.join(d, 'reference.npz')}")


def compare(a_dir, b_dir):
    a = np.load(os.path.join(a_dir, "reference.npz"))
    b = np.load(os.path.join(b_dir, "reference.npz"))
    items = {}
    for k in sorted(set(a.files) | set(b.files)):
        item = k.split("/")[0].split(".")[0]
        st = items.setdefault(item, {"n": 0, "bitwise": 0, "max_rel": 0.0, "missing": []})
        if k not in a.files or k not in b.files:
            st["missing"].append(k)
            continue
        x, y = a[k], b[k]
        st["n"] += 1
        if x.shape != y.shape:
            st["missing"].append(f"{k} (shape {x.shape} vs {y.shape})")
            continue
        if np.array_equal(x, y, equal_nan=True):
            st["bitwise"] += 1
            continue
        den = np.maximum(np.abs(x), np.abs(y))
        scale = np.nanmax(den) if np.isfinite(den).any() and np.nanmax(den) > 0 else 1.0
        rel = float(np.nanmax(np.abs(x - y)) / scale)
        st["max_rel"] = max(st["max_rel"], rel)
    for item, st in items.items():
        verdict = "bitwise" if st["bitwise"] == st["n"] and not st["missing"] else f"max rel diff {st['max_rel']:.2e}"
        print(f"{item:10s} {st['bitwise']}/{st['n']} arrays bitwise; {verdict}" + (f"; missing/changed: {st['missing']}" if st["missing"] else ""))


if __name__ == "__main__":
    if len(sys.argv) == 3 and sys.argv[1] == "record":
        record(sys.argv[2])
    elif len(sys.argv) == 4 and sys.argv[1] == "compare":
        compare(sys.argv[2], sys.argv[3])
    else:
        raise SystemExit(__doc__)
