"""Hindsight experience replay on the device: an episode-structured ring buffer and a jitted sampler.

Episodes are stored whole, [n_episodes, T, ...], written one batch of episodes at a time at a moving episode
index (a scatter of `n` rows, no copy of the buffer). The sampler draws (episode, t) uniformly and, with
probability `relabel_prob` (0.8 for the paper's k = 4, since 1 - 1/(1 + k) = 0.8), replaces the desired goal
by the goal achieved at a uniformly drawn later step of the same episode ("future" strategy). The reward is
then recomputed with the task's pure `compute_reward(achieved_goal, desired_goal)`; the adversary learns from
its negation.
"""

from __future__ import annotations

from typing import Callable, NamedTuple

import jax
import jax.numpy as jnp
from flax import struct

from advjax.types import Objective, Replay, Role, Transition


@struct.dataclass
class GoalStep:
    """One stored step of a goal-conditioned episode (goals kept apart from observations)."""

    obs: jax.Array  # [obs_size] observation at s_t, without the goal
    next_obs: jax.Array  # [obs_size] observation at s_{t+1}, without the goal
    achieved_next: jax.Array  # [goal_size] goal achieved at s_{t+1}
    desired_goal: jax.Array  # [goal_size] the episode's goal
    a_pro: jax.Array  # [pro_action_size]
    a_adv: jax.Array  # [adv_action_size]
    # The adversary's own observations (a second robot sees the scene from its side), without the goal; None
    # when the adversary acts on the protagonist's observation.
    adv_obs: jax.Array | None = None  # [adv_obs_size] at s_t
    adv_next_obs: jax.Array | None = None  # [adv_obs_size] at s_{t+1}


@struct.dataclass
class EpisodeBuffer:
    data: GoalStep  # leaves [n_episodes, T, ...]
    insert_pos: jax.Array  # [] int32, episode slot written next
    size: jax.Array  # [] int32, filled episode slots


def relabel_probability(k: int) -> float:
    """HER's replay_k: k relabelled goals per original one."""
    return 1.0 - 1.0 / (1.0 + k)


def init_episode_buffer(example: GoalStep, n_episodes: int, episode_length: int) -> EpisodeBuffer:
    """Zero-filled buffer for `n_episodes` episodes of `episode_length` steps shaped like `example`."""
    if n_episodes < 1:
        raise ValueError(f"the HER buffer needs at least one episode slot, got {n_episodes}")
    data = jax.tree.map(lambda x: jnp.zeros((n_episodes, episode_length, *x.shape), x.dtype), example)
    return EpisodeBuffer(data=data, insert_pos=jnp.zeros((), jnp.int32), size=jnp.zeros((), jnp.int32))


def insert_episodes(buf: EpisodeBuffer, episodes: GoalStep) -> EpisodeBuffer:
    """Writes a batch of whole episodes, leaves [n, T, ...] (batch-major), at the moving episode index."""
    capacity = jax.tree.leaves(buf.data)[0].shape[0]
    n = jax.tree.leaves(episodes)[0].shape[0]
    if n > capacity:
        raise ValueError(f"cannot insert {n} episodes into a HER buffer of {capacity} episodes")
    idx = (buf.insert_pos + jnp.arange(n)) % capacity
    data = jax.tree.map(lambda b, e: b.at[idx].set(e.astype(b.dtype)), buf.data, episodes)
    return EpisodeBuffer(data=data, insert_pos=(buf.insert_pos + n) % capacity,
                         size=jnp.minimum(buf.size + n, capacity))


class Draws(NamedTuple):
    """The random numbers of one HER batch (exposed so a reference implementation can reuse them)."""

    episode: jax.Array  # [B] int32 episode slot in [0, size)
    t: jax.Array  # [B] int32 step in [0, T)
    relabel: jax.Array  # [B] bool
    future: jax.Array  # [B] int32 index j in [t, T): the goal achieved after step j, i.e. at s_{j+1}


def draw(key: jax.Array, size: jax.Array, episode_length: int, batch_size: int, relabel_prob: float) -> Draws:
    k_ep, k_t, k_rel, k_fut = jax.random.split(key, 4)
    episode = jax.random.randint(k_ep, (batch_size,), 0, jnp.maximum(size, 1))
    t = jax.random.randint(k_t, (batch_size,), 0, episode_length)
    relabel = jax.random.uniform(k_rel, (batch_size,)) < relabel_prob
    u = jax.random.uniform(k_fut, (batch_size,))
    future = t + jnp.floor(u * (episode_length - t)).astype(jnp.int32)
    return Draws(episode, t, relabel, jnp.minimum(future, episode_length - 1))


def append_goal(obs: jax.Array, goal: jax.Array) -> jax.Array:
    return jnp.concatenate([obs, goal], axis=-1)


def sample(buf: EpisodeBuffer, key: jax.Array, batch_size: int, relabel_prob: float,
           compute_reward: Callable, gamma: float, learner: str = Role.PRO,
           join_goal: Callable = append_goal) -> Transition:
    """A SAC batch with goals relabelled by the "future" strategy; obs and next_obs get the goal joined
    (`join_goal(obs, goal)`, the env's layout of an agent's input; by default appended).

    Episodes only truncate, so every transition bootstraps (discount gamma). The adversary's reward is the
    negated relabelled reward; it sees its own observations (`adv_obs`, `adv_next_obs`) where they are stored.
    """
    T = jax.tree.leaves(buf.data)[0].shape[1]
    d = draw(key, buf.size, T, batch_size, relabel_prob)
    step = jax.tree.map(lambda x: x[d.episode, d.t], buf.data)
    future_goal = buf.data.achieved_next[d.episode, d.future]
    goal = jnp.where(d.relabel[:, None], future_goal, step.desired_goal)
    reward = compute_reward(step.achieved_next, goal)
    obs, next_obs = step.obs, step.next_obs
    if learner == Role.ADV:
        reward, action = -reward, step.a_adv
        if step.adv_obs is not None:
            obs, next_obs = step.adv_obs, step.adv_next_obs
    else:
        action = step.a_pro
    return Transition(
        obs=join_goal(obs, goal),
        action=action,
        reward=reward.astype(jnp.float32),
        discount=jnp.full((batch_size,), gamma, jnp.float32),
        next_obs=join_goal(next_obs, goal),
    )


def her_replay(env, cfg, size, batch_split=lambda tree: tree) -> Replay:
    """HER's episode buffer as the run's replay: `cfg.buffer_capacity // episode_length` episode slots, the
    goals kept apart from the observations (the env's `split_goal` / `join_goal` know its layout), samples
    relabelled with `cfg.her_k` future goals per original (the adversary's with `cfg.adversary_her_k` where set).
    `size`: advjax.training.players.sizes of the run."""
    T, B = env.episode_length, cfg.num_envs
    adversary_k = cfg.her_k if cfg.adversary_her_k is None else cfg.adversary_her_k
    relabel_prob = {Role.PRO: relabel_probability(cfg.her_k), Role.ADV: relabel_probability(adversary_k)}

    def slots() -> int:
        n = cfg.buffer_capacity // T
        if n < B:
            raise ValueError(f"buffer_capacity {cfg.buffer_capacity} holds {n} episodes of {T} steps, fewer than "
                             f"num_envs {B}; use buffer_capacity >= {B * T}")
        return n

    def init() -> EpisodeBuffer:
        bare, goal = jnp.zeros(size.obs - size.goal, jnp.float32), jnp.zeros(size.goal, jnp.float32)
        adv_bare = jnp.zeros(size.adv_obs - size.goal, jnp.float32) if size.own_adv_obs else None
        example = GoalStep(obs=bare, next_obs=bare, achieved_next=goal, desired_goal=goal,
                           a_pro=jnp.zeros(size.pro_action, jnp.float32),
                           a_adv=jnp.zeros(size.adv_action, jnp.float32), adv_obs=adv_bare, adv_next_obs=adv_bare)
        return init_episode_buffer(example, slots(), T)

    def insert(buf: EpisodeBuffer, r) -> EpisodeBuffer:
        slots()
        bare = lambda x: None if x is None else env.split_goal(x)[0]  # noqa: E731
        steps = GoalStep(obs=bare(r.obs), next_obs=bare(r.next_obs), achieved_next=r.achieved_goal,
                         desired_goal=r.desired_goal, a_pro=r.a_pro, a_adv=r.a_adv, adv_obs=bare(r.adv_obs),
                         adv_next_obs=bare(r.adv_next_obs))
        episodes = batch_split(jax.tree.map(lambda x: jnp.swapaxes(x, 0, 1), steps))  # [B, T, ...]
        return insert_episodes(buf, episodes)

    def sample_for(buf: EpisodeBuffer, key: jax.Array, learner) -> Transition:
        agent = cfg.protagonist if learner == Role.PRO else cfg.adversary
        batch = sample(buf, key, agent.batch_size, relabel_prob[learner], env.compute_reward, agent.gamma, learner,
                       env.join_goal)
        if learner == Role.ADV and cfg.adversary_objective == Objective.LITERAL:  # the critic keeps r
            batch = batch.replace(reward=-batch.reward)
        return batch

    return Replay(init=init, insert=insert, sample=sample_for)
