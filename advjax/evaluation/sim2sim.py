"""Sim-to-sim transfer of DClawTurnFixed policies: MJX training physics -> plain MuJoCo C.

This is the stand-in for the paper's real-robot transfer (no D'Claw here): an exported policy
(`advjax.io.policy.export_policy`, run in NumPy) is evaluated in the MuJoCo C engine (`mujoco.mj_step`, float64,
no JAX in the loop), and its success is reported next to the MJX env's success under the same disturbance
(same seed, so the same random pushes). The C model is advjax's own MJCF under a physics profile (C defaults
to `faithful`, ROBEL's settings; MJX training used `fast`), or ROBEL 0.1.2's original model with its meshes
and settings (`model="robel"`, `envs.robel`), the reference the env's contact set is measured against.

Everything task-side is the env's own: the observation, metrics and reward are `envs.dclaw.observe`,
`task_metrics` and `task_reward` with NumPy as the array module, the action mapping is
`envs.dclaw.action_to_ctrl(..., xp=np)` (as in the deploy loop), the disturbance is
`advjax.training.disturbance.Disturbance`, and on advjax's model the profile, substep count, task parameters
(`env.c_model()`) and reset state (`env.c_reset_data`) come from `envs.make("DClawTurnFixed", physics=...)`.
The MJX side (`mjx_success`) steps the env with the same NumPy policy and disturbance on the host; the deploy
CLI uses it too, next to the bus's success.

    python -c "from advjax.evaluation.sim2sim import compare; print(compare('run/policy_protagonist.npz', 'random', 0.6, 20))"
"""

from __future__ import annotations

import dataclasses
from typing import Callable

import mujoco
import numpy as np

from advjax.training.disturbance import Disturbance, Source, host_source
from envs import dclaw
from envs.dclaw import action_to_ctrl

TASK = "DClawTurnFixed"
MODELS = ("advjax", "robel")  # the C model: advjax's MJCF (a physics profile) or ROBEL's original


def _env(physics: str, episode_length: int | None, task_overrides: dict | None = None):
    import envs

    overrides = {**(task_overrides or {}), "physics": physics}
    if episode_length is not None:
        overrides["episode_length"] = episode_length
    return envs.make(TASK, **overrides)


@dataclasses.dataclass(frozen=True)
class CModel:
    """A MuJoCo C model of the task and the addresses the task logic reads from it."""

    model: mujoco.MjModel
    claw_qpos: np.ndarray  # [9] in envs.dclaw.CLAW_JOINTS order
    claw_dof: np.ndarray  # [9]
    valve_qpos: int
    n_substeps: int  # physics steps per 10 Hz env step
    reset: Callable[[], mujoco.MjData]  # the task's reset state on `model`
    physics: str  # the profile's name, or "robel" for ROBEL's own settings


def c_model(env, model: str = "advjax") -> CModel:
    """The task in MuJoCo C: advjax's MJCF with `env`'s profile and task parameters, or ROBEL's original."""
    if model == "advjax":
        m = env.c_model()
        return CModel(m, env.claw_qpos, env.claw_dof, env.valve_qpos, env.profile.n_substeps,
                      lambda: env.c_reset_data(m), str(env.config.physics))
    if model == "robel":
        from envs import robel

        ref = robel.reference()
        return CModel(ref.model, ref.claw_qpos, ref.claw_dof, ref.valve_qpos, ref.n_substeps,
                      lambda: ref.reset_data(dclaw.RESET_POSE), "robel")
    raise ValueError(f"unknown C model {model!r}; choose one of {', '.join(MODELS)}")


def mujoco_c_episodes(policy, disturbance: Disturbance, episodes: int, physics: str = "faithful",
                      episode_length: int | None = None, n_substeps: int | None = None,
                      trajectories: bool = False, task_overrides: dict | None = None, model: str = "advjax",
                      substep_hook: Callable | None = None) -> dict:
    """Success of `policy` (obs [21] -> action [9], NumPy) under `disturbance` over `episodes` MuJoCo C episodes.

    Per control step, as `DClawTurnFixed.step` does: observation (`envs.dclaw.observe`), protagonist action,
    disturbance (`disturbance.executed`: clip(a_pro + alpha a_adv, -1, 1)), servo set-points from the current
    joint angles (`action_to_ctrl`), `n_substeps` mj_step calls holding ctrl (default: the model's), then
    metrics and reward (`envs.dclaw.task_metrics`, `task_reward`), all with NumPy as the array module.
    `model` is "advjax" (the env's MJCF under `physics`) or "robel" (ROBEL's original model and settings;
    `physics` is then unused). `n_substeps` exists for negative controls in tests; `substep_hook(m, d)` is
    called after every mj_step (contact counting). With `trajectories`, also returns per episode the joint
    angles [T + 1][9] and per-step rewards [T]. `task_overrides` are further `DClawTurnConfig` fields
    (target_angle, friction, ...) passed to `envs.make`; on advjax's model its task parameters are written in.
    """
    if episodes < 1:
        raise ValueError(f"episodes must be >= 1, got {episodes}")
    env = _env(physics, episode_length, task_overrides)
    cm = c_model(env, model)
    m = cm.model
    n_sub = cm.n_substeps if n_substeps is None else int(n_substeps)
    cfg = env.config
    cq, cd, vq = cm.claw_qpos, cm.claw_dof, cm.valve_qpos
    logic = dict(target_angle=cfg.target_angle, success_threshold=cfg.success_threshold, xp=np)
    success_once, success_final, returns, valves, claws, rewards = [], [], [], [], [], []
    for _ in range(episodes):
        d = cm.reset()
        last = np.zeros(env.action_size)
        ok, ret = False, 0.0
        valve, claw, rew, mt = [float(d.qpos[vq])], [d.qpos[cq].copy()], [], None
        for _ in range(env.episode_length):
            q = d.qpos[cq].copy()
            obs = dclaw.observe(q, d.qpos[vq], last, cfg.target_angle, xp=np)
            a_pro = np.asarray(policy(obs), np.float64)
            _, a_exec = disturbance.executed(a_pro, obs)
            d.ctrl[:] = action_to_ctrl(q, a_exec, xp=np)
            for _ in range(n_sub):
                mujoco.mj_step(m, d)
                if substep_hook is not None:
                    substep_hook(m, d)
            mt = dclaw.task_metrics(d.qpos[cq], d.qvel[cd], d.qpos[vq], ok, **logic)
            ok = bool(mt["success_once"] > 0)
            r = float(dclaw.task_reward(mt))
            ret += r
            last = a_exec
            valve.append(float(d.qpos[vq]))
            claw.append(d.qpos[cq].copy())
            rew.append(r)
        success_once.append(ok)
        success_final.append(bool(mt["success"] > 0))
        returns.append(ret)
        valves.append(valve)
        if trajectories:
            claws.append(np.array(claw).tolist())
            rewards.append(rew)
    out = {
        "engine": "mujoco-c",
        "model": model,
        "episodes": episodes,
        "physics": cm.physics if model == "robel" else physics,
        "n_substeps": n_sub,
        "success_once": float(np.mean(success_once)),
        "success_final": float(np.mean(success_final)),
        "mean_return": float(np.mean(returns)),
        "return_std": float(np.std(returns)),
        "returns": [float(r) for r in returns],
        "valve": valves,  # [episodes][T + 1]
    }
    if trajectories:
        out["claw"] = claws  # [episodes][T + 1][9]
        out["rewards"] = rewards  # [episodes][T]
    return out


def mjx_success(policy, disturbance: Disturbance, episodes: int, physics: str = "fast",
                episode_length: int | None = None) -> dict:
    """Success of `policy` under `disturbance` over `episodes` MJX episodes (stepped one env at a time).

    One compiled step serves every episode; the policy and the disturbance run in NumPy on the host exactly
    as in `mujoco_c_episodes` and the deploy loop (same seed, so the same random disturbances).
    """
    import jax
    import jax.numpy as jnp

    env = _env(physics, episode_length)
    reset, step = jax.jit(env.reset), jax.jit(env.step)
    first = reset(jax.random.key(0))  # the reset is deterministic: one state serves every episode
    success_once, success_final, returns, valves = [], [], [], []
    for _ in range(episodes):
        s, ret = first, 0.0
        valve = [float(s.data.qpos[env.valve_qpos])]
        for _ in range(env.episode_length):
            obs = np.asarray(s.obs)
            a_pro = np.asarray(policy(obs), np.float64)
            _, a_exec = disturbance.executed(a_pro, obs)
            s = step(s, jnp.asarray(a_exec, jnp.float32))
            ret += float(s.reward)
            valve.append(float(s.metrics["valve_angle"]))
        success_once.append(float(s.metrics["success_once"]) > 0)
        success_final.append(float(s.metrics["success"]) > 0)
        returns.append(ret)
        valves.append(valve)
    return {
        "episodes": episodes,
        "physics": physics,
        "success_once": float(np.mean(success_once)),
        "success_final": float(np.mean(success_final)),
        "mean_return": float(np.mean(returns)),
        "valve": valves,  # [episodes][T + 1]
    }


def _disturbance(source: str, alpha: float, adversary, seed: int) -> Disturbance:
    return Disturbance(source, alpha, adversary, np.random.default_rng(seed))


def compare(policy_path: str, source: str, alpha: float, episodes: int, adversary_path: str | None = None,
            seed: int = 0, physics: str = "faithful", mjx_physics: str = "fast",
            episode_length: int | None = None) -> dict:
    """The policy at `policy_path` under the same disturbance in MuJoCo C (`physics`) and MJX (`mjx_physics`).

    `source` is "zero", "random" or "adversary" (then `adversary_path` is an exported adversary, sampled from
    its tanh-Gaussian as in the deploy loop); each side gets its own `Disturbance` seeded with `seed`, so both
    draw the same random numbers. Bad arguments raise ValueError before any simulation runs.
    """
    from advjax.io.policy import load_policy

    source = host_source(source)
    if source == Source.ADVERSARY and adversary_path is None:
        raise ValueError("source 'adversary' needs adversary_path (an exported adversary policy)")
    policy = load_policy(policy_path)
    adversary = load_policy(adversary_path) if adversary_path is not None else None
    _disturbance(source, alpha, adversary, seed)  # validates alpha before anything runs
    c = mujoco_c_episodes(policy, _disturbance(source, alpha, adversary, seed), episodes, physics, episode_length)
    mjx = mjx_success(policy, _disturbance(source, alpha, adversary, seed), episodes, mjx_physics, episode_length)
    mjx = {"engine": "mjx", **mjx}
    return {
        "task": TASK,
        "policy": policy_path,
        "adversary": adversary_path,
        "source": str(source),
        "alpha": float(alpha),
        "seed": seed,
        "episodes": episodes,
        "mujoco_c": c,
        "mjx": mjx,
        "success_once": {"mujoco_c": c["success_once"], "mjx": mjx["success_once"]},
        "success_final": {"mujoco_c": c["success_final"], "mjx": mjx["success_final"]},
        "mean_return": {"mujoco_c": c["mean_return"], "mjx": mjx["mean_return"]},
    }
