import os
import shutil
import tempfile
import uuid

os.environ.setdefault("MPLBACKEND", "Agg")


def _run_cache_dir():
    """One persistent compilation cache per test run, shared by its xdist workers and new each run.

    A program that several test files compile (the small default run, a sweep's chunk) is compiled once
    per run instead of once per worker and file, and each run still compiles as a fresh machine does,
    whatever earlier runs left in ~/.cache. JGRAN_TEST_CACHE=off switches it off."""
    if os.environ.get("JGRAN_TEST_CACHE", "").lower() in ("off", "0", "no"):
        return None
    # set in the first process of the run (pytest, or xdist's controller); its workers inherit it
    uid = os.environ.setdefault("JGRAN_TEST_RUN", f"{os.getpid()}-{uuid.uuid4().hex[:8]}")
    return os.path.join(tempfile.gettempdir(), f"jgran-test-cache-{uid}")


def _test_optimisation_level():
    """XLA's CPU back end compiles the tests' programs at LLVM's -O0: the same HLO programs (XLA's own passes,
    the fusions and the operations' order, are untouched), machine code that is cheaper to build. Compiling is
    about half of this suite's time, and -O0 cut a compile-bound file (tests/test_upwind.py) by 15-25 %.
    Set before JAX starts, and inherited by the subprocesses the tests start. JGRAN_TEST_XLA_OPT=default
    compiles as a user's run does (the numbers agree to rounding)."""
    if os.environ.get("JGRAN_TEST_XLA_OPT", "").lower() == "default":
        return
    flags = os.environ.get("XLA_FLAGS", "")
    if "xla_backend_optimization_level" not in flags:
        os.environ["XLA_FLAGS"] = (flags + " --xla_backend_optimization_level=0").strip()


_test_optimisation_level()
CACHE_DIR = _run_cache_dir()
# the CLI called in-process (jgran.cli.main) finds this cache already set and keeps it; tests/test_cli_cache.py
# runs the CLI in subprocesses with caches of their own
os.environ.setdefault("JGRAN_CACHE_DIR", CACHE_DIR or "off")

import jax  # noqa: E402

jax.config.update("jax_enable_x64", True)
if CACHE_DIR:
    os.makedirs(CACHE_DIR, exist_ok=True)
    jax.config.update("jax_compilation_cache_dir", CACHE_DIR)
    jax.config.update("jax_persistent_cache_min_compile_time_secs", 0.0)
    jax.config.update("jax_persistent_cache_min_entry_size_bytes", 0)


def pytest_sessionfinish(session, exitstatus):
    # the controller (or a run without xdist) removes the run's cache; workers leave it to the controller
    if CACHE_DIR and not os.environ.get("PYTEST_XDIST_WORKER"):
        shutil.rmtree(CACHE_DIR, ignore_errors=True)
