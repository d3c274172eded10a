"""Evaluation of trained policies under disturbances, vmapped over amplitudes (one compile per source).

Every condition uses the same fixed key, so two policies see the same episodes and the same noise. The
protagonist acts deterministically (tanh of its mean). A learned adversary samples from its stochastic
policy, which is what it is: with a deterministic reset and a deterministic adversary every episode would
be the same episode.
"""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np

from advjax.training import episode_summary, make_trainer

TABLE_ALPHAS = (0.0, 0.5, 0.8, 1.0)  # the paper's Table I amplitudes


def make_evaluator(env, cfg, episodes: int, adversary_deterministic: bool = False):
    """(pro_params, adv_params, obs_stats, alphas [A], key, source) -> dict of [A, episodes] arrays."""
    trainer = make_trainer(env, dataclasses.replace(cfg, num_envs=episodes))

    def one(pro_params, adv_params, obs_stats, alpha, key, source):
        r = trainer.rollout(pro_params, adv_params, obs_stats, alpha, key, source, deterministic=True,
                            adversary_deterministic=adversary_deterministic)
        out = episode_summary(r)
        if "valve_angle" in r.metrics:
            out["valve_angle"] = r.metrics["valve_angle"].T  # [episodes, T]
        return out

    def evaluate(pro_params, adv_params, obs_stats, alphas, key, source):
        return jax.vmap(lambda a: one(pro_params, adv_params, obs_stats, a, key, source))(alphas)

    return jax.jit(evaluate, static_argnames="source")


def evaluate_policies(evaluator, pro_params, adv_params, obs_stats, alphas, sources, seed=0,
                      traces: bool = False) -> dict:
    """Per source and alpha: the mean of each per-episode result and the return's standard deviation, as
    plain Python lists. With `traces`, also the valve angle's per-step mean, std, min and max over episodes."""
    key = jax.random.key(seed)
    out = {"alphas": [float(a) for a in alphas]}  # as given, not as float32 rounds them
    alphas = jnp.asarray(alphas, jnp.float32)
    for source in sources:
        res = jax.device_get(evaluator(pro_params, adv_params, obs_stats, alphas, key, source))
        out[source] = {k: np.asarray(v).mean(axis=1).tolist() for k, v in res.items() if k != "valve_angle"}
        out[source]["return_std"] = np.asarray(res["return"]).std(axis=1).tolist()
        out[source]["episodes"] = int(np.asarray(res["return"]).shape[1])
        if traces and "valve_angle" in res:
            angle = np.asarray(res["valve_angle"])  # [A, episodes, T]
            out[source]["valve_angle"] = {stat: getattr(np, stat)(angle, axis=1).tolist()
                                          for stat in ("mean", "std", "min", "max")}
    return out


def evaluate_run_state(env, trainer, ts, cfg, episodes: int, alphas=TABLE_ALPHAS, seed=0) -> dict:
    """The protagonist of a run under no disturbance, uniform noise and the run's own adversary."""
    evaluator = make_evaluator(env, cfg, episodes)
    sources = ["zero", "random"] + (["adversary"] if cfg.algo == "adv-sac" else [])
    res = evaluate_policies(evaluator, ts.pro.actor_params, ts.adv.actor_params, ts.obs_stats, alphas,
                            sources, seed)
    return {"task": cfg.task, "algo": cfg.algo, "train_alpha": cfg.alpha, **res}


def format_table(results: dict, metric: str = "success_once") -> str:
    """A Markdown table: one row per disturbance source, one column per alpha."""
    alphas = results["alphas"]
    lines = [f"| {results.get('algo', '')} {metric} | " + " | ".join(f"alpha={a:g}" for a in alphas) + " |",
             "|---|" + "---|" * len(alphas)]
    for source in ("zero", "random", "adversary"):
        if source in results and metric in results[source]:
            vals = results[source][metric]
            fmt = (lambda v: f"{100 * v:.0f}%") if metric.startswith("success") else (lambda v: f"{v:.1f}")
            lines.append(f"| {source} | " + " | ".join(fmt(v) for v in vals) + " |")
    return "\n".join(lines)
