"""Compile and run time of train.py's target check (advjax.training.target.make_target_check), or of its training
chunk, for a task and preset.

    python benchmarks/check_compile.py --task DClawTurnFixed --preset cpu --episodes 16 --out check.json
    python benchmarks/check_compile.py --program chunk --preset cpu --out chunk.json

The check runs the protagonist of a freshly initialised run under uniform noise at 0.05 and at the target
alpha and, for Adv-SAC, against the run's adversary; this times its compilation (lower and compile, no
persistent cache) and the best of `--repeats` calls, and records the rates, so two versions of the check can be
compared on one machine (their rates must agree: the same episodes). `--program chunk` times the training
chunk's compilation and one call of it after the warm-up, and counts the rollouts its program holds (scans of
episode_length steps, or of update_every steps when updates are interleaved, inside loops and conditionals
too): each is one copy of the physics for XLA to compile. Two versions of the trainer must give the same
metrics there too.
"""

from __future__ import annotations

import argparse
import json
import platform
import sys
import time

sys.path.insert(0, __file__.rsplit("/benchmarks/", 1)[0])
from advjax.run import cpu_pool  # noqa: E402


def rollout_scans(jaxpr, length: int) -> int:
    """Scans of `length` steps in a jaxpr, those inside loops and conditionals included."""
    count = 0
    for eqn in jaxpr.eqns:
        if eqn.primitive.name == "scan" and eqn.params["length"] == length:
            count += 1
        for v in eqn.params.values():
            for sub in v if isinstance(v, (tuple, list)) else (v,):
                inner = getattr(sub, "jaxpr", sub)
                if hasattr(inner, "eqns"):
                    count += rollout_scans(inner, length)
    return count


def time_chunk(env, cfg, run: bool = True) -> dict:
    """The training chunk of a fresh run of `cfg`: its rollout copies, compile time and, with `run`, one call's
    time (after the warm-up) and its last iteration's metrics."""
    import jax
    import numpy as np

    from advjax.training.trainer import make_trainer

    tr = make_trainer(env, cfg)
    init = jax.jit(tr.init) if run else lambda k: jax.eval_shape(tr.init, k)  # the compile needs no buffer
    ts = init(jax.random.key(cfg.seed))
    copies = rollout_scans(jax.make_jaxpr(tr.train_chunk)(ts).jaxpr, cfg.update_every or env.episode_length)
    t0 = time.perf_counter()
    compiled = jax.jit(tr.train_chunk).lower(ts).compile()
    compile_s = time.perf_counter() - t0
    res = {"iterations_per_chunk": cfg.iterations_per_chunk, "rollout_copies": copies, "compile_s": compile_s}
    if not run:
        return res
    ts = jax.block_until_ready(jax.jit(tr.warmup)(ts))
    t0 = time.perf_counter()
    _, metrics = jax.block_until_ready(compiled(ts))
    return {**res, "run_s": time.perf_counter() - t0,
            "last_iteration_metrics": {k: float(np.asarray(v)[-1]) for k, v in jax.device_get(metrics).items()}}


def main(argv=None) -> dict:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--program", choices=("check", "chunk"), default="check", help="what to compile and time")
    p.add_argument("--iterations-per-chunk", type=int, help="--program chunk: instead of the preset's")
    p.add_argument("--task", default="DClawTurnFixed")
    p.add_argument("--preset", default="cpu", help="the run's preset (networks, target alpha)")
    p.add_argument("--algo", default="adv-sac", choices=("adv-sac", "sac"))
    p.add_argument("--episodes", type=int, default=16, help="episodes per condition (train.py --target-episodes)")
    p.add_argument("--repeats", type=int, default=3,
                   help="timed calls after the compile (--program chunk: one, or with 0 none, the compile alone)")
    p.add_argument("--policies", metavar="DIR", help="a run directory or its exports (e.g. under results/): check "
                   "its trained protagonist and adversary instead of a fresh run's")
    p.add_argument("--batch-probe", action="store_true",
                   help="also evaluate.py's adversary cell at the target alpha with 1, 2 and 3 alphas vmapped beside "
                        "each other (the same episodes; rounding depends on the batch)")
    p.add_argument("--out", help="JSON file for the result")
    args = p.parse_args(argv)
    if args.program == "chunk" and (args.policies or args.batch_probe):
        p.error("--program chunk times a fresh run's training chunk; --policies and --batch-probe are the check's")
    cpu_pool.configure()
    import dataclasses

    import jax

    import envs
    from advjax.config import preset_config
    from advjax.evaluation.evaluators import device_name
    from advjax.training.target import make_target_check
    from advjax.training.trainer import make_trainer

    cfg = dataclasses.replace(preset_config(args.preset, args.task), algo=args.algo)
    if args.policies:
        from advjax.io import runs

        pro = runs.load_all(args.policies)[0]
        stats = runs.pair_stats(pro, pro.adversary)
        cfg = dataclasses.replace(runs.attack_config(pro, stats is not None), alpha=pro.train_alpha,
                                  adversary=dataclasses.replace(cfg.adversary, hidden=pro.adversary.hidden),
                                  target_alpha=cfg.target_alpha)
        call = (pro.actor_params, pro.adversary.actor_params, stats)
    env = envs.make_run_env(cfg.task, cfg.physics)
    head = {"device": device_name(), "host": platform.node(), "jax": jax.__version__, "task": cfg.task,
            "preset": args.preset, "algo": cfg.algo}
    if args.program == "chunk":
        if args.iterations_per_chunk:
            cfg = dataclasses.replace(cfg, iterations_per_chunk=args.iterations_per_chunk)
        res = {"benchmark": "chunk_compile", **head, **time_chunk(env, cfg, run=args.repeats > 0)}
        line = (f"{cfg.task} {cfg.algo} {args.preset}, {cfg.iterations_per_chunk} iterations per chunk on "
                f"{res['device']}: {res['rollout_copies']} rollout copies, compile {res['compile_s']:.1f} s")
        if (last := res.get("last_iteration_metrics")) is not None:
            line += (f", one chunk {res['run_s']:.1f} s; last iteration pro/return "
                     f"{last.get('pro/return', float('nan')):.6f}, adv/critic_loss "
                     f"{last.get('adv/critic_loss', float('nan')):.6f}")
        print(line)
        return write(res, args.out)
    if not args.policies:
        ts = make_trainer(env, cfg).init(jax.random.key(0))
        call = (ts.pro.actor_params, ts.adv.actor_params, ts.obs_stats)
    check = make_target_check(env, cfg, args.episodes)
    t0 = time.perf_counter()
    compiled = check.lower(*call).compile()
    compile_s = time.perf_counter() - t0
    seconds = []
    for _ in range(args.repeats):
        t0 = time.perf_counter()
        rates = jax.device_get(compiled(*call))
        seconds.append(time.perf_counter() - t0)
    probe = {}
    if args.batch_probe:
        import jax.numpy as jnp

        from advjax.training.target import UNDISTURBED_ALPHA
        from advjax.evaluation.evaluators import make_evaluator
        from advjax.training.players import Lineup

        evaluator, a = make_evaluator(env, Lineup.of(cfg), args.episodes), cfg.target_alpha
        for alphas in ([a], [UNDISTURBED_ALPHA, a], [UNDISTURBED_ALPHA, a, a]):
            r = evaluator(*call, jnp.asarray(alphas, jnp.float32), jax.random.key(0), "adversary")
            probe[str(alphas)] = float(jax.device_get(r["success_once"])[alphas.index(a)].mean())
        print(f"evaluate.py's adversary cell at alpha {a} beside other alphas: {probe}")
    res = {"benchmark": "check_compile", **head, "policies": args.policies, "episodes": args.episodes,
           "compile_s": compile_s, "run_s_best": min(seconds), "rates": {k: float(v) for k, v in rates.items()},
           "adversary_cell_by_batch": probe}
    print(f"{cfg.task} {cfg.algo} {args.policies or args.preset}, {args.episodes} episodes per condition on "
          f"{res['device']}: "
          f"compile {compile_s:.1f} s, run {min(seconds):.2f} s (best of {args.repeats}), rates {res['rates']}")
    return write(res, args.out)


def write(res: dict, out: str | None) -> dict:
    if out:
        with open(out, "w") as f:
            json.dump(res, f, indent=1)
    return res


if __name__ == "__main__":
    main()
