"""Regime maps (phase diagrams) of two-parameter product sweeps.

A product sweep over two names (`jgran sweep --gamma ... --vary NAME=...`)
gives, for every pair of values, an amplitude, a roll count and a status.
`plot_regime_map` draws them on one plane: colour = amplitude max|psi| on a
log scale, a digit per member with its number of rolls, failed members
hatched with their reason abbreviated, members at the numerical floor drawn
as "no flow". `regime_summary` gives the same content as a dict that a
document (or the sweep's JSON) can quote.

Both read the Dataset that `jgran.apps.sweep.sweep_dataset` builds (or the netCDF
file the CLI writes), so a map can be redrawn from a file without a run.
"""

from __future__ import annotations

import math
import textwrap

import numpy as np

FLOOR_ROW = "amplitude_at_gamma_0"  # a variable of a product's sweep file: the floor along its other name
FLOOR_MIN = 1e-12  # amplitudes at or below this are rounding noise of a rest state, whatever the attrs say

SYMBOLS = {
    "gamma": "Γ",
    "omega": "ω",
    "alpha": "α",
    "beta": "β",
    "rho_c": "ρ_c",
    "tau": "τ",
    "mu": "μ",
    "te": "T",
    "mean_density": "mean ρ",
    "side_slip": "side-wall slip length b",
    "plate_slip": "plate slip length b",
    "lid_slip": "lid slip length b",
    "aspect_ratio": "aspect ratio Nx/Nz",
}

NO_FLOW_COLOUR = "#efe9dc"  # a pale neutral, outside the colour map, so "no flow" never reads as "weak flow"
FAILED_COLOUR = "0.62"
CMAP = "viridis"


def axis_label(name: str) -> str:
    """The paper's symbol for a swept name (`gamma` -> Γ, ...); any other name as it is."""
    return SYMBOLS.get(name, name)


# --------------------------------------------------------------------------------------------------
# reading the dataset
# --------------------------------------------------------------------------------------------------


def _dims(ds, x=None, y=None):
    """(x name, y name) of a 2-D product sweep: the first swept name on x unless `x` says otherwise."""
    dims = tuple(ds["amplitude"].dims)
    if len(dims) != 2:
        kind = "a zipped sweep (one 'member' dimension)" if dims == ("member",) else f"{len(dims)} dimension(s) {dims}"
        raise ValueError(f"a regime map needs a product sweep over two names; this dataset has {kind}")
    for flag, name in (("x", x), ("y", y)):
        if name is not None and name not in dims:
            raise ValueError(f"{flag}={name!r} is not a swept name of this dataset (swept: {', '.join(dims)})")
    if x is not None and y is not None and x == y:
        raise ValueError(f"x and y are both {x!r}: give the two different swept names")
    if x is None:
        x = dims[0] if y != dims[0] else dims[1]
    if y is None:
        y = dims[1] if x == dims[0] else dims[0]
    return x, y


def amplitude_floor(ds, floor: float | None = None) -> float:
    """The amplitude at or below which a member counts as "no flow".

    `floor` if given; otherwise the largest finite, positive floor the
    attributes record (`onset_floor*` of an onset analysis, or
    `amplitude_at_gamma_0`, the Gamma = 0 member's amplitude); never below
    `FLOOR_MIN` (1e-12).
    """
    if floor is None:
        found = []
        for k, v in ds.attrs.items():
            if k.startswith("onset_floor") or k == "amplitude_at_gamma_0":
                try:
                    f = float(np.max(np.asarray(v, dtype=float)))
                except (TypeError, ValueError):
                    continue  # e.g. "None" stored as text
                if math.isfinite(f) and f > 0:
                    found.append(f)
        floor = max(found) if found else 0.0
    return max(float(floor), FLOOR_MIN)


def _table(ds, x, y, floor):
    """Everything the map and the summary need, on (y, x) arrays sorted by value."""
    ds = ds.sortby([n for n in (x, y) if n in ds.coords])  # a list such as --gamma 3,1,2 is drawn in order
    t = lambda name: ds[name].transpose(y, x).values  # noqa: E731
    amp = np.asarray(t("amplitude"), dtype=float)
    rolls = np.asarray(t("n_main_rolls" if "n_main_rolls" in ds else "n_rolls"), dtype=int)  # main rolls: the pattern
    status = np.asarray(t("status"), dtype=int)
    if "failure_reason" in ds:
        reason = np.asarray(t("failure_reason")).astype(str)
    else:
        reason = np.full(amp.shape, "", dtype=object)
    failed = status != 0
    # a finished member without a finite amplitude has nothing to draw: it goes with the failures
    bad_amp = ~failed & ~np.isfinite(amp)
    failed = failed | bad_amp
    reason = np.where(bad_amp, "finished without a finite amplitude", reason)
    reason = np.asarray([r.strip() or "no reason recorded" for r in reason.ravel()], dtype=object).reshape(amp.shape)
    threshold = amplitude_floor(ds, floor)
    local, per_row = threshold, False
    if floor is None and FLOOR_ROW in ds.data_vars:  # the Γ = 0 floor of each value of the other name
        row = ds[FLOOR_ROW].broadcast_like(ds["amplitude"]).transpose(y, x).values
        local = np.maximum(np.where(np.isfinite(row), row, 0.0), FLOOR_MIN)
        threshold, per_row = float(np.max(local)), True
    no_flow = ~failed & (amp <= local)
    flow = ~failed & ~no_flow
    return dict(ds=ds, xv=np.asarray(ds[x].values, dtype=float), yv=np.asarray(ds[y].values, dtype=float),
                amp=amp, rolls=rolls, failed=failed, reason=reason, no_flow=no_flow, flow=flow, threshold=threshold,
                per_row=per_row)


def _range(values):
    return [float(np.min(values)), float(np.max(values))]


def regime_summary(ds, x: str | None = None, y: str | None = None, floor: float | None = None) -> dict:
    """What a regime map shows, as a dict (JSON-ready) that a document can quote.

    **Returns:** a dict with

    - `names`: [x, y], `shape`: [len x, len y], `members`: their product;
    - `floor`: the amplitude at or below which a member is "no flow"
      (`amplitude_floor`);
    - `amplitude_min`, `amplitude_max`: over the finished members (None if none);
    - `rolls`: one entry per roll count among the members with flow, ordered by
      the count: `n_rolls`, `members` (how many), `ranges` (name -> [min, max]
      of the values where it occurs) and `points` ([x, y] of each member);
    - `no_flow`: the members at or below the floor, with the same keys (and
      their `n_rolls`, which count noise, not rolls);
    - `failed`: `members` (how many) and `reasons`, one entry per distinct
      reason (`reason`, `abbreviation` as the map writes it, `members`,
      `ranges`, `points`), the most frequent first.
    """
    x, y = _dims(ds, x, y)
    tb = _table(ds, x, y, floor)
    X, Y = np.meshgrid(tb["xv"], tb["yv"])  # (y, x), like the table

    def group(mask):
        m, xs, ys = mask.T, X.T, Y.T  # points in the dataset's order: x slowest
        return {"members": int(m.sum()),
                "ranges": {x: _range(xs[m]), y: _range(ys[m])} if m.any() else {},
                "points": [[float(a), float(b)] for a, b in zip(xs[m], ys[m])]}

    rolls = []
    for n in np.unique(tb["rolls"][tb["flow"]]):
        rolls.append({"n_rolls": int(n), **group(tb["flow"] & (tb["rolls"] == n))})
    no_flow = group(tb["no_flow"])
    no_flow["n_rolls"] = sorted({int(n) for n in tb["rolls"][tb["no_flow"]]})
    reasons = []
    abbr = _abbreviations(tb["reason"][tb["failed"]])
    for r, k in _reason_counts(tb["reason"][tb["failed"]]):
        reasons.append({"reason": r, "abbreviation": abbr[r], **group(tb["failed"] & (tb["reason"] == r))})
    finished = ~tb["failed"]
    amps = tb["amp"][finished]
    return {
        "names": [x, y],
        "shape": [int(tb["xv"].size), int(tb["yv"].size)],
        "members": int(tb["amp"].size),
        "floor": tb["threshold"],
        "amplitude_min": float(amps.min()) if amps.size else None,
        "amplitude_max": float(amps.max()) if amps.size else None,
        "rolls": rolls,
        "no_flow": no_flow,
        "failed": {"members": int(tb["failed"].sum()), "reasons": reasons},
    }


def _reason_counts(reasons):
    """[(reason, count)], the most frequent first (ties: alphabetical, so the order is reproducible)."""
    values, counts = np.unique(np.asarray(reasons, dtype=str), return_counts=True)
    return sorted(zip(values.tolist(), counts.tolist()), key=lambda rc: (-rc[1], rc[0]))


def _abbreviations(reasons) -> dict:
    """A short tag per distinct reason, short enough to print inside a cell (made unique with a number)."""
    known = (("non-finite", "NaN"), ("vacuum", "vac"), ("solver stopped", "stop"), ("finite amplitude", "NaN"))
    out, used = {}, {}
    for r, _ in _reason_counts(reasons):
        tag = next((t for key, t in known if key in r), None)
        if tag is None:
            word = "".join(c for c in r.split()[0] if c.isalnum()) if r.split() else ""
            tag = word[:4] or "fail"
        used[tag] = used.get(tag, 0) + 1
        out[r] = tag if used[tag] == 1 else f"{tag}{used[tag]}"
    return out


# --------------------------------------------------------------------------------------------------
# the picture
# --------------------------------------------------------------------------------------------------


def _log_spaced(v) -> bool:
    """Spaced (nearly) evenly in log but not in value: the log steps within a factor 1.5 of each
    other, so that rounded lists such as 0.01, 0.03, 0.1, 0.3, 1 count (three points at least:
    two are both)."""
    v = np.asarray(v, dtype=float)
    if v.size < 3 or np.any(v <= 0):
        return False
    d, dl = np.diff(v), np.diff(np.log(v))
    even = lambda a: np.allclose(a, a[0], rtol=1e-6, atol=0)  # noqa: E731
    return bool(not even(d) and dl.min() > 0 and dl.max() <= 1.5 * dl.min())


def _evenly_spaced(v) -> bool:
    """Steps within a factor 1.5 of each other (as `_log_spaced` judges log steps)."""
    d = np.diff(np.asarray(v, dtype=float))
    return bool(d.size < 2 or (d.min() > 0 and d.max() <= 1.5 * d.min()))


def index_reason(values) -> str | None:
    """Why a map axis is drawn as equally spaced rows labelled by value (None: drawn to scale):
    a repeated value, an infinite one (a free-slip slip length), or values neither evenly nor
    log spaced (e.g. 0, 0.1, 1, 10, 1e6, which to scale would squeeze three rows into a sliver)."""
    v = np.asarray(values, dtype=float)
    if v.size < 2:
        return None
    if not np.all(np.isfinite(v)):
        return "rows equally spaced: a value is infinite"
    if not np.all(np.diff(v) > 0):
        return "member order: a value repeats"
    if not (_evenly_spaced(v) or _log_spaced(v)):
        return "rows equally spaced, labelled by value"
    return None


def cell_edges(values):
    """Cell edges halfway between the swept values (geometric halfway if log-spaced).

    **Returns:** (edges, log, index): `index` is True when the values are drawn as
    equally spaced rows (`index_reason`: a repeated or infinite value, or uneven
    spacing), in which case the edges are on the member index 0, 1, ... and the
    ticks carry the values.
    """
    v = np.asarray(values, dtype=float)
    if index_reason(v) is not None:
        return np.arange(v.size + 1) - 0.5, False, True
    if v.size == 1:
        h = 0.5 * abs(v[0]) if v[0] != 0 else 0.5
        return np.array([v[0] - h, v[0] + h]), False, False
    log = _log_spaced(v)
    w = np.log(v) if log else v
    mid = 0.5 * (w[1:] + w[:-1])
    e = np.concatenate([[2 * w[0] - mid[0]], mid, [2 * w[-1] - mid[-1]]])
    return (np.exp(e) if log else e), log, False


def _tick(v) -> str:
    return "∞" if v == np.inf else f"{v:.3g}"


def _text_colour(rgba):
    r, g, b = rgba[:3]
    return "black" if 0.299 * r + 0.587 * g + 0.114 * b > 0.5 else "white"


def draw_regime_map(ds, x: str | None = None, y: str | None = None, floor: float | None = None):
    """The regime map of a 2-D product sweep on a new Figure (returned; the caller closes it).

    See `plot_regime_map` for what it shows. The axes carry the map (the first
    axes of the figure); a colour bar is added only when some member has flow.

    Long because it lays out one figure: the amplitude image, the roll and failure overlays, the
    colour bar and the axes, each a few lines in order; split, they would pass the same handles around.
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.colors as mcolors
    import matplotlib.ticker
    import matplotlib.pyplot as plt
    from matplotlib.patches import Patch, Rectangle

    x, y = _dims(ds, x, y)
    tb = _table(ds, x, y, floor)
    summary = regime_summary(ds, x, y, floor)
    xe, xlog, xidx = cell_edges(tb["xv"])
    ye, ylog, yidx = cell_edges(tb["yv"])
    nx, ny = tb["xv"].size, tb["yv"].size

    reasons = summary["failed"]["reasons"]
    notes = [f"{r['abbreviation']} = failed: {textwrap.shorten(r['reason'], 110, placeholder=' …')} "
             f"({r['members']} member{'s' if r['members'] != 1 else ''})" for r in reasons]
    fig = plt.figure(figsize=(7.6, 6.0 + 0.2 * len(notes)))
    legend = bool(tb["no_flow"].any() or tb["failed"].any())
    bottom = ((0.8 if legend else 0.62) + 0.2 * len(notes)) / fig.get_figheight()  # room for the legend and footnotes
    ax = fig.add_axes([0.12, bottom + 0.06, 0.70, 0.86 - bottom - 0.06])
    if xlog:
        ax.set_xscale("log")
    if ylog:
        ax.set_yscale("log")

    amp = np.where(tb["flow"], tb["amp"], np.nan)
    mesh, norm, cmap = None, None, plt.get_cmap(CMAP)
    if tb["flow"].any():
        lo, hi = float(np.nanmin(amp)), float(np.nanmax(amp))
        if not hi > lo:  # all equal: a LogNorm needs a range; centre the one colour in a decade
            lo, hi = lo / math.sqrt(10), hi * math.sqrt(10)
        norm = mcolors.LogNorm(vmin=lo, vmax=hi)
        mesh = ax.pcolormesh(xe, ye, np.ma.masked_invalid(amp), cmap=cmap, norm=norm, shading="flat")
    # the cells without a colour: no flow (neutral) and failed (grey, hatched)
    for j in range(ny):
        for i in range(nx):
            box = dict(xy=(xe[i], ye[j]), width=xe[i + 1] - xe[i], height=ye[j + 1] - ye[j])
            if tb["failed"][j, i]:
                ax.add_patch(Rectangle(**box, facecolor=FAILED_COLOUR, edgecolor="0.25", hatch="xx", lw=0.0, zorder=1))
            elif tb["no_flow"][j, i]:
                ax.add_patch(Rectangle(**box, facecolor=NO_FLOW_COLOUR, edgecolor="none", zorder=1))
    ax.set_xlim(xe[0], xe[-1])
    ax.set_ylim(ye[0], ye[-1])

    # one mark per member: its roll count, or the abbreviated reason of its failure
    abbr = {r["reason"]: r["abbreviation"] for r in reasons}
    size = float(np.clip(150.0 / max(nx, ny), 3.0, 11.0))  # digits shrink with the number of cells, never overlap much
    xc = 0.5 * (xe[1:] + xe[:-1]) if not xlog else np.sqrt(xe[1:] * xe[:-1])
    yc = 0.5 * (ye[1:] + ye[:-1]) if not ylog else np.sqrt(ye[1:] * ye[:-1])
    for j in range(ny):
        for i in range(nx):
            if tb["failed"][j, i]:
                text, colour, style = abbr[tb["reason"][j, i]], "black", "italic"
                bbox = dict(boxstyle="round,pad=0.15", fc="white", ec="none", alpha=0.8)
            elif tb["no_flow"][j, i]:
                text, colour, style, bbox = str(int(tb["rolls"][j, i])), "0.55", "italic", None
            else:
                text, colour, style, bbox = str(int(tb["rolls"][j, i])), _text_colour(cmap(norm(amp[j, i]))), "normal", None
            ax.text(xc[i], yc[j], text, ha="center", va="center", fontsize=size, color=colour, style=style,
                    bbox=bbox, zorder=3)

    for name, vals, idx, log, axis in ((x, tb["xv"], xidx, xlog, ax.xaxis), (y, tb["yv"], yidx, ylog, ax.yaxis)):
        pos = np.arange(vals.size) if idx else vals
        if vals.size <= 12:  # few values: tick each one, so the reader can find a member
            axis.set_ticks(pos)
            axis.set_ticklabels([_tick(v) for v in vals])
            if log:
                axis.set_minor_formatter(matplotlib.ticker.NullFormatter())
        elif idx:
            step = int(math.ceil(vals.size / 12))
            axis.set_ticks(pos[::step])
            axis.set_ticklabels([_tick(v) for v in vals[::step]])
    for name, vals, set_label in ((x, tb["xv"], ax.set_xlabel), (y, tb["yv"], ax.set_ylabel)):
        why = index_reason(vals)
        set_label(axis_label(name) + (f" ({why})" if why else ""))

    a = ds.attrs
    law = str(a.get("law", "?"))
    law = law[:-3].lower() if law.endswith("Law") else law
    window = f", mean over last {a['average_periods']}" if "average_periods" in a else ""
    ax.set_title(f"regime map: {law} law, {a.get('nx', '?')}×{a.get('nz', '?')} grid, {a.get('scheme', '?')} scheme, "
                 f"{a.get('periods', '?')} periods{window}\n"
                 f"digits: number of {'main ' if 'n_main_rolls' in ds else ''}rolls"
                 f"{' (|ψ| ≥ 50 % of max)' if 'n_main_rolls' in ds else ''}; colour: max |ψ| of the mean mass flux", fontsize=9)
    if mesh is not None:
        cax = fig.add_axes([0.85, bottom + 0.06, 0.03, 0.86 - bottom - 0.06])
        cb = fig.colorbar(mesh, cax=cax)
        cb.set_label("max |ψ| of the mean mass flux (log scale)", fontsize=8)
        cb.ax.tick_params(labelsize=7, which="both")  # a log bar labels minor ticks too

    handles = []
    if tb["no_flow"].any():
        handles.append(Patch(facecolor=NO_FLOW_COLOUR, edgecolor="0.5", label="no flow (max |ψ| ≤ " + ("the Γ = 0 floor of its row, " if tb["per_row"] else "")
                               + f"≤ {summary['floor']:.2g})"))
    if tb["failed"].any():
        handles.append(Patch(facecolor=FAILED_COLOUR, edgecolor="0.25", hatch="xx", label="failed"))
    if handles:
        fig.legend(handles=handles, loc="lower left", bbox_to_anchor=(0.12, bottom - 0.07), ncol=len(handles),
                   fontsize=8, frameon=False)
    for k, line in enumerate(notes):
        fig.text(0.12, bottom - 0.09 - k * 0.2 / fig.get_figheight(), line, fontsize=7.5, va="top")
    return fig


def plot_regime_map(ds, path, x: str | None = None, y: str | None = None, dpi: int = 100, floor: float | None = None) -> dict:
    """Draw the regime map of a 2-D product sweep to a PNG at `path` (atomically).

    Colour: the amplitude max|psi| on a log scale, on cells whose edges lie
    halfway between the swept values (geometrically halfway, on log axes, if
    the values are log-spaced). Each member carries its roll count `n_rolls`;
    a failed member (status 1) is a hatched grey cell with its reason
    abbreviated (the footnote lists "failed: reason (k members)" for each
    distinct reason); a member at or below the numerical floor
    (`amplitude_floor`) is drawn as "no flow" in a neutral colour.

    Parameters
    ----------
    ds : xarray.Dataset
        As `jgran.apps.sweep.sweep_dataset` builds it, with two swept dimensions.
    path : str or path
        The PNG to write (a 256-colour palette PNG, `jgran.plots.plot.save_png`).
    x, y : str, optional
        The swept name on each axis (default: the first swept name on x).
    dpi : int
    floor : float, optional
        The "no flow" amplitude (default: from the attributes, see `amplitude_floor`).

    Returns
    -------
    dict
        `regime_summary(ds, x, y, floor)`: what the map shows.
    """

    from ..plots.plot import save_png

    x, y = _dims(ds, x, y)
    fig = draw_regime_map(ds, x, y, floor)
    save_png(fig, path, dpi, palette=True)
    return regime_summary(ds, x, y, floor)
