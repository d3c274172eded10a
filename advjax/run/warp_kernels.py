"""Warp kernels built ahead of time: MJX's Warp backend compiles its CUDA kernels (NVRTC) the first time each is
launched, which on a fresh GPU host takes longer than the rest of a run's start. This builds them once, for a
CUDA architecture, on any machine with warp-lang (no GPU needed), into a Warp kernel cache that a GPU run then
loads instead of compiling:

    python -m advjax.run.warp_kernels --task DClawTurnFixed:fast --arch 90 --out build/warp_kernels
    WARP_CACHE_PATH=build/warp_kernels python train.py ...      # or copy its folders into ~/.cache/warp/<version>

How: the task's reset and one step run on Warp's CPU device while every kernel launch is recorded (its module
and the block size a CUDA launch would use); each recorded module is then compiled for `--arch` as a CUBIN
(`warp.compile_aot_module`) at each recorded block size. A module's cache name holds a hash of its code and
options, so the GPU run finds exactly these files when its kernels are the same; where they are not (another
warp-lang, another model or profile, a CUDA-only branch of mujoco_warp), Warp compiles as before.
GPU runs under advjax ask Warp for CUBINs (envs.core.put_model sets warp.config.cuda_output), so both sides agree
on the output format."""

from __future__ import annotations

import argparse
import contextlib
import os
import sys
import time


@contextlib.contextmanager
def watching_launches(note):
    """Calls `note(kernel, dim, kwargs)` before every `wp.launch` / `wp.launch_tiled` inside, which then runs
    as it would."""
    import warp

    plain, tiled = warp.launch, warp.launch_tiled

    def launch(kernel, *args, **kwargs):
        note(kernel, kwargs["dim"] if "dim" in kwargs else args[0], kwargs)
        return plain(kernel, *args, **kwargs)

    def launch_tiled(kernel, *args, **kwargs):
        note(kernel, kwargs["dim"] if "dim" in kwargs else args[0], kwargs)
        return tiled(kernel, *args, **kwargs)

    warp.launch, warp.launch_tiled = launch, launch_tiled
    try:
        yield
    finally:
        warp.launch, warp.launch_tiled = plain, tiled


@contextlib.contextmanager
def recording_launches():
    """Yields a dict {module: set of block sizes} filled by every `wp.launch` / `wp.launch_tiled` inside, with
    the block size as a CUDA launch would resolve it (256 where none is given), not the 1 a CPU launch uses."""
    seen: dict = {}

    def note(kernel, dim, kwargs):
        block_dim = kwargs.get("block_dim")
        seen.setdefault(kernel.module, set()).add(256 if block_dim is None or block_dim <= 0 else int(block_dim))

    with watching_launches(note):
        yield seen


def step_once(task: str, physics: str | None, num_envs: int = 2):
    """Resets `num_envs` envs of `task` under MJX's Warp backend on the CPU and steps them once (zero action),
    which launches every kernel a training step does."""
    import jax
    import jax.numpy as jnp
    import envs

    kw = {"physics": physics} if physics and envs.has_physics(task) else {}
    env = envs.make(task, impl="warp", warp_naconmax=64 * num_envs, **kw)

    @jax.jit
    def run(key):
        s = jax.vmap(env.reset)(jax.random.split(key, num_envs))
        s = jax.vmap(env.step)(s, jnp.zeros((num_envs, env.action_size)))
        return s.reward

    return jax.block_until_ready(run(jax.random.key(0)))


def build(tasks: list[tuple[str, str | None]], arch: int, log=print) -> list[str]:
    """Compiles, for CUDA `arch`, every module the tasks' steps launch, into Warp's kernel cache directory
    (warp.config.kernel_cache_dir). Returns the CUBINs' paths."""
    import warp

    warp.config.cuda_output = "cubin"
    seen: dict = {}
    for task, physics in tasks:
        t0 = time.perf_counter()
        with recording_launches() as got:
            step_once(task, physics)
        for module, dims in got.items():
            seen.setdefault(module, set()).update(dims)
        log(f"{task} ({physics or 'default physics'}): {len(got)} modules launched, recorded in "
            f"{time.perf_counter() - t0:.1f} s")
    paths = []
    for module in sorted(seen, key=lambda m: m.name):
        for block_dim in sorted(seen[module]):
            t0 = time.perf_counter()
            paths.append(compile_module(module, block_dim, arch))
            log(f"  sm_{arch} block {block_dim:4d}  {time.perf_counter() - t0:6.1f} s  {module.name}")
    return paths


def compile_module(module, block_dim: int, arch: int) -> str:
    """Compiles Warp `module` for CUDA `arch` at `block_dim` threads a block into the kernel cache, under the
    name a CUDA launch at that block size looks for (the module's hash covers its block size); returns the
    CUBIN's path."""
    import warp

    default = module.options["block_dim"]
    module.options["block_dim"] = block_dim
    try:
        return str(warp.compile_aot_module(module, arch=arch, use_ptx=False)[0])
    finally:
        module.options["block_dim"] = default


def parse_task(text: str) -> tuple[str, str | None]:
    task, _, physics = text.partition(":")
    return task, physics or None


def main(argv=None) -> int:
    p = argparse.ArgumentParser(prog="python -m advjax.run.warp_kernels", description=__doc__.split("\n\n")[0],
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--task", nargs="+", default=[("DClawTurnFixed", "fast")], type=parse_task,
                   help="TASK[:PHYSICS] for each task and physics profile whose kernels to build "
                        "(default DClawTurnFixed:fast)")
    p.add_argument("--arch", type=int, default=90, help="CUDA compute capability, e.g. 90 for H100/H200, 80 for "
                                                         "A100 (default 90)")
    p.add_argument("--out", help="the kernel cache directory to fill (default: Warp's own, "
                                 "~/.cache/warp/<version>)")
    args = p.parse_args(argv)
    if args.arch < 75:
        print(f"error: --arch {args.arch}: warp-lang's NVRTC builds for compute capability 75 and above", file=sys.stderr)
        return 2
    if args.out:  # Warp reads its cache path when it initialises
        os.environ["WARP_CACHE_PATH"] = os.path.abspath(args.out)
    import advjax.run.backend as backend

    if not backend.has_warp():
        print('error: warp-lang is not installed; pip install -e ".[warp]" installs it', file=sys.stderr)
        return 2
    import envs

    for task, _ in args.task:
        if task not in envs.task_names() or not envs.has_physics(task):
            print(f"error: --task {task}: not an MJX task; one of "
                  f"{', '.join(t for t in envs.task_names() if envs.has_physics(t))}", file=sys.stderr)
            return 2
    t0 = time.perf_counter()
    try:
        paths = build(args.task, args.arch)
    except ValueError as e:  # an unknown physics profile, from envs.make
        print(f"error: {e}", file=sys.stderr)
        return 2
    import warp

    size = sum(os.path.getsize(p) for p in paths)
    print(f"built {len(paths)} CUBINs for sm_{args.arch} ({size / 2**20:.1f} MiB) in {warp.config.kernel_cache_dir}"
          f" in {time.perf_counter() - t0:.0f} s")
    return 0


if __name__ == "__main__":
    sys.exit(main())
