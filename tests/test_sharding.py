"""A sweep split over 4 (forced host) devices equals the one-device sweep; so does solve_batch
split over 2 (`jgran.use_cpu_cores`).

Runs in subprocesses: the device count is fixed when JAX starts, by
XLA_FLAGS=--xla_force_host_platform_device_count=4 or jax_num_cpu_devices.
"""

import json
import os
import subprocess
import sys
import textwrap

SCRIPT = textwrap.dedent(
    """
    import json
    import jax
    import numpy as np
    from jgran import Grid, Params
    from jgran.apps.sweep import FAILED, sweep

    assert len(jax.devices()) == 4, jax.devices()
    grid = Grid(12, 12)
    # 6 members (padded to 8 = 2 per device); T = 40 members blow up at this step
    values = {"gamma": [0.5, 1.5, 2.5], "te": [2.0, 40.0]}
    # locate_failures=False: the step-by-step re-run of a failed member is single-device (tested in test_sweep)
    kw = dict(periods=4, average_periods=2, segments=2, steps_per_period=26, progress=False, locate_failures=False)
    a = sweep(grid, Params(), values, **kw)
    b = sweep(grid, Params(), values, devices=jax.devices()[:1], **kw)
    out = {"devices": [a.devices, b.devices], "status": [a.status.tolist(), b.status.tolist()]}
    for name in ("amplitude", "psi", "rho_mean", "jx_mean", "jz_mean", "history", "failed_time", "failed_after"):
        x, y = np.asarray(getattr(a, name)), np.asarray(getattr(b, name))
        out[name] = {
            "bitwise": bool(np.array_equal(x, y, equal_nan=True)),
            "max_abs": float(np.nanmax(np.abs(x - y))) if np.isfinite(x).any() else 0.0,
            "scale": float(np.nanmax(np.abs(y))) if np.isfinite(y).any() else 0.0,
            "nan_same": bool(np.array_equal(np.isnan(x), np.isnan(y))),
        }
    for f in ("rho", "vx", "vz"):
        x, y = getattr(a.final_state, f), getattr(b.final_state, f)
        ok = a.status == 0
        out["final_" + f] = {"bitwise": bool(np.array_equal(x[ok], y[ok])), "max_abs": float(np.max(np.abs(x[ok] - y[ok]))),
                             "scale": float(np.max(np.abs(y[ok]))), "nan_same": True}
    out["cells"] = [a.failed_cell.tolist(), b.failed_cell.tolist()]
    print("RESULT " + json.dumps(out))
    """
)


BATCH_SCRIPT = textwrap.dedent(
    """
    import json
    import jgran
    jgran.use_cpu_cores(2)
    import jax
    import jax.numpy as jnp
    import numpy as np
    from jgran import Grid, Params, initial_state
    from jgran import SolverConfig, solve_batch

    assert len(jax.devices()) == 2, jax.devices()
    grid = Grid(10, 10)
    s0 = initial_state(grid, noise=1e-2, seed=2)
    cfg = SolverConfig(method="rk3", periods=2, steps_per_period=26, save_periods=(0, 1, 2), probe=(3, 4), probe_per_period=8)
    out = {}
    for label, params, lanes in (("lanes", Params(gamma=jnp.linspace(0.5, 3.0, 6)), True),  # 3 a device: vmap by default
                                 ("vmap", Params(gamma=jnp.linspace(0.5, 3.0, 6), omega=jnp.linspace(0.9, 1.1, 6)), None),
                                 ("odd batch", Params(gamma=jnp.linspace(0.5, 3.0, 5)), None)):
        a = solve_batch(s0, params, grid, cfg, lanes=lanes, devices=jax.local_devices())
        b = solve_batch(s0, params, grid, cfg, lanes=lanes)
        la, lb = jax.tree_util.tree_leaves(a), jax.tree_util.tree_leaves(b)
        out[label] = {"bitwise": all(np.array_equal(np.asarray(x), np.asarray(y)) for x, y in zip(la, lb)),
                      "leaves": len(la), "shape": list(a.state.rho.shape),
                      "split": [str(d) for d in a.state.rho.sharding.device_set]}
    print("RESULT " + json.dumps(out))
    """
)


def _run(script, env_extra):
    env = dict(os.environ)
    env.update(env_extra(env))
    env["JAX_PLATFORMS"] = "cpu"
    root = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
    env["PYTHONPATH"] = root + os.pathsep + env.get("PYTHONPATH", "")
    proc = subprocess.run([sys.executable, "-c", script], env=env, capture_output=True, text=True, timeout=600, cwd=root)
    assert proc.returncode == 0, proc.stderr[-4000:]
    line = [ln for ln in proc.stdout.splitlines() if ln.startswith("RESULT ")][-1]
    return json.loads(line[len("RESULT "):])


def test_solve_batch_split_over_two_cpu_devices_is_bitwise_one_device():
    out = _run(BATCH_SCRIPT, lambda env: {})
    for label in ("lanes", "vmap", "odd batch"):
        assert out[label]["bitwise"], (label, out[label])
    assert len(out["lanes"]["split"]) == 2 and len(out["vmap"]["split"]) == 2
    assert len(out["odd batch"]["split"]) == 1  # 5 members do not divide over 2 devices: one device
    assert out["lanes"]["shape"] == [6, 3, 10, 10]


def test_sharded_sweep_equals_unsharded():
    out = _run(SCRIPT, lambda env: {"XLA_FLAGS": (env.get("XLA_FLAGS", "") + " --xla_force_host_platform_device_count=4").strip()})
    assert out["devices"] == [4, 1]
    assert out["status"][0] == out["status"][1] == [0, 1, 0, 1, 0, 1]  # (gamma, te) product order
    assert out["cells"][0] == out["cells"][1]
    for name, d in out.items():
        if not isinstance(d, dict):
            continue
        assert d["nan_same"], name
        # the same numbers: bitwise, or to rounding (per-device batch shapes can change the last bit)
        assert d["bitwise"] or d["max_abs"] <= 1e-13 * max(d["scale"], 1e-300), (name, d)
