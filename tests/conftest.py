import os

os.environ.setdefault("MPLBACKEND", "Agg")
# the CLI's persistent compilation cache stays off in tests (tests/test_cli_cache.py switches it on in a
# subprocess): each run compiles as a fresh machine does, whatever earlier runs left in ~/.cache
os.environ.setdefault("JGRAN_CACHE_DIR", "off")

import jax  # noqa: E402

jax.config.update("jax_enable_x64", True)
