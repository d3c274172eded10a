"""The same policy and disturbance in the MJX env, for the success it reaches next to the bus's success.

One compiled step serves every episode; the protagonist and the disturbance run in NumPy on the host
exactly as in the deploy loop (same seed, so the same random disturbances), so what differs is what the
rehearsal is about: the physics profile, tick quantisation, latency and noise of the bus, and the start
state its scripted reset reaches (at rest under gravity) against the env's exact reset pose.
"""

from __future__ import annotations

import numpy as np

from advjax.deploy import task


def mjx_success(policy, disturbance: task.Disturbance, episodes: int, physics: str = "fast",
                episode_length: int | None = None) -> dict:
    """Success of `policy` under `disturbance` over `episodes` MJX episodes (stepped one env at a time)."""
    import jax
    import jax.numpy as jnp

    import envs

    overrides = {"physics": physics}
    if episode_length is not None:
        overrides["episode_length"] = episode_length
    env = envs.make("DClawTurnFixed", **overrides)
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
