"""The target check of a training run: the protagonist's success under noise and against its own adversary, one
jitted rollout after every chunk, and whether it reaches the config's bar (time to target)."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np

from typing import NamedTuple

from advjax.training import players
from advjax.training.acting import episode_summary, make_acting
from advjax.training.players import Lineup

UNDISTURBED_ALPHA = 0.05  # noise this small reads as undisturbed (alpha 0 with a deterministic reset is one episode)
CHECK_KEY = 0  # the check's fixed key: every check of a run replays the same episodes


class Conditions(NamedTuple):
    """The check's conditions of a config: their names, amplitudes and whether the run's own adversary (else
    uniform noise) disturbs."""

    names: tuple
    alphas: np.ndarray  # [conditions] float32
    learned: np.ndarray  # [conditions] bool


def conditions(cfg) -> Conditions:
    """"undisturbed" (uniform noise at UNDISTURBED_ALPHA), "noise" (uniform noise at cfg.target_alpha) and, for
    Adv-SAC, "adversary" (the run's own adversary, sampling, at cfg.target_alpha)."""
    n = 3 if cfg.algo == "adv-sac" else 2
    return Conditions(names=("undisturbed", "noise", "adversary")[:n],
                      alphas=np.asarray([UNDISTURBED_ALPHA, cfg.target_alpha, cfg.target_alpha][:n], np.float32),
                      learned=np.asarray([False, False, True][:n]))


def make_target_check(env, cfg, episodes: int, population: bool = False):
    """(pro_params, adv_params, obs_stats) -> success_once rates of the protagonist, one fixed key, as a dict
    over `conditions(cfg)`: the episodes of make_evaluator's, the conditions vmapped in one rollout, so one env
    step compiles. One jitted call; with `population`, vmapped over a leading member axis of the parameters
    (each rate then [members]). Where the training chunk can run it (advjax.training.trainer's check rows), the
    run uses that instead of this program."""
    rollout = make_acting(env, cfg.disturbance_mode, episodes).rollout
    agents = players.make_agents(env, Lineup.of(cfg))
    key = jax.random.key(CHECK_KEY)
    names, alphas, learned = conditions(cfg)
    alphas, learned = jnp.asarray(alphas), jnp.asarray(learned)

    def check(pro_params, adv_params, obs_stats):
        pro = agents.protagonist(pro_params, obs_stats, deterministic=True)
        noise = players.uniform(agents.size.adv_action)

        def rate(alpha, use_adversary):
            disturbance = (players.choose(use_adversary, agents.adversary(adv_params, obs_stats), noise)
                           if cfg.algo == "adv-sac" else noise)
            return episode_summary(rollout(pro, disturbance, alpha, key))["success_once"].mean()

        rates = jax.vmap(rate)(alphas, learned)
        return {name: rates[i] for i, name in enumerate(names)}

    return jax.jit(jax.vmap(check) if population else check)


def target_met(cfg, rates: dict) -> np.ndarray:
    """Whether the check's `rates` reach the bar of `cfg` (target_noise_success and, where the run has an
    adversary, target_adversary_success), per member (a bool array; shape [] for a lone run). False where
    the bar has no condition at all."""
    bars = [("noise", cfg.target_noise_success), ("adversary", cfg.target_adversary_success)]
    bars = [(name, bar) for name, bar in bars if bar is not None and name in rates]
    met = np.ones(np.shape(rates["noise"]), bool) if bars else np.zeros(np.shape(rates["noise"]), bool)
    for name, bar in bars:
        met &= np.asarray(rates[name]) >= bar
    return met
