"""The compile figures a run logs: per program and per thread, with the persistent cache's hits."""

import os
import threading

import jax
import jax.numpy as jnp
import pytest

from advjax.run import compile_cache
from advjax.run.compiling import compile_in_background


@pytest.fixture
def fresh_cache(tmp_path):
    """JAX's persistent cache in an empty directory, writing every program (restored afterwards)."""
    names = ("jax_enable_compilation_cache", "jax_compilation_cache_dir", "jax_persistent_cache_min_compile_time_secs",
             "jax_persistent_cache_min_entry_size_bytes")
    before = {n: getattr(jax.config, n) for n in names}
    d = str(tmp_path / "jax")
    compile_cache.configure(True, d)
    jax.config.update("jax_persistent_cache_min_compile_time_secs", 0.0)
    jax.config.update("jax_persistent_cache_min_entry_size_bytes", 0)
    from jax._src import compilation_cache as cc

    cc.reset_cache()  # the cache object binds its directory on first use
    yield d
    for n, v in before.items():
        jax.config.update(n, v)
    cc.reset_cache()


def test_a_tally_counts_its_own_threads_compiles_and_the_persistent_caches_hits(fresh_cache):
    def program(scale):
        return jax.jit(lambda x: jnp.tanh(x * scale).sum() + jnp.cumsum(x).max())

    x = jnp.arange(5.0)
    with compile_cache.Tally() as first:
        program(3.0).lower(x).compile()
    assert first["trace_s"] > 0 and first["lower_s"] > 0 and first["xla_s"] > 0
    assert (first["programs"], first["cache_hits"], first["cache_writes"]) == (1, 0, 1)
    assert "0 of 1 programs from the persistent cache; 1 written to it" in first.describe()
    with compile_cache.Tally() as again:  # a new function object of the same program: traced again, loaded
        program(3.0).lower(x).compile()
    assert (again["programs"], again["cache_hits"], again["cache_writes"]) == (1, 1, 0)
    assert "1 of 1 programs from the persistent cache" in again.describe()

    # A compile on another thread (as the training chunk beside the warm-up) lands in that thread's tally alone.
    started, release = threading.Event(), threading.Event()

    class Slow:  # a "jitted function" whose compile holds until this thread has compiled its own program
        def lower(self, *args):
            started.set()
            release.wait(60)
            return program(7.0).lower(x)

    future = compile_in_background([(Slow(), ())], workers=1)[0]
    started.wait(60)
    with compile_cache.Tally() as here:
        program(5.0).lower(x).compile()
    release.set()
    background = future.result(timeout=120)
    assert (here["programs"], here["cache_writes"]) == (1, 1)
    assert (background.tally["programs"], background.tally["cache_writes"]) == (1, 1)
    assert background.seconds >= background.tally["xla_s"] > 0
    assert here["programs"] == 1  # nothing of the background compile leaked into it


def test_without_the_persistent_cache_the_figures_say_so():
    before = (jax.config.jax_enable_compilation_cache, jax.config.jax_compilation_cache_dir)
    try:
        jax.config.update("jax_enable_compilation_cache", False)
        with compile_cache.Tally() as t:
            jax.jit(lambda v: v * 2 + 1).lower(jnp.ones(3)).compile()
        assert t.describe().endswith("; no persistent cache") and t["cache_hits"] == 0
    finally:
        jax.config.update("jax_enable_compilation_cache", before[0])


def test_warp_kernel_cache_line_says_what_was_built_and_where(tmp_path, monkeypatch):
    assert compile_cache.describe_warp_cache(None, None) is None  # Warp not loaded: no line
    d = str(tmp_path)
    line = compile_cache.describe_warp_cache((d, 0), (d, 37))
    assert line.startswith("Warp kernels: 37 modules built and kept in " + d)
    assert compile_cache.describe_warp_cache((d, 37), (d, 37)) == (
        f"Warp kernels: loaded from {d} (37 modules held, none built)")
    warp = pytest.importorskip("warp")
    for name in ("wp_a_1", "wp_b_2", "other"):
        os.makedirs(os.path.join(d, name))
    monkeypatch.setattr(warp.config, "kernel_cache_dir", d)
    assert compile_cache.warp_kernel_modules() == (d, 2)
