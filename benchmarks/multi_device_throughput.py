"""Data-parallel training throughput: env steps/s and gradient updates/s of one training chunk against devices.

    python benchmarks/multi_device_throughput.py --devices 1 2 4 8 --out multi_device.json          # DClaw, gpu
    python benchmarks/multi_device_throughput.py --scaling weak --num-envs 512 --batch-size 4096    # per device
    XLA_FLAGS=--xla_force_host_platform_device_count=4 JAX_PLATFORMS=cpu \
        python benchmarks/multi_device_throughput.py --tiny --devices 1 2 4                        # CPU smoke run

For each device count n (those above the devices JAX sees are skipped) it builds the run's functions with
`make_trainer(env, cfg, mesh=make_mesh(first n devices))`, initialises, warms up the replay buffer, compiles
`train_chunk` (reported apart) and runs one chunk untimed, then times `--repeats` chunks (best one kept).
`--scaling strong` (default) keeps the global num_envs and batch size fixed, so more devices split the same
work; `--scaling weak` multiplies both by n, so every device keeps the same share. Env steps count the
rollouts of both phases; updates count the gradient steps of both agents. Timings on CPU devices forced
with XLA_FLAGS share the host's cores and say nothing about GPUs; they only check that the script runs.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import platform
import sys
import time

import jax

sys.path.insert(0, __file__.rsplit("/benchmarks/", 1)[0])
import envs  # noqa: E402
from advjax.agents.sac import SACConfig  # noqa: E402
from advjax.training.sharding import make_mesh, shard_train_state  # noqa: E402
from advjax.config import TrainConfig
from advjax.training.trainer import make_trainer  # noqa: E402


def base_config(args) -> TrainConfig:
    if args.tiny:
        sac = SACConfig(hidden=(16, 16), critic_hidden=(16, 16), batch_size=32)
        cfg = TrainConfig(task="PointReach", num_envs=8, pro_rollouts=1, adv_rollouts=1, iterations=2,
                          iterations_per_chunk=2, updates_per_rollout=4, warmup_rollouts=1, buffer_capacity=1024,
                          protagonist=sac, adversary=sac)
    else:  # train.py's gpu preset
        sac = SACConfig(batch_size=4096, layer_norm=True, tau=0.01, init_temperature=0.2)
        cfg = TrainConfig(task=args.task, physics=args.physics, num_envs=512, pro_rollouts=1, adv_rollouts=1,
                          iterations=8, iterations_per_chunk=8, updates_per_rollout=512, warmup_rollouts=1,
                          buffer_capacity=1_048_576, protagonist=sac, adversary=sac)
    sac_kw = {k: v for k, v in (("batch_size", args.batch_size),) if v is not None}
    if args.hidden:
        sac_kw.update(hidden=tuple(args.hidden), critic_hidden=tuple(args.hidden))
    kw = {k: v for k, v in dict(num_envs=args.num_envs, updates_per_rollout=args.updates_per_rollout,
                                buffer_capacity=args.buffer_capacity, iterations_per_chunk=args.iterations_per_chunk,
                                algo=args.algo).items() if v is not None}
    if "iterations_per_chunk" in kw:
        kw["iterations"] = kw["iterations_per_chunk"]
    sac = dataclasses.replace(cfg.protagonist, **sac_kw)
    return dataclasses.replace(cfg, protagonist=sac, adversary=sac, **kw)


def scaled(cfg: TrainConfig, n: int, scaling: str) -> TrainConfig:
    if scaling == "strong":
        return cfg
    sac = dataclasses.replace(cfg.protagonist, batch_size=cfg.protagonist.batch_size * n)
    return dataclasses.replace(cfg, num_envs=cfg.num_envs * n, buffer_capacity=cfg.buffer_capacity * n,
                               protagonist=sac, adversary=sac)


def measure(env, cfg: TrainConfig, devices, repeats: int) -> dict:
    mesh = make_mesh(devices)
    trainer = make_trainer(env, cfg, mesh=mesh)
    t0 = time.perf_counter()
    ts = shard_train_state(jax.jit(trainer.init)(jax.random.key(cfg.seed)), mesh)
    ts = jax.block_until_ready(jax.jit(trainer.warmup, donate_argnums=0)(ts))
    warmup_s = time.perf_counter() - t0
    t0 = time.perf_counter()
    chunk = jax.jit(trainer.train_chunk, donate_argnums=0).lower(ts).compile()
    compile_s = time.perf_counter() - t0
    ts, m = chunk(ts)  # untimed: first execution
    jax.block_until_ready(m)
    best = float("inf")
    for _ in range(repeats):
        t0 = time.perf_counter()
        ts, m = chunk(ts)
        jax.block_until_ready((ts, m))
        best = min(best, time.perf_counter() - t0)
    rollouts = cfg.pro_rollouts + (cfg.adv_rollouts if cfg.learns_adversary else 0)
    env_steps = cfg.iterations_per_chunk * rollouts * cfg.num_envs * env.episode_length
    updates = cfg.iterations_per_chunk * rollouts * cfg.updates_per_rollout
    return {"devices": len(devices), "num_envs": cfg.num_envs, "batch_size": cfg.protagonist.batch_size,
            "buffer_capacity": cfg.buffer_capacity, "updates_per_rollout": cfg.updates_per_rollout,
            "env_steps_per_chunk": env_steps, "updates_per_chunk": updates, "warmup_s": warmup_s,
            "compile_s": compile_s, "chunk_s": best, "env_steps_per_s": env_steps / best,
            "updates_per_s": updates / best, "samples_per_s": updates * cfg.protagonist.batch_size / best}


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0],
                                formatter_class=argparse.RawDescriptionHelpFormatter,
                                epilog=__doc__.split("\n\n", 1)[1])
    p.add_argument("--task", default="DClawTurnFixed")
    p.add_argument("--physics", default="fast")
    p.add_argument("--algo", default=None, help="adv-sac (default) or sac")
    p.add_argument("--devices", nargs="+", type=int, default=[1, 2, 4, 8], help="device counts to measure")
    p.add_argument("--scaling", choices=("strong", "weak"), default="strong",
                   help="strong: fixed global num_envs/batch; weak: num_envs, batch and buffer times the devices")
    p.add_argument("--num-envs", type=int, default=None, help="global parallel envs (per device count 1)")
    p.add_argument("--batch-size", type=int, default=None, help="global SAC batch of both agents")
    p.add_argument("--updates-per-rollout", type=int, default=None)
    p.add_argument("--buffer-capacity", type=int, default=None)
    p.add_argument("--iterations-per-chunk", type=int, default=None)
    p.add_argument("--hidden", nargs="+", type=int, default=None, help="actor and critic hidden widths")
    p.add_argument("--repeats", type=int, default=2, help="timed chunks per device count (best kept)")
    p.add_argument("--tiny", action="store_true", help="PointReach with tiny nets and batches (CPU smoke run)")
    p.add_argument("--out", default=None, help="write the results as JSON here")
    args = p.parse_args(argv)

    available = jax.devices()
    counts = [n for n in args.devices if 1 <= n <= len(available)]
    skipped = [n for n in args.devices if n not in counts]
    cfg = base_config(args)
    env = envs.make_run_env(cfg.task, cfg.physics)
    results = {"device": str(available[0].device_kind), "available_devices": len(available),
               "platform": platform.platform(), "jax": jax.__version__, "task": cfg.task, "algo": cfg.algo,
               "scaling": args.scaling, "config": dataclasses.asdict(cfg), "skipped_device_counts": skipped,
               "rows": []}
    print(f"device: {results['device']} x {len(available)}  task: {cfg.task}  scaling: {args.scaling}", flush=True)
    if skipped:
        print(f"skipping device counts {skipped}: only {len(available)} devices", flush=True)
    for n in counts:
        row = measure(env, scaled(cfg, n, args.scaling), available[:n], args.repeats)
        base = results["rows"][0] if results["rows"] else row
        row["speedup"] = row["env_steps_per_s"] / base["env_steps_per_s"]  # against the first count measured
        results["rows"].append(row)
        print(f"{n} device(s): num_envs {row['num_envs']:6d} batch {row['batch_size']:6d} | "
              f"{row['env_steps_per_s']:12,.0f} env steps/s {row['updates_per_s']:9,.1f} updates/s "
              f"| chunk {row['chunk_s']:.3f} s, compile {row['compile_s']:.1f} s", flush=True)
        if args.out:
            with open(args.out, "w") as f:
                json.dump(results, f, indent=1)
    return results


if __name__ == "__main__":
    main()
