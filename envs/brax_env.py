"""A thin adapter from an advjax env to `brax.envs.Env`, so brax's wrappers and trainers can run it.

    from envs.brax_env import BraxAdapter
    env = BraxAdapter(envs.make("DClawTurnFixed"))
    env = brax.envs.training.wrap(env, episode_length=env.episode_length)

The whole advjax `State` rides in brax's `pipeline_state`. `done` is termination only: brax's
`EpisodeWrapper` adds the time limit and marks it as truncation, which is how advjax tasks end.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
from brax.envs.base import Env as _BraxEnv
from brax.envs.base import State as BraxState


class BraxAdapter(_BraxEnv):
    def __init__(self, env):
        self.env = env
        self.episode_length = env.episode_length

    def _wrap(self, s) -> BraxState:
        return BraxState(
            pipeline_state=s,
            obs=s.obs,
            reward=s.reward,
            done=s.terminated.astype(jnp.float32),
            metrics=dict(s.metrics),
        )

    def reset(self, rng: jax.Array) -> BraxState:
        return self._wrap(self.env.reset(rng))

    def step(self, state: BraxState, action: jax.Array) -> BraxState:
        out = self._wrap(self.env.step(state.pipeline_state, action))
        # Keep metric keys that brax's wrappers added (EvalWrapper's "reward"): a scan needs the same tree.
        return out.replace(info=state.info, metrics={**state.metrics, **out.metrics})

    @property
    def observation_size(self) -> int:
        return self.env.observation_size

    @property
    def action_size(self) -> int:
        return self.env.action_size

    @property
    def backend(self) -> str:
        return "mjx"
