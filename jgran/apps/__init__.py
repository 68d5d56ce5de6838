"""Applications built on the pipeline: sweeps (bifurcation diagrams), fits, the paper's reproduction, studies."""
