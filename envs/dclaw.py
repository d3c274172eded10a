"""DClawTurnFixed: ROBEL's D'Claw turning a three-arm valve half a turn, in MJX.

Reproduces ROBEL 0.1.2's `DClawTurnFixed-v0`: the 21-float observation, the action mapping (normalised joint
targets, a per-step velocity bound against the current angles), the five named reward terms, ROBEL's
per-step success and the paper's "reached once in the episode", 40-step truncation and the deterministic
reset. The model (`assets/dclaw_turn.xml`) uses primitive geoms and explicit pairs: fingertips against the
valve arms, and the parts of two fingers that touch in ROBEL's own model (finger-finger contacts).
"""

from __future__ import annotations

import copy
import dataclasses
import math
import os

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
from flax import struct
from mujoco import mjx

from envs.core import (PhysicsProfile, put_model, State, load_task_model, physics_step, reset_state, resolve_profile,
                       template_data, validate_task_config)

XML_PATH = os.path.join(os.path.dirname(__file__), "assets", "dclaw_turn.xml")

CLAW_JOINTS = tuple(f"{f}_J{i}{j}" for f, i in (("FF", 1), ("MF", 2), ("TH", 3)) for j in range(3))
# ROBEL's qpos_range half-widths (top, middle, bottom joint), centred on 0; not the actuator ctrlrange.
HALF_RANGE = np.array([0.48, math.pi / 3, math.pi / 2] * 3)
RESET_POSE = np.array([0.0, -math.pi / 3, math.pi / 3] * 3)
CONTROL_DT = 0.1  # the 10 Hz policy period the velocity bound is expressed in
MAX_JOINT_VEL = 2 * math.pi / 3  # rad/s: a target is at most 0.20944 rad from the present angle
JOINT_VEL_COST_MIN = 0.5  # rad/s: slower joints are not penalised
SAFETY_MARGIN = math.radians(5)  # ROBEL counts joints this close to a qpos_range bound
SAFETY_VEL = 1.0  # rad/s: ROBEL counts joints faster than this
PLASTIC_PARTS = ("_tip", "_tipbox", "arm0", "arm1", "arm2")  # geom names of the plastic parts

PROFILES = {
    # ROBEL's own settings: for validation and sim-to-sim evaluation.
    "faithful": PhysicsProfile(
        timestep=0.0025, n_substeps=40, iterations=50, ls_iterations=50, cone="elliptic", condim=4
    ),
    # The cheapest settings whose trajectories stay close to faithful (benchmarks/physics_drift.py). Of the
    # 60 pairs' 168 contact slots only the 16 deepest enter MJX's solver: at most 11 contacts were active at
    # once in 310 episodes (benchmarks/robel_contacts.py --culling), so none that touches is dropped; on an
    # H200 at 8,192 envs this steps 2.8x faster than all 168 (benchmarks/RESULTS.md).
    "fast": PhysicsProfile(
        timestep=0.005, n_substeps=20, iterations=5, ls_iterations=8, cone="pyramidal", condim=3,
        max_contact_points=16,
    ),
    # `fast` at half the substeps (10 ms x 10, the same 0.1 s control period): half the physics per control step.
    # Replayed in MuJoCo C, the GPU-trained protagonists lost as little against ROBEL's solver under it as under
    # `fast` (mean |success difference| over 30 cells 5.0 points against 5.1; benchmarks/RESULTS.md); it is
    # measured for training on a GPU (benchmarks/step_latency.py, time_to_target.py) and is not a default.
    "fast-10x10ms": PhysicsProfile(
        timestep=0.01, n_substeps=10, iterations=5, ls_iterations=8, cone="pyramidal", condim=3,
        max_contact_points=16,
    ),
    # 12.5 ms x 8: the fewest substeps that keep the task at 5 Newton iterations (protagonists replayed in
    # MuJoCo C: as close to ROBEL's settings and model as under fast-10x10ms; 20 ms x 5 and 3 iterations are not,
    # results/physics_fidelity_cpu), 968 Warp kernels a control step against 1,210. Not yet trained with.
    "fast-12.5x8ms": PhysicsProfile(
        timestep=0.0125, n_substeps=8, iterations=5, ls_iterations=8, cone="pyramidal", condim=3,
        max_contact_points=16,
    ),
}


@dataclasses.dataclass(frozen=True)
class DClawTurnConfig:
    """Static configuration of DClawTurnFixed; the last four fields are the default task parameters."""

    physics: str | PhysicsProfile = "fast"  # a key of PROFILES, or a PhysicsProfile (e.g. a variant to measure)
    impl: str = "jax"  # MJX backend: "jax" (CPU and GPU) or "warp" (GPU, needs mujoco-warp)
    warp_naconmax: int | None = None  # Warp only: contacts of the whole batch (~48 x num_envs); see template_data
    episode_length: int = 40  # env steps before truncation (4 s at 10 Hz)
    target_angle: float = math.pi  # valve target in rad; the valve starts at 0
    success_threshold: float = 0.1  # rad: success when |wrapped error| is below this
    valve_damping: float = 0.1  # N m s/rad on the valve hinge (ROBEL: 0.1)
    friction: float = 0.2  # sliding friction of the plastic contacts (fingertip parts and valve arms)
    actuator_kp: float = 2.0  # position-servo gain in N m/rad
    valve_mass_scale: float = 1.0  # multiplies the valve's mass and rotational inertia

    def __post_init__(self):
        validate_task_config("DClawTurnFixed", self, PROFILES, (
            "valve_damping", "friction", "actuator_kp", "valve_mass_scale", "success_threshold"))


@struct.dataclass
class DClawParams:
    """Task parameters that may be swept, randomised or vmapped without recompiling."""

    valve_damping: jax.Array  # [] N m s/rad
    friction: jax.Array  # [] sliding friction of the plastic pairs (metal pairs keep ROBEL's 1.0)
    actuator_kp: jax.Array  # [] N m/rad, all nine servos
    valve_mass_scale: jax.Array  # [] multiplies valve mass and inertia


def action_to_ctrl(q, action, xp=jnp):
    """Maps a normalised action in [-1, 1]^9 to servo set-points given current joint angles `q`.

    `xp` is the array module (jax.numpy in the env, numpy for plain-MuJoCo evaluation and hardware).
    """
    a = xp.clip(action, -1.0, 1.0)
    target = xp.clip(a * HALF_RANGE, -HALF_RANGE, HALF_RANGE)
    step = xp.clip((target - q) / CONTROL_DT, -MAX_JOINT_VEL, MAX_JOINT_VEL) * CONTROL_DT
    return q + step


def plastic_pairs(mj_model: mujoco.MjModel) -> np.ndarray:
    """Indices of the explicit pairs whose two geoms are both plastic (fingertip capsule or plate, valve arm):
    the contacts whose friction is the task parameter `friction`."""
    plastic = lambda g: mj_model.geom(g).name.endswith(PLASTIC_PARTS)  # noqa: E731
    return np.array([i for i in range(mj_model.npair)
                     if plastic(mj_model.pair_geom1[i]) and plastic(mj_model.pair_geom2[i])], np.int32)


def wrapped_target(target_angle: float) -> float:
    """ROBEL stores the target wrapped with mod, so pi becomes -pi."""
    return (target_angle + math.pi) % (2 * math.pi) - math.pi


def _real(xp):
    """The float type of the task logic: float32 under JAX (as MJX), float64 in NumPy (host loops)."""
    return jnp.float32 if xp is jnp else np.float64


def angle_error(valve, target_angle: float, xp=jnp):
    """The wrapped valve error atan2(sin(e), cos(e)), e = target - valve, with ROBEL's wrapped target.

    Computed in float32 for both array modules, so NumPy reproduces the env: at valve = 0 exactly,
    float32(-pi) - 0 lies just below -pi and the error is +pi, as in the env's reset observation.
    """
    x = xp.float32(wrapped_target(target_angle)) - xp.asarray(valve, xp.float32)
    return xp.arctan2(xp.sin(x), xp.cos(x))


def observe(q, valve, last_action, target_angle: float, xp=jnp):
    """The 21-float observation: 9 joint angles, cos/sin(valve), the last clipped executed action, error."""
    theta = xp.asarray(valve, xp.float32)
    return xp.concatenate([
        xp.asarray(q, xp.float32),
        xp.stack([xp.cos(theta), xp.sin(theta)]),
        xp.asarray(last_action, xp.float32),
        angle_error(theta, target_angle, xp)[None],
    ]).astype(xp.float32)


def task_metrics(q, qd, valve, success_before, target_angle: float, success_threshold: float, xp=jnp) -> dict:
    """The five reward terms, ROBEL's success, the paper's success_once and ROBEL's safety counters of one state
    (joints within 5 degrees of a qpos_range bound, joints faster than 1 rad/s)."""
    real = _real(xp)
    q, qd = xp.asarray(q, real), xp.asarray(qd, real)
    d = xp.abs(angle_error(valve, target_angle, xp)).astype(real)
    fast = xp.abs(qd) >= JOINT_VEL_COST_MIN
    success = d < success_threshold
    # ROBEL's rule: within SAFETY_MARGIN of either bound of its qpos_range (+-HALF_RANGE), from either side.
    near_limit = (xp.abs(q + HALF_RANGE) < SAFETY_MARGIN) | (xp.abs(q - HALF_RANGE) < SAFETY_MARGIN)
    f = lambda x: xp.asarray(x, real)  # noqa: E731
    return {
        "target_dist_cost": -5.0 * d,
        "pose_diff_cost": -xp.linalg.norm(q - RESET_POSE),
        "joint_vel_cost": -xp.sqrt(xp.sum(xp.where(fast, qd * qd, 0.0))),
        "bonus_small": 10.0 * f(d < 0.25),
        "bonus_big": 50.0 * f(d < 0.10),
        "success": f(success),
        "success_once": f(success | success_before),
        "points": 1.0 - d / math.pi,
        "valve_angle": f(valve),
        "safety_near_limit": f(xp.sum(near_limit)),
        "safety_fast_joints": f(xp.sum(xp.abs(qd) > SAFETY_VEL)),
    }


def task_reward(metrics: dict):
    """The env's reward: the sum of the five named terms."""
    return sum(metrics[k] for k in REWARD_TERMS)


class DClawTurnFixed:
    """The DClawTurnFixed task. Build with `envs.make("DClawTurnFixed", **overrides)`."""

    name = "DClawTurnFixed"
    observation_size = 21
    action_size = 9
    deterministic_reset = True  # every episode starts from the same state (greedy policies: one trajectory)

    def __init__(self, config: DClawTurnConfig):
        self.config = config
        self.profile = resolve_profile(config.physics, PROFILES)
        self.episode_length = config.episode_length
        mj_model = load_task_model(self.name, XML_PATH, self.profile, CONTROL_DT)
        self.mj_model = mj_model
        jnt = [mj_model.joint(n).id for n in CLAW_JOINTS]
        self.claw_qpos = np.array([mj_model.jnt_qposadr[j] for j in jnt])
        self.claw_dof = np.array([mj_model.jnt_dofadr[j] for j in jnt])
        valve = mj_model.joint("valve").id
        self.valve_qpos = int(mj_model.jnt_qposadr[valve])
        self.valve_dof = int(mj_model.jnt_dofadr[valve])
        self.valve_body = int(mj_model.body("valve").id)
        self.plastic_pairs = plastic_pairs(mj_model)
        self.mjx_model = put_model(mj_model, config.impl)
        self._data0 = template_data(mj_model, config)
        qpos0 = np.zeros(mj_model.nq)
        qpos0[self.claw_qpos] = RESET_POSE
        self._qpos0 = qpos0

    # ---- parameters -------------------------------------------------------------------------------------
    def default_params(self) -> DClawParams:
        c = self.config
        f32 = lambda x: jnp.asarray(x, jnp.float32)  # noqa: E731
        return DClawParams(f32(c.valve_damping), f32(c.friction), f32(c.actuator_kp), f32(c.valve_mass_scale))

    def model_with(self, params: DClawParams) -> mjx.Model:
        """The MJX model with `params` written into its fields (traced, so no recompile per value)."""
        m = self.mjx_model
        vb = self.valve_body
        return m.replace(
            dof_damping=m.dof_damping.at[self.valve_dof].set(params.valve_damping),
            pair_friction=m.pair_friction.at[self.plastic_pairs, :2].set(params.friction),
            actuator_gainprm=m.actuator_gainprm.at[:, 0].set(params.actuator_kp),
            actuator_biasprm=m.actuator_biasprm.at[:, 1].set(-params.actuator_kp),
            body_mass=m.body_mass.at[vb].multiply(params.valve_mass_scale),
            body_inertia=m.body_inertia.at[vb].multiply(params.valve_mass_scale),
        )

    def c_model(self) -> mujoco.MjModel:
        """A copy of `mj_model` (profile applied) with the config's task parameters written in as
        `model_with(default_params())` writes them into the MJX model, for MuJoCo C (advjax.evaluation.sim2sim)."""
        m = copy.deepcopy(self.mj_model)
        c, vb = self.config, self.valve_body
        m.dof_damping[self.valve_dof] = c.valve_damping
        m.pair_friction[self.plastic_pairs, :2] = c.friction
        m.actuator_gainprm[:, 0] = c.actuator_kp
        m.actuator_biasprm[:, 1] = -c.actuator_kp
        m.body_mass[vb] *= c.valve_mass_scale
        m.body_inertia[vb] *= c.valve_mass_scale
        return m

    def c_reset_data(self, m: mujoco.MjModel) -> mujoco.MjData:
        """`reset`'s state in MuJoCo C on `m`: claw at RESET_POSE at rest, valve at 0, ctrl at RESET_POSE.

        qpos/ctrl are rounded through float32 as `reset` stores them, so the start state is the same bits.
        """
        d = mujoco.MjData(m)
        d.qpos[:] = np.asarray(self._qpos0, np.float32)
        d.qvel[:] = 0.0
        d.ctrl[:] = np.asarray(RESET_POSE, np.float32)
        mujoco.mj_forward(m, d)
        return d

    # ---- the env protocol -------------------------------------------------------------------------------
    def reset(self, key: jax.Array, params: DClawParams | None = None) -> State:
        """The deterministic reset: claw at RESET_POSE at rest, valve at 0, target at pi."""
        params = self.default_params() if params is None else params
        model = self.model_with(params)
        data = self._data0.replace(qpos=jnp.asarray(self._qpos0, jnp.float32))
        data = data.replace(ctrl=jnp.asarray(RESET_POSE, jnp.float32))
        # Positions only, as DoubleArmPick's reset: the observation and metrics read qpos and qvel alone, and the
        # first step's forward pass computes everything else (a full forward here put a second copy of the
        # collision and the constraint solver in every program that resets the env)
        data = mjx.kinematics(model, data)
        zeros = jnp.zeros(self.action_size, jnp.float32)
        metrics = self._metrics(data, jnp.asarray(False))
        return reset_state(data, self._observe(data, zeros), params, metrics, key)

    def step(self, state: State, action: jax.Array) -> State:
        """One 10 Hz env step: map the action to servo set-points, hold them for the physics substeps."""
        a = jnp.clip(action, -1.0, 1.0)
        q = state.data.qpos[self.claw_qpos]
        ctrl = action_to_ctrl(q, a)
        model = self.model_with(state.params)
        data = physics_step(model, state.data.replace(ctrl=ctrl), self.profile.n_substeps)
        metrics = self._metrics(data, state.metrics["success_once"] > 0)
        reward = task_reward(metrics)
        step_count = state.step_count + 1
        return state.replace(
            data=data,
            obs=self._observe(data, a),
            reward=reward,
            terminated=jnp.asarray(False),
            truncated=step_count >= self.episode_length,
            step_count=step_count,
            metrics=metrics,
        )

    # ---- pieces -----------------------------------------------------------------------------------------
    def angle_error(self, data: mjx.Data) -> jax.Array:
        return angle_error(data.qpos[self.valve_qpos], self.config.target_angle)

    def _observe(self, data: mjx.Data, last_action: jax.Array) -> jax.Array:
        return observe(data.qpos[self.claw_qpos], data.qpos[self.valve_qpos], last_action,
                       self.config.target_angle)

    def _metrics(self, data: mjx.Data, success_before: jax.Array) -> dict:
        return task_metrics(data.qpos[self.claw_qpos], data.qvel[self.claw_dof], data.qpos[self.valve_qpos],
                            success_before, self.config.target_angle, self.config.success_threshold)


REWARD_TERMS = ("target_dist_cost", "pose_diff_cost", "joint_vel_cost", "bonus_small", "bonus_big")


def make(**overrides) -> DClawTurnFixed:
    return DClawTurnFixed(DClawTurnConfig(**overrides))
