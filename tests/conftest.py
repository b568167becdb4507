"""Strict test settings shared by the whole suite (STYLE.md, "Tests").

- rank promotion raises, so silent broadcasting is a test failure;
- x64 is enabled so that float64 references are available; library code casts to float32 itself,
  and tests of float32 accuracy pass float32 arrays explicitly;
- `shared_data` gives the path of ../shared/data or skips with a clear message;
- one XLA compilation cache per test run (below).
"""

from __future__ import annotations

import atexit
import os
import pathlib
import shutil
import tempfile

os.environ.setdefault("XLA_FLAGS", "--xla_force_host_platform_device_count=2")
os.environ.setdefault("MPLBACKEND", "Agg")
# No program from an earlier run: `llt` commands run in-process or as subprocesses do not use the user's
# cache (~/.cache/llt-jax/xla) ...
os.environ.setdefault("LLT_JAX_CACHE", "0")
# ... but each program compiles once per run: a fresh folder made by the first process of the run (pytest
# itself, or xdist's controller, whose workers and every subprocess inherit the variable), removed at its
# end. The two workers, the `llt` subprocesses and the tests that build the same program again load it
# instead of compiling it again; tests that count compilations count loads from the cache too.
if "LLT_TEST_XLA_CACHE" not in os.environ:
    os.environ["LLT_TEST_XLA_CACHE"] = tempfile.mkdtemp(prefix="llt-test-xla-")
    atexit.register(shutil.rmtree, os.environ["LLT_TEST_XLA_CACHE"], True)
os.environ["JAX_COMPILATION_CACHE_DIR"] = os.environ["LLT_TEST_XLA_CACHE"]

import jax  # noqa: E402
import pytest  # noqa: E402
from hypothesis import HealthCheck, settings  # noqa: E402

jax.config.update("jax_numpy_rank_promotion", "raise")
jax.config.update("jax_enable_x64", True)

settings.register_profile(
    "llt",
    max_examples=25,
    deadline=None,
    suppress_health_check=[HealthCheck.too_slow],
    derandomize=True,
)
settings.load_profile("llt")

REPO = pathlib.Path(__file__).resolve().parents[1]
SHARED_DATA = REPO.parent / "shared" / "data"


@pytest.fixture(scope="session")
def shared_data() -> pathlib.Path:
    """Path of ../shared/data; tests that need the real mocap skip when it is absent."""
    if not (SHARED_DATA / "bandai-walk").is_dir():
        pytest.skip(f"real mocap not found at {SHARED_DATA / 'bandai-walk'} (../shared is absent)")
    return SHARED_DATA
