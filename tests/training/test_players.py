"""advjax.training.players: policies as functions of the batched env state and a key, and the acting interface that takes
them (on the pure-JAX toy task, cheap to compile)."""

import inspect

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import envs
from advjax.training import acting
from advjax.training import players
from advjax.config import SACConfig, TrainConfig
from advjax.training.players import Lineup
from advjax.training.trainer import make_trainer
from advjax.types import Rollout

TINY = SACConfig(hidden=(8,), critic_hidden=(8,), batch_size=4)


@pytest.fixture(scope="module")
def toy():
    env = envs.make("PointReach")
    cfg = TrainConfig(task="PointReach", num_envs=3, buffer_capacity=64, protagonist=TINY, adversary=TINY)
    tr = make_trainer(env, cfg)
    return env, cfg, tr, tr.init(jax.random.key(0))


def _state(env, n=3):
    return jax.vmap(env.reset)(jax.random.split(jax.random.key(5), n))


def test_traced_choices_give_each_branch_what_it_gives_alone(toy):
    env, cfg, tr, ts = toy
    s, key = _state(env), jax.random.key(7)
    adv = tr.agents.adversary(ts.adv.actor_params, ts.obs_stats)
    noise, zero = players.uniform(tr.acting.size.adv_action), players.zero(tr.acting.size.adv_action)
    alone = [np.asarray(p(s, key)) for p in (zero, noise, adv)]
    assert not np.allclose(alone[1], alone[2]) and alone[1].shape == (3, tr.acting.size.adv_action)
    for i in range(3):  # one jitted program, the index traced
        picked = jax.jit(lambda i: players.pick(i, [zero, noise, adv])(s, key))(jnp.int32(i))
        np.testing.assert_array_equal(np.asarray(picked), alone[i])
    for flag, want in ((True, alone[2]), (False, alone[1])):
        chosen = jax.jit(lambda f: players.choose(f, adv, noise)(s, key))(jnp.bool_(flag))
        np.testing.assert_array_equal(np.asarray(chosen), want)
    assert np.all(np.abs(alone[1]) <= 1) and not np.any(alone[0])


def test_actor_normalises_only_where_the_lineup_does(toy):
    env, cfg, tr, ts = toy
    s, key = _state(env), jax.random.key(1)
    stats = ts.obs_stats.replace(pro=ts.obs_stats.pro.replace(mean=ts.obs_stats.pro.mean + 3.0))
    raw = players.make_agents(env, Lineup.of(cfg))
    normed = players.make_agents(env, Lineup(normalize_obs=True, protagonist=TINY, adversary=TINY))
    a_raw = raw.protagonist(ts.pro.actor_params, stats, deterministic=True)(s, key)
    a_norm = normed.protagonist(ts.pro.actor_params, stats, deterministic=True)(s, key)
    want = tr.pro.act(ts.pro.actor_params, players.normalize_obs(s.obs, stats.pro), key, True)
    np.testing.assert_allclose(np.asarray(a_norm), np.asarray(want), rtol=1e-6)
    np.testing.assert_allclose(np.asarray(a_raw), np.asarray(tr.pro.act(ts.pro.actor_params, s.obs, key, True)))
    assert not np.allclose(np.asarray(a_raw), np.asarray(a_norm))
    with pytest.raises(ValueError, match="unknown disturbance source 'wind'"):
        raw.disturbance("wind")


def test_the_rollout_takes_at_most_six_parameters_and_returns_named_tuples(toy):
    env, cfg, tr, ts = toy
    for fn in (tr.acting.rollout, tr.acting.steps):
        assert len(inspect.signature(fn).parameters) <= 6
    a = acting.make_acting(env, "internal", 2)
    pro, noise = players.uniform(a.size.pro_action), players.uniform(a.size.adv_action)
    r = jax.jit(lambda k: a.rollout(pro, noise, jnp.float32(0.3), k))(jax.random.key(2))
    assert isinstance(r, Rollout) and r.obs.shape == (env.episode_length, 2, env.observation_size)
    out = jax.jit(lambda k: a.steps(a.reset(k), jax.random.split(k, 4), pro, noise, jnp.float32(0.3)))(
        jax.random.key(2))
    assert isinstance(out, acting.Steps) and out.rollout.reward.shape == (4, 2)
    # The executed action is clip(a_pro + alpha a_adv): the same random players at alpha 0 and 0.3 differ.
    r0 = jax.jit(lambda k: a.rollout(pro, noise, jnp.float32(0.0), k))(jax.random.key(2))
    np.testing.assert_array_equal(np.asarray(r0.a_pro), np.asarray(r.a_pro))
    assert not np.allclose(np.asarray(r0.next_obs), np.asarray(r.next_obs))
