"""Safety limits of the deploy loop: a violation stops the episode and torque goes off.

Checked every tick: each goal before it is sent (a command near a joint limit is never sent), and each
reading (joint near a limit, joint speed, servo current). The default joint limits sit `LIMIT_SLACK` outside
ROBEL's `qpos_range` (`HALF_RANGE`), which the action mapping never commands beyond, so a policy can use its
whole range while a joint pushed or calibrated outside it stops the run.
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np

from advjax.deploy import calibration as cal
from envs.dclaw import CLAW_JOINTS, HALF_RANGE, SAFETY_MARGIN

LIMIT_SLACK = 0.15  # rad between ROBEL's qpos_range and the default hard limits


class SafetyStop(Exception):
    """A safety limit was hit; `reason` says which and where."""

    def __init__(self, reason: str):
        super().__init__(reason)
        self.reason = reason


@dataclasses.dataclass
class SafetyLimits:
    joint_low: np.ndarray = dataclasses.field(default_factory=lambda: -(HALF_RANGE + LIMIT_SLACK))  # [9] rad
    joint_high: np.ndarray = dataclasses.field(default_factory=lambda: HALF_RANGE + LIMIT_SLACK)  # [9] rad
    margin: float = SAFETY_MARGIN  # rad: a joint or goal this close to a limit counts as at the limit
    max_speed: float = 5.0  # rad/s, any claw joint
    max_current: float = 1.5  # A, any claw servo (absolute)

    def __post_init__(self):
        self.joint_low = np.broadcast_to(np.asarray(self.joint_low, np.float64), (9,)).copy()
        self.joint_high = np.broadcast_to(np.asarray(self.joint_high, np.float64), (9,)).copy()
        if np.any(self.joint_high - self.joint_low <= 2 * self.margin):
            raise ValueError("safety: every joint needs joint_high - joint_low > 2 * margin")
        for name in ("margin", "max_speed", "max_current"):
            v = getattr(self, name)
            if not (math.isfinite(v) and v >= 0):
                raise ValueError(f"safety: {name} must be finite and >= 0, got {v}")

    def _joint(self, k: int) -> str:
        return f"{CLAW_JOINTS[k]} (ID {cal.CLAW_IDS[k]})"

    def _limit_violation(self, values, what: str) -> str | None:
        lo, hi = self.joint_low + self.margin, self.joint_high - self.margin
        for k, v in enumerate(np.asarray(values, np.float64)):
            if not math.isfinite(v):
                return f"{what} of {self._joint(k)} is not finite"
            if v < lo[k] or v > hi[k]:
                return (f"{what} {v:+.3f} rad of {self._joint(k)} is within {self.margin:.3f} rad of its limits "
                        f"[{self.joint_low[k]:+.3f}, {self.joint_high[k]:+.3f}]")
        return None

    def check_command(self, goal) -> None:
        """Raises SafetyStop before a goal near a joint limit is sent."""
        reason = self._limit_violation(goal, "goal")
        if reason:
            raise SafetyStop(reason)

    def check_state(self, state) -> None:
        """Raises SafetyStop for a joint near a limit, a joint too fast or a servo current too high."""
        reason = self._limit_violation(state.q, "angle")
        if reason:
            raise SafetyStop(reason)
        speed = np.abs(np.asarray(state.qd, np.float64))
        k = int(np.argmax(speed))
        if speed[k] > self.max_speed:
            raise SafetyStop(f"speed {speed[k]:.2f} rad/s of {self._joint(k)} exceeds {self.max_speed:g} rad/s")
        current = np.abs(np.asarray(state.current, np.float64))
        k = int(np.argmax(current))
        if current[k] > self.max_current:
            raise SafetyStop(f"current {current[k]:.2f} A of {self._joint(k)} exceeds {self.max_current:g} A")
