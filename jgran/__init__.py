"""jgran: the traffic equations (model B) of a vibrated granular bed, in JAX.

float64 is switched on at import (`JGRAN_FLOAT32=1` in the environment keeps
JAX's float32 default instead).
"""

import os as _os

import jax as _jax

if _os.environ.get("JGRAN_FLOAT32", "0") != "1":
    _jax.config.update("jax_enable_x64", True)

from .grid import Grid
from .laws import CutoffLaw, EnskogLaw, FunctionLaw, LongTailLaw
from .params import Params
from .state import State, initial_state, uniform_fixed_bed

__all__ = [
    "Grid",
    "State",
    "Params",
    "CutoffLaw",
    "LongTailLaw",
    "EnskogLaw",
    "FunctionLaw",
    "initial_state",
    "uniform_fixed_bed",
]
