"""The target check of a training run: the protagonist's success under noise and against its own adversary, one
jitted rollout after every chunk, and whether it reaches the config's bar (time to target)."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np

from advjax.training import players
from advjax.training.acting import episode_summary, make_acting
from advjax.training.players import Lineup

UNDISTURBED_ALPHA = 0.05  # noise this small reads as undisturbed (alpha 0 with a deterministic reset is one episode)


def make_target_check(env, cfg, episodes: int, population: bool = False):
    """(pro_params, adv_params, obs_stats) -> success_once rates of the protagonist, one fixed key, as a dict:
    "undisturbed" (uniform noise at UNDISTURBED_ALPHA), "noise" (uniform noise at cfg.target_alpha) and, for
    Adv-SAC, "adversary" (the run's own adversary, sampling, at cfg.target_alpha): the episodes of
    make_evaluator's, the conditions vmapped in one rollout, so one env step compiles. One jitted call; with
    `population`, vmapped over a leading member axis of the parameters (each rate then [members])."""
    rollout = make_acting(env, cfg.disturbance_mode, episodes).rollout
    agents = players.make_agents(env, Lineup.of(cfg))
    key = jax.random.key(0)
    names = ["undisturbed", "noise"] + (["adversary"] if cfg.algo == "adv-sac" else [])
    alphas = jnp.asarray([UNDISTURBED_ALPHA, cfg.target_alpha, cfg.target_alpha][:len(names)], jnp.float32)
    learned = jnp.asarray([False, False, True][:len(names)])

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
