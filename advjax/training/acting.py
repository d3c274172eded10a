"""One batched rollout of two players, for training, evaluation, videos, exploitability and the benchmarks.

    acting = make_acting(env, Mode.INTERNAL, episodes=100)
    agents = players.make_agents(env, lineup)
    r = acting.rollout(agents.protagonist(pro_params, obs_stats, deterministic=True), players.uniform(9), 0.8, key)
    episode_summary(r)["success_once"]           # [episodes]

A rollout is `episodes` envs reset together with fresh keys and stepped `env.episode_length` times. Each step
the protagonist and the disturbance (advjax.training.players policies: functions of the batched env state and a key)
act, and the disturbance's action enters the env by the mode (advjax.training.disturbance) at amplitude `alpha`. The
result is a time-major `Rollout` [T, episodes, ...]. `steps` runs any number of steps from given states (the
interleaved-update trainer steps a rollout in bursts with it).
"""

from __future__ import annotations

from typing import Any, Callable, NamedTuple

import jax
import jax.numpy as jnp

import envs  # noqa: F401  (loads MJX quietly, before brax imports it: see advjax/__init__.py)
from brax.training.acme import running_statistics, specs

from advjax.training import disturbance
from advjax.training.players import (NORM_CLIP, NORM_STD_MIN, Policy, Sizes, is_goal_task, normalize_obs, sizes, views)  # noqa: F401
from advjax.types import ObsStats, Rollout


def init_obs_stats(size: Sizes) -> ObsStats:
    """Empty running statistics of both agents' inputs."""
    spec = lambda n: specs.Array((n,), jnp.dtype("float32"))  # noqa: E731
    return ObsStats(pro=running_statistics.init_state(spec(size.obs)),
                    adv=running_statistics.init_state(spec(size.adv_obs)))


def update_obs_stats(normalize: bool, stats: ObsStats, pro_obs, adv_obs) -> ObsStats:
    """Both agents' statistics after a rollout's observations ([T, B, size] each); unchanged unless `normalize`."""
    if not normalize:
        return stats
    up = lambda st, x: running_statistics.update(st, x, std_min_value=NORM_STD_MIN)  # noqa: E731
    return ObsStats(pro=up(stats.pro, pro_obs), adv=up(stats.adv, adv_obs))


def agent_input(normalize: bool, obs, stats: ObsStats, who: str):
    """`who`'s (Role.PRO or Role.ADV) normalised input; `stats` is unused (may be None) unless `normalize`."""
    return normalize_obs(obs, getattr(stats, who)) if normalize else obs


class Steps(NamedTuple):
    """What Acting.steps returns."""

    last: Any  # the batched env State after the steps
    rollout: Rollout  # their Rollout [n, episodes, ...]


class Acting(NamedTuple):
    """Pure functions stepping `episodes` envs together, built by make_acting."""

    reset: Callable[..., Any]  # (key, env_params=None, keys=None) -> batched env State [episodes]
    steps: Callable[..., Steps]  # (states, step_keys [n], protagonist, disturbance, alpha, capture=None) -> Steps
    rollout: Callable[..., Rollout]  # (protagonist, disturbance, alpha, key, env_params=None, capture=None)
    size: Sizes


def make_acting(env, mode: str, episodes: int, batch_split: Callable = lambda tree: tree) -> Acting:
    """The rollout of `episodes` envs of `env` with the disturbance entering by `mode`. `batch_split` lays env
    states out over a device mesh."""
    size = sizes(env, mode)
    goal_task, B, T = is_goal_task(env), episodes, env.episode_length
    adv_view = views(env, mode)[1]

    def reset(key, env_params=None, keys=None):
        """The batch reset from `key` split over the envs, or from each env's own key of `keys` ([B])."""
        one = env.reset if env_params is None else (lambda k: env.reset(k, env_params))
        return batch_split(jax.vmap(one)(jax.random.split(key, B) if keys is None else keys))

    def steps(states, step_keys, protagonist: Policy, disturbance_: Policy, alpha, capture=None) -> Steps:
        """len(step_keys) steps of the whole batch from `states`. `capture` (static, e.g. for videos): a function
        of one env State returning a pytree; `Rollout.captured` then stacks it for `states` and after every
        step, [n + 1, B, ...]."""

        def body(s, k):
            k_pro, k_adv = jax.random.split(k)
            a_pro, a_adv = protagonist(s, k_pro), disturbance_(s, k_adv)
            s = batch_split(jax.vmap(env.step)(s, disturbance.combine(mode, a_pro, a_adv, alpha)))
            # the step's record: a Rollout row without the observations before the step (shifted in below)
            return s, Rollout(None, a_pro, a_adv, s.reward, s.obs, s.terminated, s.metrics,
                              s.achieved_goal if goal_task else None, s.desired_goal if goal_task else None, None,
                              adv_view(s) if size.own_adv_obs else None,
                              jax.vmap(capture)(s) if capture is not None else None)

        last, rec = jax.lax.scan(body, states, step_keys)
        captured = rec.captured
        if capture is not None:
            captured = jax.tree.map(lambda first, rest: jnp.concatenate([first[None], rest], axis=0),
                                    jax.vmap(capture)(states), captured)
        shift = lambda first, nxt: jnp.concatenate([first[None], nxt[:-1]], axis=0)  # noqa: E731
        obs = shift(states.obs, rec.next_obs)
        adv_obs = shift(adv_view(states), rec.adv_next_obs) if size.own_adv_obs else None
        return Steps(last, rec._replace(obs=obs, adv_obs=adv_obs, captured=captured))

    def rollout(protagonist: Policy, disturbance_: Policy, alpha, key, env_params=None, capture=None) -> Rollout:
        """`episodes` episodes from a synchronous reset (with the task's traced `env_params` where given)."""
        k_reset, k_steps = jax.random.split(key)
        return steps(reset(k_reset, env_params), jax.random.split(k_steps, T), protagonist, disturbance_, alpha,
                     capture).rollout

    return Acting(reset=reset, steps=steps, rollout=rollout, size=size)


def episode_summary(r: Rollout) -> dict:
    """Per-episode results of a rollout: return, and the success notions the task reports, each [B]."""
    out = {"return": r.reward.sum(0)}
    if "success_once" in r.metrics:
        out["success_once"] = r.metrics["success_once"][-1]
    if "success" in r.metrics:
        out["success_final"] = r.metrics["success"][-1]
    return out
