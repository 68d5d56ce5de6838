"""The model: grid, state, parameters, mean-speed laws, wall ghosts and the right-hand sides of model B (centred and upwind)."""
