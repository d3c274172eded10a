"""Compiling beside running: the training chunk and the target check compile on threads while the warm-up
runs, in as many workers as the host has cores for."""

from __future__ import annotations
import concurrent.futures
import os
import threading
import time
from typing import Any, NamedTuple

import jax

from advjax.run.compile_cache import Tally


def shapes_of(tree):
    """`tree`'s arrays (or ShapeDtypeStructs) as jax.ShapeDtypeStruct (shape, dtype, sharding, weak type): what a
    program compiles for."""
    return jax.tree.map(lambda x: jax.ShapeDtypeStruct(x.shape, x.dtype, sharding=x.sharding,
                                                       weak_type=getattr(x, "weak_type", False)), tree)


class Compiled(NamedTuple):
    """A background compile's result."""

    program: Any  # the compiled program
    seconds: float  # its compilation's wall-clock
    tally: Tally  # tracing, lowering, XLA seconds and the persistent cache's hits (advjax.run.compile_cache)


_COMPILERS: list = []  # (thread, stop event) of every compile_in_background call of this process


def compile_workers(n_jobs: int, platform: str | None = None, cores: int | None = None) -> int:
    """Threads compile_in_background compiles on: one (the jobs one after another) where the programs run on the
    CPU or the host has fewer than 8 cores, since there a compile takes the core XLA's one-thread pool leaves
    free (advjax.run.cpu_pool); every job at once on an accelerator's host with 8 cores or more, where XLA's
    compiles use several threads each and the host otherwise idles (on an H200 with 16 host cores the D'Claw
    training chunk and the target check took 48 s each, one after the other)."""
    platform = jax.default_backend() if platform is None else platform
    cores = (os.cpu_count() or 1) if cores is None else cores
    return 1 if platform == "cpu" or cores < 8 else max(1, n_jobs)


def compile_in_background(jobs, workers: int | None = None) -> list:
    """Compiles each (jitted function, example arguments) of `jobs` on daemon threads while the caller goes on
    running others: `workers` threads (default compile_workers), each taking every workers-th job in order, so
    with one thread they compile one after another. Returns one Future per job, resolving to a Compiled
    (program, seconds, tally) or raising what failed. The arguments' shapes are taken now, so the
    caller may donate them afterwards."""
    jobs = [(fn, shapes_of(args)) for fn, args in jobs]
    futures = [concurrent.futures.Future() for _ in jobs]
    workers = compile_workers(len(jobs)) if workers is None else workers
    stop = threading.Event()

    def work(mine):
        for (fn, args), future in mine:
            if stop.is_set():  # stop_background_compiles: the run ended before this job was needed
                future.cancel()
                continue
            t0 = time.perf_counter()
            try:
                with Tally() as tally:
                    program = fn.lower(*args).compile()
                future.set_result(Compiled(program, time.perf_counter() - t0, tally))
            except BaseException as e:  # handed to whoever waits for it
                future.set_exception(e)

    pairs = list(zip(jobs, futures))
    for w in range(min(workers, len(pairs)) or 1):
        thread = threading.Thread(target=work, args=(pairs[w::workers],), name=f"advjax-compile-{w}",
                                  daemon=True)  # daemon: Ctrl-C does not wait
        thread.start()
        _COMPILERS.append((thread, stop))
    return futures


def stop_background_compiles() -> bool:
    """Starts no further background compile; True while one is still running. XLA aborts the process (exit
    134, "terminate called") if the interpreter shuts down during a compile, so a command line that sees True
    ends with os._exit once its files are closed (cli.exit_now)."""
    for _, stop in _COMPILERS:
        stop.set()
    _COMPILERS[:] = [(t, s) for t, s in _COMPILERS if t.is_alive()]
    return bool(_COMPILERS)
