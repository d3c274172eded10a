"""Wall-clock of a vmapped population of N (alpha, seed) members against one member alone, same config.

    python benchmarks/population_scaling.py --preset gpu --iterations 4 --alphas 0.2,0.4,0.6,0.8 --seeds 2 \
        --out population.json

Both runs go through train.py's `train` (warm-up, ahead-of-time compiled chunk, checkpoints off the clock):
the single run is `--alpha <first> --seed 0`, the population every alpha x seed. Reported per run: the
warm-up (with its compile), the chunk compile, the training seconds (sum of chunk wall-clock) and env steps/s
over all members, and the population's training time as a multiple of the single member's.
"""

from __future__ import annotations

import argparse
import json
import os
import re
import sys
import tempfile
import time

sys.path.insert(0, __file__.rsplit("/benchmarks/", 1)[0])
import train as train_cli  # noqa: E402


def run(argv, members):
    import jax

    args = train_cli.parse_args(argv)
    cfg = train_cli.build_config(args)
    members = train_cli.population_members(args, cfg) if members else None
    lines = []
    with tempfile.TemporaryDirectory() as d:
        t0 = time.perf_counter()
        ts, history, env, *_ = train_cli.train(cfg, os.path.join(d, "run"), save_buffer=False, quiet=True,
                                              log=lines.append, members=members)
        jax.block_until_ready(ts)
        total = time.perf_counter() - t0
    text = "\n".join(lines)
    warm = float(re.search(r"warmup: .* in ([0-9.]+) s", text).group(1))
    comp = float(re.search(r"compiled the training chunk in ([0-9.]+) s", text).group(1))
    n = len(members) if members else 1
    chunks = {}
    for row in history:  # one row per member and iteration; chunk_seconds repeats within a chunk
        chunks.setdefault(int(row["iteration"] - 1) // cfg.iterations_per_chunk, row["chunk_seconds"])
    train_s = sum(chunks.values())
    steps = cfg.iterations * (cfg.pro_rollouts + (cfg.adv_rollouts if cfg.learns_adversary else 0)) \
        * cfg.num_envs * env.episode_length * n
    return {"members": n, "warmup_with_compile_s": warm, "chunk_compile_s": comp, "train_s": train_s,
            "total_s": total, "env_steps": steps, "env_steps_per_s": steps / train_s}


def main(argv=None):
    import jax

    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--task", default="DClawTurnFixed")
    p.add_argument("--algo", default="adv-sac")
    p.add_argument("--preset", default="tiny")
    p.add_argument("--iterations", type=int, default=4)
    p.add_argument("--alphas", default="0.2,0.4,0.6,0.8")
    p.add_argument("--seeds", type=int, default=2)
    p.add_argument("--out", default=None)
    args = p.parse_args(argv)
    base = ["--task", args.task, "--algo", args.algo, "--preset", args.preset, "--iterations", str(args.iterations)]
    single = run(base + ["--alpha", args.alphas.split(",")[0]], members=False)
    print(f"single member: {json.dumps(single)}", flush=True)
    pop = run(base + ["--alpha", args.alphas, "--seeds", str(args.seeds)], members=True)
    print(f"population:    {json.dumps(pop)}", flush=True)
    res = {"device": jax.devices()[0].device_kind, "jax": jax.__version__, "argv": base, "single": single,
           "population": pop, "train_time_ratio": pop["train_s"] / single["train_s"],
           "total_time_ratio": pop["total_s"] / single["total_s"]}
    print("| run | members | warm-up (with compile) s | chunk compile s | training s | env steps/s (all) |\n"
          "|---|---|---|---|---|---|\n"
          + "\n".join(f"| {k} | {r['members']} | {r['warmup_with_compile_s']:.1f} | {r['chunk_compile_s']:.1f} | "
                      f"{r['train_s']:.1f} | {r['env_steps_per_s']:,.0f} |" for k, r in (("single", single),
                                                                                     ("population", pop)))
          + f"\n\npopulation / single training time: {res['train_time_ratio']:.2f}x "
            f"(total with compile {res['total_time_ratio']:.2f}x)")
    if args.out:
        with open(args.out, "w") as f:
            json.dump(res, f, indent=1)
    return res


if __name__ == "__main__":
    main()
