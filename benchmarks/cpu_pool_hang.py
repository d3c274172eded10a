"""The CPU hang that advjax.run.cpu_pool avoids, reproduced, and what its remedy costs.

    python benchmarks/cpu_pool_hang.py --batches 512 1024 2048 --timeout 30 --out DIR

Part 1, each case in a fresh process under both pools (ADVJAX_CPU_POOL=all: XLA's default, one thread per CPU;
one: advjax.run.cpu_pool's single thread): a jitted scan of 20 steps, each with two independent batched Cholesky
factorisations of 10 x 10 matrices (the shape of D'Claw's constraint Hessian in MJX's Newton solver),
`batch` matrices each. A case that does not finish within --timeout seconds is reported as a hang.

Part 2, unless --no-speed: raw D'Claw env steps/s (benchmarks/env_throughput.py, physics `fast`) at
--speed-batches under both pools, one process each, one after the other on the same machine; a process
that has not finished after --speed-timeout seconds is killed and reported with the rows it wrote.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import subprocess
import sys
import time

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
sys.path.insert(0, ROOT)


def child(batch: int) -> None:
    from advjax.run import cpu_pool

    cpu_pool.configure()
    import jax
    import jax.numpy as jnp

    def factor(m):
        return jax.vmap(lambda a: jax.scipy.linalg.cho_factor(a)[0])(m)

    def run(a):
        def body(c, _):
            lower = factor(c) + factor(c * 1.01)  # two independent factorisations, free to run at once
            return c + 1e-6 * lower @ jnp.swapaxes(lower, -1, -2), None
        return jax.lax.scan(body, a, None, length=20)[0]

    a = jnp.broadcast_to(jnp.eye(10, dtype=jnp.float32) * 2.0, (batch, 10, 10))
    t0 = time.perf_counter()
    jax.block_until_ready(jax.jit(run)(a))
    print(json.dumps({"seconds": time.perf_counter() - t0}))


def pool_env(pool: str) -> dict:
    """This process's environment for a CPU-only child under `pool` ("all" or "one")."""
    from advjax.run import cpu_pool

    return {**os.environ, cpu_pool.ENV_VAR: pool, "JAX_PLATFORMS": "cpu"}


def case(batch: int, pool: str, timeout: float) -> dict:
    env = pool_env(pool)
    t0 = time.perf_counter()
    try:
        out = subprocess.run([sys.executable, __file__, "--child", str(batch)], env=env, capture_output=True,
                             text=True, timeout=timeout)
        result = "ok" if out.returncode == 0 else f"error (rc {out.returncode}): {out.stderr.strip()[-200:]}"
    except subprocess.TimeoutExpired:
        result = "hang"
    return {"batch": batch, "pool": pool, "result": result, "wall_s": round(time.perf_counter() - t0, 1)}


def speed(batches, pool: str, out_dir: str, timeout: float) -> dict:
    """env_throughput.py's rows under `pool`, and whether its process hung (no progress until `timeout`)."""
    path = os.path.join(out_dir, f"env_throughput_pool_{pool}.json")
    cmd = [sys.executable, os.path.join(ROOT, "benchmarks", "env_throughput.py"), "--profiles", "fast",
           "--batch-sizes", *map(str, batches), "--steps", "10", "--max-seconds", "60", "--out", path]
    env = pool_env(pool)
    try:
        subprocess.run(cmd, env=env, check=True, timeout=timeout)
        ended = "ok"
    except subprocess.TimeoutExpired:
        ended = f"killed after {timeout:.0f} s (a hang unless the rows show it still running)"
    rows = []
    if os.path.exists(path):
        with open(path) as f:
            rows = json.load(f)["rows"]
    return {"ended": ended, "rows": rows}


def main(argv=None) -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--child", type=int, help=argparse.SUPPRESS)
    p.add_argument("--batches", nargs="+", type=int, default=[512, 1024, 2048])
    p.add_argument("--timeout", type=float, default=30.0, help="seconds after which a case counts as a hang")
    p.add_argument("--no-speed", action="store_true", help="skip part 2")
    p.add_argument("--speed-batches", nargs="+", type=int, default=[16, 256])
    p.add_argument("--speed-timeout", type=float, default=600.0, help="seconds for each pool's throughput run")
    p.add_argument("--out", help="directory for hang.json (and the throughput files)")
    args = p.parse_args(argv)
    if args.child is not None:
        return child(args.child)
    if not args.out:
        p.error("--out is required")
    os.makedirs(args.out, exist_ok=True)
    report = {"machine": platform.node(), "cpus": len(os.sched_getaffinity(0)), "cases": []}
    for batch in args.batches:
        for pool in ("all", "one"):
            report["cases"].append(case(batch, pool, args.timeout))
            print(json.dumps(report["cases"][-1]), flush=True)
    if not args.no_speed:
        report["speed"] = {}
        for pool in ("all", "one"):
            report["speed"][pool] = speed(args.speed_batches, pool, args.out, args.speed_timeout)
            print(json.dumps({pool: report["speed"][pool]["ended"]}), flush=True)
    with open(os.path.join(args.out, "hang.json"), "w") as f:
        json.dump(report, f, indent=1)


if __name__ == "__main__":
    main()
