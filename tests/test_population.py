"""Population training: a member of a vmapped population equals the same config trained alone."""

import jax
import numpy as np

import envs
from advjax.population import make_population, member, member_keys
from advjax.sac import SACConfig
from advjax.training import TrainConfig, make_trainer

SAC = SACConfig(hidden=(16, 16), critic_hidden=(16, 16), batch_size=64)


def test_population_member_equals_single_run_with_same_key_and_alpha():
    env = envs.make("PointReach")
    cfg = TrainConfig(task="PointReach", alpha=0.5, num_envs=8, iterations=2, iterations_per_chunk=2,
                      updates_per_rollout=8, buffer_capacity=2048, protagonist=SAC, adversary=SAC)
    trainer = make_trainer(env, cfg)
    pop = make_population(trainer)
    alphas, seeds = [0.2, 0.8, 0.2], [0, 0, 1]
    ts = jax.jit(pop.init)(member_keys(seeds), np.asarray(alphas, np.float32))
    ts = jax.jit(pop.warmup)(ts)
    ts, metrics = jax.jit(pop.train_chunk)(ts)
    assert metrics["pro/return"].shape == (3, cfg.iterations_per_chunk)
    for i, (alpha, seed) in enumerate(zip(alphas, seeds)):
        single = jax.jit(trainer.init)(jax.random.key(seed)).replace(alpha=np.float32(alpha))
        single, m = jax.jit(trainer.train_chunk)(jax.jit(trainer.warmup)(single))
        got = member(ts, i)
        for a, b in zip(jax.tree.leaves((got.pro, got.adv)), jax.tree.leaves((single.pro, single.adv))):
            np.testing.assert_allclose(np.asarray(a), np.asarray(b), rtol=1e-5, atol=1e-6)
        np.testing.assert_allclose(np.asarray(metrics["adv/return"][i]), np.asarray(m["adv/return"]), rtol=1e-5)
    # Members really differ: other alpha, other seed.
    assert not np.allclose(np.asarray(metrics["adv/return"][0]), np.asarray(metrics["adv/return"][1]))
    assert not np.allclose(np.asarray(metrics["adv/return"][0]), np.asarray(metrics["adv/return"][2]))
