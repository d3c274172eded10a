"""advjax.evaluation.sim2sim: an exported policy in MuJoCo C against the MJX env on the same model and profile.

One MJX compile (the `fast` profile, 20-step episodes, a target angle the test policy reaches) serves every
test; `compare` runs its real MJX loop (`mjx_success`) on those compiled functions.
"""

import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import envs
from advjax.evaluation import sim2sim
from advjax.training.disturbance import Disturbance
from advjax.io.policy import export_policy, load_policy
from advjax.config import SACConfig
from advjax.agents.sac import make_sac
from envs import dclaw
from envs.dclaw import HALF_RANGE

PHYSICS = "fast"
T = 20  # episode length of these tests
POLICY_SEED = 3  # a random actor that does push the valve (to about -0.5 rad)
TOL_Q = 1e-3  # rad: joint and valve angles, C against MJX (observed ~1e-4)
TOL_R = 2e-2  # per-step reward (observed ~1e-3)


class Scripted:
    """Plays a fixed action sequence and records the observations it was given."""

    def __init__(self, actions):
        self.actions, self.k, self.obs = np.asarray(actions), 0, []

    def __call__(self, obs):
        self.obs.append(np.array(obs))
        a = self.actions[min(self.k, len(self.actions) - 1)]
        self.k += 1
        return a


class Recording:
    def __init__(self, policy):
        self.policy, self.obs = policy, []

    def __call__(self, obs):
        self.obs.append(np.array(obs))
        return self.policy(obs)


def contact_actions(n=T):
    """Reach toward the valve arms, sweep the top joints (turns the valve), then random actions."""
    rng = np.random.default_rng(0)
    reach, sweep = np.array([0.0, -0.2, 0.2] * 3), np.array([1.0, -0.2, 0.2] * 3)
    return np.array([reach] * 4 + [sweep] * 4 + list(rng.uniform(-1, 1, (n - 8, 9))))


def export_random_policy(path, seed):
    params = make_sac(21, 9, SACConfig(hidden=(16, 16), critic_hidden=(16, 16))).init(jax.random.key(seed)).actor_params
    meta = {"task": "DClawTurnFixed", "role": "protagonist", "physics": PHYSICS, "alpha": 0.0}
    export_policy(str(path), jax.device_get(params), np.zeros(21), np.ones(21), meta)
    return str(path)


def _margin(valve, target):
    """Smallest distance of any step's |error| from the success / bonus thresholds (0.1, 0.25)."""
    d = np.abs(np.asarray(dclaw.angle_error(np.asarray(valve[1:]), target, xp=np), np.float64))
    return float(np.min(np.abs(d[:, None] - np.array([0.1, 0.25]))))


def pick_target(policy):
    """A target angle the policy's own C trajectory reaches (so success is not trivially 0 on both sides),
    with every step's error well away from the reward thresholds (so float32 MJX cannot flip a bonus)."""
    best = None
    base = sim2sim.mujoco_c_episodes(policy, Disturbance("zero", 0.0), 1, PHYSICS, T)["valve"][0][-1]
    for off in np.linspace(-0.06, 0.06, 13):
        target = float(base + off)
        c = sim2sim.mujoco_c_episodes(policy, Disturbance("zero", 0.0), 1, PHYSICS, T,
                                      task_overrides={"target_angle": target})
        if c["success_once"] == 1.0:
            m = _margin(c["valve"][0], target)
            if best is None or m > best[1]:
                best = (target, m)
    assert best is not None and best[1] > 5e-3, best
    return best[0]


@pytest.fixture(scope="module")
def setup(tmp_path_factory):
    path = export_random_policy(tmp_path_factory.mktemp("sim2sim") / "pro.npz", POLICY_SEED)
    policy = load_policy(path)
    target = pick_target(policy)
    env = envs.make("DClawTurnFixed", physics=PHYSICS, episode_length=T, target_angle=target)
    reset, step = jax.jit(env.reset), jax.jit(env.step)
    return dict(path=path, policy=policy, target=target, env=env, reset=reset, step=step,
                state0=reset(jax.random.key(0)))


def mjx_rollout(setup, policy, disturbance=None):
    """The MJX env under a NumPy policy, as advjax.evaluation.sim2sim.mjx_success steps it, with full traces."""
    s = setup["state0"]
    obs, q, r = [], [np.asarray(s.data.qpos)], []
    for _ in range(T):
        o = np.asarray(s.obs)
        obs.append(o)
        a = np.asarray(policy(o), np.float64)
        if disturbance is not None:
            _, a = disturbance.executed(a, o)
        s = setup["step"](s, jnp.asarray(a, jnp.float32))
        q.append(np.asarray(s.data.qpos))
        r.append(float(s.reward))
    return dict(obs=np.array(obs), qpos=np.array(q), rewards=np.array(r), return_=sum(r),
                success_once=float(s.metrics["success_once"]), success=float(s.metrics["success"]))


def c_run(setup, policy, disturbance=None, **kw):
    return sim2sim.mujoco_c_episodes(policy, disturbance or Disturbance("zero", 0.0), 1, PHYSICS, T,
                                     trajectories=True, task_overrides={"target_angle": setup["target"]}, **kw)


def _traj_error(c, ref):
    claw, valve, rew = np.array(c["claw"][0]), np.array(c["valve"][0]), np.array(c["rewards"][0])
    return (np.abs(claw - ref["qpos"][:, :9]).max(), np.abs(valve - ref["qpos"][:, 9]).max(),
            np.abs(rew - ref["rewards"]).max())


# ---- tests ------------------------------------------------------------------------------------------------
@pytest.mark.slow
def test_reset_state_and_observation_equal_env_reset(setup):
    env, s0 = setup["env"], setup["state0"]
    d = env.c_reset_data(env.c_model())
    np.testing.assert_array_equal(d.qpos.astype(np.float32), np.asarray(s0.data.qpos))
    np.testing.assert_array_equal(d.qvel, 0.0)
    np.testing.assert_array_equal(np.asarray(s0.data.qvel), 0.0)
    rec = Recording(setup["policy"])
    c_run(setup, rec)
    np.testing.assert_allclose(rec.obs[0], np.asarray(s0.obs), atol=1e-6)
    assert rec.obs[0][-1] == pytest.approx(float(dclaw.angle_error(0.0, setup["target"], xp=np)), abs=1e-6)


@pytest.mark.slow
def test_c_model_carries_profile_and_env_params(setup):
    env = setup["env"]
    m, mx = env.c_model(), env.model_with(env.default_params())
    assert m.opt.timestep == env.profile.timestep and m.opt.iterations == env.profile.iterations
    assert (m.pair_dim == env.profile.condim).all()
    for field in ("dof_damping", "pair_friction", "actuator_gainprm", "actuator_biasprm", "body_mass", "body_inertia"):
        np.testing.assert_allclose(getattr(m, field), np.asarray(getattr(mx, field)), rtol=1e-6, err_msg=field)
    # a changed task parameter reaches the C model (and env.mj_model itself is not modified)
    shifted = envs.make("DClawTurnFixed", physics=PHYSICS, friction=0.5, valve_damping=0.3)
    ms = shifted.c_model()
    plastic = shifted.plastic_pairs[0]  # a fingertip-valve or fingertip-fingertip pair
    assert ms.pair_friction[plastic, 0] == 0.5 and ms.dof_damping[shifted.valve_dof] == pytest.approx(0.3)
    assert shifted.mj_model.pair_friction[plastic, 0] == pytest.approx(0.2)


@pytest.mark.slow
def test_same_actions_give_the_mjx_trajectory_and_negative_controls_break_it(setup, monkeypatch):
    actions = contact_actions()
    ref = mjx_rollout(setup, Scripted(actions))
    pol = Scripted(actions)
    c = c_run(setup, pol)
    assert np.ptp(c["valve"][0]) > 0.05, "the sequence must turn the valve"
    eq, ev, er = _traj_error(c, ref)
    assert eq < TOL_Q and ev < TOL_Q and er < TOL_R, (eq, ev, er)
    np.testing.assert_allclose(np.array(pol.obs), ref["obs"], atol=5 * TOL_Q)  # incl. last action and error
    # one substep fewer per control step
    wrong = c_run(setup, Scripted(actions), n_substeps=setup["env"].profile.n_substeps - 1)
    eq, ev, er = _traj_error(wrong, ref)
    assert max(eq, ev) > 5 * TOL_Q and er > 5 * TOL_R, (eq, ev, er)

    # the action mapped to targets without the per-step velocity bound
    def unbounded(q, action, xp=np):
        return xp.clip(action, -1, 1) * HALF_RANGE

    monkeypatch.setattr(sim2sim, "action_to_ctrl", unbounded)
    eq, ev, er = _traj_error(c_run(setup, Scripted(actions)), ref)
    assert max(eq, ev) > 5 * TOL_Q and er > 5 * TOL_R, (eq, ev, er)
    monkeypatch.undo()


@pytest.mark.slow
def test_policy_success_and_return_agree_with_mjx(setup):
    policy = setup["policy"]
    ref = mjx_rollout(setup, policy)
    c = c_run(setup, policy)
    assert c["success_once"] == ref["success_once"] == 1.0  # the target was chosen so the policy reaches it
    assert c["success_final"] == ref["success"]
    assert c["mean_return"] == pytest.approx(ref["return_"], abs=T * TOL_R)
    eq, ev, er = _traj_error(c, ref)
    assert eq < TOL_Q and ev < TOL_Q and er < TOL_R, (eq, ev, er)
    assert c["return_std"] == 0.0 and len(c["valve"][0]) == T + 1


class RecordingDisturbance(Disturbance):
    def __init__(self, *args, **kw):
        super().__init__(*args, **kw)
        self.drawn = []

    def adversary_action(self, obs):
        a = super().adversary_action(obs)
        self.drawn.append(np.array(a))
        return a


@pytest.mark.slow
def test_random_disturbance_uses_the_same_draws_as_mjx(setup):
    policy = setup["policy"]
    d_mjx, d_c, d_other = (RecordingDisturbance("random", 0.5, rng=np.random.default_rng(s)) for s in (8, 8, 9))
    ref = mjx_rollout(setup, policy, d_mjx)
    same, other = c_run(setup, policy, d_c), c_run(setup, policy, d_other)
    assert len(d_c.drawn) == T
    np.testing.assert_array_equal(np.array(d_c.drawn), np.array(d_mjx.drawn))
    assert not np.allclose(np.array(d_other.drawn), np.array(d_mjx.drawn))
    # Pushed episodes diverge faster between engines (contact is sensitive), but far less than another seed's.
    _, ev_same, _ = _traj_error(same, ref)
    _, ev_other, _ = _traj_error(other, ref)
    assert ev_same < 0.05 < ev_other, (ev_same, ev_other)


@pytest.fixture
def reuse_compiled(setup, monkeypatch):
    """Lets `compare` (and `mjx_success` inside it) build the module's env and reuse its compiled reset/step
    instead of compiling MJX again (~20 s on CPU); the requested config is checked on the way."""
    env, real_make, real_jit = setup["env"], envs.make, jax.jit
    compiled = {env.reset: setup["reset"], env.step: setup["step"]}
    requests = []

    def make(name, **overrides):
        requests.append((name, overrides))
        assert overrides.pop("target_angle", setup["target"]) == setup["target"]  # c_run passes it; compare not
        assert name == "DClawTurnFixed" and overrides == {"physics": PHYSICS, "episode_length": T}, overrides
        return env

    monkeypatch.setattr(envs, "make", make)
    monkeypatch.setattr(jax, "jit", lambda f, *a, **kw: compiled[f] if f in compiled else real_jit(f, *a, **kw))
    yield requests
    monkeypatch.undo()
    assert envs.make is real_make


@pytest.mark.slow
def test_compare_reports_both_engines_side_by_side(setup, reuse_compiled):
    out = sim2sim.compare(setup["path"], "zero", 0.0, episodes=2, physics=PHYSICS, mjx_physics=PHYSICS,
                          episode_length=T)
    assert len(reuse_compiled) == 2  # the C side and the MJX side each built the task
    c, m = out["mujoco_c"], out["mjx"]
    assert c["engine"] == "mujoco-c" and m["engine"] == "mjx" and c["physics"] == m["physics"] == PHYSICS
    assert out["success_once"] == {"mujoco_c": c["success_once"], "mjx": m["success_once"]}
    assert c["success_once"] == m["success_once"] == 1.0 and c["success_final"] == m["success_final"]
    assert c["mean_return"] == pytest.approx(m["mean_return"], abs=T * TOL_R)
    np.testing.assert_allclose(c["valve"][1], m["valve"][1], atol=TOL_Q)
    # the disturbance seed reaches both sides: each equals its own engine's run with that seed
    out = sim2sim.compare(setup["path"], "random", 0.5, episodes=1, seed=8, physics=PHYSICS, mjx_physics=PHYSICS,
                          episode_length=T)
    c_ref = c_run(setup, setup["policy"], Disturbance("random", 0.5, rng=np.random.default_rng(8)))
    mjx_ref = mjx_rollout(setup, setup["policy"], Disturbance("random", 0.5, rng=np.random.default_rng(8)))
    np.testing.assert_allclose(out["mujoco_c"]["valve"][0], c_ref["valve"][0], atol=1e-12)
    np.testing.assert_allclose(out["mjx"]["valve"][0], mjx_ref["qpos"][:, 9], atol=1e-6)
    assert out["mjx"]["mean_return"] == pytest.approx(mjx_ref["return_"], abs=1e-3)


@pytest.mark.parametrize("source, alpha, adversary", [("wind", 0.5, False), ("random", -0.1, False),
                                                       ("random", math.nan, False), ("adversary", 0.5, False)])
@pytest.mark.slow
def test_bad_source_or_alpha_raises(setup, source, alpha, adversary):
    with pytest.raises(ValueError):
        sim2sim.compare(setup["path"], source, alpha, episodes=1, physics=PHYSICS, mjx_physics=PHYSICS,
                        episode_length=T)


@pytest.mark.slow
def test_bad_episodes_or_physics_raise(setup):
    with pytest.raises(ValueError):
        sim2sim.mujoco_c_episodes(setup["policy"], Disturbance("zero", 0.0), 0, PHYSICS, T)
    with pytest.raises(ValueError):
        sim2sim.mujoco_c_episodes(setup["policy"], Disturbance("zero", 0.0), 1, "exact", T)


def test_c_episodes_alone_see_the_reset_observation_and_reproduce_the_seeded_pushes(tmp_path):
    """The MuJoCo C side without any MJX compile: the policy's first observation is the env's reset one, a
    deterministic run repeats exactly, and the random source's pushes follow the disturbance's seed."""
    steps = 5
    rec = Recording(lambda obs: np.zeros(9))
    c = sim2sim.mujoco_c_episodes(rec, Disturbance("zero", 0.0), 2, PHYSICS, steps, trajectories=True)
    reset_obs = dclaw.observe(np.float32(dclaw.RESET_POSE), 0.0, np.zeros(9), math.pi, xp=np)
    np.testing.assert_allclose(rec.obs[0], reset_obs, atol=1e-6)
    np.testing.assert_allclose(rec.obs[steps], reset_obs, atol=1e-6)  # the second episode starts from reset
    assert len(rec.obs) == 2 * steps and len(c["valve"][0]) == len(c["claw"][0]) == steps + 1
    assert c["return_std"] == 0.0 and c["mean_return"] == pytest.approx(sum(c["rewards"][0]))
    assert c["success_once"] == 0.0 and c["mean_return"] < 0  # zero actions leave the valve at 0, far from pi
    pushed = [sim2sim.mujoco_c_episodes(rec, Disturbance("random", 0.5, rng=np.random.default_rng(s)), 1, PHYSICS,
                                        steps)["valve"][0] for s in (1, 1, 2)]
    assert pushed[0] == pushed[1] and pushed[0] != pushed[2] and pushed[0] != c["valve"][0]
    with pytest.raises(ValueError, match="unknown disturbance source"):
        sim2sim.compare(str(tmp_path / "never-read.npz"), "wind", 0.5, episodes=1)
    with pytest.raises(ValueError, match="adversary_path"):
        sim2sim.compare(str(tmp_path / "never-read.npz"), "adversary", 0.5, episodes=1)
