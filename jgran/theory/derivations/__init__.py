"""Symbolic (sympy) re-derivations of the paper's analytic formulas.

`linearisation`: the mode equation (eq. 20) of the uniform bouncing block,
re-derived from model B (eqs. 1-3); run ``python -m jgran.theory.derivations.linearisation``.
"""
