"""Particles: LAMMPS runs of the vibrated bed (`dem`), readers of particle data (`readers`), coarse-graining
to the model's cells (`coarse_grain`) and the observation file that `jgran fit --data` reads (`observations`).

The model's core never imports this package; LAMMPS is optional (`pip install 'jgran[dem]'`)."""

from .coarse_grain import CellGrid, CoarseFields, Frames, Plate, coarse_grain, overlap_areas, rectangle_overlap
from .observations import DEFAULT_DENSITY_SCALE, observation_dataset, write_observation
from .readers import read_lammps_dump, read_table

__all__ = ["CellGrid", "CoarseFields", "Frames", "Plate", "coarse_grain", "overlap_areas", "rectangle_overlap",
           "DEFAULT_DENSITY_SCALE", "observation_dataset", "write_observation", "read_lammps_dump", "read_table"]
