"""Strict test settings shared by the whole suite (STYLE.md, "Tests").

- rank promotion raises, so silent broadcasting is a test failure;
- x64 is enabled so that float64 references are available; library code casts to float32 itself,
  and tests of float32 accuracy pass float32 arrays explicitly;
- `shared_data` gives the path of ../shared/data or skips with a clear message.
"""

from __future__ import annotations

import os
import pathlib

os.environ.setdefault("XLA_FLAGS", "--xla_force_host_platform_device_count=2")
os.environ.setdefault("MPLBACKEND", "Agg")
# Tests compile from scratch: no persistent XLA cache from `llt` commands run in-process or as subprocesses.
os.environ.setdefault("LLT_JAX_CACHE", "0")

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
