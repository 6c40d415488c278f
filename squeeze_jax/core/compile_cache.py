"""JAX's persistent compilation cache for the command-line tools.

On a CPU most of a short command's time is XLA compiling the same programs as last time
(``calibrate.py``: the seven hand-eye solvers, their refinements, the pixel refinement and
its bootstrap). ``enable_compile_cache()`` points JAX's persistent cache at a folder in the
user's cache directory, so that a second run on the same machine loads them instead.
"""

from __future__ import annotations

import os
from pathlib import Path

__all__ = ["cache_dir", "enable_compile_cache"]


def cache_dir(app: str = "squeeze_jax") -> Path:
    """``$JAX_COMPILATION_CACHE_DIR`` if set, else ``$XDG_CACHE_HOME/<app>/xla`` (default
    ``~/.cache/<app>/xla``)."""
    if os.environ.get("JAX_COMPILATION_CACHE_DIR"):
        return Path(os.environ["JAX_COMPILATION_CACHE_DIR"])
    base = os.environ.get("XDG_CACHE_HOME") or Path.home() / ".cache"
    return Path(base) / app / "xla"


def enable_compile_cache(path=None, *, min_compile_seconds: float = 0.5) -> Path | None:
    """Cache every compiled program that took ``min_compile_seconds`` or more in ``path``
    (default ``cache_dir()``); returns the folder, or None where it cannot be made (the
    command then runs as without the cache). With ``$JAX_COMPILATION_CACHE_DIR`` set and
    no ``path``, JAX already uses that folder and its settings are left as they are."""
    import jax

    if path is None and os.environ.get("JAX_COMPILATION_CACHE_DIR"):
        return cache_dir()

    path = Path(path) if path is not None else cache_dir()
    try:
        path.mkdir(parents=True, exist_ok=True)
    except OSError:
        return None
    jax.config.update("jax_compilation_cache_dir", str(path))
    jax.config.update("jax_persistent_cache_min_compile_time_secs", float(min_compile_seconds))
    return path
