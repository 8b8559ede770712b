"""Turn on JAX's persistent compilation cache (CLIs and tests call `enable()`).

The cache lives in $TELEGATE_JAX_CACHE, else $XDG_CACHE_HOME/telegate_jax/jax, else
~/.cache/telegate_jax/jax. Compiling the MJX step takes minutes on a 2-core CPU; a
warm cache turns that into seconds for every later process.
"""

from __future__ import annotations

import os
from pathlib import Path


def cache_dir() -> Path:
    env = os.environ.get("TELEGATE_JAX_CACHE")
    if env:
        return Path(env)
    base = os.environ.get("XDG_CACHE_HOME") or Path.home() / ".cache"
    return Path(base) / "telegate_jax" / "jax"


def enable(path: str | os.PathLike | None = None) -> Path:
    import jax

    where = Path(path) if path else cache_dir()
    where.mkdir(parents=True, exist_ok=True)
    jax.config.update("jax_compilation_cache_dir", str(where))
    # cache everything that took noticeable time to compile, whatever its size
    jax.config.update("jax_persistent_cache_min_compile_time_secs", 0.5)
    jax.config.update("jax_persistent_cache_min_entry_size_bytes", 0)
    return where
