"""The small pure-functional environment API shared by every advjax task.

An environment is an object built once from static config (model, sizes, physics profile) that exposes two
pure functions:

    reset(key, params=None) -> State
    step(state, action) -> State

Both are jit- and vmap-able; batched stepping is `jax.vmap(env.step)`. Values a user may sweep or randomise
(damping, friction, gains, ...) live in `State.params` as traced arrays, so changing them never recompiles.
"""

from __future__ import annotations

import dataclasses
import functools
import math
from typing import Any, Optional

import jax
import jax.numpy as jnp
import mujoco
from flax import struct
from mujoco import mjx


@struct.dataclass
class State:
    """One environment's state after `reset` or `step`."""

    data: mjx.Data  # MJX physics state
    obs: jax.Array  # [observation_size] float32
    reward: jax.Array  # [] float32, reward of the step that produced this state (0 after reset)
    terminated: jax.Array  # [] bool, the task ended (no bootstrap)
    truncated: jax.Array  # [] bool, the time limit was reached (bootstrap through it)
    step_count: jax.Array  # [] int32, env steps since reset
    params: Any  # task parameters (a pytree of traced scalars)
    metrics: dict  # named reward terms and success flags of this step, each []
    key: jax.Array  # PRNG key for any randomness inside the task
    achieved_goal: Optional[jax.Array] = None  # [goal_size] for goal-conditioned tasks
    desired_goal: Optional[jax.Array] = None  # [goal_size] for goal-conditioned tasks


def reset_state(data, obs, params, metrics: dict, key, achieved_goal=None, desired_goal=None) -> State:
    """The State right after a reset: zero reward, neither terminated nor truncated, step 0, and `metrics`
    (a dict with the structure `step` returns) zeroed."""
    return State(
        data=data,
        obs=obs,
        reward=jnp.zeros((), jnp.float32),
        terminated=jnp.asarray(False),
        truncated=jnp.asarray(False),
        step_count=jnp.zeros((), jnp.int32),
        params=params,
        metrics=jax.tree.map(jnp.zeros_like, metrics),
        key=key,
        achieved_goal=achieved_goal,
        desired_goal=desired_goal,
    )


@dataclasses.dataclass(frozen=True)
class PhysicsProfile:
    """MuJoCo solver settings for one named accuracy/speed trade-off."""

    timestep: float  # physics step in seconds
    n_substeps: int  # physics steps per env step (zero-order hold of ctrl)
    iterations: int  # constraint solver iterations
    ls_iterations: int  # line-search iterations per solver iteration
    cone: str  # friction cone: "elliptic" or "pyramidal"
    condim: int  # contact dimensionality of every explicit pair (3: sliding, 4: + torsional)
    solver: str = "newton"  # "newton" or "cg"
    tolerance: float = 1e-10  # solver early-exit tolerance
    # MJX (JAX backend) contact culling, ignored by MuJoCo C; -1 keeps every candidate. Per group of pairs of
    # one geom-type combination, only the `max_geom_pairs` nearest (by bounding spheres) are collided; of
    # the contacts so found, only the `max_contact_points` deepest per condim enter the solver.
    max_geom_pairs: int = -1
    max_contact_points: int = -1

    @property
    def control_dt(self) -> float:
        return self.timestep * self.n_substeps


_CONES = {"elliptic": mujoco.mjtCone.mjCONE_ELLIPTIC, "pyramidal": mujoco.mjtCone.mjCONE_PYRAMIDAL}
_SOLVERS = {"newton": mujoco.mjtSolver.mjSOL_NEWTON, "cg": mujoco.mjtSolver.mjSOL_CG}


def apply_profile(mj_model: mujoco.MjModel, profile: PhysicsProfile) -> mujoco.MjModel:
    """Writes the profile's solver settings into `mj_model` (in place) and returns it."""
    opt = mj_model.opt
    opt.timestep = profile.timestep
    opt.iterations = profile.iterations
    opt.ls_iterations = profile.ls_iterations
    opt.tolerance = profile.tolerance
    opt.cone = _CONES[profile.cone]
    opt.solver = _SOLVERS[profile.solver]
    mj_model.pair_dim[:] = profile.condim
    return mj_model


def load_task_model(task: str, xml_path: str, profile: PhysicsProfile, control_dt: float) -> mujoco.MjModel:
    """The task's MJCF compiled with `profile` applied; the profile must keep the task's control period."""
    if abs(profile.control_dt - control_dt) > 1e-9:
        raise ValueError(f"{task}: a physics profile must keep the control period of {control_dt:g} s, "
                         f"got {profile.timestep:g} s x {profile.n_substeps}")
    spec = mujoco.MjSpec.from_file(xml_path)
    # Bodies without joints merge into their parents: the same dynamics (they never move), a shallower tree, and
    # so fewer of the per-tree-level kernels of MJX's Warp backend (D'Claw: 130 to 121 a substep,
    # benchmarks/kernel_count.py).
    spec.compiler.fusestatic = True
    for name in ("max_geom_pairs", "max_contact_points"):  # MJX reads these custom numerics by name
        if getattr(profile, name) > -1:
            numeric = spec.add_numeric()
            numeric.name, numeric.data = name, [float(getattr(profile, name))]
    return apply_profile(spec.compile(), profile)


@functools.partial(jax.jit, static_argnums=2)
def physics_step(model: mjx.Model, data: mjx.Data, n_substeps: int) -> mjx.Data:
    """Advances `data` by `n_substeps` MJX steps holding `data.ctrl` fixed. Jitted, so the MJX step is traced
    once per process for the shapes it sees and that trace serves every program that steps the env (the
    warm-up, the training chunk and the target check each traced it anew before: on 2 CPU cores the D'Claw
    chunk's tracing went from 7.5 s to 3.3 s once the warm-up had traced it). XLA inlines the call: the
    warm-up and a training chunk of D'Claw's cpu preset give bit-identical states with and without it."""

    def body(d, _):
        return mjx.step(model, d), None

    data, _ = jax.lax.scan(body, data, None, length=n_substeps)
    return data


def wrap_angle(x: jax.Array) -> jax.Array:
    """Wraps to [-pi, pi] through atan2, which keeps ROBEL's sign at exactly +-pi."""
    return jnp.arctan2(jnp.sin(x), jnp.cos(x))


def resolve_profile(physics, profiles: dict) -> PhysicsProfile:
    """A task config's `physics`: a PhysicsProfile as given, or the named one of `profiles`."""
    return physics if isinstance(physics, PhysicsProfile) else profiles[physics]


def validate_task_config(task: str, cfg, profiles: dict, nonnegative: tuple[str, ...]) -> None:
    """The checks every MJX task config shares: a known physics profile and backend, a positive episode
    length, and the named fields finite and >= 0. Raises a one-line ValueError naming the task."""
    if not isinstance(cfg.physics, PhysicsProfile) and cfg.physics not in profiles:
        raise ValueError(f"{task}: unknown physics profile {cfg.physics!r}; choose one of {', '.join(profiles)} "
                         f"or pass an envs.PhysicsProfile")
    if cfg.impl not in ("jax", "warp"):
        raise ValueError(f"{task}: impl must be 'jax' or 'warp', got {cfg.impl!r}")
    if cfg.warp_naconmax is not None and not (isinstance(cfg.warp_naconmax, int) and cfg.warp_naconmax > 0):
        raise ValueError(f"{task}: warp_naconmax must be a positive int or None, got {cfg.warp_naconmax!r}")
    if cfg.episode_length < 1:
        raise ValueError(f"{task}: episode_length must be >= 1, got {cfg.episode_length}")
    for name in nonnegative:
        value = getattr(cfg, name)
        if not (math.isfinite(value) and value >= 0):
            raise ValueError(f"{task}: {name} must be finite and >= 0, got {value}")


def check_overrides(name: str, config_cls, overrides: dict) -> None:
    """Raises a one-line error for override keys that `config_cls` does not have."""
    known = {f.name for f in dataclasses.fields(config_cls)}
    unknown = sorted(set(overrides) - known)
    if unknown:
        raise ValueError(
            f"{name}: unknown option(s) {', '.join(unknown)}; known options are {', '.join(sorted(known))}"
        )


def put_model(mj_model, impl: str):
    """mjx.put_model under `impl`. Under Warp, mujoco_warp's device-side overflow printfs are turned off
    (opt.warn_overflow = 0; it prints "solver iterations limit reached" from every env at every substep where the
    fast profile's capped solver stops at its iteration cap, which is what the cap is for). The overflow flags are
    still recorded per world in the data (`_impl.overflow`); contact capacity is set by warp_naconmax."""
    from mujoco import mjx

    if impl == "warp":  # Warp's one line per kernel module loaded (hundreds) off; its warnings stay
        import warp

        warp.config.log_level = warp.LOG_WARNING
        # CUBINs, never PTX: the format Warp picks otherwise depends on the driver, and kernels built ahead of
        # time for a GPU (advjax.run.warp_kernels) are CUBINs
        warp.config.cuda_output = "cubin"
    m = mjx.put_model(mj_model, impl=impl)
    if impl == "warp":
        m = m.replace(opt=m.opt.replace(_impl=m.opt._impl.replace(warn_overflow=0)))
    return m


def template_data(mj_model, cfg):
    """The mjx.Data every reset starts from, built once from the MjModel outside any trace (MJX's Warp
    backend accepts nothing else). Under Warp, cfg.warp_naconmax is the contact capacity shared by the
    whole batch of envs (mujoco_warp's naconmax); its default, one env's worth, overflows in a batch and
    contacts are then dropped (mujoco_warp prints "broadphase overflow")."""
    from mujoco import mjx

    extra = {"naconmax": cfg.warp_naconmax} if cfg.impl == "warp" and cfg.warp_naconmax else {}
    return mjx.make_data(mj_model, impl=cfg.impl, **extra)
