"""DoubleArmPick in training: external second robot, simultaneous schedule, HER episode buffer.

One tiny Adv-SAC run (observations normalised) and one normal-SAC run (raw observations) are shared by every
test (MJX compiles slowly on CPU).
"""

import dataclasses

import jax
import numpy as np
import pytest

import train as train_cli
from advjax.agents import her
from advjax.config import SACConfig
from advjax.config import TrainConfig
from tests.helpers import leaves_equal

TINY_SAC = SACConfig(hidden=(32, 32), critic_hidden=(32, 32), batch_size=64, gamma=0.98)


def arm_config(**kw):
    base = dict(task="DoubleArmPick", algo="adv-sac", disturbance_mode="external", schedule="simultaneous",
                num_envs=4, iterations=2, iterations_per_chunk=2, updates_per_rollout=4, warmup_rollouts=1,
                buffer_capacity=16 * 50, her_k=4, protagonist=TINY_SAC, adversary=TINY_SAC)
    base.update(kw)
    return TrainConfig(**base)


@pytest.fixture(scope="module")
def runs(tmp_path_factory):
    d = tmp_path_factory.mktemp("arm")
    out = {}
    for algo in ("adv-sac", "sac"):
        cfg = arm_config(algo=algo, normalize_obs=algo == "adv-sac")
        lines = []
        ts, hist, env, tr, _ = train_cli.train(cfg, str(d / algo), quiet=True, log=lines.append)
        # The HER buffer's state after the warm-up has the types the chunk compiled for beside it.
        assert not [ln for ln in lines if "again" in ln] and any("compiled the training chunk" in ln for ln in lines)
        init = jax.jit(tr.init)(jax.random.key(cfg.seed))
        out[algo] = (cfg, ts, hist, env, init)
        out[algo + "/trainer"] = (tr, d / algo)
    return out


@pytest.mark.slow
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


@pytest.mark.slow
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


@pytest.mark.slow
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


@pytest.mark.slow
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


@pytest.mark.slow
def test_each_agent_normalises_with_statistics_of_its_own_view(runs):
    cfg, ts, _, env, init = runs["adv-sac"]
    assert cfg.normalize_obs
    n = int(ts.buffer.size)
    assert n < ts.buffer.data.obs.shape[0]  # nothing overwritten: the buffer holds every rollout so far
    data = jax.tree.map(lambda x: np.asarray(x[:n], np.float64), ts.buffer.data)
    # Statistics over every observation the agents acted on (warm-up included), goal appended.
    pro_in = np.concatenate([data.obs, data.desired_goal], -1).reshape(-1, env.observation_size)
    adv_in = np.concatenate([data.adv_obs, data.desired_goal], -1).reshape(-1, env.observation_size)
    for stats, x in ((ts.obs_stats.pro, pro_in), (ts.obs_stats.adv, adv_in)):
        np.testing.assert_allclose(np.asarray(stats.mean), x.mean(0), atol=1e-5)
        np.testing.assert_allclose(np.asarray(stats.std), np.maximum(x.std(0), 1e-2), rtol=1e-3, atol=1e-5)
    # The two views differ (own gripper first), so one shared normaliser would be wrong for one of them.
    assert abs(float(ts.obs_stats.pro.mean[0] - ts.obs_stats.adv.mean[0])) > 0.03
    # The SAC run does not normalise: its statistics never move.
    sac_ts, sac_init = runs["sac"][1], runs["sac"][4]
    assert leaves_equal(sac_ts.obs_stats, sac_init.obs_stats)


def test_normaliser_floors_std_and_clips():
    from brax.training.acme.running_statistics import NestedMeanStd

    from advjax.training.players import normalize_obs

    stats = NestedMeanStd(mean=np.array([1.0, 0.0, 0.0], np.float32), std=np.array([0.5, 1e-6, 2.0], np.float32))
    x = np.array([[2.0, 0.001, 100.0], [0.0, -1.0, -4.0]], np.float32)
    np.testing.assert_allclose(np.asarray(normalize_obs(x, stats)), [[2.0, 0.1, 5.0], [-2.0, -5.0, -2.0]],
                               rtol=1e-6)


@pytest.mark.slow
def test_exports_carry_each_agents_normaliser_and_match_jax(runs, tmp_path):
    from advjax.io import checkpoint
    from advjax.io.policy import load_policy
    from advjax.training.players import normalize_obs

    cfg, ts, _, env, _ = runs["adv-sac"]
    tr, _ = runs["adv-sac/trainer"]
    checkpoint.export_policies(str(tmp_path), ts, cfg, env)
    rng = np.random.default_rng(0)
    n = int(ts.buffer.size)
    obs = np.concatenate([np.asarray(ts.buffer.data.obs[:n, 5]), np.asarray(ts.buffer.data.desired_goal[:n, 5])], -1)
    obs[0, 14] = 10.0  # a velocity far outside the statistics: clipped in both
    for role, agent, stats, sac in (("protagonist", ts.pro, ts.obs_stats.pro, tr.pro),
                                    ("adversary", ts.adv, ts.obs_stats.adv, tr.adv)):
        pol = load_policy(str(tmp_path / f"policy_{role}.npz"))
        np.testing.assert_allclose(pol.obs_mean, np.asarray(stats.mean), rtol=1e-6)
        assert pol.meta["obs_clip"] == 5.0
        want = sac.act(agent.actor_params, normalize_obs(obs, stats), jax.random.key(0), True)
        np.testing.assert_allclose(pol(obs), np.asarray(want), atol=2e-5)
        assert not np.allclose(pol(obs + rng.normal(0, 0.05, obs.shape).astype(np.float32)), pol(obs))


@pytest.mark.slow
def test_evaluation_refuses_to_pair_normalised_and_raw_policies(runs, tmp_path):
    from advjax.errors import InputError
    from advjax.io.runs import load, pair_stats

    pro = load(str(runs["adv-sac/trainer"][1]))
    sac = load(str(runs["sac/trainer"][1]))
    assert pro.obs_mean_std is not None and pro.adversary.obs_mean_std is not None and sac.obs_mean_std is None
    np.testing.assert_allclose(np.asarray(pro.adversary.obs_mean_std.mean), np.asarray(runs["adv-sac"][1].obs_stats.adv.mean))
    stats = pair_stats(pro, pro.adversary)
    assert stats.pro is pro.obs_mean_std and stats.adv is pro.adversary.obs_mean_std
    assert pair_stats(sac, None) is None
    with pytest.raises(InputError, match="normalisation"):
        pair_stats(sac, pro.adversary)


def test_config_errors_are_one_line():
    import envs
    from advjax.training.trainer import make_trainer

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
    args = train_cli.parse_args(["--task", "DoubleArmPick", "--algo", "sac", "--preset", "tiny"])
    cfg = train_cli.build_config(args)
    assert (cfg.disturbance_mode, cfg.schedule, cfg.num_envs, cfg.buffer_capacity) == ("external", "simultaneous",
                                                                                        8, 3200)
    assert cfg.protagonist.hidden == (64, 64)
    gpu = train_cli.build_config(train_cli.parse_args(["--task", "DoubleArmPick", "--preset", "gpu",
                                                       "--schedule", "alternating"]))
    assert gpu.schedule == "alternating" and gpu.num_envs == 1024 and gpu.protagonist.gamma == 0.98
    assert gpu.normalize_obs and not cfg.normalize_obs
    raw = train_cli.build_config(train_cli.parse_args(["--task", "DoubleArmPick", "--preset", "gpu",
                                                       "--no-normalize-obs"]))
    assert not raw.normalize_obs
    slow = train_cli.build_config(train_cli.parse_args(["--task", "DoubleArmPick", "--preset", "gpu",
                                                        "--adversary-lr", "1e-4"]))
    assert (slow.adversary.actor_lr, slow.adversary.critic_lr, slow.protagonist.actor_lr) == (1e-4, 1e-4, 1e-3)
    with pytest.raises(train_cli.UsageError, match="learning rate|lr"):
        train_cli.build_config(train_cli.parse_args(["--task", "DoubleArmPick", "--adversary-lr", "-1"]))
    dclaw = train_cli.build_config(train_cli.parse_args(["--preset", "gpu"]))
    assert dclaw.disturbance_mode == "internal" and dclaw.schedule == "alternating" and dclaw.num_envs == 64
    assert dataclasses.asdict(dclaw)["her_k"] == 4


def test_cli_flags_of_both_agents_and_the_adversary_over_the_pick_presets_adversary_lr():
    build = lambda *flags: train_cli.build_config(train_cli.parse_args(  # noqa: E731
        ["--task", "DoubleArmPick", "--preset", "gpu", *flags]))
    preset = build()
    assert (preset.protagonist.actor_lr, preset.adversary.actor_lr, preset.adversary.critic_lr) == (1e-3, 1e-4, 1e-4)
    both = build("--actor-lr", "5e-4")  # a flag of both agents beats the preset's value for the adversary
    assert (both.protagonist.actor_lr, both.adversary.actor_lr, both.adversary.critic_lr) == (5e-4, 5e-4, 1e-4)
    own = build("--adversary-lr", "3e-4", "--adversary-critic-lr", "2e-4", "--adversary-gamma", "0.9")
    assert (own.adversary.actor_lr, own.adversary.critic_lr, own.adversary.gamma) == (3e-4, 2e-4, 0.9)
    assert own.protagonist == preset.protagonist
    assert build("--target-adversary-success", "0.7").target_adversary_success == 0.7
    assert build("--target-noise-success", "0.9").target_noise_success == 0.9  # over the task's None
