"""Evaluate trained runs under disturbances: the paper's Table I (success rate against amplitude).

    python evaluate.py runs/adv runs/sac --adversary-from runs/adv --episodes 100 --out results/table1.json

Each run's protagonist (its latest checkpoint) is evaluated with a fixed key, so every policy sees the same
episodes and the same noise, under: no disturbance (`zero`), uniform noise U(-1, 1) scaled by alpha
(`random`), and a trained adversary scaled by alpha (`adversary`: the run's own for Adv-SAC runs, or the one
of --adversary-from). All amplitudes of a source are one vmapped, compiled call. Success is the paper's
("the valve reached the target at least once in the episode"); ROBEL's final-step success is saved too.
"""

from __future__ import annotations

import argparse
import json
import os
import sys


class UsageError(Exception):
    pass


def parse_floats(text: str, what: str) -> list[float]:
    try:
        values = [float(x) for x in text.split(",") if x.strip()]
    except ValueError:
        raise UsageError(f"{what} must be comma-separated numbers, got {text!r}") from None
    if not values:
        raise UsageError(f"{what} is empty; give at least one value, e.g. 0,0.5,0.8,1.0")
    return values


def load_run(run_dir: str):
    """(cfg, env, TrainState) of the latest checkpoint of `run_dir`."""
    import jax

    import envs
    from advjax import checkpoint
    from advjax.training import make_trainer

    try:
        cfg, options = checkpoint.read_config(run_dir)
    except ValueError as e:
        raise UsageError(str(e)) from None
    env = envs.make(cfg.task, **({"physics": cfg.physics} if cfg.task != "PointReach" else {}))
    template = jax.jit(make_trainer(env, cfg).init)(jax.random.key(cfg.seed))
    ckpts = checkpoint.Checkpoints(run_dir, include_buffer=options.get("save_buffer", True))
    return cfg, env, ckpts.restore(template)


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0], epilog=__doc__.split("\n\n", 1)[1],
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("runs", nargs="+", help="run directories made by train.py")
    p.add_argument("--adversary-from", default=None,
                   help="run whose adversary attacks every protagonist (default: each Adv-SAC run's own)")
    p.add_argument("--alphas", default="0,0.5,0.8,1.0", help="comma-separated amplitudes (default Table I's)")
    p.add_argument("--sources", default="zero,random,adversary", help="disturbance sources to evaluate")
    p.add_argument("--episodes", type=int, default=100, help="episodes per condition (default 100)")
    p.add_argument("--seed", type=int, default=0, help="evaluation key (the same for every policy)")
    p.add_argument("--out", default=None, help="write all results as JSON here (and a .md table beside it)")
    args = p.parse_args(argv)
    try:
        from advjax import disturbance
        from advjax.evaluation import evaluate_policies, format_table, make_evaluator

        alphas = parse_floats(args.alphas, "--alphas")
        if any(a < 0 or a != a for a in alphas):
            raise UsageError(f"--alphas must be >= 0, got {args.alphas}")
        sources = [s.strip() for s in args.sources.split(",") if s.strip()]
        for s in sources:
            if s not in disturbance.SOURCES:
                raise UsageError(f"unknown condition {s!r}; choose from {', '.join(disturbance.SOURCES)}")
        if args.episodes < 1:
            raise UsageError("--episodes must be >= 1")
        for d in args.runs + ([args.adversary_from] if args.adversary_from else []):
            if not os.path.isdir(d):
                raise UsageError(f"run directory {d} does not exist")
        adversary = load_run(args.adversary_from) if args.adversary_from else None
        results = []
        for run_dir in args.runs:
            cfg, env, ts = load_run(run_dir)
            adv_cfg, _, adv_ts = adversary if adversary else (cfg, env, ts)
            if adv_cfg.task != cfg.task:
                raise UsageError(f"{args.adversary_from} is a {adv_cfg.task} run, {run_dir} is {cfg.task}")
            run_sources = list(sources)
            if "adversary" in run_sources and adv_cfg.algo != "adv-sac":
                print(f"note: {run_dir} has no trained adversary (pass --adversary-from); skipping that source",
                      file=sys.stderr)
                run_sources.remove("adversary")
            ev = make_evaluator(env, cfg, args.episodes)
            res = evaluate_policies(ev, ts.pro.actor_params, adv_ts.adv.actor_params, ts.obs_stats, alphas,
                                    run_sources, args.seed)
            res.update(run=run_dir, task=cfg.task, algo=cfg.algo, train_alpha=cfg.alpha,
                       adversary_from=args.adversary_from or run_dir, iteration=int(ts.iteration),
                       env_steps=int(ts.env_steps))
            results.append(res)
            print(f"## {run_dir} ({cfg.algo}, trained alpha {cfg.alpha}, {int(ts.env_steps):,} env steps)")
            print(format_table(res, "success_once"))
            print(format_table(res, "return"))
        if args.out:
            os.makedirs(os.path.dirname(os.path.abspath(args.out)), exist_ok=True)
            with open(args.out, "w") as f:
                json.dump(results, f, indent=1)
            with open(os.path.splitext(args.out)[0] + ".md", "w") as f:
                for res in results:
                    f.write(f"## {res['run']} ({res['algo']})\n\n{format_table(res)}\n\n")
    except UsageError as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    except ValueError as e:
        print(f"error: {e}", file=sys.stderr)
        return 1
    return 0


if __name__ == "__main__":
    sys.exit(main())
