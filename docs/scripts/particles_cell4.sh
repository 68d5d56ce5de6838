#!/bin/sh
# The 4-d-cell observation files docs/data/particles/*_cell4.nc (10 cells across 40 d), coarse-grained again from the
# run folders that particles_dataset.sh left in RUNS: the small grids the calibration fits (particles_calibrate.py).
set -e
RUNS=${RUNS:-/tmp/dem}
for name in w40_g1.5 w40_g2 w40_g2.25 w40_g2.5 w40_g3 w40_g4 w40_g2.25_frictionless w40_g2.25_frictionless_all w20_g2.25 w20_tall_g2.25 w80_g2.25; do
    nice -n 10 python -m jgran dem --coarse-grain "$RUNS/$name" --cell 4 --obs "docs/data/particles/${name}_cell4.nc" --no-plot
done
