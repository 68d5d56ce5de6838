"""File formats: the run file and the sweep file, each with its writer and reader in one place."""
