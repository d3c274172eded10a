"""advjax environments: pure-functional MJX tasks stepped in batches with `jax.vmap`.

    env = envs.make("DClawTurnFixed", physics="fast")
    state = env.reset(jax.random.key(0))
    state = env.step(state, action)
"""

from __future__ import annotations

import contextlib as _contextlib
import dataclasses as _dataclasses
import io as _io

# mujoco.mjx prints "Failed to import warp" on import when warp-lang (its optional Warp backend) is not installed;
# the JAX backend needs nothing of it (train.py refuses --impl warp without it, in one line).
with _contextlib.redirect_stdout(_io.StringIO()):
    from mujoco import mjx as _mjx  # noqa: F401

from envs.core import PhysicsProfile, State, check_overrides

_TASKS = {}


def _register_defaults():
    from envs import dclaw, double_arm, toy

    _TASKS["DClawTurnFixed"] = (dclaw.DClawTurnFixed, dclaw.DClawTurnConfig)
    _TASKS["DoubleArmPick"] = (double_arm.DoubleArmPick, double_arm.DoubleArmConfig)
    _TASKS["PointReach"] = (toy.PointReach, toy.PointReachConfig)  # a tiny task for tests


def task_names() -> tuple[str, ...]:
    if not _TASKS:
        _register_defaults()
    return tuple(_TASKS)


def check_config(name: str, **overrides) -> None:
    """Raises the one-line ValueError that `make(name, **overrides)` would for its config (an unknown task,
    field or physics profile, a value out of range), without building the env."""
    if name not in task_names():
        raise ValueError(f"unknown task {name!r}; available tasks: {', '.join(task_names())}")
    _, config_cls = _TASKS[name]
    check_overrides(name, config_cls, overrides)
    config_cls(**overrides)


def make(name: str, **overrides):
    """Builds the task `name` with config fields overridden by keyword (e.g. physics="faithful")."""
    if name not in task_names():
        raise ValueError(f"unknown task {name!r}; available tasks: {', '.join(task_names())}")
    env_cls, config_cls = _TASKS[name]
    check_overrides(name, config_cls, overrides)
    return env_cls(config_cls(**overrides))


def has_physics(name: str) -> bool:
    """Whether task `name` is simulated by MuJoCo and so has physics profiles (PointReach is pure JAX)."""
    if name not in task_names():
        raise ValueError(f"unknown task {name!r}; available tasks: {', '.join(task_names())}")
    return "physics" in {f.name for f in _dataclasses.fields(_TASKS[name][1])}


def make_run_env(name: str, physics: str, **overrides):
    """The env of a run's config: `make(name, physics=physics, ...)`, the profile left out for a task without
    physics profiles."""
    return make(name, **({"physics": physics} if has_physics(name) else {}), **overrides)


__all__ = ["make", "check_config", "make_run_env", "has_physics", "task_names", "State", "PhysicsProfile"]
