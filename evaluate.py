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
import dataclasses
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


@dataclasses.dataclass
class Policy:
    """A protagonist or adversary actor loaded from a run directory or a policy export."""

    source: str  # the path it came from
    task: str
    physics: str
    algo: str
    train_alpha: float
    disturbance_mode: str
    hidden: tuple  # actor hidden widths
    actor_params: object
    obs_mean_std: object  # brax NestedMeanStd, or None when training did not normalise
    env_steps: int
    adversary: "Policy | None" = None  # the run's own adversary (Adv-SAC runs)
    can_sample: bool = True  # False for exports without a log-std head: use them deterministically


def load(path: str) -> Policy:
    """A run directory (its latest checkpoint) or an exported `policy_*.npz`."""
    import jax
    import numpy as np
    from brax.training.acme.running_statistics import NestedMeanStd

    from advjax import checkpoint
    from advjax.policy import actor_params_from_export, load_policy

    if path.endswith(".npz"):
        if not os.path.isfile(path):
            raise UsageError(f"policy export {path} does not exist")
        pol = load_policy(path)
        m = pol.meta
        stats = None
        if np.any(pol.obs_mean != 0) or np.any(pol.obs_std != 1):
            stats = NestedMeanStd(mean=pol.obs_mean, std=pol.obs_std)
        return Policy(path, m["task"], m["physics"], m["algo"], m["alpha"], m["disturbance_mode"],
                      tuple(k.shape[1] for k, _ in pol.hidden), actor_params_from_export(pol), stats,
                      m.get("env_steps", -1), can_sample=pol.log_std_head is not None)
    if not os.path.isdir(path):
        raise UsageError(f"run directory {path} does not exist")
    import envs
    from advjax.training import make_trainer

    try:
        cfg, options = checkpoint.read_config(path)
    except ValueError as e:
        raise UsageError(str(e)) from None
    env = envs.make(cfg.task, **({"physics": cfg.physics} if cfg.task != "PointReach" else {}))
    template = jax.jit(make_trainer(env, cfg).init)(jax.random.key(cfg.seed))
    ts = checkpoint.Checkpoints(path, include_buffer=options.get("save_buffer", True)).restore(template)
    stats = NestedMeanStd(mean=ts.obs_stats.mean, std=ts.obs_stats.std) if cfg.normalize_obs else None
    common = (cfg.task, cfg.physics, cfg.algo, cfg.alpha, cfg.disturbance_mode)
    pro = Policy(path, *common, cfg.protagonist.hidden, ts.pro.actor_params, stats, int(ts.env_steps))
    if cfg.algo == "adv-sac":
        pro.adversary = Policy(path, *common, cfg.adversary.hidden, ts.adv.actor_params, stats, int(ts.env_steps))
    return pro


def evaluation_config(pro: Policy, adv: Policy | None):
    from advjax.sac import SACConfig
    from advjax.training import TrainConfig

    return TrainConfig(task=pro.task, physics=pro.physics, algo=pro.algo, alpha=pro.train_alpha,
                       disturbance_mode=pro.disturbance_mode, normalize_obs=pro.obs_mean_std is not None,
                       protagonist=SACConfig(hidden=pro.hidden),
                       adversary=SACConfig(hidden=adv.hidden if adv else pro.hidden))


def write_figures(out_dir: str, sweeps: list, valves: list, mismatches: list) -> None:
    """sweep.json + fig4_alpha_sweep.png, valve_angle.json + fig5_valve_angle.png, mismatch.json +
    mismatch.png (each when computed)."""
    from advjax import plots

    for name, data, figure, png in (
        ("sweep", sweeps, plots.alpha_sweep_figure, "fig4_alpha_sweep.png"),
        ("valve_angle", valves, plots.valve_angle_figure, "fig5_valve_angle.png"),
        ("mismatch", mismatches, plots.mismatch_figure, "mismatch.png"),
    ):
        if not data:
            continue
        with open(os.path.join(out_dir, f"{name}.json"), "w") as f:
            json.dump(data, f, indent=1)
        png = os.path.join(out_dir, png)
        try:
            figure(data, png)
            print(f"wrote {png}")
        except ImportError:
            print(f"note: matplotlib is not installed; {name}.json written without its figure", file=sys.stderr)


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0], epilog=__doc__.split("\n\n", 1)[1],
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("runs", nargs="+", help="run directories made by train.py, or exported policy_*.npz files")
    p.add_argument("--adversary-from", default=None,
                   help="run (or policy_adversary.npz) whose adversary attacks every protagonist "
                        "(default: each Adv-SAC run's own)")
    p.add_argument("--alphas", default="0,0.5,0.8,1.0", help="comma-separated amplitudes (default Table I's)")
    p.add_argument("--sources", default="zero,random,adversary", help="disturbance sources to evaluate")
    p.add_argument("--episodes", type=int, default=100, help="episodes per condition (default 100)")
    p.add_argument("--seed", type=int, default=0, help="evaluation key (the same for every policy)")
    p.add_argument("--deterministic-adversary", action="store_true",
                   help="the adversary acts with tanh(mean) instead of sampling its policy")
    p.add_argument("--sweep", action="store_true",
                   help="also sweep alpha from 0 to --sweep-max (one vmapped call per source) and plot Fig. 4")
    p.add_argument("--sweep-max", type=float, default=1.4, help="largest alpha of the sweep (default 1.4)")
    p.add_argument("--sweep-step", type=float, default=0.1, help="alpha step of the sweep (default 0.1)")
    p.add_argument("--valve-alpha", type=float, default=None, metavar="ALPHA",
                   help="also record the valve angle against time at this alpha and plot Fig. 5")
    p.add_argument("--mismatch", action="store_true",
                   help="also scale each task parameter (damping, friction, gain, mass...) by 0.5..2 and the first "
                        "two jointly, one vmapped call per grid (model-mismatch table and heat map)")
    p.add_argument("--mismatch-source", default="zero", help="disturbance during the mismatch grid (default zero)")
    p.add_argument("--mismatch-alpha", type=float, default=0.0, help="its amplitude (default 0)")
    p.add_argument("--out", default=None,
                   help="write the Table I results as JSON here (a .md table, sweep.json, valve_angle.json "
                        "and PNG figures beside it)")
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
        sweep_alphas = []
        if args.sweep:
            if not (args.sweep_step > 0 and 0 <= args.sweep_max < 100):
                raise UsageError("--sweep-step must be > 0 and --sweep-max in [0, 100)")
            n = int(round(args.sweep_max / args.sweep_step)) + 1
            sweep_alphas = [round(i * args.sweep_step, 6) for i in range(n)]
        if args.mismatch and args.mismatch_source not in disturbance.SOURCES:
            raise UsageError(f"unknown condition {args.mismatch_source!r} for --mismatch-source")
        if not (args.mismatch_alpha >= 0):
            raise UsageError(f"--mismatch-alpha must be >= 0, got {args.mismatch_alpha}")
        if args.valve_alpha is not None and not (args.valve_alpha >= 0):
            raise UsageError(f"--valve-alpha must be >= 0, got {args.valve_alpha}")
        import envs

        shared_adv = None
        if args.adversary_from:
            shared_adv = load(args.adversary_from)
            shared_adv = shared_adv.adversary or shared_adv
        results, sweeps, valves, mismatches = [], [], [], []
        for path in args.runs:
            pro = load(path)
            adv = shared_adv or pro.adversary
            if adv is not None and adv.task != pro.task:
                raise UsageError(f"the adversary is a {adv.task} policy but {path} is {pro.task}")
            run_sources = list(sources)
            if "adversary" in run_sources and adv is None:
                print(f"note: {path} has no trained adversary (pass --adversary-from); skipping that source",
                      file=sys.stderr)
                run_sources.remove("adversary")
            cfg = evaluation_config(pro, adv)
            env = envs.make(cfg.task, **({"physics": cfg.physics} if cfg.task != "PointReach" else {}))
            adv_det = args.deterministic_adversary or (adv is not None and not adv.can_sample)
            if adv is not None and not adv.can_sample and not args.deterministic_adversary:
                print(f"note: {adv.source} has no log-std head; its adversary acts deterministically",
                      file=sys.stderr)
            ev = make_evaluator(env, cfg, args.episodes, adversary_deterministic=adv_det)
            adv_params = adv.actor_params if adv else pro.actor_params
            res = evaluate_policies(ev, pro.actor_params, adv_params, pro.obs_mean_std, alphas, run_sources,
                                    args.seed)
            res.update(run=path, task=cfg.task, algo=cfg.algo, train_alpha=cfg.alpha, adversary_deterministic=adv_det,
                       adversary_from=adv.source if adv else None, env_steps=pro.env_steps)
            results.append(res)
            extra = dict(run=path, algo=cfg.algo, adversary_from=res["adversary_from"])
            if sweep_alphas:
                sweep_sources = [x for x in run_sources if x != "zero"]
                sweeps.append({**extra, **evaluate_policies(ev, pro.actor_params, adv_params, pro.obs_mean_std,
                                                            sweep_alphas, sweep_sources, args.seed)})
            if args.mismatch:
                from advjax.evaluation import make_mismatch_evaluator, mismatch_grid

                source = args.mismatch_source
                if source == "adversary" and adv is None:
                    raise UsageError(f"--mismatch-source adversary needs an adversary for {path}")
                mev = make_mismatch_evaluator(env, cfg, args.episodes, adversary_deterministic=adv_det)
                mismatches.append({**extra, **mismatch_grid(mev, env, pro.actor_params, adv_params,
                                                            pro.obs_mean_std, args.mismatch_alpha, source,
                                                            seed=args.seed)})
            if args.valve_alpha is not None:
                valves.append({**extra, **evaluate_policies(ev, pro.actor_params, adv_params, pro.obs_mean_std,
                                                            [args.valve_alpha], run_sources, args.seed,
                                                            traces=True)})
            trained = f"trained alpha {cfg.alpha}" if cfg.algo == "adv-sac" else "no disturbance in training"
            print(f"## {path} ({cfg.algo}, {trained}, {pro.env_steps:,} env steps)")
            print(format_table(res, "success_once"))
            print(format_table(res, "return"))
        if args.out:
            os.makedirs(os.path.dirname(os.path.abspath(args.out)), exist_ok=True)
            with open(args.out, "w") as f:
                json.dump(results, f, indent=1)
            with open(os.path.splitext(args.out)[0] + ".md", "w") as f:
                for res in results:
                    f.write(f"## {res['run']} ({res['algo']})\n\n{format_table(res)}\n\n")
            out_dir = os.path.dirname(os.path.abspath(args.out))
            write_figures(out_dir, sweeps, valves, mismatches)
    except UsageError as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    except ValueError as e:
        print(f"error: {e}", file=sys.stderr)
        return 1
    return 0


if __name__ == "__main__":
    sys.exit(main())
