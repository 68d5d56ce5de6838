"""Analysis of solutions: diagnostics (streamfunction, rolls, amplitudes) and the exact Floquet analysis of the period map."""
