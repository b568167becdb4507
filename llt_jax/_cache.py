"""XLA's persistent compilation cache for llt-jax programs: a second process starts in seconds.

The tracker's step takes 10-20 s to compile on a 2-core CPU; with the cache, a later process with the
same program (same model config, shapes and JAX version) loads it from disk instead. `llt` turns it on
for every command; a library user calls `llt_jax.enable_compilation_cache()` once, before the first
jitted call (the README's "Calling it from JAX").
"""

from __future__ import annotations

import os
import pathlib

DEFAULT_DIR = pathlib.Path("~/.cache/llt-jax/xla")


def enable_compilation_cache(directory: str | os.PathLike | None = None) -> pathlib.Path | None:
    """Keep compiled programs in `directory` (default: `$LLT_JAX_CACHE_DIR`, else ~/.cache/llt-jax/xla,
    created where missing); programs that compile in under a second are not kept. Returns the folder, or
    None where `LLT_JAX_CACHE=0` turns the cache off. Any JAX program of the process is cached there,
    not only llt-jax's: this is JAX's global `jax_compilation_cache_dir` setting."""
    if os.environ.get("LLT_JAX_CACHE", "1") == "0":
        return None
    import jax

    if directory is None:
        directory = os.environ.get("LLT_JAX_CACHE_DIR") or DEFAULT_DIR
    path = pathlib.Path(directory).expanduser()
    path.mkdir(parents=True, exist_ok=True)
    jax.config.update("jax_compilation_cache_dir", str(path))
    jax.config.update("jax_persistent_cache_min_compile_time_secs", 1.0)
    return path
