"""Raw MJX env throughput: env steps per second against the number of parallel envs, per physics profile.

    python benchmarks/env_throughput.py --task DClawTurnFixed --profiles fast faithful \
        --batch-sizes 1 64 1024 8192 32768 --out results.json

Each measurement jits one `lax.scan` of `steps` batched env steps with uniform random actions, runs it once to
compile (reported apart), then times a second run. The random actions come from a key inside the scan, so
nothing crosses to the host while it runs.

`--rollout` also times, at every batch size, the training rollout itself: `make_trainer(env, cfg).rollout`
with cfg the `gpu` preset of train.py for the task (Adv-SAC, its networks and observation normalisation) at
num_envs = the batch, the adversary source, both policies sampling their actions, at the training amplitude:
a synchronous reset of the whole batch, then one episode (the task's episode length) in which the
protagonist and the adversary both act at every step. Its env steps/s (`rollout_steps_per_s`, batch x
episode length / time) against the raw figure of the same batch (`rollout_vs_raw`) says how much of the raw
ceiling a training rollout keeps. Replay writes and gradient updates are not part of it (train.py's chunk
times hold everything).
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
import train  # noqa: E402
from advjax.run import cpu_pool  # noqa: E402


def make_rollout(env, steps):
    def rollout(states, key):
        def body(carry, _):
            s, k = carry
            k, sub = jax.random.split(k)
            a = jax.random.uniform(sub, (s.obs.shape[0], env.action_size), minval=-1.0, maxval=1.0)
            s = jax.vmap(env.step)(s, a)
            return (s, k), s.reward.mean()

        (states, _), rewards = jax.lax.scan(body, (states, key), None, length=steps)
        return states, rewards

    return jax.jit(rollout, donate_argnums=0)


def call_seconds(call, repeats):
    """(seconds of call(1), which compiles; [seconds of call(2), ..., call(1 + repeats)]), each call's result
    blocked on."""
    def timed(i):
        t0 = time.perf_counter()
        jax.block_until_ready(call(i))
        return time.perf_counter() - t0

    return timed(1), [timed(2 + i) for i in range(repeats)]


def time_calls(call, repeats):
    """(seconds of call(1), which compiles; best seconds of the `repeats` calls after it) (call_seconds)."""
    first, seconds = call_seconds(call, repeats)
    return first, min(seconds)


def parse_profile(task: str, text: str):
    """A profile name, or a name with overrides: 'fast+max_geom_pairs=8+max_contact_points=24'."""
    name, *overrides = text.split("+")
    if not overrides:
        return name
    base = envs.make(task, physics=name).profile
    fields = {k: type(getattr(base, k))(v) for k, v in (o.split("=", 1) for o in overrides)}
    return dataclasses.replace(base, **fields)


def measure(env, batch, steps, repeats=2):
    keys = jax.random.split(jax.random.key(0), batch)
    states = jax.jit(jax.vmap(env.reset))(keys)
    rollout = make_rollout(env, steps)

    def call(i):  # the states are donated, so every call continues from the last one's
        nonlocal states
        states, rewards = rollout(states, jax.random.key(i))
        return rewards

    compile_s, best = time_calls(call, repeats)
    return {"batch": batch, "steps": steps, "compile_s": compile_s, "run_s": best, "steps_per_s": batch * steps / best}


def gpu_preset_config(task: str, batch: int, episode_length: int):
    """train.py's `gpu` preset for `task` (Adv-SAC) at num_envs = batch, with the smallest replay it accepts
    (the rollout never touches the replay)."""
    cfg = train.build_config(train.parse_args(["--task", task, "--preset", "gpu", "--num-envs", str(batch)]))
    capacity = max(batch * episode_length, cfg.protagonist.batch_size, cfg.adversary.batch_size)
    return dataclasses.replace(cfg, buffer_capacity=capacity)


def measure_rollout(env, cfg, repeats=2):
    """Env steps/s of one training rollout (reset + one episode, both policies sampling) of cfg.num_envs envs."""
    from advjax.training.trainer import make_trainer

    trainer = make_trainer(env, cfg)
    ts = jax.jit(trainer.init)(jax.random.key(0))
    alpha = ts.alpha

    @jax.jit
    def rollout(key):
        players = (trainer.agents.protagonist(ts.pro.actor_params, ts.obs_stats),
                   trainer.agents.adversary(ts.adv.actor_params, ts.obs_stats))
        r = trainer.acting.rollout(*players, alpha, key)
        return jax.tree.map(lambda x: x.sum(), r.metrics)  # a small output, so no episode leaves the device

    compile_s, best = time_calls(lambda i: rollout(jax.random.key(i)), repeats)
    steps = cfg.num_envs * env.episode_length
    return {"rollout_compile_s": compile_s, "rollout_run_s": best, "rollout_env_steps": steps,
            "rollout_steps_per_s": steps / best}


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--task", default="DClawTurnFixed")
    p.add_argument("--profiles", nargs="+", default=["fast", "faithful"],
                   help="profile names, each optionally with field overrides: fast+max_geom_pairs=8")
    p.add_argument("--batch-sizes", nargs="+", type=int, default=[1, 64, 1024, 4096, 8192, 16384, 32768])
    p.add_argument("--steps", type=int, default=40, help="env steps per timed scan")
    p.add_argument("--max-env-steps", type=float, default=2e6,
                   help="shrink the scan for big batches so one timing is at most this many env steps")
    p.add_argument("--max-seconds", type=float, default=60.0,
                   help="skip larger batches of a profile once one timing takes longer than this")
    p.add_argument("--impl", default="jax", choices=("jax", "warp"), help="MJX backend: jax or warp")
    p.add_argument("--warp-contacts-per-env", type=int, default=48,
                   help="Warp: contact capacity per env; the batch's naconmax is this x the batch size (default 48)")
    p.add_argument("--rollout", action="store_true",
                   help="also time the training rollout (gpu preset, both policies acting) at every batch size")
    p.add_argument("--out", default=None, help="write the results as JSON here")
    args = p.parse_args(argv)
    cpu_pool.configure()  # on a CPU, a one-thread XLA pool (advjax.run.cpu_pool; ADVJAX_CPU_POOL=all keeps all)
    results = {"device": str(jax.devices()[0].device_kind), "platform": platform.platform(),
               "jax": jax.__version__, "task": args.task, "impl": args.impl, "rows": []}
    print(f"device: {results['device']}  task: {args.task}  impl: {args.impl}", flush=True)
    for profile in args.profiles:
        for batch in args.batch_sizes:
            # Warp sizes its contact buffer for the whole batch (as train.py does), so each batch size gets its
            # own env.
            try:
                backend = train.env_backend(args.task, args.impl, args.warp_contacts_per_env, batch)
            except train.UsageError as e:
                p.error(str(e))
            env = envs.make(args.task, physics=parse_profile(args.task, profile), **backend)
            steps = max(1, min(args.steps, int(args.max_env_steps // batch)))
            row = {"profile": profile, **measure(env, batch, steps)}
            results["rows"].append(row)
            print(f"{profile:9s} batch {batch:6d} steps {steps:3d}: {row['steps_per_s']:12.0f} env steps/s "
                  f"(compile {row['compile_s']:.1f} s)", flush=True)
            if args.rollout:
                cfg = dataclasses.replace(gpu_preset_config(args.task, batch, env.episode_length),
                                          physics=env.config.physics)
                row.update(measure_rollout(env, cfg))
                row["rollout_vs_raw"] = row["rollout_steps_per_s"] / row["steps_per_s"]
                print(f"{'':9s} training rollout, both policies: {row['rollout_steps_per_s']:12.0f} env steps/s "
                      f"= {100 * row['rollout_vs_raw']:.0f} % of raw (compile {row['rollout_compile_s']:.1f} s)",
                      flush=True)
            if args.out:
                with open(args.out, "w") as f:
                    json.dump(results, f, indent=1)
            if row["run_s"] > args.max_seconds:
                print(f"{profile}: stopping at batch {batch} (one timing took {row['run_s']:.0f} s)")
                break
    return results


if __name__ == "__main__":
    main()
