"""jgran's benchmarks: one entry point, one results file per section.

    python -m benchmarks --list
    python -m benchmarks SECTION [--quick] [options]     # python -m benchmarks SECTION --help

Each section is a module `benchmarks/<section>.py` with a `main(argv)`; a full run writes
`benchmarks/results/<section>.json` (machine, versions, date, commit, command, numbers), `--quick`
runs a small version in well under a minute and writes only to a temporary folder.
"""

#: section name -> (module, the question it answers)
SECTIONS = {
    "step": ("step", "the step's speed per scheme, precision and grid against this CPU's peak (roofline), "
                     "and the robust step against the centred one"),
    "sweep": ("sweep", "jgran sweep against one library solve_batch call of the same members, float32 against "
                       "float64 end to end"),
    "peers": ("peers", "jgran against a batched NumPy version of its scheme and py-pde's numba backend; "
                       "scaling in batch and grid, float32, the gradient"),
    "imex": ("imex", "IMEX against rk3 at equal accuracy: the implicit solve's cost, single runs per grid, "
                     "a 128^2 sweep"),
    "continuation": ("continuation", "jgran continue against the brute-force sweep of the same range; the "
                                     "Neimark-Sacker point continued in tau"),
    "maps": ("maps", "a Gamma x omega map with members at their own step against all at the finest step"),
    "fit": ("fit", "recovery of a learned V0(rho) by jgran fit --law spline, and its cost"),
    "first-result": ("first_result", "how long a user waits for the first result of jgran sweep and jgran run"),
    "gpu": ("gpu", "the step and large batches on an accelerator, achieved memory bandwidth (needs a GPU)"),
}
