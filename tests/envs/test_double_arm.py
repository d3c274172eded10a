"""DoubleArmPick: rewards, scripted solvability against a locked and a pushing adversary, MJX against MuJoCo C,
workspace limits, resets, parameters, observations and the fast profile's drift from faithful."""

import math

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
import pytest

import envs
from envs import double_arm as da

B = 8  # envs per batched call; every MJX call in this file uses this batch so one compile serves all
T = 50


class Compiled:
    """The fast profile's batched reset/step, compiled once for the module."""

    def __init__(self):
        self.env = envs.make("DoubleArmPick")
        self.reset = jax.jit(jax.vmap(self.env.reset))
        self.step = jax.jit(jax.vmap(self.env.step))
        self.adversary_obs = jax.jit(jax.vmap(self.env.adversary_obs))
        self.states0 = self.reset(jax.random.split(jax.random.key(0), B))


@pytest.fixture(scope="module")
def fast():
    return Compiled()


def rollout(c, adversary):
    """A scripted-protagonist episode for every env; the adversary is "locked" (zero action) or "pusher"."""
    s = c.states0
    states, actions = [], []
    for _ in range(T):
        a_pro = da.scripted_protagonist(np.asarray(s.obs), np)
        if adversary == "locked":
            a_adv = np.zeros((B, 4), np.float32)
        else:
            a_adv = da.scripted_pusher(np.asarray(c.adversary_obs(s)), np)
        a = np.concatenate([a_pro, a_adv], axis=1)
        s = c.step(s, jnp.asarray(a))
        states.append(s)
        actions.append(a)
    return states, np.array(actions)


@pytest.fixture(scope="module")
def locked_run(fast):
    return rollout(fast, "locked")


@pytest.fixture(scope="module")
def pusher_run(fast):
    return rollout(fast, "pusher")


def unbatch(states, i):
    return jax.tree.map(lambda x: x[i], states)


# ---- sizes, reset -------------------------------------------------------------------------------------------
@pytest.mark.slow
def test_sizes_and_start_observation(fast):
    env, s = fast.env, fast.states0
    assert env.observation_size == 36 and s.obs.shape == (B, 36)
    assert env.action_size == 8 and env.protagonist_action_size == 4 and env.adversary_action_size == 4
    assert env.episode_length == 50 and env.mj_model is not None
    obs, adv = np.asarray(s.obs), np.asarray(fast.adversary_obs(s))
    pro_start, adv_start = np.array([1.15, 0.75, 0.6]), np.array([1.45, 0.75, 0.6])
    np.testing.assert_allclose(obs[:, 0:3], np.tile(pro_start, (B, 1)), atol=1e-6)
    np.testing.assert_allclose(obs[:, 25:28], np.tile(adv_start, (B, 1)), atol=1e-6)
    np.testing.assert_allclose(adv[:, 0:3], np.tile(adv_start, (B, 1)), atol=1e-6)
    np.testing.assert_allclose(adv[:, 25:28], np.tile(pro_start, (B, 1)), atol=1e-6)
    # Grippers 0.2 m over the table top, fingers open, block resting at Fetch's height_offset.
    np.testing.assert_allclose(obs[:, 9:11], 0.05, atol=1e-6)
    np.testing.assert_allclose(obs[:, 31:33], 0.05, atol=1e-6)
    np.testing.assert_allclose(obs[:, 5], 0.42489, atol=2e-4)
    np.testing.assert_allclose(obs[:, 6:9], obs[:, 3:6] - obs[:, 0:3], atol=1e-6)
    np.testing.assert_allclose(obs[:, 11:25], 0.0, atol=1e-5)  # at rest, unrotated
    np.testing.assert_allclose(obs[:, 33:36], np.asarray(s.desired_goal), atol=1e-6)
    np.testing.assert_allclose(np.asarray(s.achieved_goal), obs[:, 3:6], atol=1e-6)
    assert np.all(np.asarray(s.reward) == 0) and not np.any(np.asarray(s.truncated))


@pytest.mark.slow
def test_resets_differ_across_keys_and_follow_fetch_sampling(fast):
    env = fast.env
    s = fast.states0
    blocks, goals = np.asarray(s.achieved_goal), np.asarray(s.desired_goal)
    assert len({tuple(b.round(6)) for b in blocks}) == B and len({tuple(g.round(6)) for g in goals}) == B
    n = 4000
    keys = jax.random.split(jax.random.key(1), (n, 3))
    xy = np.asarray(jax.jit(jax.vmap(env.sample_block_xy))(keys[:, 0]))
    goal = np.asarray(jax.jit(jax.vmap(env.sample_goal))(keys[:, 0], keys[:, 1], keys[:, 2]))
    center = np.array([1.3, 0.75])
    np.testing.assert_allclose(env.center, center, atol=1e-9)
    assert np.all(np.abs(xy - center) <= 0.15 + 1e-6)
    assert np.linalg.norm(xy - np.array([1.15, 0.75]), axis=1).min() >= 0.1
    assert np.abs(xy - center).max() > 0.14  # the whole square is used
    assert np.all(np.abs(goal[:, :2] - center) <= 0.15 + 1e-6)
    lift = goal[:, 2] - env.height_offset
    assert lift.min() >= -1e-6 and lift.max() <= 0.45 + 1e-6
    raised = lift > 1e-6
    assert 0.45 < raised.mean() < 0.55 and 0.2 < lift[raised].mean() < 0.25
    flat = envs.make("DoubleArmPick", target_in_the_air=False)
    g = np.asarray(jax.jit(jax.vmap(flat.sample_goal))(keys[:64, 0], keys[:64, 1], keys[:64, 2]))
    np.testing.assert_allclose(g[:, 2], flat.height_offset, atol=1e-6)


# ---- reward -------------------------------------------------------------------------------------------------
def test_compute_reward_is_vectorised_and_fetch_sparse():
    goal = np.array([1.3, 0.75, 0.5])
    for shape in [(), (5,), (2, 3)]:
        g = np.broadcast_to(goal, shape + (3,))
        near, far = g + np.array([0.049, 0, 0]), g + np.array([0, 0.051, 0])
        for xp in (np, jnp):
            assert np.all(np.asarray(da.compute_reward(xp.asarray(near), xp.asarray(g), xp=xp)) == 0)
            r = np.asarray(da.compute_reward(xp.asarray(far), xp.asarray(g), xp=xp))
            assert r.shape == shape and np.all(r == -1)
    env = envs.make("DoubleArmPick", distance_threshold=0.1)
    assert float(env.compute_reward(jnp.asarray(goal + 0.07), jnp.asarray(goal))) == -1
    assert float(env.compute_reward(jnp.asarray(goal + 0.05), jnp.asarray(goal))) == 0


@pytest.mark.slow
def test_env_reward_equals_compute_reward_on_random_rollouts(fast):
    s = fast.states0
    # Half of the envs get their goal at the block, so both reward values occur.
    at_block = (np.arange(B) % 2 == 0)[:, None]
    s = s.replace(desired_goal=jnp.where(at_block, s.achieved_goal, s.desired_goal))
    actions = np.random.default_rng(0).uniform(-1, 1, (20, B, 8)).astype(np.float32)
    rewards, achieved, desired = [], [], []
    for a in actions:
        s = fast.step(s, jnp.asarray(a))
        r = np.asarray(s.reward)
        np.testing.assert_array_equal(r, np.asarray(fast.env.compute_reward(s.achieved_goal, s.desired_goal)))
        block = np.asarray(s.data.qpos)[:, fast.env._block_q : fast.env._block_q + 3]
        np.testing.assert_allclose(np.asarray(s.achieved_goal), block, atol=1e-7)
        np.testing.assert_array_equal(np.asarray(s.metrics["success"]), (r == 0).astype(np.float32))
        rewards.append(r)
        achieved.append(np.asarray(s.achieved_goal))
        desired.append(np.asarray(s.desired_goal))
    rewards = np.array(rewards)
    assert (rewards == 0).any() and (rewards == -1).any()
    # The same function on the whole [T, B, 3] history, as hindsight relabelling calls it.
    np.testing.assert_array_equal(da.compute_reward(np.array(achieved), np.array(desired), xp=np), rewards)
    assert int(s.step_count[0]) == 20 and not np.any(np.asarray(s.truncated))


# ---- scripted episodes --------------------------------------------------------------------------------------
@pytest.mark.slow
def test_scripted_protagonist_solves_the_task_against_a_locked_adversary(locked_run):
    states, _ = locked_run
    final = states[-1]
    success = np.asarray(final.metrics["success"])
    assert success.sum() >= 6, success
    assert np.all(np.asarray(final.metrics["success_once"]) >= success)
    assert np.all(np.asarray(final.truncated)) and not np.any(np.asarray(final.terminated))
    assert not any(bool(np.asarray(st.truncated).any()) for st in states[:-1])
    assert float(np.asarray(final.metrics["block_off_table"]).sum()) == 0
    # A locked adversary holds its start pose.
    adv_grip = np.asarray(final.obs)[:, 25:28]
    np.testing.assert_allclose(adv_grip, np.tile([1.45, 0.75, 0.6], (B, 1)), atol=2e-3)


@pytest.mark.slow
def test_pushing_adversary_makes_the_scripted_protagonist_fail(locked_run, pusher_run):
    locked = np.asarray(locked_run[0][-1].metrics["success"]).sum()
    states, _ = pusher_run
    final = states[-1]
    pushed = np.asarray(final.metrics["success"]).sum()
    off = np.asarray(final.metrics["block_off_table"])
    assert pushed <= locked / 2, (pushed, locked)
    assert off.sum() >= B / 2
    # A block pushed off the table ends, and stays, below the table top.
    z = np.array([np.asarray(st.achieved_goal)[:, 2] for st in states[-5:]])
    assert np.all(z[:, off > 0] < da.TABLE_TOP - 0.05)


# ---- MJX against MuJoCo C -----------------------------------------------------------------------------------
def c_replay(env, state, actions, n_substeps=None):
    d = env.c_data(state)
    out = []
    for a in actions:
        if n_substeps is None:
            env.c_step(d, a)
        else:
            q = d.qpos
            grip = np.stack([q[r : r + 3] for r in env._root_q])
            fingers = np.stack([q[f] for f in env._finger_q])
            target, ctrl = da.action_to_controls(grip, fingers, a, env._low, env._high, np)
            d.mocap_pos[env._mocap] = target
            d.ctrl[env._ctrl.reshape(-1)] = ctrl.reshape(-1)
            mujoco.mj_step(env.mj_model, d, nstep=n_substeps)
        out.append(d.qpos.copy())
    return np.array(out)


@pytest.mark.slow
def test_mjx_matches_mujoco_c(fast, locked_run):
    env = fast.env
    states, actions = locked_run
    mjx_qpos = np.array([np.asarray(st.data.qpos) for st in states])  # [T, B, nq]
    bq = env._block_q
    # The env whose block travels farthest: approach, grasp, carry.
    travel = np.linalg.norm(mjx_qpos[-1, :, bq : bq + 3] - mjx_qpos[0, :, bq : bq + 3], axis=1)
    i = int(np.argmax(travel))
    assert travel[i] > 0.1
    n = env.profile.n_substeps
    ref = c_replay(env, unbatch(fast.states0, i), actions[:, i])
    free = 6  # steps before any finger touches the block (the block rests on the table throughout)
    tol = 5e-4
    np.testing.assert_allclose(mjx_qpos[:free, i], ref[:free], atol=tol)
    # Through the grasp and carry, contacts make small differences grow, but block and grippers stay close.
    for idx in (list(range(bq, bq + 3)), list(range(env._root_q[0], env._root_q[0] + 3))):
        np.testing.assert_allclose(mjx_qpos[:, i, idx], ref[:, idx], atol=1e-2)
    assert np.linalg.norm(ref[-1, bq : bq + 3] - ref[0, bq : bq + 3]) > 0.1
    # Negative control: one substep fewer per step breaks the free-motion tolerance several times over.
    wrong = c_replay(env, unbatch(fast.states0, i), actions[:free, i], n_substeps=n - 1)
    assert np.abs(wrong - mjx_qpos[:free, i]).max() > 5 * tol


@pytest.mark.slow
def test_pushing_outcomes_agree_with_mujoco_c(fast, pusher_run):
    env = fast.env
    states, actions = pusher_run
    mjx_off = np.asarray(states[-1].metrics["block_off_table"]) > 0
    c_off = np.array(
        [c_replay(env, unbatch(fast.states0, i), actions[:, i])[-1, env._block_q + 2] < 0.35 for i in range(B)]
    )
    # Pushing is chaotic (a block that rotates against the pusher may stay on the table a few steps longer), so
    # compare outcomes: C also pushes most blocks off, and agrees with MJX on nearly every episode.
    assert c_off.sum() >= B / 2 and (mjx_off == c_off).sum() >= B - 2, (mjx_off, c_off)


# ---- action mapping, workspace ------------------------------------------------------------------------------
def test_action_mapping_is_fetchs():
    low, high = np.array([1.05, 0.35, 0.42]), np.array([1.55, 1.15, 0.9])
    grip = np.array([[1.2, 0.7, 0.6], [1.54, 0.36, 0.43]])
    fingers = np.array([[0.05, 0.05], [0.02, 0.03]])
    action = np.array([0.5, -1.0, 3.0, -1.0, 1.0, -1.0, -1.0, 0.3])
    target, ctrl = da.action_to_controls(grip, fingers, action, low, high, np)
    np.testing.assert_allclose(target[0], [1.225, 0.65, 0.65])  # + 0.05 * clip(a)
    np.testing.assert_allclose(target[1], [1.55, 0.35, 0.42])  # clipped to the workspace
    np.testing.assert_allclose(ctrl[0], [0.0, 0.0])  # q + a[3], clipped to 0..0.2
    np.testing.assert_allclose(ctrl[1], [0.2, 0.2])  # 0.32 and 0.33 clipped
    j_target, j_ctrl = da.action_to_controls(jnp.asarray(grip), jnp.asarray(fingers), jnp.asarray(action), low, high)
    np.testing.assert_allclose(np.asarray(j_target), target, atol=1e-6)
    np.testing.assert_allclose(np.asarray(j_ctrl), ctrl, atol=1e-6)


@pytest.mark.slow
def test_grippers_follow_at_fetchs_speed_and_stay_in_the_workspace(fast):
    env = fast.env
    low, high = np.asarray(env.config.workspace_low), np.asarray(env.config.workspace_high)
    s = fast.states0
    # First the protagonist heads for the (+x, +y, +z) corner and the adversary for the opposite one; then
    # they swap sides in x and y, the protagonist high and the adversary low so that they pass each other.
    phase1 = np.array([1, 1, 1, 0, -1, -1, -1, 0], np.float32)
    phase2 = np.array([-1, -1, 1, 0, 1, 1, -1, 0], np.float32)
    grips = []
    for t in range(50):
        a = phase1 if t < 20 else phase2
        s = fast.step(s, jnp.asarray(np.tile(a, (B, 1))))
        obs = np.asarray(s.obs)
        grips.append(np.stack([obs[:, 0:3], obs[:, 25:28]], axis=1))  # [B, 2, 3]
    grips = np.array(grips)
    first_step = grips[0, :, 0] - np.array([1.15, 0.75, 0.6])
    assert np.all((first_step > 0.027) & (first_step < 0.034)), first_step  # Fetch: 0.029-0.032 m
    margin = 0.005
    assert np.all(grips >= low - margin) and np.all(grips <= high + margin)
    np.testing.assert_allclose(grips[19, :, 0], np.tile(high, (B, 1)), atol=0.01)
    np.testing.assert_allclose(grips[19, :, 1], np.tile(low, (B, 1)), atol=0.01)
    np.testing.assert_allclose(grips[-1, :, 0], np.tile([low[0], low[1], high[2]], (B, 1)), atol=0.01)
    np.testing.assert_allclose(grips[-1, :, 1], np.tile([high[0], high[1], low[2]], (B, 1)), atol=0.01)


# ---- parameters ---------------------------------------------------------------------------------------------
@pytest.mark.slow
def test_params_are_traced_and_reach_the_physics(fast):
    env = fast.env
    p = env.default_params().replace(block_mass_scale=jnp.float32(3.0), friction=jnp.float32(0.4))
    m = env.model_with(p)
    assert float(m.body_mass[env.block_body]) == pytest.approx(6.0)
    assert np.allclose(np.asarray(m.pair_friction[:, :2]), 0.4)
    heavy = envs.make("DoubleArmPick", block_mass_scale=2.0, friction=0.5)
    assert float(heavy.default_params().block_mass_scale) == 2.0
    assert heavy.mj_model.body_mass[heavy.block_body] == pytest.approx(4.0)
    assert np.allclose(heavy.mj_model.pair_friction[:, :2], 0.5)
    # A block sliding at 0.5 m/s: friction 1 stops it within ~1.3 cm, friction 0.1 lets it slide several cm.
    s = fast.states0
    bv = env._block_v
    s = s.replace(
        data=s.data.replace(qvel=s.data.qvel.at[:, bv].set(0.5)),
        params=s.params.replace(
            friction=jnp.asarray([1.0] * 4 + [0.1] * 4, jnp.float32),
            block_mass_scale=jnp.asarray([1.0, 4.0] * 4, jnp.float32),
        ),
    )
    cache = fast.step._cache_size()
    x0 = np.asarray(s.achieved_goal)[:, 0]
    for _ in range(5):
        s = fast.step(s, jnp.zeros((B, 8)))
    assert fast.step._cache_size() == cache, "a new parameter value must not recompile"
    slid = np.asarray(s.achieved_goal)[:, 0] - x0
    assert np.all(slid[:4] < 0.025) and np.all(slid[4:] > 0.05), slid


# ---- observations -------------------------------------------------------------------------------------------
@pytest.mark.slow
def test_observation_velocities_match_mujoco(fast, pusher_run):
    env = fast.env
    states, _ = pusher_run
    # A moment with the block sliding under the pusher.
    speeds = np.array([np.linalg.norm(np.asarray(st.obs)[:, 14:17] + np.asarray(st.obs)[:, 20:23], axis=1)
                       for st in states[:30]])
    t, i = np.unravel_index(np.argmax(speeds), speeds.shape)
    st = unbatch(states[t], i)
    d = env.c_data(st)
    goal = np.asarray(st.desired_goal)
    for agent, obs in ((0, np.asarray(st.obs)), (1, np.asarray(env.adversary_obs(st)))):
        np.testing.assert_allclose(env.c_obs(d, goal, agent), obs, atol=2e-5)
    dt = 0.04
    vel = np.zeros(6)
    mujoco.mj_objectVelocity(env.mj_model, d, mujoco.mjtObj.mjOBJ_BODY, env.block_body, vel, 0)
    obs = np.asarray(st.obs)
    assert np.linalg.norm(vel[3:]) * dt > 1e-3
    np.testing.assert_allclose(obs[14:17] + obs[20:23], vel[3:] * dt, atol=1e-5)
    np.testing.assert_allclose(obs[17:20], vel[:3] * dt, atol=1e-5)
    site = mujoco.mj_name2id(env.mj_model, mujoco.mjtObj.mjOBJ_SITE, "pro_grip")
    mujoco.mj_objectVelocity(env.mj_model, d, mujoco.mjtObj.mjOBJ_SITE, site, vel, 0)
    np.testing.assert_allclose(obs[20:23], vel[3:] * dt, atol=1e-5)


def test_block_euler_angles_follow_fetchs_convention():
    for axis, k in (([0, 0, 1], 2), ([1, 0, 0], 0), ([0, 1, 0], 1)):
        angle = 0.4
        q = np.concatenate([[math.cos(angle / 2)], math.sin(angle / 2) * np.array(axis, float)])
        euler = da.mat_to_euler(da.quat_to_mat(q, np), np)
        expected = np.zeros(3)
        expected[k] = angle
        np.testing.assert_allclose(euler, expected, atol=1e-9)
        mat = np.zeros(9)
        mujoco.mju_quat2Mat(mat, q)
        np.testing.assert_allclose(da.quat_to_mat(q, np), mat.reshape(3, 3), atol=1e-12)


# ---- physics profiles ---------------------------------------------------------------------------------------
@pytest.mark.slow
def test_fast_profile_stays_close_to_faithful(fast):
    """Scripted pick episodes in MuJoCo C: same outcomes, block trajectories within millimetres."""
    faithful = envs.make("DoubleArmPick", physics="faithful")
    envs_ = {"fast": fast.env, "faithful": faithful}
    drift, outcome = [], []
    for i in range(4):
        s = unbatch(fast.states0, i)
        goal = np.asarray(s.desired_goal)
        traj = {}
        for name, env in envs_.items():
            d, tr = env.c_data(s), []
            for _ in range(T):
                env.c_step(d, np.concatenate([da.scripted_protagonist(env.c_obs(d, goal), np), np.zeros(4)]))
                tr.append(d.qpos[env._block_q : env._block_q + 3].copy())
            traj[name] = np.array(tr)
        drift.append(np.linalg.norm(traj["fast"] - traj["faithful"], axis=1).max())
        outcome.append([np.linalg.norm(traj[k][-1] - goal) < 0.05 for k in envs_])
    assert np.median(drift) < 0.005 and max(drift) < 0.02, drift
    assert all(a == b for a, b in outcome)


# ---- config -------------------------------------------------------------------------------------------------
def test_registry_and_bad_config_fail_with_one_line_errors():
    assert "DoubleArmPick" in envs.task_names()
    with pytest.raises(ValueError, match="unknown option"):
        envs.make("DoubleArmPick", block_mas=2.0)
    with pytest.raises(ValueError, match="physics profile"):
        envs.make("DoubleArmPick", physics="exact")
    with pytest.raises(ValueError, match="friction"):
        envs.make("DoubleArmPick", friction=float("nan"))
    with pytest.raises(ValueError, match="workspace"):
        envs.make("DoubleArmPick", workspace_low=(1.6, 0.35, 0.42))
    with pytest.raises(ValueError, match="episode_length"):
        envs.make("DoubleArmPick", episode_length=0)
