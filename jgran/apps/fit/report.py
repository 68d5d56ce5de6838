"""The report of a fit: its text summary and its picture (data against the initial and fitted
model, and the loss history)."""

from __future__ import annotations

from typing import Sequence

import numpy as np

from .data import Condition
from .optimise import FitResult


def value_of(result: FitResult, label: str) -> float:
    """The fitted value of one label (`beta`, or `gamma[file]` for a per-condition name)."""
    name = label.split("[", 1)[0]
    v = result.values[name]
    if isinstance(v, list):  # per-condition: position among this name's labels
        v = v[[lab for lab in result.labels if lab.startswith(name + "[")].index(label)]
    return v


def summary_lines(result: FitResult, wall_time_s: float, peak_rss: float) -> list[str]:
    """What `jgran fit` prints: value +- sigma per label, the correlations, and how it stopped."""
    lines = [f"{lab} = {_fmt(result, lab, 6)}" for lab in result.labels]
    if len(result.labels) > 1:
        rows = ", ".join(
            f"{a}/{b} {result.correlation[i, j]:+.3f}"
            for i, a in enumerate(result.labels) for j, b in enumerate(result.labels) if j > i
        )
        lines.append(f"correlation: {rows}")
    lines.append(
        f"{result.message}; {result.adam_steps} Adam + {result.lm_steps} LM iterations (accepted steps, as logged; "
        f"{result.lm_trials} LM trials), {result.n_gradient} gradients, {result.n_forward} forward runs, loss {result.loss:.6e} "
        f"(at the files' values {result.loss_at_file_values:.6e}), RMS misfit {result.misfit:.3g} of the data's scale "
        f"(converged needs <= {result.misfit_limit:.2g}); {result.precision}, {wall_time_s:.1f} s, peak RSS {peak_rss:.0f} MB"
    )
    return lines


def plot_fit(result: FitResult, conditions: Sequence[Condition], path) -> None:
    """Data against the initial and the fitted model (profile or first observable), and the loss history."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    nc = len(conditions)
    ncol = min(nc, 4) + 1
    fig, axes = plt.subplots(1, ncol, figsize=(3.6 * ncol, 3.6), squeeze=False)
    axes = axes[0]
    obs = result.observables
    k = next((o for o in ("profile", "rho_mean") if o in obs), obs[0])
    for ax, c, m, m0 in zip(axes[:-1], conditions, result.model, result.model_initial):
        if k in ("profile", "rho_mean"):  # the field is drawn as its x-mean profile
            prof = (lambda a: a) if k == "profile" else (lambda a: np.mean(a, axis=0))
            z = c.grid.z_centres()
            ax.plot(prof(c.data[k]), z, "o", ms=3, label="data")
            ax.plot(prof(m0[k]), z, ":", label="initial model")
            ax.plot(prof(m[k]), z, "-", label="fitted model")
            ax.set_xlabel(r"$\bar\rho(z)$" + (" (x-mean of rho_mean)" if k == "rho_mean" else ""))
            ax.set_ylabel("z")
        else:
            ax.plot(np.ravel(c.data[k]), ".", ms=3, label="data")
            ax.plot(np.ravel(m0[k]), ":", label="initial model")
            ax.plot(np.ravel(m[k]), "-", label="fitted model")
            ax.set_xlabel(f"{k} (sample)")
        title = str(c.name).rsplit("/", 1)[-1]
        ax.set_title(f"{title}\nGamma = {float(c.params.gamma):g}", fontsize=9)
        ax.legend(fontsize=7)
    ax = axes[-1]
    ax.semilogy(np.arange(len(result.loss_history)), result.loss_history, ".-")
    phases = ["lm" if ph == "start" else ph for ph in result.phase_history]  # the start point opens LM's part
    for i in range(1, len(phases)):  # a dashed line where the optimiser changes, labelled with the new one
        if phases[i] != phases[i - 1]:
            ax.axvline(i - 0.5, color="0.6", lw=0.8, ls="--")
            ax.text(i - 0.4, max(result.loss_history), "LM" if phases[i] == "lm" else "Adam", fontsize=7, va="top")
    order = [ph for i, ph in enumerate(phases) if i == 0 or ph != phases[i - 1]]
    ax.set_xlabel(f"iteration ({', then '.join('LM' if ph == 'lm' else 'Adam' for ph in order)})")
    ax.set_ylabel("loss")
    ax.set_title("\n".join(f"{lab}: {_fmt(result, lab)}" for lab in result.labels), fontsize=8)
    fig.tight_layout()
    from ...plots.plot import save_png

    save_png(fig, path, dpi=110)


def _fmt(result, label, digits=5):
    """value ± sigma, or the value and 'undetermined' where the data do not fix it (no sigma)."""
    sig = result.uncertainties[label]
    if label in result.undetermined or sig is None:
        return f"{value_of(result, label):.{digits}g} (undetermined by these data: the loss does not change with it)"
    return f"{value_of(result, label):.{digits}g} ± {sig:.2g}"
