"""HER on the device: episode ring buffer and the "future" relabelling sampler."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from advjax.agents import her


def compute_reward(achieved, desired):
    return -(jnp.linalg.norm(achieved - desired, axis=-1) > 0.05).astype(jnp.float32)


def make_episodes(n, T, seed=0, first=0):
    rng = np.random.default_rng(seed + first)
    ep = np.arange(first, first + n, dtype=np.float32)[:, None, None]
    t = np.arange(T, dtype=np.float32)[None, :, None]
    # Achieved goals encode (episode, step) so a relabelled goal tells where it came from.
    achieved = np.concatenate([np.broadcast_to(ep, (n, T, 1)), np.broadcast_to(t + 1, (n, T, 1)),
                               rng.uniform(size=(n, T, 1))], axis=-1).astype(np.float32)
    desired = np.broadcast_to(rng.uniform(50, 60, (n, 1, 3)), (n, T, 3)).astype(np.float32)
    return her.GoalStep(
        obs=jnp.asarray(np.broadcast_to(t, (n, T, 1)) + 100 * ep), next_obs=jnp.asarray(np.broadcast_to(t + 1, (n, T, 1)) + 100 * ep),
        achieved_next=jnp.asarray(achieved), desired_goal=jnp.asarray(desired),
        a_pro=jnp.asarray(rng.uniform(-1, 1, (n, T, 2)), jnp.float32),
        a_adv=jnp.asarray(rng.uniform(-1, 1, (n, T, 2)), jnp.float32))


def filled(n, T, capacity, chunk=4):
    """n episodes inserted `chunk` at a time, numbered 0..n-1."""
    ex = jax.tree.map(lambda x: x[0, 0], make_episodes(1, T))
    buf = her.init_episode_buffer(ex, capacity, T)
    for first in range(0, n, chunk):
        buf = her.insert_episodes(buf, make_episodes(min(chunk, n - first), T, first=first))
    return buf


def test_relabelled_goals_come_from_a_later_step_of_the_same_episode():
    T, buf = 10, filled(6, 10, 8)
    batch = jax.jit(lambda b, k: her.sample(b, k, 4096, 0.8, compute_reward, 0.98))(buf, jax.random.key(0))
    obs, goal = np.asarray(batch.obs[:, 0]), np.asarray(batch.obs[:, 1:])
    episode, t = obs // 100, obs % 100
    relabelled = goal[:, 0] < 40  # original goals are in [50, 60]
    assert 0.75 < relabelled.mean() < 0.85
    np.testing.assert_array_equal(goal[relabelled, 0], episode[relabelled])
    # achieved_next[j] is the goal at s_{j+1}: a future goal is from step t+1 .. T.
    assert np.all(goal[relabelled, 1] >= t[relabelled] + 1) and np.all(goal[relabelled, 1] <= T)
    assert np.all(episode < 6), "only filled episodes are sampled"
    # The reward is recomputed for the relabelled goal; hitting it exactly is a success.
    exact = relabelled & (goal[:, 1] == t + 1)
    assert exact.any() and np.all(np.asarray(batch.reward)[exact] == 0)
    assert np.all(np.asarray(batch.reward)[~relabelled] == -1)
    np.testing.assert_allclose(np.asarray(batch.discount), 0.98)
    np.testing.assert_array_equal(np.asarray(batch.next_obs[:, 1:]), goal)


def test_one_step_episodes_relabel_to_success_and_adversary_reward_is_negated():
    buf = filled(5, 1, 5)
    sample = jax.jit(lambda b, k, learner: her.sample(b, k, 512, 1.0, compute_reward, 0.9, learner),
                     static_argnums=2)
    pro = sample(buf, jax.random.key(1), "pro")
    assert np.all(np.asarray(pro.reward) == 0)
    mixed = jax.jit(lambda b, k: her.sample(b, k, 512, 0.5, compute_reward, 0.9, "pro"))(buf, jax.random.key(2))
    adv = jax.jit(lambda b, k: her.sample(b, k, 512, 0.5, compute_reward, 0.9, "adv"))(buf, jax.random.key(2))
    np.testing.assert_array_equal(np.asarray(adv.reward), -np.asarray(mixed.reward))
    assert set(np.unique(np.asarray(mixed.reward))) == {-1.0, 0.0}


def reference_sample(buf, key, batch_size, relabel_prob, gamma):
    """A plain Python loop over the same draws."""
    data = jax.tree.map(np.asarray, buf.data)
    T = data.obs.shape[1]
    d = jax.tree.map(np.asarray, her.draw(key, buf.size, T, batch_size, relabel_prob))
    rows = []
    for i in range(batch_size):
        e, t = int(d.episode[i]), int(d.t[i])
        goal = data.achieved_next[e, int(d.future[i])] if d.relabel[i] else data.desired_goal[e, t]
        dist = np.linalg.norm(data.achieved_next[e, t] - goal)
        rows.append((np.concatenate([data.obs[e, t], goal]), data.a_pro[e, t], -float(dist > 0.05),
                     np.concatenate([data.next_obs[e, t], goal])))
    return [np.array(c) for c in zip(*rows)]


def test_sampler_matches_python_reference_on_a_fixed_key():
    buf = filled(7, 6, 5)  # 7 episodes into 5 slots: the ring wrapped
    assert int(buf.size) == 5 and int(buf.insert_pos) == 2
    key = jax.random.key(3)
    b = her.sample(buf, key, 256, 0.8, compute_reward, 0.98)
    obs, act, rew, nxt = reference_sample(buf, key, 256, 0.8, 0.98)
    np.testing.assert_allclose(np.asarray(b.obs), obs, rtol=1e-6)
    np.testing.assert_allclose(np.asarray(b.action), act)
    np.testing.assert_array_equal(np.asarray(b.reward), rew)
    np.testing.assert_allclose(np.asarray(b.next_obs), nxt, rtol=1e-6)


def test_ring_overwrites_oldest_episodes_and_checks_size():
    buf = filled(7, 3, 5)
    eps = np.asarray(buf.data.obs[:, 0, 0]) // 100
    np.testing.assert_array_equal(eps, [5, 6, 2, 3, 4])
    ex = jax.tree.map(lambda x: x[0, 0], make_episodes(1, 3))
    with pytest.raises(ValueError, match="cannot insert"):
        her.insert_episodes(her.init_episode_buffer(ex, 2, 3), make_episodes(3, 3))
    assert her.relabel_probability(4) == pytest.approx(0.8)


def test_adversary_sees_its_own_stored_observations_with_the_same_goal():
    base = filled(5, 4, 5)
    data = base.data.replace(adv_obs=-base.data.obs - 1000.0, adv_next_obs=-base.data.next_obs - 1000.0)
    buf = base.replace(data=data)
    key = jax.random.key(4)
    pro = her.sample(buf, key, 256, 0.8, compute_reward, 0.98, "pro")
    adv = her.sample(buf, key, 256, 0.8, compute_reward, 0.98, "adv")
    np.testing.assert_array_equal(np.asarray(adv.obs[:, 0]), -np.asarray(pro.obs[:, 0]) - 1000.0)
    np.testing.assert_array_equal(np.asarray(adv.next_obs[:, 0]), -np.asarray(pro.next_obs[:, 0]) - 1000.0)
    np.testing.assert_array_equal(np.asarray(adv.obs[:, 1:]), np.asarray(pro.obs[:, 1:]))
    np.testing.assert_array_equal(np.asarray(adv.reward), -np.asarray(pro.reward))
    # Without stored adversary observations it falls back to the protagonist's.
    plain = her.sample(base, key, 256, 0.8, compute_reward, 0.98, "adv")
    np.testing.assert_array_equal(np.asarray(plain.obs), np.asarray(pro.obs))


class _GoalEnv:
    """What her_replay asks of an env: the episode length, the goal layout and the reward."""

    episode_length = 4
    compute_reward = staticmethod(compute_reward)

    @staticmethod
    def split_goal(x):
        return x[..., :1], x[..., 1:]

    @staticmethod
    def join_goal(obs, goal):
        return her.append_goal(obs, goal)


def test_adversary_her_k_sets_the_adversarys_relabelling_apart():
    from advjax.training.players import Sizes
    from advjax.config import TrainConfig
    from advjax.types import Role
    size = Sizes(obs=4, pro_action=2, adv_action=2, adv_obs=4, own_adv_obs=False, goal=3)
    buf = filled(5, 4, 5)
    key = jax.random.key(2)
    for adv_k, relabels in ((0, False), (None, True)):
        cfg = TrainConfig(num_envs=2, buffer_capacity=400, her_k=4, adversary_her_k=adv_k)
        replay = her.her_replay(_GoalEnv, cfg, size)
        pro, adv = replay.sample(buf, key, Role.PRO), replay.sample(buf, key, Role.ADV)
        desired = np.asarray(buf.data.desired_goal[:, 0])  # [5, 3] one goal per episode
        episode = np.asarray(pro.obs[:, 0]) // 100
        pro_goal, adv_goal = np.asarray(pro.obs[:, 1:]), np.asarray(adv.obs[:, 1:])
        assert not np.all(pro_goal == desired[episode.astype(int)])  # the protagonist's goals are relabelled
        own = np.all(adv_goal == desired[(np.asarray(adv.obs[:, 0]) // 100).astype(int)], axis=-1)
        assert own.all() != relabels, own.mean()
        if not relabels:  # only the stored goal: the adversary's reward is the episode's own outcome
            np.testing.assert_array_equal(np.asarray(adv.reward), 1.0)  # no stored episode reaches its goal
    with pytest.raises(ValueError, match="adversary_her_k"):
        TrainConfig(adversary_her_k=-1)
