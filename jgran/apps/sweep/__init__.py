"""Parameter sweeps of model B: a whole bifurcation diagram in one compiled, vectorised call.

`sweep` runs a batch of members through `jgran.integrate.solve.solve` under `vmap`: the
vibration strength Gamma by default, any scalar leaf of `Params` (law leaves
such as `beta`, `rho_c`, `alpha` included), the mean density of the initial
state, one at a time, zipped, or the product of two. The batch axis is split
over every visible device (`jax.shard_map` over a one-axis `Mesh`, inputs
placed with `NamedSharding`), so the same call runs on one CPU, one GPU or a
multi-host cluster, and gives the same numbers on each.

Time is cut into `segments` of equal length. Each segment is one call of the
same compiled function, continuing from the previous segment's final state;
between segments the host records each member's convection amplitude (a
convergence history and the progress display) and which members went bad. A
member that blows up only marks itself: `vmap` keeps members independent, so
its NaNs never reach the others. Its failure is then located to the step by
re-running that member alone over the segment in which it failed.

`continuation` steps Gamma up and then down, each member starting from the
previous one's final state (hysteresis: a subcritical onset shows two
branches). `onset_analysis` decides from the amplitudes whether the mean flow
appears at a sharp threshold or grows smoothly from Gamma = 0.
"""

from ...files.io import sweep_dataset  # noqa: F401  (the sweep file is io's; re-exported, as documented)
from ...integrate.batch import to_host  # noqa: F401
from ...integrate.health import (  # noqa: F401
    FAILED,
    FINISHED,
    STATUS_MEANINGS,
    bad_cells,
    locate_failure,
)
from ...plots.bifurcation import plot_bifurcation  # noqa: F401
from .continuation import Continuation, continuation  # noqa: F401
from .members import (  # noqa: F401
    PARAM_NAMES,
    STATE_NAMES,
    batched_params,
    batched_state,
    member_table,
    parameter_path,
)
from .onset import onset_analysis  # noqa: F401
from .result import SweepResult, split_value, subset  # noqa: F401
from .run import (  # noqa: F401
    MAX_STEPS,
    STEP_GROUP_RATIO,
    device_mesh,
    segment_config,
    segment_length,
    step_groups,
    sweep,
)
