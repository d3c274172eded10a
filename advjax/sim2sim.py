"""Sim-to-sim transfer of DClawTurnFixed policies: MJX training physics -> plain MuJoCo C.

This is the stand-in for the paper's real-robot transfer (no D'Claw here): an exported policy
(`advjax.policy.export_policy`, run in NumPy) is evaluated in the MuJoCo C engine (`mujoco.mj_step`, float64,
no JAX in the loop) on the same model, and its success is reported next to the MJX env's success under the
same disturbance (same seed, so the same random pushes). What may differ is the engine (C vs MJX, float64 vs
float32) and the physics profile (C defaults to `faithful`, ROBEL's settings; MJX training used `fast`).

Everything task-side is reused, not re-implemented: the observation, metrics, reward and disturbance are the
NumPy mirrors in `advjax.deploy.task`, the action mapping is `envs.dclaw.action_to_ctrl(..., xp=np)` (as in
the deploy loop), and the compiled model, its physics profile (timestep, solver, cone, condim, already
written into `env.mj_model`), the substep count, the C model with the task parameters (`env.c_model()`) and
the reset state (`env.c_reset_data`) come from `envs.make("DClawTurnFixed", physics=...)`.

    python -c "from advjax.sim2sim import compare; print(compare('run/policy_protagonist.npz', 'random', 0.6, 20))"
"""

from __future__ import annotations

import mujoco
import numpy as np

from advjax.deploy import task
from envs.dclaw import action_to_ctrl

TASK = "DClawTurnFixed"


def _env(physics: str, episode_length: int | None, task_overrides: dict | None = None):
    import envs

    overrides = {**(task_overrides or {}), "physics": physics}
    if episode_length is not None:
        overrides["episode_length"] = episode_length
    return envs.make(TASK, **overrides)


def mujoco_c_episodes(policy, disturbance: task.Disturbance, episodes: int, physics: str = "faithful",
                      episode_length: int | None = None, n_substeps: int | None = None,
                      trajectories: bool = False, task_overrides: dict | None = None) -> dict:
    """Success of `policy` (obs [21] -> action [9], NumPy) under `disturbance` over `episodes` MuJoCo C episodes.

    Per control step, as `DClawTurnFixed.step` does: observation (`task.observe`), protagonist action,
    disturbance (`disturbance.executed`: clip(a_pro + alpha a_adv, -1, 1)), servo set-points from the current
    joint angles (`action_to_ctrl`), `n_substeps` mj_step calls holding ctrl (default: the profile's), then
    metrics and reward (`task.metrics`, `task.reward`). `n_substeps` exists for negative controls in tests.
    With `trajectories`, also returns per episode the joint angles [T + 1][9] and per-step rewards [T].
    `task_overrides` are further `DClawTurnConfig` fields (target_angle, friction, valve_damping, ...) passed to
    `envs.make`; the task parameters among them are written into the C model as the env writes them into MJX.
    """
    if episodes < 1:
        raise ValueError(f"episodes must be >= 1, got {episodes}")
    env = _env(physics, episode_length, task_overrides)
    m = env.c_model()
    n_sub = env.profile.n_substeps if n_substeps is None else int(n_substeps)
    target, threshold = env.config.target_angle, env.config.success_threshold
    cq, cd, vq = env.claw_qpos, env.claw_dof, env.valve_qpos
    success_once, success_final, returns, valves, claws, rewards = [], [], [], [], [], []
    for _ in range(episodes):
        d = env.c_reset_data(m)
        last = np.zeros(env.action_size)
        ok, ret = False, 0.0
        valve, claw, rew, mt = [float(d.qpos[vq])], [d.qpos[cq].copy()], [], None
        for _ in range(env.episode_length):
            q = d.qpos[cq].copy()
            obs = task.observe(q, d.qpos[vq], last, target)
            a_pro = np.asarray(policy(obs), np.float64)
            _, a_exec = disturbance.executed(a_pro, obs)
            d.ctrl[:] = action_to_ctrl(q, a_exec, xp=np)
            for _ in range(n_sub):
                mujoco.mj_step(m, d)
            mt = task.metrics(d.qpos[cq], d.qvel[cd], d.qpos[vq], ok, target, threshold)
            ok = mt["success_once"] > 0
            r = task.reward(mt)
            ret += r
            last = a_exec
            valve.append(float(d.qpos[vq]))
            claw.append(d.qpos[cq].copy())
            rew.append(r)
        success_once.append(ok)
        success_final.append(mt["success"] > 0)
        returns.append(ret)
        valves.append(valve)
        if trajectories:
            claws.append(np.array(claw).tolist())
            rewards.append(rew)
    out = {
        "engine": "mujoco-c",
        "episodes": episodes,
        "physics": physics,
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


def _disturbance(source: str, alpha: float, adversary, seed: int) -> task.Disturbance:
    return task.Disturbance(source, alpha, adversary, np.random.default_rng(seed))


def compare(policy_path: str, source: str, alpha: float, episodes: int, adversary_path: str | None = None,
            seed: int = 0, physics: str = "faithful", mjx_physics: str = "fast",
            episode_length: int | None = None) -> dict:
    """The policy at `policy_path` under the same disturbance in MuJoCo C (`physics`) and MJX (`mjx_physics`).

    `source` is "none", "random" or "adversary" (then `adversary_path` is an exported adversary, sampled from
    its tanh-Gaussian as in the deploy loop); each side gets its own `Disturbance` seeded with `seed`, so both
    draw the same random numbers. Bad arguments raise ValueError before any simulation runs.
    """
    from advjax.deploy.compare import mjx_success
    from advjax.policy import load_policy

    if source not in task.DISTURBANCES:
        raise ValueError(f"unknown disturbance {source!r}; choose one of {', '.join(task.DISTURBANCES)}")
    if source == "adversary" and adversary_path is None:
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
        "source": source,
        "alpha": float(alpha),
        "seed": seed,
        "episodes": episodes,
        "mujoco_c": c,
        "mjx": mjx,
        "success_once": {"mujoco_c": c["success_once"], "mjx": mjx["success_once"]},
        "success_final": {"mujoco_c": c["success_final"], "mjx": mjx["success_final"]},
        "mean_return": {"mujoco_c": c["mean_return"], "mjx": mjx["mean_return"]},
    }
