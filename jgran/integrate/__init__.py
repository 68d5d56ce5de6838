"""Time integration: stable step choice, the steppers, `solve`/`simulate`/`solve_batch`, and checkpointed runs in pieces."""
