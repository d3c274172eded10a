"""DoubleArmPick: FetchPickAndPlace with a second, adversarial robot on the far side of the table, in MJX.

The protagonist (the -x side, where Fetch stands) must pick the block and place it at the goal, on the table or
in the air, within 50 steps; the adversary (its mirror image on the +x side) acts on the same block and can
touch the protagonist's gripper and arm link. Each robot is a mocap-driven end effector with Fetch's action
mapping; see `assets/double_arm_pick.xml` for the model.

Actions: 8 floats in [-1, 1], the protagonist's 4 then the adversary's 4. Per robot, Fetch's mapping: the
mocap target is put at the gripper's present grip point plus 0.05 m * a[:3] (Fetch resets the mocap to the
welded body and adds the displacement, so the soft weld moves the gripper about 0.029-0.033 m per step at
full action), clipped to a workspace box (config `workspace_low`/`workspace_high`, default x 1.05..1.55,
y 0.35..1.15, z 0.42..0.90: the table in x, 5 cm past its edges in y so a block can be pushed off, the
grip point above the table top and below 0.5 m over it); both fingers get `ctrl = finger position + a[3]`,
clipped to the actuators' range 0..0.2.

Observations (36 floats per agent, the agent's own view):
    [0:3]   own grip point                  [3:6]   block position          [6:9]   block - grip point
    [9:11]  own finger positions             [11:14] block Euler angles (Fetch's mat2euler convention)
    [14:17] (block velocity - grip velocity) * dt                            [17:20] block angular velocity * dt
    [20:23] grip velocity * dt               [23:25] finger velocities * dt
    [25:28] other robot's grip point         [28:31] other robot's grip velocity * dt
    [31:33] other robot's finger positions   [33:36] the goal
with dt = 0.04 s. [0:25] is Fetch's observation; the goal is appended so a policy can read `obs` alone.
`State.obs` is the protagonist's; the adversary's is `env.adversary_obs(state)`, a pure function of the state.

Goal-conditioned: `State.achieved_goal` is the block position, `State.desired_goal` the goal; the reward is
`env.compute_reward(achieved_goal, desired_goal)` (-1 if farther than `distance_threshold`, else 0), pure and
batched for hindsight relabelling. Metrics per step: success (distance < threshold now; Fetch benchmarks
report it at the final step), success_once, block_off_table (block centre more than 0.05 m below the table
top), distance. Episodes are truncated at 50 steps, never terminated, and never reset automatically.
"""

from __future__ import annotations

import dataclasses
import os

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
from flax import struct
from mujoco import mjx

from envs.core import (PhysicsProfile, put_model, State, load_task_model, physics_step, reset_state, resolve_profile,
                       template_data, validate_task_config)

XML_PATH = os.path.join(os.path.dirname(__file__), "assets", "double_arm_pick.xml")

CONTROL_DT = 0.04  # 25 Hz, Fetch's 20 x 2 ms
ACTION_SCALE = 0.05  # m of mocap displacement per step at full action
FINGER_CTRL_RANGE = (0.0, 0.2)
FINGER_OPEN = 0.05  # the finger joints' upper limit
TABLE_CENTER = (1.3, 0.75)
TABLE_TOP = 0.4
OFF_TABLE_DROP = 0.05  # block_off_table: block centre this far below the table top
MIN_BLOCK_GRIPPER_DIST = 0.1  # Fetch: the block starts at least this far (x, y) from the protagonist's gripper
AIR_PROBABILITY = 0.5  # Fetch: half of the goals are raised...
AIR_MAX_HEIGHT = 0.45  # ...by U(0, 0.45) m
RESET_TRIES = 16  # rejection-sampling draws for the block; a miss of all is pushed out to the 0.1 m circle

PROFILES = {
    # Fetch's timing with a tight solver: 2 ms x 20, Newton, elliptic cones, torsional friction on every pair.
    "faithful": PhysicsProfile(
        timestep=0.002, n_substeps=20, iterations=50, ls_iterations=50, cone="elliptic", condim=4
    ),
    # The cheapest settings measured to stay close to faithful: 4 ms x 10 keeps the 25 Hz control period.
    # Scripted pick episodes in MuJoCo C (200 starts): the block's path stays within 2.4 mm of faithful's
    # (median of the per-episode maximum; 90th percentile 3.9 mm), success 100 % and pushed-off 90 % as on
    # faithful; MJX on CPU runs about 17x faster than faithful (2 ms x 20 pyramidal: 0.4 mm, 7x).
    "fast": PhysicsProfile(
        timestep=0.004, n_substeps=10, iterations=10, ls_iterations=8, cone="pyramidal", condim=3
    ),
}

ROBOTS = ("pro", "adv")  # index 0: protagonist, 1: adversary


@dataclasses.dataclass(frozen=True)
class DoubleArmConfig:
    """Static configuration of DoubleArmPick; the last two fields are the default task parameters."""

    physics: str | PhysicsProfile = "fast"  # a key of PROFILES, or a PhysicsProfile (e.g. a variant to measure)
    impl: str = "jax"  # MJX backend: "jax" (CPU and GPU) or "warp" (GPU, needs mujoco-warp)
    warp_naconmax: int | None = None  # Warp only: contacts of the whole batch (~48 x num_envs); see template_data
    episode_length: int = 50  # env steps before truncation (2 s at 25 Hz)
    distance_threshold: float = 0.05  # m: success when the block is this close to the goal
    obj_range: float = 0.15  # m: block start uniform within +-obj_range (x, y) of the working centre
    target_range: float = 0.15  # m: goal uniform within +-target_range (x, y) of the working centre
    target_in_the_air: bool = True  # half of the goals raised above the table
    workspace_low: tuple = (1.05, 0.35, 0.42)  # m: lower corner of the box the mocap targets are clipped to
    workspace_high: tuple = (1.55, 1.15, 0.90)  # m: upper corner
    block_mass_scale: float = 1.0  # multiplies the block's mass (2 kg) and rotational inertia
    friction: float = 1.0  # sliding friction of every explicit contact pair

    def __post_init__(self):
        validate_task_config("DoubleArmPick", self, PROFILES, (
            "distance_threshold", "obj_range", "target_range", "block_mass_scale", "friction"))
        if self.block_mass_scale == 0:
            raise ValueError("DoubleArmPick: block_mass_scale must be > 0")
        lo, hi = self.workspace_low, self.workspace_high
        if not (len(lo) == 3 and len(hi) == 3 and all(a < b for a, b in zip(lo, hi))):
            raise ValueError(f"DoubleArmPick: workspace_low {lo} must be below workspace_high {hi} on 3 axes")


@struct.dataclass
class DoubleArmParams:
    """Task parameters that may be swept, randomised or vmapped without recompiling."""

    block_mass_scale: jax.Array  # [] multiplies block mass and inertia
    friction: jax.Array  # [] sliding friction coefficient of every explicit pair


# ---- pure helpers (numpy or jax.numpy through `xp`) ----------------------------------------------------------
def compute_reward(achieved_goal, desired_goal, distance_threshold=0.05, xp=jnp):
    """Fetch's sparse reward: -1 where ||achieved - desired|| > threshold, else 0; any leading batch shape."""
    d = xp.linalg.norm(achieved_goal - desired_goal, axis=-1)
    return -(d > distance_threshold).astype(xp.float32)


def action_to_controls(grip_pos, finger_pos, action, low, high, xp=jnp):
    """Fetch's action mapping for both robots.

    grip_pos [2, 3] present grip points, finger_pos [2, 2] present finger positions, action [8]
    (protagonist's 4 then adversary's 4). Returns the mocap targets [2, 3] and the finger set-points [2, 2].
    """
    a = xp.clip(action, -1.0, 1.0).reshape(2, 4)
    target = xp.clip(grip_pos + ACTION_SCALE * a[:, :3], xp.asarray(low), xp.asarray(high))
    ctrl = xp.clip(finger_pos + a[:, 3:4], FINGER_CTRL_RANGE[0], FINGER_CTRL_RANGE[1])
    return target, ctrl


def quat_to_mat(q, xp=jnp):
    w, x, y, z = q[0], q[1], q[2], q[3]
    s = 2.0 / xp.sum(q * q)
    return xp.stack(
        [
            xp.stack([1 - s * (y * y + z * z), s * (x * y - w * z), s * (x * z + w * y)]),
            xp.stack([s * (x * y + w * z), 1 - s * (x * x + z * z), s * (y * z - w * x)]),
            xp.stack([s * (x * z - w * y), s * (y * z + w * x), 1 - s * (x * x + y * y)]),
        ]
    )


def mat_to_euler(mat, xp=jnp):
    """Rotation matrix to the Euler angles Fetch observes (gymnasium-robotics' `rotations.mat2euler`)."""
    cy = xp.sqrt(mat[2, 2] ** 2 + mat[1, 2] ** 2)
    regular = cy > 4 * np.finfo(np.float64).eps
    ez = xp.where(regular, -xp.arctan2(mat[0, 1], mat[0, 0]), -xp.arctan2(-mat[1, 0], mat[1, 1]))
    ey = -xp.arctan2(-mat[0, 2], cy)
    ex = xp.where(regular, -xp.arctan2(mat[1, 2], mat[2, 2]), 0.0)
    return xp.stack([ex, ey, ez])


# Observation slices (see the module docstring).
GRIP, BLOCK, REL, FINGERS = slice(0, 3), slice(3, 6), slice(6, 9), slice(9, 11)
OTHER_GRIP, OTHER_FINGERS, GOAL = slice(25, 28), slice(31, 33), slice(33, 36)


def scripted_protagonist(obs, xp=jnp):
    """A hover-descend-close-carry pick-and-place controller; a pure function of the protagonist's observation.

    Stateless (the phase is read from the observation) and batched over leading axes. Holding (block between
    closed fingers): carry it so that the block, not the grip point, reaches the goal. At the block: close.
    Above it: descend with open fingers. Otherwise: go to 8 cm above the block, open.
    """
    grip, block, rel, goal = obs[..., GRIP], obs[..., BLOCK], obs[..., REL], obs[..., GOAL]
    width = obs[..., FINGERS].sum(-1)
    xy_err = xp.linalg.norm(rel[..., :2], axis=-1)
    holding = (xp.linalg.norm(rel, axis=-1) < 0.03) & (width < 0.055)
    at_block = (xy_err < 0.01) & (xp.abs(rel[..., 2]) < 0.01)
    above = xy_err < 0.015
    hover = block + xp.asarray([0.0, 0.0, 0.08])
    target = xp.where(holding[..., None], goal - rel, xp.where((at_block | above)[..., None], block, hover))
    grip_cmd = xp.where(holding | at_block, -1.0, 1.0)
    move = xp.clip(20.0 * (target - grip), -1.0, 1.0)
    return xp.concatenate([move, grip_cmd[..., None]], axis=-1).astype(xp.float32)


def scripted_pusher(obs, xp=jnp):
    """An adversary that pushes the block off the nearer long (y) edge of the table; pure, on its own
    observation (`adversary_obs`), batched over leading axes.

    With closed fingers it goes straight to a point just behind the block on the table-centre side, at block
    height, then drives through the block toward the edge, keeping its x on the block's.
    """
    grip, block, rel = obs[..., GRIP], obs[..., BLOCK], obs[..., REL]
    s = xp.where(block[..., 1] >= TABLE_CENTER[1], 1.0, -1.0)[..., None]  # push direction along y
    e_y = xp.asarray([0.0, 1.0, 0.0])
    in_place = (xp.abs(rel[..., 0]) < 0.02) & (rel[..., 1] * s[..., 0] > 0.03) & (xp.abs(rel[..., 2]) < 0.02)
    target = xp.where(in_place[..., None], block + 0.3 * s * e_y, block - 0.055 * s * e_y)
    move = xp.clip(20.0 * (target - grip), -1.0, 1.0)
    return xp.concatenate([move, -xp.ones_like(s)], axis=-1).astype(xp.float32)


class DoubleArmPick:
    """The DoubleArmPick task. Build with `envs.make("DoubleArmPick", **overrides)`."""

    name = "DoubleArmPick"
    observation_size = 36
    protagonist_action_size = 4
    adversary_action_size = 4
    action_size = 8  # protagonist's 4 then adversary's 4
    goal_size = 3

    def __init__(self, config: DoubleArmConfig):
        self.config = config
        self.profile = resolve_profile(config.physics, PROFILES)
        self.episode_length = config.episode_length
        self.dt = self.profile.control_dt
        base = load_task_model(self.name, XML_PATH, self.profile, CONTROL_DT)
        m = base
        jq = lambda n: int(m.jnt_qposadr[m.joint(n).id])  # noqa: E731
        jv = lambda n: int(m.jnt_dofadr[m.joint(n).id])  # noqa: E731
        self._root_q = [jq(f"{r}_root") for r in ROBOTS]
        self._root_v = [jv(f"{r}_root") for r in ROBOTS]
        self._finger_q = [np.array([jq(f"{r}_finger_r"), jq(f"{r}_finger_l")]) for r in ROBOTS]
        self._finger_v = [np.array([jv(f"{r}_finger_r"), jv(f"{r}_finger_l")]) for r in ROBOTS]
        self._mocap = np.array([int(m.body_mocapid[m.body(f"{r}_mocap").id]) for r in ROBOTS])
        self._ctrl = np.array([[m.actuator(f"{r}_finger_{s}").id for s in "rl"] for r in ROBOTS])
        self._block_q, self._block_v = jq("block"), jv("block")
        self.block_body = int(m.body("block").id)
        self.start_grip = np.array([m.body_pos[m.body(f"{r}_gripper").id] for r in ROBOTS])
        # The working centre: midpoint of the two grippers' start (x), the table's centre line (y).
        self.center = np.array([self.start_grip[:, 0].mean(), TABLE_CENTER[1]])
        self._low = np.asarray(config.workspace_low, np.float64)
        self._high = np.asarray(config.workspace_high, np.float64)
        self.mjx_model = put_model(base, config.impl)
        self._data0 = template_data(base, config)
        # Plain MuJoCo model with the config's parameters written in: the reference for `c_step`.
        self.mj_model = load_task_model(self.name, XML_PATH, self.profile, CONTROL_DT)
        self._write_params_c(self.mj_model, config.block_mass_scale, config.friction)
        self._qpos0, self.height_offset = self._settle()

    # ---- parameters -------------------------------------------------------------------------------------
    def default_params(self) -> DoubleArmParams:
        c = self.config
        return DoubleArmParams(jnp.float32(c.block_mass_scale), jnp.float32(c.friction))

    def model_with(self, params: DoubleArmParams) -> mjx.Model:
        """The MJX model with `params` written into its fields (traced, so no recompile per value)."""
        m, b = self.mjx_model, self.block_body
        return m.replace(
            body_mass=m.body_mass.at[b].multiply(params.block_mass_scale),
            body_inertia=m.body_inertia.at[b].multiply(params.block_mass_scale),
            pair_friction=m.pair_friction.at[:, :2].set(params.friction),
        )

    def _write_params_c(self, mj_model, block_mass_scale, friction):
        b = self.block_body
        mj_model.body_mass[b] *= block_mass_scale
        mj_model.body_inertia[b] *= block_mass_scale
        mj_model.pair_friction[:, :2] = friction

    def _settle(self):
        """The start configuration: grippers at their start pose, fingers open, block settled on the table.

        Returns qpos and the block's resting height (Fetch's `height_offset`, 0.42489 m on the faithful profile).
        """
        m = self.mj_model
        d = mujoco.MjData(m)
        for r in range(2):
            d.qpos[self._finger_q[r]] = FINGER_OPEN
            d.ctrl[self._ctrl[r]] = FINGER_OPEN
        d.qpos[self._block_q : self._block_q + 3] = (*self.center, 0.425)
        mujoco.mj_forward(m, d)
        mujoco.mj_step(m, d, nstep=200)
        qpos = m.qpos0.copy()
        for r in range(2):
            qpos[self._finger_q[r]] = FINGER_OPEN
        z = float(d.qpos[self._block_q + 2])
        qpos[self._block_q + 2] = z
        return qpos, z

    # ---- the env protocol -------------------------------------------------------------------------------
    def reset(self, key: jax.Array, params: DoubleArmParams | None = None) -> State:
        """Grippers at their start pose with fingers open; block and goal sampled as in FetchPickAndPlace."""
        params = self.default_params() if params is None else params
        model = self.model_with(params)
        key, k_block, k_goal, k_air, k_height = jax.random.split(key, 5)
        block_xy = self.sample_block_xy(k_block)
        goal = self.sample_goal(k_goal, k_air, k_height)
        qpos = jnp.asarray(self._qpos0, jnp.float32)
        qpos = qpos.at[self._block_q : self._block_q + 2].set(block_xy)
        ctrl = jnp.full((model.nu,), FINGER_OPEN, jnp.float32)
        data = self._data0.replace(
            qpos=qpos,
            ctrl=ctrl,
            mocap_pos=jnp.asarray(self.start_grip[np.argsort(self._mocap)], jnp.float32),
            mocap_quat=jnp.tile(jnp.asarray([1.0, 0.0, 0.0, 0.0], jnp.float32), (2, 1)),
        )
        # Positions only (no collision or constraint pass, which would cost a second solver compile): the
        # first `step` computes everything else.
        data = mjx.kinematics(model, data)
        achieved = qpos[self._block_q : self._block_q + 3]
        return reset_state(data, self._agent_obs(data.qpos, data.qvel, goal, 0, jnp), params,
                           self._metrics(achieved, goal, jnp.asarray(False)), key,
                           achieved_goal=achieved, desired_goal=goal)

    def step(self, state: State, action: jax.Array) -> State:
        """One 25 Hz step: both robots' mocap targets and finger set-points, held for the physics substeps."""
        data = state.data
        grip = jnp.stack([data.qpos[q : q + 3] for q in self._root_q])
        fingers = jnp.stack([data.qpos[f] for f in self._finger_q])
        target, ctrl = action_to_controls(grip, fingers, action, self._low, self._high)
        data = data.replace(
            mocap_pos=data.mocap_pos.at[self._mocap].set(target.astype(data.mocap_pos.dtype)),
            ctrl=data.ctrl.at[self._ctrl.reshape(-1)].set(ctrl.reshape(-1)),
        )
        data = physics_step(self.model_with(state.params), data, self.profile.n_substeps)
        achieved = data.qpos[self._block_q : self._block_q + 3]
        goal = state.desired_goal
        metrics = self._metrics(achieved, goal, state.metrics["success_once"] > 0)
        step_count = state.step_count + 1
        return state.replace(
            data=data,
            obs=self._agent_obs(data.qpos, data.qvel, goal, 0, jnp),
            reward=self.compute_reward(achieved, goal),
            terminated=jnp.asarray(False),
            truncated=step_count >= self.episode_length,
            step_count=step_count,
            metrics=metrics,
            achieved_goal=achieved,
        )

    def compute_reward(self, achieved_goal, desired_goal):
        """-1 where the block is farther than `distance_threshold` from the goal, else 0; batched, pure."""
        return compute_reward(achieved_goal, desired_goal, self.config.distance_threshold)

    def split_goal(self, obs: jax.Array) -> tuple[jax.Array, jax.Array]:
        """(observation without the goal, goal) of an agent's input [..., size] (either robot's: the goal is
        its last `goal_size` floats); `join_goal` is the inverse."""
        return obs[..., : obs.shape[-1] - self.goal_size], obs[..., obs.shape[-1] - self.goal_size :]

    def join_goal(self, obs: jax.Array, goal: jax.Array) -> jax.Array:
        """An agent's input from its goal-free observation and a (possibly relabelled) goal."""
        return jnp.concatenate([obs, goal], axis=-1)

    def adversary_obs(self, state: State) -> jax.Array:
        """The adversary's 36-float observation of `state` (its own gripper first, the protagonist's as other)."""
        return self._agent_obs(state.data.qpos, state.data.qvel, state.desired_goal, 1, jnp)

    # ---- sampling -----------------------------------------------------------------------------------------
    def sample_block_xy(self, key):
        """Uniform within +-obj_range of the centre, at least 0.1 m (x, y) from the protagonist's gripper."""
        r = self.config.obj_range
        xy = jnp.asarray(self.center, jnp.float32) + jax.random.uniform(
            key, (RESET_TRIES, 2), minval=-r, maxval=r
        )
        home = jnp.asarray(self.start_grip[0, :2], jnp.float32)
        dist = jnp.linalg.norm(xy - home, axis=-1)
        ok = dist >= MIN_BLOCK_GRIPPER_DIST
        first = jnp.argmax(ok)
        # If every draw is too close (probability ~1e-12), push the last one out to the circle.
        last, last_d = xy[-1], dist[-1]
        away = jnp.where(last_d > 1e-6, (last - home) / jnp.maximum(last_d, 1e-6), jnp.asarray([1.0, 0.0]))
        fixed = home + away * MIN_BLOCK_GRIPPER_DIST * 1.0001
        return jnp.where(jnp.any(ok), xy[first], fixed)

    def sample_goal(self, k_goal, k_air, k_height):
        r = self.config.target_range
        xy = jnp.asarray(self.center, jnp.float32) + jax.random.uniform(k_goal, (2,), minval=-r, maxval=r)
        raised = self.config.target_in_the_air & (jax.random.uniform(k_air) < AIR_PROBABILITY)
        lift = jnp.where(raised, jax.random.uniform(k_height, minval=0.0, maxval=AIR_MAX_HEIGHT), 0.0)
        return jnp.concatenate([xy, jnp.asarray(self.height_offset, jnp.float32)[None] + lift[None]])

    # ---- pieces -----------------------------------------------------------------------------------------
    def _agent_obs(self, qpos, qvel, goal, me: int, xp):
        other = 1 - me
        dt = self.dt
        rq, rv = self._root_q[me], self._root_v[me]
        grip, grip_v = qpos[rq : rq + 3], qvel[rv : rv + 3] * dt
        bq, bv = self._block_q, self._block_v
        block = qpos[bq : bq + 3]
        rot = quat_to_mat(qpos[bq + 3 : bq + 7], xp)
        block_v = qvel[bv : bv + 3] * dt
        block_w = rot @ qvel[bv + 3 : bv + 6] * dt  # the free joint's angular velocity is in the body frame
        oq, ov = self._root_q[other], self._root_v[other]
        return xp.concatenate(
            [
                grip,
                block,
                block - grip,
                qpos[self._finger_q[me]],
                mat_to_euler(rot, xp),
                block_v - grip_v,
                block_w,
                grip_v,
                qvel[self._finger_v[me]] * dt,
                qpos[oq : oq + 3],
                qvel[ov : ov + 3] * dt,
                qpos[self._finger_q[other]],
                goal,
            ]
        ).astype(xp.float32)

    def _metrics(self, block, goal, success_before):
        d = jnp.linalg.norm(block - goal)
        success = d < self.config.distance_threshold
        f32 = lambda x: jnp.asarray(x, jnp.float32)  # noqa: E731
        return {
            "success": f32(success),
            "success_once": f32(success | success_before),
            "block_off_table": f32(block[2] < TABLE_TOP - OFF_TABLE_DROP),
            "distance": d,
        }

    # ---- plain MuJoCo (C) reference -----------------------------------------------------------------------
    def c_step(self, mj_data: mujoco.MjData, action) -> None:
        """`step`'s action mapping and physics on a plain MuJoCo `MjData` with `self.mj_model`, in place."""
        q = mj_data.qpos
        grip = np.stack([q[r : r + 3] for r in self._root_q])
        fingers = np.stack([q[f] for f in self._finger_q])
        target, ctrl = action_to_controls(grip, fingers, np.asarray(action, np.float64), self._low, self._high, np)
        mj_data.mocap_pos[self._mocap] = target
        mj_data.ctrl[self._ctrl.reshape(-1)] = ctrl.reshape(-1)
        mujoco.mj_step(self.mj_model, mj_data, nstep=self.profile.n_substeps)

    def c_obs(self, mj_data: mujoco.MjData, goal, agent: int = 0) -> np.ndarray:
        """The observation of `agent` (0 protagonist, 1 adversary) from a plain MuJoCo `MjData`."""
        return self._agent_obs(mj_data.qpos, mj_data.qvel, np.asarray(goal, np.float64), agent, np)

    def c_data(self, state: State) -> mujoco.MjData:
        """A plain MuJoCo `MjData` holding one (unbatched) MJX state's physics, for `c_step`.

        Copies the state proper (time, qpos, qvel, mocap pose, ctrl, solver warm start) and recomputes the rest.
        """
        d = mujoco.MjData(self.mj_model)
        src = state.data
        d.time = float(src.time)
        for name in ("qpos", "qvel", "mocap_pos", "mocap_quat", "ctrl", "qacc_warmstart"):
            getattr(d, name)[:] = np.asarray(getattr(src, name), np.float64)
        mujoco.mj_forward(self.mj_model, d)
        return d


def make(**overrides) -> DoubleArmPick:
    return DoubleArmPick(DoubleArmConfig(**overrides))
