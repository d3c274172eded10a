"""n-step returns for time-major rollouts of episode-synchronous environments."""

from __future__ import annotations

import jax
import jax.numpy as jnp

from advjax.types import Transition


def _shift(x: jax.Array, k: int, fill) -> jax.Array:
    """x[t + k] along axis 0, padded with `fill` past the end."""
    if k == 0:
        return x
    pad = jnp.full((k, *x.shape[1:]), fill, x.dtype)
    return jnp.concatenate([x[k:], pad], axis=0)


def nstep_transitions(
    obs: jax.Array,  # [T, B, obs_dim]
    action: jax.Array,  # [T, B, act_dim]
    reward: jax.Array,  # [T, B]
    next_obs: jax.Array,  # [T, B, obs_dim], true next observation of step t (never a reset)
    terminated: jax.Array,  # [T, B] bool, True where step t ended the episode (no bootstrap)
    n: int,
    gamma: float,
) -> Transition:
    """One n-step Transition per (t, b), leading shape [T, B].

    The window of step t covers m = min(n, steps up to and including the first
    termination, T - t) steps: reward = sum_k gamma^k r[t+k], next_obs =
    next_obs[t+m-1], discount = 0 if the window ends in a termination, else
    gamma^m. Running out of rollout (t+m = T) is a truncation and bootstraps.
    A step right after a termination starts a fresh window, which is what an
    auto-resetting env needs; rows of an env that is frozen after terminating
    are meaningless and must be masked by the caller.
    """
    if n < 1:
        raise ValueError(f"n must be >= 1, got {n}")
    if not 0 < gamma <= 1:
        raise ValueError(f"gamma must be in (0, 1], got {gamma}")
    terminated = terminated.astype(jnp.bool_)
    ret = jnp.zeros_like(reward)
    discount = jnp.ones_like(reward)
    bootstrap_obs = next_obs
    # alive[t]: the window of t has reached step t+k without terminating or leaving the rollout.
    alive = jnp.ones_like(terminated)
    for k in range(n):  # static: n is small
        in_rollout = _shift(jnp.ones_like(terminated), k, False)
        step = alive & in_rollout
        term_k = _shift(terminated, k, False)
        ret = ret + jnp.where(step, gamma**k * _shift(reward, k, 0), 0)
        discount = jnp.where(step, jnp.where(term_k, 0.0, gamma ** (k + 1)), discount).astype(reward.dtype)
        step_obs = step.reshape(step.shape + (1,) * (next_obs.ndim - step.ndim))
        bootstrap_obs = jnp.where(step_obs, _shift(next_obs, k, 0), bootstrap_obs)
        alive = step & ~term_k
    return Transition(obs=obs, action=action, reward=ret, discount=discount, next_obs=bootstrap_obs)
