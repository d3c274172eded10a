"""A training chunk's parts timed from a run's latest checkpoint and from a fresh state of the same config.

    python benchmarks/chunk_parts.py runs/DClawTurnFixed-adv-sac-cpu-s0 --repeats 3 --out chunk_parts.json

Whether a late chunk is slower than an early one because of the state it starts from (the policies, their
temperature, a full replay buffer) or because of the machine: one learner's `updates_per_rollout` updates
(`advjax.training.trainer.learn`, sampling from the replay included) and one training rollout of `num_envs` envs
(the training disturbance, both policies sampling) are jitted once and timed on both states, in turns
(fresh, trained, fresh, trained), each the best and the worst of `--repeats` calls after a compiling one.
`--chunk` also times one whole training chunk (`Trainer.train_chunk`, compiled once) from each state, once.
The fresh state has had the run's warm-up, so its buffer holds the warm-up's random steps.
"""

from __future__ import annotations

import argparse
import json
import platform
import sys
import time

sys.path.insert(0, __file__.rsplit("/benchmarks/", 1)[0])
from advjax.run import cpu_pool  # noqa: E402


def timed(call, state, repeats: int) -> dict:
    """{best_s, worst_s} of call(state, key) over `repeats` calls after a first (compiling) one."""
    import jax

    from benchmarks.env_throughput import call_seconds  # after cpu_pool.configure(): it imports train.py

    _, seconds = call_seconds(lambda i: call(state, jax.random.key(i)), repeats)
    return {"best_s": min(seconds), "worst_s": max(seconds)}


def main(argv=None) -> dict:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("run_dir", help="a train.py run directory (its config and latest checkpoint)")
    p.add_argument("--repeats", type=int, default=3, help="timed calls per part and state")
    p.add_argument("--rounds", type=int, default=2, help="turns of (fresh, trained)")
    p.add_argument("--chunk", action="store_true", help="also time one whole training chunk from each state")
    p.add_argument("--out", help="write the results as JSON here")
    args = p.parse_args(argv)
    cpu_pool.configure()
    import jax

    from advjax.io import checkpoint
    from advjax.training import trainer as training
    from advjax.io.runs import make_env
    from advjax.types import Role

    cfg, options = checkpoint.read_config(args.run_dir)
    env = make_env(cfg.task, cfg.physics)
    trainer = training.make_trainer(env, cfg)
    parts = trainer.train_chunk.args[0]  # the Parts the trainer's functions close over
    fresh = jax.jit(trainer.warmup)(jax.jit(trainer.init)(jax.random.key(cfg.seed)))
    trained = checkpoint.Checkpoints(args.run_dir, include_buffer=options.get("save_buffer", True),
                                    config=cfg).restore(fresh)
    n_updates = cfg.updates_per_rollout
    learn = jax.jit(lambda ts, k: training.learn(parts, ts, Role.PRO, k, n_updates)[1])
    rollout = jax.jit(lambda ts, k: parts.acting.rollout(*training.training_players(parts, ts), ts.alpha, k).reward)
    device = jax.devices()[0]
    res = {"run_dir": args.run_dir, "device": getattr(device, "device_kind", str(device)),
           "cpu": platform.processor() or platform.machine(), "num_envs": cfg.num_envs, "updates": n_updates,
           "trained_env_steps": int(trained.env_steps), "rounds": []}
    for r in range(args.rounds):
        for name, state in (("fresh", fresh), ("trained", trained)):
            row = {"round": r, "state": name, "updates": timed(learn, state, args.repeats),
                   "rollout": timed(rollout, state, args.repeats)}
            res["rounds"].append(row)
            print(f"round {r} {name:7s}: {n_updates} updates {row['updates']['best_s']:.2f}-"
                  f"{row['updates']['worst_s']:.2f} s | one rollout of {cfg.num_envs} envs "
                  f"{row['rollout']['best_s']:.2f}-{row['rollout']['worst_s']:.2f} s", flush=True)
        write(res, args.out)
    if args.chunk:
        chunk = jax.jit(trainer.train_chunk).lower(fresh).compile()
        res["chunk_s"] = {}
        for name, state in (("fresh", fresh), ("trained", trained)):
            t0 = time.perf_counter()
            jax.block_until_ready(chunk(state))
            res["chunk_s"][name] = time.perf_counter() - t0
            print(f"one chunk of {cfg.iterations_per_chunk} iterations from the {name} state: "
                  f"{res['chunk_s'][name]:.1f} s", flush=True)
            write(res, args.out)
    return res


def write(res: dict, path: str | None) -> None:
    if path:
        with open(path, "w") as f:
            json.dump(res, f, indent=1)


if __name__ == "__main__":
    main()
