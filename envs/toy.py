"""PointReach: a tiny pure-JAX task with the same protocol as the MJX tasks, for fast learning tests.

A point in the plane starts uniformly in [-1, 1]^2 and should reach the origin. Its action in [-1, 1]^2
moves it by `speed * action` per step; the reward is minus the distance to the origin after the step.
Learning it takes seconds on a CPU, which makes it the place to test that SAC learns and that a trained
adversary hurts more than noise of the same amplitude.
"""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp
from flax import struct

from envs.core import State, reset_state


@dataclasses.dataclass(frozen=True)
class PointReachConfig:
    """Static configuration of PointReach."""

    episode_length: int = 10  # steps before truncation
    speed: float = 0.2  # displacement per step at full action
    success_radius: float = 0.1  # success when the point is this close to the origin


@struct.dataclass
class PointReachParams:
    speed: jax.Array  # [] displacement per unit action


class PointReach:
    name = "PointReach"
    observation_size = 2
    action_size = 2
    mj_model = None

    def __init__(self, config: PointReachConfig):
        self.config = config
        self.episode_length = config.episode_length

    def default_params(self) -> PointReachParams:
        return PointReachParams(jnp.float32(self.config.speed))

    def _metrics(self, pos, success_before):
        dist = jnp.linalg.norm(pos)
        success = dist < self.config.success_radius
        return {
            "distance_cost": -dist,
            "success": success.astype(jnp.float32),
            "success_once": (success | success_before).astype(jnp.float32),
        }

    def reset(self, key, params=None) -> State:
        params = self.default_params() if params is None else params
        key, sub = jax.random.split(key)
        pos = jax.random.uniform(sub, (2,), minval=-1.0, maxval=1.0)
        return reset_state(pos, pos, params, self._metrics(pos, jnp.asarray(False)), key)

    def step(self, state: State, action) -> State:
        pos = jnp.clip(state.data + state.params.speed * jnp.clip(action, -1.0, 1.0), -2.0, 2.0)
        metrics = self._metrics(pos, state.metrics["success_once"] > 0)
        step_count = state.step_count + 1
        return state.replace(data=pos, obs=pos, reward=metrics["distance_cost"], metrics=metrics,
                             step_count=step_count, truncated=step_count >= self.episode_length)
