"""DClawTurnFixed's observation, reward and disturbance in NumPy, for the deploy loop.

The observation and reward are the env's own definitions (`envs.dclaw.observe`, `task_metrics`,
`task_reward`) run with NumPy as the array module, and the task's defaults (episode length, target angle,
success threshold) are `envs.dclaw.DClawTurnConfig`'s, so a deployed policy sees exactly what it saw in
training; the disturbance is the library's NumPy one (`advjax.training.disturbance.Disturbance`, checked against the
env's JAX disturbance on the same states).
"""

from __future__ import annotations

import numpy as np

from advjax.training.disturbance import Disturbance, sample_policy  # noqa: F401 - the loop's disturbance
from envs import dclaw

_DEFAULTS = dclaw.DClawTurnConfig()
EPISODE_LENGTH = _DEFAULTS.episode_length
SUCCESS_THRESHOLD = _DEFAULTS.success_threshold
TARGET_ANGLE = _DEFAULTS.target_angle


def angle_error(valve, target_angle: float = TARGET_ANGLE):
    """The env's wrapped valve error (`envs.dclaw.angle_error`, float32) in NumPy."""
    return dclaw.angle_error(valve, target_angle, xp=np)


def observe(q, valve: float, last_action, target_angle: float = TARGET_ANGLE) -> np.ndarray:
    """The env's 21-float observation (`envs.dclaw.observe`) in NumPy."""
    return dclaw.observe(q, valve, last_action, target_angle, xp=np)


def metrics(q, qd, valve: float, success_before: bool, target_angle: float = TARGET_ANGLE,
            success_threshold: float = SUCCESS_THRESHOLD) -> dict:
    """The env's named reward terms and flags for a state (`envs.dclaw.task_metrics`), as floats."""
    m = dclaw.task_metrics(q, qd, valve, bool(success_before), target_angle, success_threshold, xp=np)
    return {k: float(v) for k, v in m.items()}


def reward(m: dict) -> float:
    """The env's reward (`envs.dclaw.task_reward`) of `metrics`' terms."""
    return float(dclaw.task_reward(m))
