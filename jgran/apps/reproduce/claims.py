"""The claims table: for each claim of the paper, what it says, our numbers, a verdict (agree,
partly, differ, not reproduced) and why. One function per figure group (`_claims_fig1` ...
`_claim_fig9b`); `claims` collects their rows."""

from __future__ import annotations

from ...integrate.health import describe_blowup
from .settings import DIED, QUIET, SIGNIFICANT, Settings
from .text import fmt, wall_words, describe_rolls


def _lt_claim(f, want_rolls, paper, fig, extra=None, wall_more=None):
    """Verdict for a long-tail roll-count claim (and, at high frequency, for "more flow near the walls").

    A pattern counts only if it lasts: a mean flow that has died down (below 1% of its start-up
    peak) or is still falling (to less than half over the second half of the run) has no pattern.
    """
    if not f.get("ok"):
        return ("not reproduced", f"blew up {describe_blowup(f.get('blowup'))}; Mach number of the forced motion (eq. 11) "
                f"{fmt(f.get('mach'), 2)}",
                "the forced motion is supersonic: the bed is thrown against the lid faster than sound, the centred mass fluxes "
                "do not keep the density positive, and the run breaks down (see the Figs. 6–9 section)")
    h = f["history"]
    ours = (f"{f['n_main']} main rolls ({f['n_rolls']} ≥5%): {describe_rolls(f['rolls'], True)}; max|ψ| = {fmt(f['amplitude'])}, "
            f"{h['trend']} (end/mid {fmt(h['end_over_mid'])}, end/peak {fmt(h['end_over_peak'])}); {wall_words(f)}")
    if f["lid_residual"] > 0.05:
        ours += f"; lid residual of ψ {fmt(f['lid_residual'], 2)} (window not periodic)"
    if extra:
        ours += "; " + extra
    if h["end_over_peak"] < DIED:
        return "differ", ours, f"the mean flow has died down to {fmt(h['end_over_peak'])} of its start-up peak: no lasting {want_rolls}-roll pattern"
    if h["end_over_mid"] < 0.5:
        return "differ", ours, f"the mean flow is still dying out (×{fmt(h['end_over_mid'], 2)} over the second half): no lasting pattern"
    count = _count_verdict(f, want_rolls)
    why = "" if count == "agree" else _count_why(f, want_rolls)
    if wall_more is None:
        return count, ours, why
    verdict = "agree" if count == "agree" and wall_more else ("differ" if count == "differ" and not wall_more else "partly")
    if not wall_more:
        why = (why + "; " if why else "") + "the share of the mean flux near the side walls is not higher than at ω = 1"
    return verdict, ours, why


def _fig5a_verdict(f, cr):
    """Two main rolls "at the centre" (read as: in the middle half of the width) and two counter-rotating corner rolls."""
    main_x = f["main_x"]
    central = bool(main_x) and all(0.25 < x < 0.75 for x in main_x)
    counts = f["n_main"] == 2 and cr["counter_rotating"] >= 2
    if counts and central:
        return "agree", ""
    if counts:
        return "partly", ("roll count and corner rolls agree, but the main rolls sit at mid-height next to the side walls "
                          f"(x/Lx = {', '.join(fmt(x, 2) for x in main_x)}), not in the middle of the box; \"at the center\" "
                          "agrees only if it means mid-height")
    return ("partly" if f["n_main"] == 2 else "differ"), ""


def _dt_summary(dtc) -> str:
    """"; with dt/4: rk3 ..., euler ..." from the time-step check, if it was run."""
    finest = {}
    for d in dtc:
        if d["factor"] > finest.get(d["method"], {"factor": 1})["factor"]:
            finest[d["method"]] = d
    if not finest:
        return ""
    k = max(d["factor"] for d in finest.values())
    return f"; with the step divided by {k}: " + ", ".join(f"{m} {fmt(d['amplitude'], 4)}" for m, d in sorted(finest.items()))


def _count_verdict(f, want) -> str:
    """agree: as many main rolls as the paper; partly: as many significant ones; else differ."""
    if f["n_main"] == want:
        return "agree"
    return "partly" if f["n_sig"] == want else "differ"


def _count_why(f, want) -> str:
    if f["n_sig"] == want:
        return f"{f['n_main']} main rolls, but {f['n_sig']} with at least {SIGNIFICANT:.0%} of max|ψ|"
    return f"{f['n_main']} main and {f['n_sig']} significant (≥{SIGNIFICANT:.0%}) rolls, not {want}"


def _claims_fig1(add, num: dict, settings: Settings) -> None:
    """Fig. 1a (the law), Fig. 1b (the PDE at rest against eq. 7), section II.A (the uniform bed)."""
    f1 = num["fig1a"]
    add("Fig. 1a", "V₀(ρ) = (ρ_c − ρ)^β θ(ρ_c − ρ), ρ_c = 0.501, β = 2/3",
        f"drawn from `CutoffLaw()`: V₀(0) = {f1['v0_at_0']:.4f}, V₀ = 0 for ρ ≥ ρ_c", "agree", "a formula", "fig01")
    g = num["fig1b"]
    add("Fig. 1b, eq. 7", "static profile from eq. 7 (mass constraint); the PDE agrees \"to a very high accuracy\"",
        f"PDE relaxed at Γ = 0 ({g['periods']} periods) vs eq. 7: max |Δρ| = {fmt(g['max_diff'])} ({fmt(100 * g['max_diff_rel'])}% of ρ_c); "
        f"locked layer up to z = {fmt(g['locked_pde'])} (ODE {fmt(g['locked_ode'])}); lateral spread {fmt(g['lateral_spread'])}; "
        f"residual |v| {fmt(g['max_speed'])}",
        "agree" if g["max_diff_rel"] < 0.02 else "differ",
        "eq. 7 read as d_z ln ρ = −V₀/(τT) (inconsistency 1); the difference is the 2nd-order discretisation error, "
        "largest at the kink where the locked layer ends; no checkerboard (staggered grid)", "fig01")
    ub = num["uniform_bed"]
    add("§II.A", "uniform bed ρ = ρ_c, v = 0 is a stationary solution (cutoff law)",
        "max |d/dt| of the discrete right-hand side at ρ = ρ_c: " + ", ".join(f"{v:.1e} at Γ = {k}" for k, v in ub.items()),
        "agree" if max(ub.values()) < 1e-12 else "differ",
        "V₀(ρ_c) = 0 removes the forcing, so it stays at rest even under vibration (the \"bouncing\" block of eq. 11 has zero "
        "amplitude at ρ₀ = ρ_c)")


def _claims_methods(add, num: dict, settings: Settings) -> None:
    """Section II.B: Euler against rk3, and n^2 against (2n)^2 cells."""
    f3 = num["fig3"]
    a, b = f3["rk3_n"], f3["euler_n"]
    if a.get("ok") and b.get("ok"):
        rel = abs(a["amplitude"] - b["amplitude"]) / a["amplitude"]
        same = a["n_main"] == b["n_main"] and a["walls"]["left"] == b["walls"]["left"] and a["walls"]["right"] == b["walls"]["right"]
        add("§II.B methods", "centre differences (1st order in time) and Runge–Kutta (3rd order) give consistent conclusions",
            f"{settings.n}² cells, Γ = {settings.gamma_convection:g}: Euler {b['n_main']} main rolls, max|ψ| = {fmt(b['amplitude'], 4)}; "
            f"rk3 {a['n_main']} main rolls, max|ψ| = {fmt(a['amplitude'], 4)}; relative difference {fmt(rel)}"
            + _dt_summary(num.get("fig3_dt", [])),
            ("agree" if rel < 0.05 else "partly") if same else "differ",
            "same rolls and wall directions; the amplitude of the (second-order, streaming-like) mean flow carries the time "
            "error of each method at its stability-limited step (see the time-step check in the Fig. 3 section)"
            if same and rel >= 0.05 else "", "fig03")
    c, d = f3["rk3_n"], f3["rk3_2n"]
    if c.get("ok") and d.get("ok"):
        rel = abs(c["amplitude"] - d["amplitude"]) / d["amplitude"]
        same = c["n_main"] == d["n_main"] and c["walls"]["left"] == d["walls"]["left"]
        add("§II.B resolution", "lower or higher grid numbers: \"no significant changes\"",
            f"same box, {settings.n}² vs {2 * settings.n}² cells (rk3): main rolls {c['n_main']} vs {d['n_main']}, "
            f"max|ψ| {fmt(c['amplitude'], 4)} vs {fmt(d['amplitude'], 4)} (relative difference {fmt(rel)}); "
            f"roll centres {describe_rolls(c['rolls'], True)} vs {describe_rolls(d['rolls'], True)}",
            ("agree" if rel < 0.1 else "partly") if same else "differ",
            "the pattern is resolved on the paper's grid; the amplitude carries the 2nd-order spatial error", "fig03")


def _claims_fig2(add, num: dict, settings: Settings) -> None:
    """Fig. 2 (the bouncing state), the mean flow below Gamma_c, and the onset."""
    f2 = num["fig2"]
    add("Fig. 2", "bouncing state (Γ < Γ_c): v_z and ρ at (15, 15) oscillate at ω \"and some harmonics\"",
        f"Γ = {f2['gamma']:g}, cell {tuple(f2['cell'])}: v_z amplitude {fmt(f2['vz_amplitude'])}, harmonics 1–5 relative to ω: "
        + ", ".join(fmt(v, 2) for v in f2["vz"]["relative"])
        + f"; share of the power at multiples of ω: v_z {fmt(f2['vz']['all_harmonics_power'], 6)}, ρ {fmt(f2['rho']['all_harmonics_power'], 6)}",
        "agree" if f2["vz"]["all_harmonics_power"] > 0.99 else "differ", "time-periodic state locked to the forcing", "fig02")
    fl = f2["flow"]
    h = fl["history"]
    persists = h["end_over_mid"] > 0.5 and fl["amplitude"] > 0
    add("Fig. 2, §II.B(a)", "below Γ_c \"the convection pattern disappears\" after a long time: no lasting mean flow",
        f"Γ = {f2['gamma']:g}: max|ψ| = {fmt(fl['amplitude'])} ({fmt(fl['amplitude'] / num['fig3']['rk3_n']['amplitude'])} of Γ = {settings.gamma_convection:g}), "
        f"{h['trend']} (end/mid {fmt(h['end_over_mid'], 4)}); {fl['n_main']} main rolls, {wall_words(fl)}; mean speed at the probe "
        f"{fmt(f2['mean_speed_cell'])} = {fmt(f2['mean_over_oscillation'])} of the v_z oscillation; at Γ = 0 the flow does decay "
        f"(max|ψ| = {fmt(num['onset']['gamma0_amplitude'])})",
        "differ" if persists else "agree",
        "a steady streaming flow, driven by the oscillation against the no-slip walls, persists at every Γ > 0; it is weak, "
        "not zero" if persists else "", "fig02")
    o = num["onset"]
    add("§II.B(a) onset", "convection sets in at a numerically determined Γ_c ≈ 1.5 (bouncing solutions below)",
        f"max|ψ| grows smoothly from Γ = 0: fit ∝ Γ^{o['exponent']:.2f}; local exponents "
        + ", ".join(fmt(v, 2) for v in o["local_exponents"])
        + "; relative to Γ = 2.25: " + ", ".join(f"{fmt(r, 2)} at {gg:g}" for gg, r in o["ratio_below"]),
        "differ", "no threshold in the mean flow of this model and scheme; the exact (Floquet) onset of the bouncing state is "
        "computed elsewhere (docs/stability.md, inconsistency 7)", "fig02_onset")


def _claims_fig3(add, num: dict, settings: Settings) -> None:
    """Fig. 3: roll count, wall direction, the mean density against eq. 7."""
    f3 = num["fig3"]
    a = f3["rk3_n"]
    if a.get("ok"):
        add("Fig. 3a rolls", f"Γ = {settings.gamma_convection:g}: two convection rolls",
            f"{a['n_main']} main rolls: {describe_rolls(a['rolls'], True)}; all ≥5%: {describe_rolls(a['rolls'])}; max|ψ| = {fmt(a['amplitude'], 4)}",
            _count_verdict(a, 2), "positions as (x/Lx, z/Lz) of the ψ extrema; small rolls listed with their share",
            "fig03")
        up = a["walls"]["left"] == "up" and a["walls"]["right"] == "up"
        add("Fig. 3a direction", "flow close to the walls is upward (the text also says the centre moves up, which mass "
            "conservation forbids)", f"{wall_words(a)} (band flux / max|ψ|: {fmt(a['walls']['left_flux'], 2)}, "
            f"{fmt(a['walls']['right_flux'], 2)}, centre {fmt(a['walls']['centre_flux'], 2)})",
            "agree" if up else "differ", "up at the walls, down in the middle", "fig03")
        add("Fig. 3b", "period-averaged density stays close to the static solution; the instantaneous one swings around it",
            f"centre column: max |ρ̄ − ρ_eq.7| = {fmt(a['profile_dev'])}; snapshot − mean up to {fmt(a['snapshot_swing'])}",
            "agree" if a["profile_dev"] < 0.05 else "differ", "", "fig03_density")


def _claims_aspect(add, num: dict, settings: Settings) -> None:
    """Figs. 4-5: rolls and locked layer of the narrow box, the wide boxes' rolls and quiet middle."""
    asp = num["aspect"]
    f1_ = asp.get("1", {})
    for key, label in (("0.5", "Fig. 4a"), ("0.5 tall", "Fig. 4a, tall box")):
        f4 = asp.get(key, {})
        if not (f4.get("ok") and f1_.get("ok")):
            continue
        higher = f4["main_z"] > f1_["main_z"] + 0.05
        box = f"{f4['nx']}×{f4['nz']} cells"
        add(label, "Nx/Nz = 0.5: the two rolls move to the top of the container",
            f"{box}: main rolls {describe_rolls(f4['rolls'], True)} (mean height z/Lz = {fmt(f4['main_z'], 2)}; Nx/Nz = 1: "
            f"{fmt(f1_['main_z'], 2)}); max|ψ| = {fmt(f4['amplitude'])}",
            "agree" if higher and f4["n_main"] == 2 else ("partly" if higher else "differ"),
            "" if key == "0.5" else "the paper's profile \"at x = 16\" is the centre of this 32-wide box", "fig04")
        add(label.replace("4a", "4b"), "particles near the bottom almost locked; density varies less at the bottom than at the top",
            f"{box}: locked layer (ρ̄ ≥ ρ_c − 0.01) up to z/Lz = {fmt(f4['locked_top'], 2)}, with |J̄| < {QUIET:.0%} of max in "
            f"{fmt(100 * f4['quiet_bottom'], 3)}% of it; max |ρ̄ − ρ_eq.7| = {fmt(f4['profile_dev'])}",
            "agree" if f4["quiet_bottom"] > 0.5 else "differ", "", "fig04")
    f5 = asp.get("2", {})
    if f5.get("ok"):
        cr = f5["corner_rolls"]
        add("Fig. 5a", "Nx/Nz = 2: two main rolls at the centre plus two small counter-rotating rolls at the top corners",
            f"{f5['n_main']} main rolls {describe_rolls(f5['rolls'], True)}; top-corner small rolls: {cr['n']} "
            f"({cr['counter_rotating']} counter-rotating): {describe_rolls(cr['list'])}; max|ψ| = {fmt(f5['amplitude'])}",
            *_fig5a_verdict(f5, cr), "fig05")
    f6 = asp.get("4", {})
    if f6.get("ok"):
        add("Fig. 5b", "Nx/Nz = 4: two rolls only near the side walls, a wide middle with zero convection",
            f"{f6['n_main']} main rolls at x/Lx = {', '.join(fmt(v, 2) for v in f6['main_x'])}; width with column max |J̄| < "
            f"{QUIET:.0%} of max: {fmt(100 * f6['quiet_width'], 3)}% of Lx; max|ψ| = {fmt(f6['amplitude'])}",
            "agree" if f6["n_main"] == 2 and f6["quiet_width"] > 0.3 else "differ", "", "fig05")


def _claims_longtail(add, num: dict, settings: Settings) -> None:
    """Section II.C's direction and Figs. 6-8 (each alpha at omega = 1 and the high omega)."""
    f3 = num["fig3"]
    lt = num["longtail"]
    w_hi = max(settings.omegas)
    ref = f3["rk3_n"]
    lt05 = lt.get("0.5_1", {})
    if lt05.get("ok") and ref.get("ok"):
        diff_dir = lt05["walls"]["left"] != ref["walls"]["left"] or lt05["walls"]["right"] != ref["walls"]["right"]
        add("§II.C direction", "with the long-tail law \"the direction of the convection rolls is quite different\" from the cutoff law",
            f"long tail α = 0.5, ω = 1: {wall_words(lt05)}, main rolls {describe_rolls(lt05['rolls'], True)}; cutoff Γ = "
            f"{settings.gamma_convection:g}: {wall_words(ref)}, main rolls {describe_rolls(ref['rolls'], True)}",
            "agree" if diff_dir else "differ",
            "" if diff_dir else "the same sense at the walls (up); what changes is where the rolls sit", "fig07")
    specs = [("Fig. 6a", 0.1, 1.0, 2, "α = 0.1, ω = 1: two rolls"),
             ("Fig. 6b", 0.1, w_hi, 2, f"α = 0.1, ω = {w_hi:g}: two rolls, higher flow rate close to the boundaries"),
             ("Fig. 7a", 0.5, 1.0, 4, "α = 0.5, ω = 1: four rolls"),
             ("Fig. 7b", 0.5, w_hi, 2, f"α = 0.5, ω = {w_hi:g}: two rolls, higher flow rate close to the boundaries"),
             ("Fig. 8a", 5.1, 1.0, 4, "α = 5.1, ω = 1: four rolls persist"),
             ("Fig. 8b", 5.1, w_hi, 2, f"α = 5.1, ω = {w_hi:g}: two rolls, higher flow rate close to the boundaries")]
    for item, al, w, want, paper in specs:
        f = lt.get(f"{al:g}_{w:g}")
        if f is None:
            continue
        extra, wall_more = None, None
        if w > 1 and f.get("ok"):
            lo = lt.get(f"{al:g}_1", {})
            extra = f"share of ∫|J̄| within Lx/8 of the side walls {fmt(f['wall_share'], 2)} (ω = 1: {fmt(lo.get('wall_share'), 2)})"
            wall_more = bool(lo.get("ok")) and f["wall_share"] > lo["wall_share"]
        verdict, ours, why = _lt_claim(f, want, paper, item, extra, wall_more)
        thr = num.get("launch_threshold", {}).get(f"{w:g}")
        if w > 1 and thr and f.get("ok"):
            why += f"; Γ = {settings.gamma_longtail:g} is far below the launch threshold √(1 + ω²τ²) = {thr:.2f} of eq. 13 at this ω"
        f8 = num.get("fig8_fine")
        if al == max(settings.alphas) and w == 1.0 and f8 and not f.get("ok"):
            ours += (f"; on {f8['nx']}² cells (dx halved, {f8['steps_per_period']} steps/period) it "
                     + (f"blew up too, {describe_blowup(f8['blowup'])}" if not f8["ok"] else f"survived the {f8['periods']} periods tried"))
        add(item, paper, ours, verdict, why, f"fig{item[5]:0>2}")


def _claim_fig9b(add, num: dict, settings: Settings) -> None:
    """Fig. 9b: the high-frequency mean flow decays, its one-period means look random."""
    lt = num["longtail"]
    w_hi = max(settings.omegas)
    f = lt.get(f"0.5_{w_hi:g}")
    fr = lt.get("0.5_resolved")
    if f is not None:
        parts = []
        pair = [("auto dt", f)] + ([(f"{settings.hf_resolved_steps} steps/period", fr)] if fr and not fr.get("skipped") else [])
        for lab, g_ in pair:
            if g_.get("ok"):
                h = g_["history"]
                op = g_.get("one_period", {})
                parts.append(f"{lab} (dt = {fmt(g_['dt'])}): max|ψ| falls from {fmt(h['peak'])} to {fmt(h['end'])} "
                             f"(×{fmt(h['end_over_peak'])}), then {h['trend']}; last {op.get('n')} one-period means vary by "
                             f"{fmt(100 * op.get('cv', float('nan')), 2)}% (coefficient of variation)")
            else:
                parts.append(f"{lab}: blew up")
        decays = all(g_.get("ok") and g_["history"]["end_over_peak"] < DIED for _, g_ in pair)
        random_ = all(g_.get("ok") and g_.get("one_period", {}).get("cv", 0) > 0.1 for _, g_ in pair)
        add("Fig. 9b", f"α = 0.5, ω = {w_hi:g}: the four-roll pattern disappears; one-period means look random and the convection "
            "decays with the periods", "; ".join(parts),
            "agree" if decays and random_ else ("partly" if decays else "differ"),
            (f"the mean flow decays by orders of magnitude to a small floor ({_floor_words(pair)}), and the one-period means "
             "repeat: periodic, not random" if decays and not random_ else "")
            + f"; at ω = {w_hi:g} the launch threshold of eq. 13 is Γ = √(1 + ω²τ²) = {num['launch_threshold'][f'{w_hi:g}']:.2f} "
            f"(at ω = 1: {num['launch_threshold']['1']:.2f}), so Γ = {settings.gamma_longtail:g} never lifts the bed", "fig09")

def _floor_words(pair) -> str:
    """Whether the floor a decayed mean flow stops at depends on the time step: measured, from the two
    runs of `pair` (automatic step and `hf_resolved_steps`), not assumed."""
    ends = [g_["history"]["end"] for _, g_ in pair if g_.get("ok")]
    if len(ends) < 2:
        return "one time step only: whether it depends on the step is not measured"
    change = abs(ends[1] - ends[0]) / max(abs(ends[0]), 1e-300)
    if change < 0.1:
        return (f"the same to {100 * change:.0f}% at {pair[1][0]}: converged in the time step, a residual mean flow of the "
                "forced oscillation, not a pattern")
    return f"{100 * change:.0f}% different at {pair[1][0]}: it depends on the time step (time-discretisation streaming)"


CLAIMS = (_claims_fig1, _claims_methods, _claims_fig2, _claims_fig3, _claims_aspect, _claims_longtail, _claim_fig9b)


def claims(num: dict, settings: Settings) -> list[dict]:
    """The claims table: paper item, what the paper says, our numbers, verdict, why."""
    rows = []

    def add(item, paper, ours, verdict, why="", fig=""):
        rows.append({"item": item, "paper": paper, "ours": ours, "verdict": verdict, "why": why, "figure": fig})

    for part in CLAIMS:
        part(add, num, settings)
    return rows
