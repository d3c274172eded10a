"""Test settings shared by every file (tests/ and its folders): JAX on CPU, and JAX's persistent compilation cache
when JAX_COMPILATION_CACHE_DIR is set; and the trained runs that tests of several files read. Compiling MJX on CPU
dominates test time, so each file compiles what it needs once, in module-scoped fixtures; a run that files of
several folders read is made once per session here. Shared helpers (ROOT, point_config) are tests/helpers.py.

Tests marked `slow` (pyproject.toml registers the marker) compile MJX for D'Claw or DoubleArmPick, learn, or
run a long CLI job: `python -m pytest` runs everything, `python -m pytest -m "not slow"` the quick tier.
"""

import os

import jax
import pytest

# Tests run on CPU; the persistent cache makes repeated runs (and CI reruns) skip most compilation.
jax.config.update("jax_platforms", "cpu")
_cache = os.environ.get("JAX_COMPILATION_CACHE_DIR")
if _cache:
    jax.config.update("jax_compilation_cache_dir", _cache)
    jax.config.update("jax_persistent_cache_min_compile_time_secs", 0.5)


@pytest.fixture(scope="session")
def tiny_run(tmp_path_factory):
    """A tiny trained PointReach run directory (train.py's command line, 2 iterations), for evaluate.py and the
    evaluation tests. Read only: a test that writes into a run copies it first."""
    import train as train_cli

    d = str(tmp_path_factory.mktemp("tiny") / "run")
    assert train_cli.main(["--task", "PointReach", "--preset", "tiny", "--iterations", "2", "--num-envs", "8",
                           "--out", d, "--quiet"]) == 0
    return d


@pytest.fixture(scope="session")
def learned(tmp_path_factory):
    """{algo: (config, train state, env)} of a SAC and an Adv-SAC run that learned PointReach (slow tests only)."""
    import train as train_cli
    from tests.helpers import point_config

    d = tmp_path_factory.mktemp("learn")
    runs = {}
    for algo in ("sac", "adv-sac"):
        cfg = point_config(algo=algo, iterations=30, iterations_per_chunk=10, updates_per_rollout=24)
        ts, hist, env, tr, _ = train_cli.train(cfg, str(d / algo), quiet=True, log=lambda *a: None)
        runs[algo] = (cfg, ts, env)
    return runs
