"""XLA's CPU thread pool for the command-line tools (train.py, evaluate.py): one thread where JAX runs on the CPU.

(evaluate.py keeps the default pool where its work is Table I-like cells of at most 256 episodes each (32 for
DoubleArmPick, whose larger Hessians split the kernel's batch sooner), which it
runs one per CPU on host threads, far below the hang's 1,024 factorisations per call; `--exploit`, `--mismatch`,
larger cells or ADVJAX_CPU_POOL=one give it this module's one-thread pool, as train.py always has.)

On the CPU, MJX's Newton solver factorises every env's constraint Hessian with LAPACK's batched Cholesky
(jaxlib 0.10.2's `lapack_spotrf_ffi`). From about 1,024 factorisations per call that kernel splits its batch
over XLA's intra-op thread pool and waits for the parts on the thread that called it; when two such calls run
at once (independent parts of one program do), every thread of a two-thread pool waits and nothing runs
again: the process hangs at 0 % CPU. Seen with `train.py --num-envs 1536`, a 6-member population of 256
envs and `evaluate.py --exploit --exploit-envs 256` on 2 cores; `benchmarks/cpu_pool_hang.py` reproduces it
in a few lines and `tests/run/test_cpu_pool.py` checks the remedy.

The remedy: the pool is created with a single thread, which runs such a kernel's parts itself. XLA sizes the
pool from the CPUs the creating thread may use, so `configure()` restricts the calling thread to one CPU,
creates JAX's CPU client, then lets every thread of the process use all CPUs again (the pool keeps its one
thread; compilation's threads use every CPU). Large kernels then run on one thread at a time
(`benchmarks/cpu_pool_hang.py` measures what that costs). ADVJAX_CPU_POOL=all keeps XLA's default pool
(faster for large batches; safe below about 1,000 envs per program in the runs measured). Nothing changes
where a GPU build of jax is installed and a GPU device is present, on systems without CPU affinity, or once
JAX's backends exist.
"""

from __future__ import annotations

import glob
import importlib.metadata
import os

ENV_VAR = "ADVJAX_CPU_POOL"  # "all": keep XLA's default CPU thread pool (one thread per CPU)


def gpu_build_installed() -> bool:
    """Whether a GPU plugin of jax (jax-cuda*/jax-rocm*) is installed."""
    for dist in importlib.metadata.distributions():
        name = (dist.metadata["Name"] or "").lower().replace("_", "-")
        if name.startswith(("jax-cuda", "jax-rocm")):
            return True
    return False


GPU_DEVICE_FILES = ("/dev/nvidia[0-9]*", "/dev/kfd")  # an NVIDIA card's device node; AMD's compute driver


def gpu_device_present() -> bool:
    """Whether the system shows a GPU to processes (the device files a CUDA or ROCm build of jax opens), without
    initialising JAX."""
    return any(glob.glob(pattern) for pattern in GPU_DEVICE_FILES)


def wanted(environ=None) -> bool:
    """Whether configure() should make the pool single-threaded: not turned off by ADVJAX_CPU_POOL=all, and
    JAX will compute on the CPU (JAX_PLATFORMS names only cpu, or no GPU build of jax is installed, or one is
    but the system has no GPU device)."""
    environ = os.environ if environ is None else environ
    setting = environ.get(ENV_VAR, "one").strip().lower()
    if setting not in ("one", "all"):
        raise ValueError(f"{ENV_VAR} must be 'one' or 'all', got {setting!r}")
    if setting == "all" or not hasattr(os, "sched_setaffinity"):
        return False
    return not computes_on_gpu(environ)


def computes_on_gpu(environ=None) -> bool:
    """Whether JAX will compute on a GPU, told without initialising JAX (so before configure() and
    jax.distributed.initialize): JAX_PLATFORMS names more than cpu, or, where it is unset, a GPU build of jax
    is installed and the system shows a GPU device."""
    environ = os.environ if environ is None else environ
    platforms = [p.strip() for p in environ.get("JAX_PLATFORMS", "").lower().split(",") if p.strip()]
    if platforms:
        return platforms != ["cpu"]
    return gpu_build_installed() and gpu_device_present()


def configure(environ=None) -> bool:
    """Creates JAX's CPU client with a one-thread pool where wanted() (see the module docstring); returns
    whether it did. Call after jax.distributed.initialize and before anything else initialises JAX."""
    if not wanted(environ):
        return False
    import jax
    from jax._src import xla_bridge

    if xla_bridge.backends_are_initialized():
        return False
    cpus = os.sched_getaffinity(0)
    os.sched_setaffinity(0, {min(cpus)})
    try:
        jax.devices("cpu")
    finally:
        # The pool keeps the size it was created with; every thread (the client's too) may use all CPUs again.
        for tid in _threads():
            try:
                os.sched_setaffinity(tid, cpus)
            except OSError:  # a thread that ended meanwhile
                pass
    return True


def _threads() -> list[int]:
    try:
        return [int(t) for t in os.listdir("/proc/self/task")]
    except OSError:  # no /proc: only this thread
        return [0]
