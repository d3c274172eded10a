"""Test settings shared by every file: JAX on CPU, and JAX's persistent compilation cache when
JAX_COMPILATION_CACHE_DIR is set. There are no shared fixtures: each file compiles what it needs once, in
module-scoped fixtures, since compiling MJX on CPU dominates test time.

Tests marked `slow` (pyproject.toml registers the marker) compile MJX for D'Claw or DoubleArmPick, learn, or
run a long CLI job: `python -m pytest` runs everything, `python -m pytest -m "not slow"` the quick tier.
"""

import os

import jax

# Tests run on CPU; the persistent cache makes repeated runs (and CI reruns) skip most compilation.
jax.config.update("jax_platforms", "cpu")
_cache = os.environ.get("JAX_COMPILATION_CACHE_DIR")
if _cache:
    jax.config.update("jax_compilation_cache_dir", _cache)
    jax.config.update("jax_persistent_cache_min_compile_time_secs", 0.5)
