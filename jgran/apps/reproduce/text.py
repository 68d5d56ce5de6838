"""Text pieces shared by the claims, the report and the figures: numbers, rolls and wall directions as words."""

from __future__ import annotations

import numpy as np

from ...analysis.diagnostics import MAIN_FRACTION


def describe_rolls(rolls, main_only=False) -> str:
    rs = [r for r in rolls if r["strength"] >= MAIN_FRACTION] if main_only else rolls
    if not rs:
        return "none"
    parts = []
    for r in rs:
        share = "" if r["strength"] >= MAIN_FRACTION else f" {r['strength']:.0%}"
        parts.append(f"{r['sense']} ({r['x']:.2f}, {r['z']:.2f}){share}")
    return ", ".join(parts)


def fmt(x, digits=3):
    if x is None:
        return "—"
    if isinstance(x, str):
        return x
    if not np.isfinite(x):
        return "nan"
    return f"{x:.{digits}g}"


def wall_words(f):
    w = f["walls"]
    return f"left wall {w['left']}, right wall {w['right']}, centre {w['centre']}"

