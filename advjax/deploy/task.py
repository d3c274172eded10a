"""DClawTurnFixed's observation, reward and disturbance in NumPy, for the deploy loop.

The observation and reward are the env's own definitions (`envs.dclaw.observe`, `task_metrics`) run with
NumPy as the array module, so a deployed policy sees exactly what it saw in training; the disturbance mirrors
`advjax.disturbance` (a test checks it against the env on the same states).
"""

from __future__ import annotations

import math

import mujoco
import numpy as np

from envs import dclaw
from envs.dclaw import CLAW_JOINTS, XML_PATH
from advjax.networks import LOG_STD_MAX, LOG_STD_MIN

DISTURBANCES = ("none", "random", "adversary")
_DEFAULTS = dclaw.DClawTurnConfig()
EPISODE_LENGTH = _DEFAULTS.episode_length
SUCCESS_THRESHOLD = _DEFAULTS.success_threshold
TARGET_ANGLE = _DEFAULTS.target_angle
_LOG_STD_OFFSET = math.log((0.0 - LOG_STD_MIN) / (LOG_STD_MAX - 0.0))


def _joint_ranges() -> tuple[np.ndarray, np.ndarray]:
    m = mujoco.MjModel.from_xml_path(XML_PATH)
    r = np.array([m.jnt_range[m.joint(n).id] for n in CLAW_JOINTS])
    return r[:, 0], r[:, 1]


RANGE_LOW, RANGE_HIGH = _joint_ranges()  # the MJCF joint ranges the env's safety counters use


def angle_error(valve, target_angle: float = TARGET_ANGLE):
    """The env's wrapped valve error (`envs.dclaw.angle_error`, float32) in NumPy."""
    return dclaw.angle_error(valve, target_angle, xp=np)


def observe(q, valve: float, last_action, target_angle: float = TARGET_ANGLE) -> np.ndarray:
    """The env's 21-float observation (`envs.dclaw.observe`) in NumPy."""
    return dclaw.observe(q, valve, last_action, target_angle, xp=np)


def metrics(q, qd, valve: float, success_before: bool, target_angle: float = TARGET_ANGLE,
            success_threshold: float = SUCCESS_THRESHOLD) -> dict:
    """The env's named reward terms and flags for a state (`envs.dclaw.task_metrics`), as floats."""
    m = dclaw.task_metrics(q, qd, valve, bool(success_before), target_angle, success_threshold, RANGE_LOW,
                           RANGE_HIGH, xp=np)
    return {k: float(v) for k, v in m.items()}


def reward(m: dict) -> float:
    return float(dclaw.task_reward(m))


def executed_action(a_pro, a_adv, alpha: float) -> np.ndarray:
    """The internal disturbance of training: clip(a_pro + alpha * a_adv, -1, 1)."""
    return np.clip(np.asarray(a_pro, np.float64) + alpha * np.asarray(a_adv, np.float64), -1.0, 1.0)


def _features(policy, obs) -> np.ndarray:
    x = (np.asarray(obs, np.float32) - policy.obs_mean) / policy.obs_std
    for k, b in policy.hidden:
        x = np.maximum(x @ k + b, 0.0)
    return x


def sample_policy(policy, obs, rng: np.random.Generator) -> np.ndarray:
    """A sample of the exported tanh-Gaussian policy (its mean when the export has no log-std head)."""
    x = _features(policy, obs)
    mean = x @ policy.head[0] + policy.head[1]
    if policy.log_std_head is None:
        return np.tanh(mean)
    raw = x @ policy.log_std_head[0] + policy.log_std_head[1]
    log_std = LOG_STD_MIN + (LOG_STD_MAX - LOG_STD_MIN) / (1.0 + np.exp(-(raw + _LOG_STD_OFFSET)))
    return np.tanh(mean + np.exp(log_std) * rng.standard_normal(mean.shape).astype(np.float32))


class Disturbance:
    """Where the adversary's action comes from: none (zeros), random U(-1, 1)^9, or an exported adversary.

    `executed(a_pro, obs)` returns (a_adv, a_exec) with a_exec = clip(a_pro + alpha * a_adv, -1, 1); works on
    one observation [21] or a batch [B, 21].
    """

    def __init__(self, source: str, alpha: float, adversary=None, rng=None, deterministic: bool = False,
                 action_size: int = 9):
        if source not in DISTURBANCES:
            raise ValueError(f"unknown disturbance {source!r}; choose one of {', '.join(DISTURBANCES)}")
        if not (math.isfinite(alpha) and alpha >= 0):
            raise ValueError(f"alpha must be a finite number >= 0, got {alpha}")
        if source == "adversary" and adversary is None:
            raise ValueError("--disturb adversary needs an adversary policy (--adversary PATH)")
        self.source, self.alpha, self.adversary = source, float(alpha), adversary
        self.rng = rng if rng is not None else np.random.default_rng(0)
        self.deterministic = deterministic
        self.action_size = action_size

    def adversary_action(self, obs) -> np.ndarray:
        shape = np.shape(obs)[:-1] + (self.action_size,)
        if self.source == "none":
            return np.zeros(shape)
        if self.source == "random":
            return self.rng.uniform(-1.0, 1.0, shape)
        if self.deterministic:
            return np.asarray(self.adversary(obs), np.float64)
        return np.asarray(sample_policy(self.adversary, obs, self.rng), np.float64)

    def executed(self, a_pro, obs) -> tuple[np.ndarray, np.ndarray]:
        a_adv = self.adversary_action(obs)
        return a_adv, executed_action(a_pro, a_adv, self.alpha)
