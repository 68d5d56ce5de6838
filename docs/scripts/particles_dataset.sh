#!/bin/sh
# The committed coarse-grained dataset docs/data/particles/*.nc (issue 31): one LAMMPS run each, one core,
# run one after another. RUNS=/tmp/dem holds the run folders (dumps, restarts: ~160 MB each, not committed).
set -e
RUNS=${RUNS:-/tmp/dem}
DATA=docs/data/particles
run() {  # name, flags...
    name=$1; shift
    rm -rf "$RUNS/$name"
    nice -n 10 python -m jgran dem "$@" --out "$RUNS/$name" --obs "$DATA/$name.nc"
}
for g in 1.5 2 2.25 2.5 3 4; do
    run "w40_g$g" --gamma "$g"                      # aspect 1 (40 x 40 d box), 800 grains, frictional walls
done
run w40_g2.25_frictionless --gamma 2.25 --wall-friction 0
run w20_g2.25 --gamma 2.25 --width 20              # box aspect 0.5 (the bed about as deep as wide)
run w80_g2.25 --gamma 2.25 --width 80              # box aspect 2 (bed about 4 times as wide as deep)
run w40_g2.25_frictionless_all --gamma 2.25 --wall-friction 0 --plate-friction 0   # no wall friction anywhere
run w20_tall_g2.25 --gamma 2.25 --width 20 --layers 40 --height 60   # aspect 0.5 of the bed: a vertically long container
