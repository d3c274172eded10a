"""Players as policies: a policy is a function (batched env State, key) -> actions [B, n], built once from its
params inside the traced program, as brax's `make_policy(params)` is.

    agents = make_agents(env, Lineup.of(cfg))                       # or a Lineup read from an export
    pro = agents.protagonist(params.pro, obs_stats, deterministic=True)
    noise = uniform(agents.size.adv_action)
    acting.rollout(pro, choose(use_adversary, agents.adversary(params.adv, obs_stats), noise), alpha, key)

Constructors: `actor` (a SAC actor with its normaliser and its view of the env state), `uniform` U(-1, 1),
`zero`, `choose` (a traced bool between two policies) and `pick` (a traced index among several). Every player
of a step is called with the same key it would have drawn alone, so a traced choice gives, for each picked
branch, the actions that branch gives by itself.

`Lineup` is what acting needs to know of the two learners, and all evaluation needs: the disturbance mode, whether
observations are normalised, and each agent's SAC config (their networks). Training builds it from its
TrainConfig (`Lineup.of`), evaluation from the exported policies.
"""

from __future__ import annotations

import dataclasses
from typing import Any, Callable, NamedTuple

import jax
import jax.numpy as jnp

from advjax.config import SACConfig
from advjax.agents.sac import make_sac
from advjax.types import Mode, Source

Policy = Callable[[Any, jax.Array], jax.Array]  # (batched env State, key) -> actions [B, n]

# The observation normaliser: (obs - running mean) / running std, the std floored at NORM_STD_MIN and the
# result clipped to +-NORM_CLIP (HER's normaliser: without the floor, a feature that barely moves, such as a
# locked robot's gripper, would be blown up to noise). Applied only where the Lineup normalises.
NORM_STD_MIN = 1e-2
NORM_CLIP = 5.0


def normalize_obs(obs: jax.Array, stats) -> jax.Array:
    """The normaliser of one agent's running `stats` (see NORM_STD_MIN)."""
    std = jnp.maximum(stats.std, NORM_STD_MIN)
    return jnp.clip((obs - stats.mean) / std, -NORM_CLIP, NORM_CLIP)


def batch_of(state) -> int:
    return state.obs.shape[0]


def actor(act: Callable, params, view: Callable, stats=None, deterministic=False) -> Policy:
    """A SAC actor (`act`: advjax.agents.sac.SAC.act) on `view(state)`, normalised by `stats` where given (None: raw
    observations); `deterministic` (static bool or traced) acts with tanh of its mean."""

    def policy(state, key):
        x = view(state)
        return act(params, x if stats is None else normalize_obs(x, stats), key, deterministic)

    return policy


def uniform(size: int) -> Policy:
    """Uniform noise U(-1, 1)^size."""
    return lambda state, key: jax.random.uniform(key, (batch_of(state), size), minval=-1.0, maxval=1.0)


def zero(size: int) -> Policy:
    """No action: zeros (no disturbance, or a locked second robot)."""
    return lambda state, key: jnp.zeros((batch_of(state), size), jnp.float32)


def choose(flag: jax.Array, if_true: Policy, if_false: Policy) -> Policy:
    """`if_true` where the traced bool `flag` holds, else `if_false` (both computed, one kept)."""
    return lambda state, key: jnp.where(flag, if_true(state, key), if_false(state, key))


def pick(index: jax.Array, policies) -> Policy:
    """policies[index] for a traced integer `index` (each computed, one kept; past the end: the last)."""
    policies = list(policies)

    def policy(state, key):
        actions = [p(state, key) for p in policies]
        out = actions[-1]
        for i in range(len(actions) - 2, -1, -1):
            out = jnp.where(index == i, actions[i], out)
        return out

    return policy


@dataclasses.dataclass(frozen=True)
class Lineup:
    """What acting and evaluation need of the two learners (hashable: programs are cached by it)."""

    mode: str = Mode.INTERNAL  # how the adversary's action enters the env (advjax.training.disturbance)
    normalize_obs: bool = False  # whether both agents act on normalised observations
    protagonist: SACConfig = SACConfig()  # its networks
    adversary: SACConfig = SACConfig()  # the adversary's (its objective included, which acting ignores)

    @staticmethod
    def of(cfg) -> "Lineup":
        """The Lineup of a TrainConfig's run."""
        return Lineup(cfg.disturbance_mode, cfg.normalize_obs, cfg.protagonist, cfg.adversary_sac())


class Sizes(NamedTuple):
    """The shapes one run's agents and replay need."""

    obs: int  # protagonist observation (the goal included for goal-conditioned tasks)
    pro_action: int
    adv_action: int
    adv_obs: int  # the adversary's observation (its own view in external mode, else the protagonist's)
    own_adv_obs: bool  # whether the adversary acts on env.adversary_obs(state)
    goal: int  # goal size (0 without goals)


def is_goal_task(env) -> bool:
    """Goal-conditioned tasks have a pure `compute_reward(achieved, desired)` (and HER replay)."""
    return hasattr(env, "compute_reward")


def sizes(env, mode: str) -> Sizes:
    """Internal disturbance acts on the protagonist's joints; external drives the second robot, which acts on its
    own view of the scene where the env has one."""
    own = mode == Mode.EXTERNAL and hasattr(env, "adversary_obs")
    obs = env.observation_size
    internal = mode == Mode.INTERNAL
    return Sizes(obs=obs, pro_action=env.action_size if internal else env.protagonist_action_size,
                 adv_action=env.action_size if internal else env.adversary_action_size,
                 adv_obs=getattr(env, "adversary_observation_size", obs) if own else obs, own_adv_obs=own,
                 goal=env.goal_size if is_goal_task(env) else 0)


def views(env, mode: str) -> tuple[Callable, Callable]:
    """What each agent observes of a batched env State: (protagonist's, adversary's)."""
    own = sizes(env, mode).own_adv_obs
    pro_view = lambda s: s.obs  # noqa: E731
    return pro_view, ((lambda s: jax.vmap(env.adversary_obs)(s)) if own else pro_view)


class Agents(NamedTuple):
    """Policy builders for one lineup on one env (make_agents)."""

    size: Sizes
    normalize: bool
    pro_act: Callable  # advjax.agents.sac.SAC.act of the protagonist's networks
    adv_act: Callable
    pro_view: Callable  # batched State -> the protagonist's observation
    adv_view: Callable

    def protagonist(self, params, obs_stats=None, deterministic=False) -> Policy:
        """The protagonist's actor; `obs_stats` (advjax.types.ObsStats) is used only where the lineup normalises."""
        return actor(self.pro_act, params, self.pro_view, obs_stats.pro if self.normalize else None, deterministic)

    def adversary(self, params, obs_stats=None, deterministic=False) -> Policy:
        return actor(self.adv_act, params, self.adv_view, obs_stats.adv if self.normalize else None, deterministic)

    def disturbance(self, source: str, adv_params=None, obs_stats=None, deterministic=False) -> Policy:
        """The adversary's slot from a static `source` (advjax.types.Source)."""
        if source == Source.ADVERSARY:
            return self.adversary(adv_params, obs_stats, deterministic)
        if source == Source.RANDOM:
            return uniform(self.size.adv_action)
        if source == Source.ZERO:
            return zero(self.size.adv_action)
        raise ValueError(f"unknown disturbance source {source!r}; choose one of {', '.join(Source)}")


def make_agents(env, lineup: Lineup, pro_act: Callable | None = None, adv_act: Callable | None = None) -> Agents:
    """The lineup's policy builders on `env`; `pro_act` / `adv_act` default to advjax.agents.sac.make_sac's of its
    configs."""
    size = sizes(env, lineup.mode)
    pro_act = pro_act or make_sac(size.obs, size.pro_action, lineup.protagonist).act
    adv_act = adv_act or make_sac(size.adv_obs, size.adv_action, lineup.adversary).act
    return Agents(size, bool(lineup.normalize_obs), pro_act, adv_act, *views(env, lineup.mode))
