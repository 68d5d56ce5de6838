"""Recovery of a learned V0(rho) by `jgran fit --law spline`, and its cost.

Data: `jgran run` with each built-in law (cutoff beta = 2/3, cutoff beta = 1/2, long tail
alpha = 0.5), at the Gamma values of GAMMAS, on a small box. Each law's runs are fitted together
(one batched solve) by a spline on KNOTS from a straight line, clean and with Gaussian noise of
NOISE x RMS, the smoothness weight by GCV. Reported per fit: the recovery error on the visited
densities (1-99% of the stored fields), the 2-sigma band's coverage of the truth there, the
refitted model's max|psi| against the data's (a fresh `jgran run` with the fitted knots), and the
cost (wall time, forward solves, gradients) against the two-parameter fit of the true form.

    python -m benchmarks fit [--out DIR] [--lm-steps 80] [--laws ...] [--tag T]
    python -m benchmarks fit --quick       # one law, one Γ, 8^2 box, 3 LM steps, clean only

The data runs are kept in DIR (default /tmp/jgran_spline_study) and reused. A full run writes
benchmarks/results/fit.json (one record per --tag, part `spline<tag>`) and docs/figures/spline_study<tag>.png.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import time

import numpy as np

from benchmarks import _record

HERE = os.path.dirname(os.path.abspath(__file__))
ROOT = os.path.dirname(HERE)
JGRAN = [sys.executable, "-m", "jgran"]

GAMMAS = (2.0, 3.0)
BOX = ["--nx", "16", "--nz", "16", "--periods", "16", "--average-periods", "4"]
KNOTS = "0:0.6:9"
NOISE = 0.01
LAWS = {
    "cutoff_b2/3": (["--law", "cutoff", "--beta", "0.6666666666666666"], ("beta", "rho_c")),
    "cutoff_b1/2": (["--law", "cutoff", "--beta", "0.5"], ("beta", "rho_c")),
    "longtail_a0.5": (["--law", "longtail", "--alpha", "0.5"], ("alpha", "beta")),
}


def run(args, out):
    """One `jgran run`; returns its printed summary (the last line, JSON)."""
    if not os.path.exists(out):
        p = subprocess.run([*JGRAN, "run", *args, "--out", out, "--no-plot"], capture_output=True, text=True, check=True,
                           env=_record.worker_env(), cwd=ROOT)
        with open(out + ".json", "w") as f:
            f.write(p.stdout.strip().splitlines()[-1])
    with open(out + ".json") as f:
        return json.loads(f.read())


def main(argv=None):
    argv = list(sys.argv[1:] if argv is None else argv)
    ap = argparse.ArgumentParser(prog="python -m benchmarks fit", description=__doc__.splitlines()[0])
    ap.add_argument("--out", default="/tmp/jgran_spline_study", help="folder of the data runs (reused)")
    ap.add_argument("--quick", action="store_true", help="one law, one Γ, an 8^2 box, 3 LM steps, clean only, no "
                                                         "two-parameter fit; writes only to a temporary folder")
    ap.add_argument("--laws", default=None, help="comma list of keys of LAWS (default all)")
    ap.add_argument("--lm-steps", type=int, default=30)
    ap.add_argument("--knots", default=KNOTS, help=f"spline knots (default {KNOTS}; a comma list for uneven ones)")
    ap.add_argument("--gammas", default=None, help="comma list: fit only the runs of these Gamma (default all of GAMMAS)")
    ap.add_argument("--clean-only", action="store_true", help="no noisy refit")
    ap.add_argument("--tag", default="", help="suffix of the JSON and figure names")
    ap.add_argument("--no-baseline", action="store_true", help="skip the two-parameter fit")
    a = ap.parse_args(argv)
    box = BOX
    if a.quick:
        import tempfile

        a.out, a.gammas, a.lm_steps, a.no_baseline = tempfile.mkdtemp(prefix="jgran-fit-quick-"), "2.0", 3, True
        box = ["--nx", "8", "--nz", "8", "--periods", "8", "--average-periods", "4"]
    os.makedirs(a.out, exist_ok=True)
    load0 = _record.load_average()

    import jax.numpy as jnp

    import jgran  # noqa: F401
    from jgran import SplineLaw
    from jgran.apps.fit import fit, load_conditions
    from jgran.apps.fit.spline import band, visited_densities, visited_range
    from jgran.cli.common import parse_knots

    knots = a.knots
    x = np.asarray(parse_knots(knots))
    gammas = GAMMAS if a.gammas is None else tuple(float(g) for g in a.gammas.split(","))
    keys = list(LAWS) if a.laws is None else a.laws.split(",")
    if a.quick:
        keys = keys[:1]
    results = {"gammas": gammas, "box": box, "knots": knots, "noise": NOISE, "fits": []}
    for key in keys:
        flags, two = LAWS[key]
        files = []
        for g in gammas:
            f = os.path.join(a.out, f"{key.replace('/', '_')}_g{g}.nc")
            info = run([*box, *flags, "--gamma", str(g)], f)
            files.append((f, info))
        paths = [f for f, _ in files]
        conds = load_conditions(paths, ("rho_mean",))
        truth = conds[0].params.law
        visited = visited_densities(paths)
        lo, hi = visited_range(visited)
        top = float(np.asarray(truth(jnp.asarray(0.0))))
        start = SplineLaw.from_values(x, top * (1.0 - x / x[-1]) + 1e-3)  # a straight line: not the truth's form
        # the two-parameter fit of the true form, from a start off the truth, for the cost comparison
        init = {"beta": 0.5, "rho_c": 0.55} if two == ("beta", "rho_c") else {"alpha": 0.4, "beta": 0.7}
        if key.startswith("cutoff_b1/2"):
            init = {"beta": 0.6, "rho_c": 0.55}
        t0 = time.perf_counter()
        if not a.no_baseline:
            base = fit(conds, two, init, adam_steps=0, lm_steps=a.lm_steps)
            results["fits"].append({"law": key, "kind": "two-parameter", "params": list(two), "values": base.values,
                                    "uncertainties": base.uncertainties, "misfit": base.misfit, "converged": base.converged,
                                    "wall_s": time.perf_counter() - t0, "forward": base.n_forward, "gradient": base.n_gradient,
                                    "lm_steps": base.lm_steps})
            print(json.dumps(results["fits"][-1]), flush=True)
        for noise in ((0.0,) if a.quick or a.clean_only else (0.0, NOISE)):
            t0 = time.perf_counter()
            res = fit(conds, ["knots"], law=start, adam_steps=0, lm_steps=a.lm_steps, noise=noise, noise_seed=1)
            wall = time.perf_counter() - t0
            post = res.extra["spline"]
            rho = np.linspace(lo, hi, 201)
            v, sig = band(post, rho)
            vt = np.asarray(truth(jnp.asarray(rho)))
            err = np.abs(v - vt)
            knot_args = ",".join(f"{val:.10g}" for val in post["values"])
            tag = f"{key.replace('/', '_')}_n{noise}{a.tag}"
            refits = [run([*box, "--law", "spline", "--knots", knots, "--knot-values", knot_args, "--gamma", str(g)],
                          os.path.join(a.out, f"refit_{tag}_g{g}.nc")) for g in gammas]
            row = {
                "law": key, "kind": "spline", "noise": noise, "visited": [lo, hi],
                "max_abs_error_visited": float(err.max()), "max_rel_error_visited": float(err.max() / top),
                "rms_rel_error_visited": float(np.sqrt(np.mean(err**2)) / top),
                "band_coverage_2sigma": float(np.mean(err <= 2 * sig)),
                "lambda": post["lambda"], "trace_h": post["trace_h"], "lambda_history": post["lambda_history"],
                "values": post["values"], "sigma": post["sigma"], "truth_at_knots": np.asarray(truth(jnp.asarray(x))).tolist(),
                "misfit": res.misfit, "converged": res.converged, "message": res.message,
                "amplitude_data": [info["amplitude"] for _, info in files],
                "amplitude_refit": [r["amplitude"] for r in refits],
                "wall_s": wall, "forward": res.n_forward, "gradient": res.n_gradient, "lm_steps": res.lm_steps,
                "lm_trials": res.lm_trials,
            }
            results["fits"].append(row)
            print(json.dumps({k: v for k, v in row.items() if k not in ("values", "sigma", "truth_at_knots")}), flush=True)
            if noise == 0.0:
                results.setdefault("_plot", []).append((key, post, truth, visited))
        with open(os.path.join(a.out, f"spline_study{a.tag}.json"), "w") as f:  # after every law: nothing lost
            json.dump({k: v for k, v in results.items() if k != "_plot"}, f, indent=1)
    figure_dir = a.out if a.quick else os.path.join(ROOT, "docs", "figures")
    _figure(results.get("_plot", []), os.path.join(figure_dir, f"spline_study{a.tag}.png"))
    _record.write("fit", f"spline{a.tag}", json.loads(json.dumps({k: v for k, v in results.items() if k != "_plot"})),
                  argv, quick=a.quick, load=[load0, _record.load_average()])
    return 0


def _figure(panels, path):
    import jax.numpy as jnp
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from jgran.apps.fit.spline import band, visited_range

    if not panels:
        return
    fig, axes = plt.subplots(1, len(panels), figsize=(4.2 * len(panels), 3.6), squeeze=False)
    for ax, (key, post, truth, visited) in zip(axes[0], panels):
        x = np.asarray(post["rho_knots"])
        rho = np.linspace(x[0], x[-1], 400)
        v, sig = band(post, rho)
        lo, hi = visited_range(visited)
        ax.axvspan(lo, hi, color="0.9", label="visited (1-99%)")
        h, e = np.histogram(visited, bins=40, range=(x[0], x[-1]))
        ax.bar(e[:-1], 0.2 * float(np.max(v)) * h / max(h.max(), 1), width=np.diff(e), align="edge", color="0.7")
        ax.fill_between(rho, v - 2 * sig, v + 2 * sig, color="C0", alpha=0.3, label="±2σ")
        ax.plot(rho, v, "C0-", label="learned spline")
        ax.plot(x, post["values"], "C0o", ms=3)
        ax.plot(rho, np.asarray(truth(jnp.asarray(rho))), "k--", lw=1, label="truth")
        ax.set_ylim(0, 1.2 * float(np.max(v + 2 * sig)))
        ax.set_title(f"{key}: λ = {post['lambda']:.2g} (GCV)", fontsize=9)
        ax.set_xlabel(r"$\rho$")
        ax.set_ylabel(r"$V_0(\rho)$")
        ax.legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(path, dpi=110)


if __name__ == "__main__":
    sys.exit(main())
