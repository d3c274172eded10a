"""JAX's persistent compilation cache for the command-line tools (train.py, evaluate.py).

On by default: compiled programs are written to `cache_dir()` and a later run with the same programs loads
them instead of compiling again. The directory is JAX_COMPILATION_CACHE_DIR where set, else
$XDG_CACHE_HOME/advjax/jax, else ~/.cache/advjax/jax.
"""

from __future__ import annotations

import os

NO_CACHE_HELP = ("do not use JAX's persistent compilation cache (default: on, in $JAX_COMPILATION_CACHE_DIR, "
                 "else $XDG_CACHE_HOME/advjax/jax or ~/.cache/advjax/jax)")
MIN_COMPILE_SECONDS = 0.5  # programs that compile faster than this are not worth a cache entry


def cache_dir(environ=None) -> str:
    """Where compiled programs are kept (see the module docstring)."""
    environ = os.environ if environ is None else environ
    if environ.get("JAX_COMPILATION_CACHE_DIR"):
        return environ["JAX_COMPILATION_CACHE_DIR"]
    base = environ.get("XDG_CACHE_HOME") or os.path.join(os.path.expanduser("~"), ".cache")
    return os.path.join(base, "advjax", "jax")


def configure(enabled: bool = True, directory: str | None = None) -> str | None:
    """Turns the cache on in `directory` (default cache_dir()) and returns it, or turns it off (None; also
    where the directory cannot be created). Call before the first compilation."""
    import jax

    directory = directory or cache_dir()
    try:
        if enabled:
            os.makedirs(directory, exist_ok=True)
    except OSError:
        enabled = False
    if not enabled:
        jax.config.update("jax_enable_compilation_cache", False)
        return None
    jax.config.update("jax_enable_compilation_cache", True)
    jax.config.update("jax_compilation_cache_dir", directory)
    jax.config.update("jax_persistent_cache_min_compile_time_secs", MIN_COMPILE_SECONDS)
    return directory


def describe() -> str:
    """Where this process's compiled programs come from, in words: JAX's persistent cache (its directory and
    how many programs it holds) or compiling every program."""
    import jax

    if not jax.config.jax_enable_compilation_cache or not jax.config.jax_compilation_cache_dir:
        return "no compilation cache: every program compiles"  # --no-compile-cache
    directory = jax.config.jax_compilation_cache_dir
    try:
        names = [n for n in os.listdir(directory) if not n.startswith(".")]
    except OSError:
        names = []
    entries = [n for n in names if n.endswith("-cache")]  # JAX writes <key>-cache and <key>-atime per program
    held = len(entries) if entries else len(names)
    if not held:
        return f"JAX's compilation cache in {directory} is empty: every program compiles, kept for the next run"
    return (f"JAX's compilation cache in {directory} holds {held} programs: those this run needs load instead of "
            f"compiling")
