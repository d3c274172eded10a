"""One batched rollout of the protagonist and a disturbance, for training, evaluation, videos, exploitability
and the benchmarks.

    acting = make_acting(env, cfg, episodes=100)
    r = acting.rollout(pro_params, adv_params, obs_stats, alpha, key, Source.RANDOM, deterministic=True)
    episode_summary(r)["success_once"]           # [episodes]

A rollout is `episodes` envs reset together with fresh keys and stepped `env.episode_length` times; the
protagonist acts on its (optionally normalised) observation, the adversary's action comes from `source`
(advjax.types.Source) and enters the env by the config's disturbance mode (advjax.disturbance). The result
is a time-major `Rollout` [T, episodes, ...]. `steps` runs any number of steps from given states (the
interleaved-update trainer steps a rollout in bursts with it).
"""

from __future__ import annotations

from typing import Any, Callable, NamedTuple

import jax
import jax.numpy as jnp

import envs  # noqa: F401  (loads MJX quietly, before brax imports it: see advjax/__init__.py)
from brax.training.acme import running_statistics, specs

from advjax import disturbance
from advjax.config import TrainConfig
from advjax.sac import make_sac
from advjax.types import Mode, ObsStats, Role, Rollout, Source

# The observation normaliser: (obs - running mean) / running std, the std floored at NORM_STD_MIN and the
# result clipped to +-NORM_CLIP (HER's normaliser: without the floor, a feature that barely moves, such as a
# locked robot's gripper, would be blown up to noise). Applied only when `TrainConfig.normalize_obs` is set.
NORM_STD_MIN = 1e-2
NORM_CLIP = 5.0


def normalize_obs(obs: jax.Array, stats) -> jax.Array:
    """The normaliser of `TrainConfig.normalize_obs` for one agent's `stats` (see NORM_STD_MIN)."""
    std = jnp.maximum(stats.std, NORM_STD_MIN)
    return jnp.clip((obs - stats.mean) / std, -NORM_CLIP, NORM_CLIP)


def is_goal_task(env) -> bool:
    """Goal-conditioned tasks have a pure `compute_reward(achieved, desired)` (and HER replay)."""
    return hasattr(env, "compute_reward")


def adversary_action_size(env, mode: str) -> int:
    """Internal disturbance acts on the protagonist's joints; external drives the second robot."""
    return env.action_size if mode == Mode.INTERNAL else env.adversary_action_size


def protagonist_action_size(env, mode: str) -> int:
    return env.action_size if mode == Mode.INTERNAL else env.protagonist_action_size


class Sizes(NamedTuple):
    """The shapes one run's agents and replay need."""

    obs: int  # protagonist observation (the goal included for goal-conditioned tasks)
    pro_action: int
    adv_action: int
    adv_obs: int  # the adversary's observation (its own view in external mode, else the protagonist's)
    own_adv_obs: bool  # whether the adversary acts on env.adversary_obs(state)
    goal: int  # goal size (0 without goals)


def sizes(env, cfg: TrainConfig) -> Sizes:
    mode = cfg.disturbance_mode
    own = mode == Mode.EXTERNAL and hasattr(env, "adversary_obs")
    obs = env.observation_size
    return Sizes(obs=obs, pro_action=protagonist_action_size(env, mode), adv_action=adversary_action_size(env, mode),
                 adv_obs=getattr(env, "adversary_observation_size", obs) if own else obs, own_adv_obs=own,
                 goal=env.goal_size if is_goal_task(env) else 0)


def init_obs_stats(size: Sizes) -> ObsStats:
    """Empty running statistics of both agents' inputs."""
    spec = lambda n: specs.Array((n,), jnp.dtype("float32"))  # noqa: E731
    return ObsStats(pro=running_statistics.init_state(spec(size.obs)),
                    adv=running_statistics.init_state(spec(size.adv_obs)))


def update_obs_stats(cfg: TrainConfig, stats: ObsStats, pro_obs, adv_obs) -> ObsStats:
    """Both agents' statistics after a rollout's observations ([T, B, size] each); unchanged without
    `cfg.normalize_obs`."""
    if not cfg.normalize_obs:
        return stats
    up = lambda st, x: running_statistics.update(st, x, std_min_value=NORM_STD_MIN)  # noqa: E731
    return ObsStats(pro=up(stats.pro, pro_obs), adv=up(stats.adv, adv_obs))


def agent_input(cfg: TrainConfig, obs, stats: ObsStats, who: Role):
    """`who`'s (protagonist or adversary) normalised input; `stats` is unused (may be None) without
    normalisation."""
    return normalize_obs(obs, getattr(stats, who)) if cfg.normalize_obs else obs


class Acting(NamedTuple):
    """Pure functions stepping `episodes` envs together, built by make_acting."""

    reset: Callable[..., Any]  # (key, env_params=None) -> batched env State [episodes]
    steps: Callable[..., tuple]  # (states, step_keys [n], pro_params, adv_params, obs_stats, alpha, source, ...)
    #                              -> (states after n steps, Rollout [n, episodes])
    rollout: Callable[..., Rollout]  # (pro_params, adv_params, obs_stats, alpha, key, source, ...) -> Rollout [T, ...]


def make_acting(env, cfg: TrainConfig, episodes: int, pro_act=None, adv_act=None,
                batch_split: Callable = lambda tree: tree) -> Acting:
    """The rollout of `episodes` envs for the agents of `cfg` (their `act` functions, by default those of
    advjax.sac.make_sac for cfg's agents). `batch_split` lays env states out over a device mesh."""
    size = sizes(env, cfg)
    if pro_act is None:
        pro_act = make_sac(size.obs, size.pro_action, cfg.protagonist).act
    if adv_act is None:
        adv_act = make_sac(size.adv_obs, size.adv_action, cfg.adversary_sac()).act
    goal_task, B, T = is_goal_task(env), episodes, env.episode_length
    adv_view = (lambda s: jax.vmap(env.adversary_obs)(s)) if size.own_adv_obs else (lambda s: s.obs)  # noqa: E731

    def reset(key, env_params=None):
        one = env.reset if env_params is None else (lambda k: env.reset(k, env_params))
        return batch_split(jax.vmap(one)(jax.random.split(key, B)))

    def act(s, k, pro_params, adv_params, obs_stats, alpha, source, deterministic, random_protagonist, adv_det,
            use_adversary=None):
        """The env action of one step of the batch: (a_pro, a_adv, executed). `use_adversary` (a traced bool or
        None): where True, the learned adversary's action replaces `source`'s."""
        k_pro, k_adv = jax.random.split(k)
        if random_protagonist:
            a_pro = jax.random.uniform(k_pro, (B, size.pro_action), minval=-1.0, maxval=1.0)
        else:
            a_pro = pro_act(pro_params, agent_input(cfg, s.obs, obs_stats, Role.PRO), k_pro, deterministic)
        learned = None
        if source == Source.ADVERSARY or use_adversary is not None:
            learned = adv_act(adv_params, agent_input(cfg, adv_view(s), obs_stats, Role.ADV), k_adv, adv_det)
        a_adv = disturbance.adversary_action(source, learned, (B, size.adv_action), k_adv)
        if use_adversary is not None:
            a_adv = jnp.where(use_adversary, learned, a_adv)
        return a_pro, a_adv, disturbance.combine(cfg.disturbance_mode, a_pro, a_adv, alpha)

    def steps(states, step_keys, pro_params, adv_params, obs_stats, alpha, source: str,
              deterministic: bool = False, random_protagonist: bool = False, adversary_deterministic=None,
              capture=None, use_adversary=None):
        """len(step_keys) steps of the whole batch from `states`: (the states after them, their Rollout)."""
        adv_det = deterministic if adversary_deterministic is None else adversary_deterministic

        def body(s, k):
            a_pro, a_adv, executed = act(s, k, pro_params, adv_params, obs_stats, alpha, source, deterministic,
                                         random_protagonist, adv_det, use_adversary)
            s = batch_split(jax.vmap(env.step)(s, executed))
            extra = (s.achieved_goal, s.desired_goal) if goal_task else (None, None)
            extra += (adv_view(s),) if size.own_adv_obs else (None,)
            extra += (jax.vmap(capture)(s),) if capture is not None else (None,)
            return s, (a_pro, a_adv, s.reward, s.obs, s.terminated, s.metrics, *extra)

        last, (a_pro, a_adv, reward, next_obs, terminated, metrics, achieved, desired, adv_next, captured) = (
            jax.lax.scan(body, states, step_keys))
        if capture is not None:
            captured = jax.tree.map(lambda first, rest: jnp.concatenate([first[None], rest], axis=0),
                                    jax.vmap(capture)(states), captured)
        shift = lambda first, nxt: jnp.concatenate([first[None], nxt[:-1]], axis=0)  # noqa: E731
        obs = shift(states.obs, next_obs)
        adv_obs = shift(adv_view(states), adv_next) if size.own_adv_obs else None
        return last, Rollout(obs, a_pro, a_adv, reward, next_obs, terminated, metrics, achieved, desired, adv_obs,
                             adv_next, captured)

    def rollout(pro_params, adv_params, obs_stats, alpha, key, source: str, deterministic: bool = False,
                random_protagonist: bool = False, env_params=None, adversary_deterministic=None,
                capture=None, use_adversary=None) -> Rollout:
        """`episodes` episodes from a synchronous reset; `source` and the flags are static.

        `adversary_deterministic` defaults to `deterministic`. `capture` (static, e.g. for videos) is a function
        of one env State returning a pytree; when given, `Rollout.captured` stacks it for the reset state and
        after every step, [T + 1, B, ...]. `use_adversary` (traced, e.g. vmapped over conditions): where True
        the learned adversary acts instead of `source`, so one program rolls out both.
        """
        k_reset, k_steps = jax.random.split(key)
        _, r = steps(reset(k_reset, env_params), jax.random.split(k_steps, T), pro_params, adv_params, obs_stats,
                     alpha, source, deterministic, random_protagonist, adversary_deterministic, capture,
                     use_adversary)
        return r

    return Acting(reset=reset, steps=steps, rollout=rollout)


def episode_summary(r: Rollout) -> dict:
    """Per-episode results of a rollout: return, and the success notions the task reports, each [B]."""
    out = {"return": r.reward.sum(0)}
    if "success_once" in r.metrics:
        out["success_once"] = r.metrics["success_once"][-1]
    if "success" in r.metrics:
        out["success_final"] = r.metrics["success"][-1]
    return out
