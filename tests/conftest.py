"""Shared fixtures. Compiling MJX on CPU dominates test time, so compiled functions are module-scoped."""

import os

import jax

# Tests run on CPU; the persistent cache makes repeated runs (and CI reruns) skip most compilation.
jax.config.update("jax_platforms", "cpu")
_cache = os.environ.get("JAX_COMPILATION_CACHE_DIR")
if _cache:
    jax.config.update("jax_compilation_cache_dir", _cache)
    jax.config.update("jax_persistent_cache_min_compile_time_secs", 0.5)
