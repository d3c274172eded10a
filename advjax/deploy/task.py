"""DClawTurnFixed's observation, reward and disturbance in NumPy, for the deploy loop.

These mirror `envs.dclaw.DClawTurnFixed._observe`, `_metrics` and `advjax.disturbance` term by term (a test
checks them against the env on the same states), so a deployed policy sees exactly what it saw in training.
"""

from __future__ import annotations

import math

import mujoco
import numpy as np

from envs.dclaw import (CLAW_JOINTS, JOINT_VEL_COST_MIN, REWARD_TERMS, RESET_POSE, SAFETY_MARGIN, SAFETY_VEL,
                        XML_PATH, wrapped_target)
from advjax.networks import LOG_STD_MAX, LOG_STD_MIN

DISTURBANCES = ("none", "random", "adversary")
EPISODE_LENGTH = 40
SUCCESS_THRESHOLD = 0.1
TARGET_ANGLE = math.pi
_LOG_STD_OFFSET = math.log((0.0 - LOG_STD_MIN) / (LOG_STD_MAX - 0.0))


def _joint_ranges() -> tuple[np.ndarray, np.ndarray]:
    m = mujoco.MjModel.from_xml_path(XML_PATH)
    r = np.array([m.jnt_range[m.joint(n).id] for n in CLAW_JOINTS])
    return r[:, 0], r[:, 1]


RANGE_LOW, RANGE_HIGH = _joint_ranges()  # the MJCF joint ranges the env's safety counters use


def wrap(x):
    return np.arctan2(np.sin(x), np.cos(x))


def angle_error(valve, target_angle: float = TARGET_ANGLE):
    """atan2(sin(target - valve), cos(target - valve)) with ROBEL's wrapped target (pi -> -pi).

    In float32 like the env: at valve = 0 exactly (2048 ticks) float32(-pi) - 0 lies just below -pi, so the
    error is +pi, as in the env's reset observation.
    """
    x = np.float32(wrapped_target(target_angle)) - np.asarray(valve, np.float32)
    return np.arctan2(np.sin(x), np.cos(x))


def observe(q, valve: float, last_action, target_angle: float = TARGET_ANGLE) -> np.ndarray:
    """The 21-float observation: 9 joint angles, cos/sin(valve), last clipped executed action, error."""
    valve = float(valve)
    return np.concatenate([np.asarray(q, np.float64), [math.cos(valve), math.sin(valve)],
                           np.asarray(last_action, np.float64), [float(angle_error(valve, target_angle))]]
                          ).astype(np.float32)


def metrics(q, qd, valve: float, success_before: bool, target_angle: float = TARGET_ANGLE,
            success_threshold: float = SUCCESS_THRESHOLD) -> dict:
    """The env's named reward terms and flags for a state (floats)."""
    q, qd = np.asarray(q, np.float64), np.asarray(qd, np.float64)
    d = abs(float(angle_error(valve, target_angle)))
    fast = np.abs(qd) >= JOINT_VEL_COST_MIN
    success = d < success_threshold
    near = (q < RANGE_LOW + SAFETY_MARGIN) | (q > RANGE_HIGH - SAFETY_MARGIN)
    return {
        "target_dist_cost": -5.0 * d,
        "pose_diff_cost": -float(np.linalg.norm(q - RESET_POSE)),
        "joint_vel_cost": -float(np.sqrt(np.sum(np.where(fast, qd * qd, 0.0)))),
        "bonus_small": 10.0 * float(d < 0.25),
        "bonus_big": 50.0 * float(d < 0.10),
        "success": float(success),
        "success_once": float(success or bool(success_before)),
        "points": 1.0 - d / math.pi,
        "valve_angle": float(valve),
        "safety_near_limit": float(np.sum(near)),
        "safety_fast_joints": float(np.sum(np.abs(qd) > SAFETY_VEL)),
    }


def reward(m: dict) -> float:
    return float(sum(m[k] for k in REWARD_TERMS))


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
