"""DoubleArmPick in training: external second robot, simultaneous schedule, HER episode buffer.

One tiny Adv-SAC run and one normal-SAC run are shared by every test (MJX compiles slowly on CPU).
"""

import dataclasses

import jax
import numpy as np
import pytest

import train as train_cli
from advjax import her
from advjax.sac import SACConfig
from advjax.training import TrainConfig

TINY_SAC = SACConfig(hidden=(32, 32), critic_hidden=(32, 32), batch_size=64, gamma=0.98)


def arm_config(**kw):
    base = dict(task="DoubleArmPick", algo="adv-sac", disturbance_mode="external", schedule="simultaneous",
                num_envs=4, iterations=2, iterations_per_chunk=2, updates_per_rollout=4, warmup_rollouts=1,
                buffer_capacity=16 * 50, her_k=4, protagonist=TINY_SAC, adversary=TINY_SAC)
    base.update(kw)
    return TrainConfig(**base)


def leaves_equal(a, b):
    return all(np.array_equal(np.asarray(x), np.asarray(y)) for x, y in zip(jax.tree.leaves(a), jax.tree.leaves(b)))


@pytest.fixture(scope="module")
def runs(tmp_path_factory):
    d = tmp_path_factory.mktemp("arm")
    out = {}
    for algo in ("adv-sac", "sac"):
        cfg = arm_config(algo=algo)
        ts, hist, env, tr = train_cli.train(cfg, str(d / algo), quiet=True, log=lambda *a: None)
        init = jax.jit(tr.init)(jax.random.key(cfg.seed))
        out[algo] = (cfg, ts, hist, env, init)
    return out


def test_adv_sac_run_stores_episodes_of_the_real_block_and_updates_both_agents(runs):
    cfg, ts, hist, env, init = runs["adv-sac"]
    assert len(hist) == cfg.iterations
    for row in hist:
        assert all(np.isfinite(v) for v in row.values()), row
        assert "pro/critic_loss" in row and "adv/critic_loss" in row
    buf = ts.buffer
    assert isinstance(buf, her.EpisodeBuffer)
    assert int(buf.size) == cfg.num_envs * (cfg.warmup_rollouts + cfg.iterations)
    n = int(buf.size)
    data = jax.tree.map(lambda x: np.asarray(x[:n]), buf.data)
    assert data.obs.shape == (n, env.episode_length, env.observation_size - env.goal_size)
    # The achieved goal after each step is the block's position observed at that step.
    np.testing.assert_allclose(data.achieved_next, data.next_obs[..., 3:6], atol=1e-6)
    assert np.ptp(data.achieved_next[..., :2], axis=(0, 1)).min() > 0.01  # blocks start in different places
    # The adversary's own view: its grip point is the protagonist's "other robot".
    np.testing.assert_allclose(data.adv_obs[..., 0:3], data.obs[..., 25:28], atol=1e-6)
    np.testing.assert_allclose(data.adv_obs[..., 25:28], data.obs[..., 0:3], atol=1e-6)
    np.testing.assert_array_equal(data.obs[:, 1:], data.next_obs[:, :-1])
    # Simultaneous schedule: both agents learned; external training runs at alpha 1.
    assert not leaves_equal(ts.pro.actor_params, init.pro.actor_params)
    assert not leaves_equal(ts.adv.actor_params, init.adv.actor_params)
    assert float(ts.alpha) == 1.0
    assert int(ts.pro_env_steps) == int(ts.adv_env_steps) == cfg.iterations * cfg.num_envs * env.episode_length


def test_sac_run_locks_the_second_robot(runs):
    cfg, ts, hist, env, init = runs["sac"]
    assert all(np.isfinite(v) for row in hist for v in row.values())
    assert not any(k.startswith("adv/") for k in hist[0])
    assert leaves_equal(ts.adv, init.adv)
    assert not leaves_equal(ts.pro.actor_params, init.pro.actor_params)
    n = int(ts.buffer.size)
    data = jax.tree.map(lambda x: np.asarray(x[:n]), ts.buffer.data)
    assert np.all(data.a_adv == 0)
    start = np.asarray(env.start_grip[1])
    np.testing.assert_allclose(data.adv_next_obs[..., 0:3], np.broadcast_to(start, data.adv_next_obs[..., 0:3].shape),
                               atol=5e-3)


def test_external_actions_move_the_adversary_gripper(runs):
    _, ts, _, env, _ = runs["adv-sac"]
    n = int(ts.buffer.size)
    data = jax.tree.map(lambda x: np.asarray(x[:n]), ts.buffer.data)
    assert np.abs(data.a_adv).max() > 0.5
    moved = np.linalg.norm(data.adv_next_obs[:, -1, 0:3] - np.asarray(env.start_grip[1]), axis=-1)
    assert moved.max() > 0.05, moved
    # The gripper's motion follows its own action (0.05 m per unit action; the soft weld follows ~60 %).
    dx = data.adv_next_obs[..., 0:3] - data.adv_obs[..., 0:3]
    free = (data.adv_obs[..., 0] > 1.1) & (data.adv_obs[..., 0] < 1.5) & (data.adv_obs[..., 2] > 0.47)
    corr = np.corrcoef(dx[free][:, 0], data.a_adv[free][:, 0])[0, 1]
    assert corr > 0.5, corr


def test_her_batches_from_the_trained_buffer_recompute_rewards(runs):
    cfg, ts, _, env, _ = runs["adv-sac"]
    buf, key, batch = ts.buffer, jax.random.key(7), 4096
    p = her.relabel_probability(cfg.her_k)
    b = her.sample(buf, key, batch, p, env.compute_reward, 0.98)
    d = her.draw(key, buf.size, env.episode_length, batch, p)
    achieved = np.asarray(buf.data.achieved_next[d.episode, d.t])
    goal = np.asarray(b.obs[:, -env.goal_size:])
    np.testing.assert_array_equal(np.asarray(b.reward), np.asarray(env.compute_reward(achieved, goal)))
    original = np.asarray(buf.data.desired_goal[d.episode, d.t])
    relabelled = np.asarray(d.relabel)
    np.testing.assert_array_equal(goal[~relabelled], original[~relabelled])
    stored_success = np.asarray(env.compute_reward(achieved, original)) == 0
    zeros = np.asarray(b.reward) == 0
    assert zeros.mean() > 0.1 and zeros.mean() > stored_success.mean() + 0.05, (zeros.mean(), stored_success.mean())
    # The adversary learns from its own observation, the same goal and the negated reward.
    a = her.sample(buf, key, batch, p, env.compute_reward, 0.98, "adv")
    np.testing.assert_array_equal(np.asarray(a.reward), -np.asarray(b.reward))
    np.testing.assert_array_equal(np.asarray(a.obs[:, -3:]), goal)
    np.testing.assert_allclose(np.asarray(a.obs[:, 0:3]), np.asarray(b.obs[:, 25:28]), atol=1e-6)


def test_config_errors_are_one_line():
    import envs
    from advjax.training import make_trainer

    with pytest.raises(ValueError, match="unknown schedule"):
        arm_config(schedule="sometimes")
    with pytest.raises(ValueError, match="her_k"):
        arm_config(her_k=-1)
    env = envs.make("DoubleArmPick")
    with pytest.raises(ValueError, match="n_step"):
        make_trainer(env, arm_config(n_step=3))
    tr = make_trainer(env, arm_config(buffer_capacity=150))
    with pytest.raises(ValueError, match="fewer than num_envs"):
        tr.init(jax.random.key(0))


def test_build_config_picks_external_simultaneous_for_double_arm():
    args = train_cli.parse_args(["--task", "DoubleArmPick", "--algo", "sac"])
    cfg = train_cli.build_config(args)
    assert (cfg.disturbance_mode, cfg.schedule, cfg.num_envs, cfg.buffer_capacity) == ("external", "simultaneous",
                                                                                        8, 3200)
    assert cfg.protagonist.hidden == (64, 64)
    gpu = train_cli.build_config(train_cli.parse_args(["--task", "DoubleArmPick", "--preset", "gpu",
                                                       "--schedule", "alternating"]))
    assert gpu.schedule == "alternating" and gpu.num_envs == 1024 and gpu.protagonist.gamma == 0.98
    dclaw = train_cli.build_config(train_cli.parse_args(["--preset", "gpu"]))
    assert dclaw.disturbance_mode == "internal" and dclaw.schedule == "alternating" and dclaw.num_envs == 512
    assert dataclasses.asdict(dclaw)["her_k"] == 4
