"""DClawTurnFixed: the spec's numbers, MJX against MuJoCo C, action mapping, rewards, batching."""

import math

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
import pytest

import envs
from envs.dclaw import HALF_RANGE, MAX_JOINT_VEL, CONTROL_DT, RESET_POSE, action_to_ctrl
from tests.helpers import ROOT

HOLD = RESET_POSE / HALF_RANGE  # the action whose targets are the reset pose


class Compiled:
    def __init__(self, physics):
        self.env = envs.make("DClawTurnFixed", physics=physics)
        self.reset = jax.jit(self.env.reset)
        self.step = jax.jit(self.env.step)
        self.state0 = self.reset(jax.random.key(0))


@pytest.fixture(scope="module")
def faithful():
    return Compiled("faithful")


@pytest.fixture(scope="module")
def fast():
    return Compiled("fast")


@pytest.mark.slow
def test_reset_observation_matches_spec(faithful):
    expected = np.array([0, -1.0472, 1.0472] * 3 + [1, 0] + [0] * 9 + [3.1416])
    np.testing.assert_allclose(np.asarray(faithful.state0.obs), expected, atol=1e-4)
    assert faithful.state0.obs.shape == (21,) and faithful.env.observation_size == 21
    assert faithful.env.action_size == 9 and faithful.env.episode_length == 40


@pytest.mark.slow
def test_first_zero_action_step_gives_spec_reward_terms(faithful):
    s = faithful.step(faithful.state0, jnp.zeros(9))
    m = {k: float(v) for k, v in s.metrics.items()}
    assert m["target_dist_cost"] == pytest.approx(-15.708, abs=1e-3)
    assert m["pose_diff_cost"] == pytest.approx(-0.505, abs=0.02)
    assert m["joint_vel_cost"] == pytest.approx(-1.686, abs=0.08)
    assert m["bonus_small"] == 0 and m["bonus_big"] == 0
    assert float(s.reward) == pytest.approx(-17.90, abs=0.1)
    assert float(s.reward) == pytest.approx(sum(m[k] for k in envs.dclaw.REWARD_TERMS), abs=1e-5)


def _c_rollout(mj_model, actions, n_substeps):
    d = mujoco.MjData(mj_model)
    d.qpos[:9] = RESET_POSE
    mujoco.mj_forward(mj_model, d)
    out = []
    for a in actions:
        d.ctrl[:] = action_to_ctrl(d.qpos[:9].copy(), a, xp=np)
        for _ in range(n_substeps):
            mujoco.mj_step(mj_model, d)
        out.append(d.qpos.copy())
    return np.array(out)


def _contact_actions():
    """Reach toward the valve arms, sweep the top joints (pushes the valve), then random actions."""
    rng = np.random.default_rng(0)
    reach = np.array([0.0, -0.2, 0.2] * 3)
    sweep = np.array([1.0, -0.2, 0.2] * 3)
    return [reach] * 4 + [sweep] * 4 + list(rng.uniform(-1, 1, (4, 9)))


@pytest.mark.parametrize("physics", ["fast", "faithful"])
@pytest.mark.slow
def test_mjx_matches_mujoco_c(physics, fast, faithful):
    c = {"fast": fast, "faithful": faithful}[physics]
    actions = _contact_actions()
    s, mjx_qpos = c.state0, []
    for a in actions:
        s = c.step(s, jnp.asarray(a, jnp.float32))
        mjx_qpos.append(np.asarray(s.data.qpos))
    mjx_qpos = np.array(mjx_qpos)
    n = c.env.profile.n_substeps
    ref = _c_rollout(c.env.mj_model, actions, n)
    assert np.ptp(ref[:, 9]) > 0.05, "the sequence must turn the valve"
    tol = 1e-3
    np.testing.assert_allclose(mjx_qpos, ref, atol=tol)
    # The tolerance is tight enough to catch one substep too few or a 20 % weaker actuator.
    wrong_count = _c_rollout(c.env.mj_model, actions, n - 1)
    assert np.abs(wrong_count - mjx_qpos).max() > 5 * tol
    weak = mujoco.MjModel.from_xml_path(envs.dclaw.XML_PATH)
    envs.core.apply_profile(weak, c.env.profile)
    weak.actuator_gainprm[:, 0] = 1.6
    weak.actuator_biasprm[:, 1] = -1.6
    assert np.abs(_c_rollout(weak, actions, n) - mjx_qpos).max() > 5 * tol


def test_action_mapping_bounds_the_step():
    rng = np.random.default_rng(1)
    q = rng.uniform(-1.5, 1.5, (100, 9))
    a = rng.uniform(-3, 3, (100, 9))
    ctrl = action_to_ctrl(q, a, xp=np)
    assert np.all(np.abs(ctrl - q) <= MAX_JOINT_VEL * CONTROL_DT + 1e-12)
    target = np.clip(a, -1, 1) * HALF_RANGE
    near = np.abs(target - q) < MAX_JOINT_VEL * CONTROL_DT
    np.testing.assert_allclose(ctrl[near], target[near])
    np.testing.assert_allclose(np.asarray(action_to_ctrl(jnp.asarray(q), jnp.asarray(a))), ctrl, atol=1e-5)


@pytest.mark.slow
def test_commanded_joint_moves_toward_target_within_bound(fast):
    action = HOLD.copy()
    action[0] = 1.0  # FF top joint to +0.48 rad
    s, traj = fast.state0, [0.0]
    for _ in range(6):
        s = fast.step(s, jnp.asarray(action, jnp.float32))
        traj.append(float(s.data.qpos[0]))
    steps = np.diff(traj)
    assert np.all(steps > -0.01), "the joint moves toward its target (a few mrad of overshoot at most)"
    assert steps[0] > 0.1 and steps.max() <= 0.20944 + 0.02, "within the per-step velocity bound"
    # A kp = 2 servo holding a finger against gravity settles a little short of its set-point.
    assert 0.40 < traj[-1] <= 0.48 + 0.01
    np.testing.assert_allclose(np.asarray(s.data.qpos[3:9]), RESET_POSE[3:], atol=0.05)


def _with_valve(c, angle):
    s = c.state0
    return s.replace(data=s.data.replace(qpos=s.data.qpos.at[c.env.valve_qpos].set(angle)))


@pytest.mark.slow
def test_reward_terms_respond_to_valve_angle(fast):
    at_target = fast.step(_with_valve(fast, math.pi), jnp.asarray(HOLD, jnp.float32))
    m = {k: float(v) for k, v in at_target.metrics.items()}
    assert m["bonus_small"] == 10 and m["bonus_big"] == 50
    assert m["success"] == 1 and m["success_once"] == 1 and m["target_dist_cost"] > -0.5
    near = fast.step(_with_valve(fast, math.pi - 0.18), jnp.asarray(HOLD, jnp.float32))
    assert float(near.metrics["bonus_small"]) == 10 and float(near.metrics["bonus_big"]) == 0
    assert float(near.metrics["success"]) == 0
    # The paper's success is "reached once": it survives moving away from the target.
    away = at_target.replace(data=at_target.data.replace(qpos=at_target.data.qpos.at[9].set(0.0)))
    away = fast.step(away, jnp.asarray(HOLD, jnp.float32))
    assert float(away.metrics["success"]) == 0 and float(away.metrics["success_once"]) == 1
    # Holding the reset pose keeps the pose term near zero.
    assert float(at_target.metrics["pose_diff_cost"]) > -0.1


@pytest.mark.slow
def test_truncates_at_40_without_terminating(fast):
    s = fast.state0
    for t in range(40):
        assert not bool(s.truncated)
        s = fast.step(s, jnp.zeros(9))
    assert bool(s.truncated) and not bool(s.terminated) and int(s.step_count) == 40


@pytest.mark.slow
def test_batched_step_equals_single_steps_and_params_do_not_recompile(fast):
    env = fast.env
    traces = []

    def batched(states, actions):
        traces.append(1)
        return jax.vmap(env.step)(states, actions)

    batched = jax.jit(batched)
    n = 3
    keys = jax.random.split(jax.random.key(1), n)
    states = jax.vmap(env.reset)(keys)
    actions = jnp.asarray(np.random.default_rng(2).uniform(-1, 1, (n, 9)), jnp.float32)
    out = batched(states, actions)
    for i in range(n):
        single = fast.step(jax.tree.map(lambda x: x[i], states), actions[i])
        np.testing.assert_allclose(np.asarray(out.obs[i]), np.asarray(single.obs), atol=1e-5)
    # A different servo gain per env is a traced value: new results, no new trace.
    kp = jnp.array([1.0, 2.0, 4.0])
    states2 = states.replace(params=states.params.replace(actuator_kp=kp))
    out2 = batched(states2, actions)
    assert len(traces) == 1
    moved = np.abs(np.asarray(out2.obs[:, :9] - states.obs[:, :9])).sum(axis=1)
    assert moved[0] < moved[1] < moved[2]
    np.testing.assert_allclose(np.asarray(out2.obs[1]), np.asarray(out.obs[1]), atol=1e-6)


@pytest.mark.slow
def test_params_reach_the_model(fast):
    env = fast.env
    p = env.default_params().replace(valve_damping=jnp.float32(0.01), friction=jnp.float32(0.5))
    m = env.model_with(p)
    assert float(m.dof_damping[env.valve_dof]) == pytest.approx(0.01)
    # The friction parameter is the plastic contacts' (fingertip parts, valve arms); metal keeps ROBEL's 1.
    assert np.allclose(np.asarray(m.pair_friction[env.plastic_pairs, :2]), 0.5)
    metal = np.setdiff1d(np.arange(env.mj_model.npair), env.plastic_pairs)
    assert len(metal) > 0 and np.allclose(np.asarray(m.pair_friction[metal, :2]), 1.0)
    overridden = envs.make("DClawTurnFixed", valve_damping=0.01)
    assert float(overridden.default_params().valve_damping) == pytest.approx(0.01)


def test_static_bodies_are_fused_into_their_parents_without_changing_the_motion():
    import mujoco

    from envs.core import apply_profile
    from envs.dclaw import PROFILES, XML_PATH

    for task in ("DClawTurnFixed", "DoubleArmPick"):
        fused = envs.make(task).mj_model
        moving = [b for b in range(1, fused.nbody) if fused.body_jntnum[b] or fused.body_mocapid[b] >= 0]
        assert moving == list(range(1, fused.nbody)), task  # every body but the world moves
    spec = mujoco.MjSpec.from_file(XML_PATH)  # the MJCF as written: the claw's mount, base and finger bases
    plain = apply_profile(spec.compile(), PROFILES["fast"])
    fused = envs.make("DClawTurnFixed").mj_model
    assert plain.nbody == fused.nbody + 5 and (plain.ngeom, plain.npair, plain.nv) == (fused.ngeom, fused.npair, fused.nv)
    rng = np.random.default_rng(0)
    ctrls = rng.uniform(plain.actuator_ctrlrange[:, 0], plain.actuator_ctrlrange[:, 1], (20, plain.nu))
    finals = []
    for m in (plain, fused):
        d = mujoco.MjData(m)
        for ctrl in ctrls:  # 2 s of random targets, the fingers striking the valve
            d.ctrl[:] = ctrl
            for _ in range(20):
                mujoco.mj_step(m, d)
        finals.append((d.qpos.copy(), d.ncon))
    assert finals[0][1] == finals[1][1] and np.allclose(finals[0][0], finals[1][0], atol=1e-6)
    assert np.abs(finals[0][0] - plain.qpos0).max() > 0.1  # it moved


def test_the_coarser_profiles_keep_fasts_solver_and_the_control_period():
    import dataclasses

    from envs.dclaw import PROFILES

    fast = PROFILES["fast"]
    for name, (dt, n) in {"fast-10x10ms": (0.01, 10), "fast-12.5x8ms": (0.0125, 8)}.items():
        p = PROFILES[name]
        assert (p.timestep, p.n_substeps) == (dt, n) and abs(p.control_dt - fast.control_dt) < 1e-12, name
        assert dataclasses.replace(p, timestep=fast.timestep, n_substeps=fast.n_substeps) == fast, name
    env = envs.make("DClawTurnFixed", physics="fast-12.5x8ms")
    assert env.mj_model.opt.timestep == 0.0125 and env.profile.n_substeps == 8


def test_a_physics_profile_object_is_used_as_given():
    import dataclasses

    from envs.dclaw import PROFILES

    variant = dataclasses.replace(PROFILES["fast"], iterations=3, ls_iterations=4)
    env = envs.make("DClawTurnFixed", physics=variant)
    assert env.profile == variant and env.mj_model.opt.iterations == 3 and env.mj_model.opt.ls_iterations == 4
    # The named profiles are untouched by it.
    assert envs.make("DClawTurnFixed", physics="fast").mj_model.opt.iterations == PROFILES["fast"].iterations == 5


def test_bad_names_fail_with_one_line_errors():
    with pytest.raises(ValueError, match="unknown task 'Nope'"):
        envs.make("Nope")
    with pytest.raises(ValueError, match="unknown option"):
        envs.make("DClawTurnFixed", dampnig=0.1)
    with pytest.raises(ValueError, match="physics profile"):
        envs.make("DClawTurnFixed", physics="exact")
    with pytest.raises(ValueError, match="friction"):
        envs.make("DClawTurnFixed", friction=float("nan"))
    with pytest.raises(ValueError, match="impl must be"):
        envs.make("DClawTurnFixed", impl="cuda")
    with pytest.raises(ValueError, match="warp_naconmax"):
        envs.make("DClawTurnFixed", warp_naconmax=0)


@pytest.mark.slow
def test_fast_profile_stays_close_to_faithful(fast, faithful):
    """Same random actions in both profiles: the valve's final angle and the return barely differ (3 episodes:
    a faithful step, 2.5 ms x 40 with Newton's 50 iterations over every contact pair, costs seconds on a CPU)."""
    rng = np.random.default_rng(3)
    errors, returns = [], {"fast": [], "faithful": []}
    for _ in range(3):
        actions = jnp.asarray(rng.uniform(-1, 1, (40, 9)), jnp.float32)
        finals = {}
        for name, c in (("fast", fast), ("faithful", faithful)):
            s, ret = c.state0, 0.0
            for a in actions:
                s = c.step(s, a)
                ret += float(s.reward)
            finals[name] = float(s.data.qpos[9])
            returns[name].append(ret)
        errors.append(abs(finals["fast"] - finals["faithful"]))
    assert np.median(errors) < 0.05
    rel = abs(np.mean(returns["fast"]) - np.mean(returns["faithful"])) / abs(np.mean(returns["faithful"]))
    assert rel < 0.05


@pytest.mark.slow
def test_brax_adapter_runs_under_brax_training_wrappers(fast):
    from brax.envs import training as brax_training

    from envs.brax_env import BraxAdapter

    env = brax_training.wrap(BraxAdapter(fast.env), episode_length=2, action_repeat=1)
    state = jax.jit(env.reset)(jax.random.split(jax.random.PRNGKey(0), 2))  # brax uses raw uint32 keys
    step = jax.jit(env.step)
    actions = jnp.zeros((2, 9))
    state = step(state, actions)
    direct = fast.step(fast.state0, jnp.zeros(9))
    np.testing.assert_allclose(np.asarray(state.obs[0]), np.asarray(direct.obs), atol=1e-5)
    assert float(state.reward[0]) == pytest.approx(float(direct.reward), abs=1e-4)
    state = step(state, actions)
    # brax's episode wrapper ends the episode at its limit as a truncation, and auto-resets.
    assert np.all(np.asarray(state.done) == 1) and np.all(np.asarray(state.info["truncation"]) == 1)
    np.testing.assert_allclose(np.asarray(state.obs[0]), np.asarray(fast.state0.obs), atol=1e-6)
    # brax's EvalWrapper adds metric keys at reset; the adapter's step must keep them (a scan carry).
    from brax.envs.wrappers.training import EvalWrapper

    ev = EvalWrapper(brax_training.wrap(BraxAdapter(fast.env), episode_length=2, action_repeat=1))
    s0 = jax.jit(ev.reset)(jax.random.split(jax.random.PRNGKey(0), 2))
    s1 = jax.jit(ev.step)(s0, actions)
    assert set(s1.metrics) == set(s0.metrics) and "reward" in s1.metrics


def test_importing_the_packages_prints_nothing():
    """mujoco.mjx's notice about the absent optional Warp backend does not reach the user's terminal."""
    import subprocess
    import sys

    done = subprocess.run([sys.executable, "-c", "import envs, advjax.training.trainer"], capture_output=True, text=True,
                          cwd=ROOT)
    assert done.returncode == 0 and done.stdout == ""


def test_brax_adapter_steps_point_reach_under_brax_training_wrappers():
    """BraxAdapter on PointReach (no MJX compile): brax's wrappers step it as the env steps itself, end the
    episode at their limit as a truncation and auto-reset to the first observation."""
    from brax.envs import training as brax_training

    from envs.brax_env import BraxAdapter

    base = envs.make("PointReach")
    adapter = BraxAdapter(base)
    assert (adapter.observation_size, adapter.action_size) == (base.observation_size, base.action_size)
    env = brax_training.wrap(adapter, episode_length=2, action_repeat=1)
    keys = jax.random.split(jax.random.PRNGKey(0), 2)  # brax uses raw uint32 keys
    state = env.reset(keys)
    direct = jax.vmap(base.reset)(keys)
    np.testing.assert_allclose(np.asarray(state.obs), np.asarray(direct.obs), atol=1e-6)
    actions = jnp.array([[1.0, 0.0], [0.0, -1.0]])
    state = env.step(state, actions)
    direct = jax.vmap(base.step)(direct, actions)
    np.testing.assert_allclose(np.asarray(state.obs), np.asarray(direct.obs), atol=1e-6)
    np.testing.assert_allclose(np.asarray(state.reward), np.asarray(direct.reward), atol=1e-6)
    assert not np.any(np.asarray(state.done))
    state = env.step(state, actions)
    assert np.all(np.asarray(state.done) == 1) and np.all(np.asarray(state.info["truncation"]) == 1)
    np.testing.assert_allclose(np.asarray(state.obs), np.asarray(jax.vmap(base.reset)(keys).obs), atol=1e-6)


def test_safety_counter_counts_joints_near_robels_qpos_range_bounds_from_either_side():
    import math

    from envs import dclaw

    def near(q):
        m = dclaw.task_metrics(np.asarray(q, float), np.zeros(9), 0.0, False, math.pi, 0.1, xp=np)
        return int(m["safety_near_limit"])
    assert near(dclaw.RESET_POSE) == 3  # the middle joints rest at -pi/3, their qpos_range bound
    assert near(np.zeros(9)) == 0  # the centre of every range
    q = np.zeros(9)
    q[0] = 0.48 - math.radians(4)  # top joint just inside its bound (0.48; the MJCF allows up to 1.35)
    q[3] = -0.48 - math.radians(4)  # just outside, within 5 degrees
    q[6] = 0.48 + math.radians(10)  # far past it: ROBEL counts only within the margin
    assert near(q) == 2
