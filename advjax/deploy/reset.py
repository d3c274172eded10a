"""The scripted reset of the real D'Claw: valve to its start with its own motor, then the claw to its pose.

One attempt:
  1. claw torque on, claw moved (speed-bounded, at 10 Hz) to the reset pose, clear of the valve;
  2. valve servo (ID 50) torque on, goal = start angle, until it arrives or `valve_timeout` passes;
  3. valve torque off (free: it must turn passively during the episode), `settle` seconds;
  4. claw goal = reset pose again, held `settle` seconds;
  5. verify: |wrapped valve - start| < valve_tol and every |q - pose| < claw_tol.
After `attempts` failed attempts the operator is asked (`operator(message) -> bool`; the CLI prompts on the
terminal): True runs another round of attempts, False aborts with ResetFailed.
"""

from __future__ import annotations

import dataclasses
import math
from typing import Callable, Optional

import numpy as np

from envs.dclaw import CONTROL_DT, RESET_POSE


class ResetFailed(RuntimeError):
    """The reset could not be verified and the operator gave up."""


@dataclasses.dataclass
class ResetConfig:
    valve_start: float = 0.0  # rad, the valve's angle at the start of every episode
    claw_pose: np.ndarray = dataclasses.field(default_factory=lambda: RESET_POSE.copy())  # [9] rad
    valve_tol: float = 0.1  # rad
    claw_tol: float = 0.1  # rad
    attempts: int = 3  # attempts before the operator is asked
    claw_speed: float = 1.0  # rad/s while moving the claw to its pose
    valve_timeout: float = 3.0  # s for the valve to reach its start
    settle: float = 0.3  # s after freeing the valve and after the final claw goal

    def __post_init__(self):
        if self.attempts < 1:
            raise ValueError(f"reset: attempts must be >= 1, got {self.attempts}")


@dataclasses.dataclass
class ResetReport:
    attempts: int  # attempts made (all rounds)
    operator_calls: int
    valve_error: float  # rad, at the verification that passed
    claw_error: float  # rad, max over joints
    duration: float  # s on the clock


def _wrap(x: float) -> float:
    return math.atan2(math.sin(x), math.cos(x))


def _move_claw(bus, clock, pose: np.ndarray, speed: float) -> None:
    step = speed * CONTROL_DT
    goal = bus.read_state().q
    t = clock.now()
    while True:
        delta = np.clip(pose - goal, -step, step)
        goal = goal + delta
        bus.write_claw_goals(goal)
        t += CONTROL_DT
        clock.sleep_until(t)
        if np.all(np.abs(pose - goal) < 1e-9):
            return


def reset_once(bus, clock, cfg: ResetConfig) -> tuple[bool, float, float]:
    """One attempt; returns (verified, valve error, max claw error)."""
    pose = np.asarray(cfg.claw_pose, np.float64)
    bus.set_torque(bus.claw_ids, True)
    _move_claw(bus, clock, pose, cfg.claw_speed)
    bus.set_torque((bus.valve_id,), True)
    bus.write_valve_goal(cfg.valve_start)
    deadline = clock.now() + cfg.valve_timeout
    while clock.now() < deadline:
        clock.sleep(CONTROL_DT)
        s = bus.read_state()
        if abs(_wrap(s.valve - cfg.valve_start)) < 0.5 * cfg.valve_tol and abs(s.valve_vel) < 0.2:
            break
    bus.set_torque((bus.valve_id,), False)
    clock.sleep(cfg.settle)
    bus.write_claw_goals(pose)
    clock.sleep(cfg.settle)
    s = bus.read_state()
    valve_err = abs(_wrap(s.valve - cfg.valve_start))
    claw_err = float(np.max(np.abs(s.q - pose)))
    return valve_err < cfg.valve_tol and claw_err < cfg.claw_tol, valve_err, claw_err


def scripted_reset(bus, clock, cfg: ResetConfig, operator: Optional[Callable[[str], bool]] = None,
                   log: Callable[[str], None] = lambda msg: None) -> ResetReport:
    """Resets until verified; asks `operator` after every `cfg.attempts` failures (None: fail at once)."""
    t0 = clock.now()
    attempts = calls = 0
    while True:
        for _ in range(cfg.attempts):
            attempts += 1
            ok, valve_err, claw_err = reset_once(bus, clock, cfg)
            if ok:
                return ResetReport(attempts, calls, valve_err, claw_err, clock.now() - t0)
            log(f"reset attempt {attempts} not verified: valve off by {valve_err:.3f} rad "
                f"(tolerance {cfg.valve_tol}), claw off by {claw_err:.3f} rad (tolerance {cfg.claw_tol})")
        message = (f"reset failed {cfg.attempts} times in a row (valve off by {valve_err:.3f} rad, claw off by "
                   f"{claw_err:.3f} rad); put the valve at {cfg.valve_start:.2f} rad and clear the claw")
        calls += 1
        if operator is None or not operator(message):
            raise ResetFailed(message)
