"""advjax.run.cpu_pool: the one-thread XLA CPU pool that keeps large CPU batches from hanging."""

import os

import pytest

from advjax.run import cpu_pool
from benchmarks import cpu_pool_hang

TWO_CPUS = hasattr(os, "sched_getaffinity") and len(os.sched_getaffinity(0)) >= 2


def test_the_pool_is_narrowed_only_where_jax_computes_on_the_cpu(monkeypatch):
    monkeypatch.setattr(cpu_pool, "gpu_build_installed", lambda: False)
    assert cpu_pool.wanted({}) == hasattr(os, "sched_setaffinity")
    assert not cpu_pool.wanted({"ADVJAX_CPU_POOL": "all"})
    assert not cpu_pool.wanted({"JAX_PLATFORMS": "cuda"})
    assert not cpu_pool.wanted({"JAX_PLATFORMS": "cuda,cpu"})
    monkeypatch.setattr(cpu_pool, "gpu_build_installed", lambda: True)
    monkeypatch.setattr(cpu_pool, "gpu_device_present", lambda: True)
    assert not cpu_pool.wanted({})  # a GPU build and a GPU: JAX computes on the GPU
    monkeypatch.setattr(cpu_pool, "gpu_device_present", lambda: False)
    assert cpu_pool.wanted({}) == hasattr(os, "sched_setaffinity")  # a GPU build without a GPU: on the CPU
    assert cpu_pool.wanted({"JAX_PLATFORMS": "cpu"}) == hasattr(os, "sched_setaffinity")
    with pytest.raises(ValueError, match="ADVJAX_CPU_POOL must be 'one' or 'all'"):
        cpu_pool.wanted({"ADVJAX_CPU_POOL": "two"})


def test_gpu_device_files_are_what_the_system_shows(tmp_path, monkeypatch):
    monkeypatch.setattr(cpu_pool, "GPU_DEVICE_FILES", (str(tmp_path / "nvidia[0-9]*"),))
    (tmp_path / "nvidiactl").touch()  # the control node alone is no card
    assert not cpu_pool.gpu_device_present()
    (tmp_path / "nvidia0").touch()
    assert cpu_pool.gpu_device_present()


def test_configure_leaves_an_initialised_jax_alone():
    import jax

    jax.devices()  # this process's backends exist (the other tests' too)
    assert cpu_pool.configure({"JAX_PLATFORMS": "cpu"}) is False


@pytest.mark.skipif(not TWO_CPUS, reason="the hang needs a pool of two or more threads")
def test_two_large_batched_factorisations_finish_with_the_one_thread_pool():
    # Two independent batched Cholesky factorisations of 2,048 matrices per step, as MJX's Newton solver makes
    # them for 2,048 envs; in a fresh process that calls cpu_pool.configure() first.
    res = cpu_pool_hang.case(2048, "one", timeout=90)
    assert res["result"] == "ok", res


@pytest.mark.slow
@pytest.mark.skipif(not TWO_CPUS, reason="the hang needs a pool of two or more threads")
def test_the_same_program_hangs_with_xlas_default_pool():
    # The negative control: what configure() avoids (jaxlib 0.10.2 on two or more CPUs). The deadlock is a race:
    # beside a training run on the other core the program once finished (2.7 s), while alone, and beside a busy
    # loop on the other core, it hung 3 times in 3. So up to three tries, and where none hung on a busy machine
    # the test cannot tell and skips.
    tries = []
    for _ in range(3):
        tries.append(cpu_pool_hang.case(2048, "all", timeout=20))
        if tries[-1]["result"] == "hang":
            return
    load = os.getloadavg()[0]
    if load > len(os.sched_getaffinity(0)) - 0.5:
        pytest.skip(f"no hang in 3 tries, but the machine is busy (load average {load:.1f}): {tries}")
    assert tries[-1]["result"] == "hang", tries
