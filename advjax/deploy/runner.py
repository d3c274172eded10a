"""The 10 Hz episode loop on the robot (real or simulated bus), with safety stops, logging and torque-off.

Tick k (scheduled at t0 + k * 0.1 s): the reading taken at the tick gives the observation; the protagonist
(and the disturbance) give the executed action clip(a_pro + alpha * a_adv, -1, 1); `action_to_ctrl` maps
it to goals against the MEASURED angles, exactly as the env does against qpos; the safety check sees the
goals, they are written, and the loop sleeps to the next tick, whose reading closes the step (reward,
success). Any exception, a safety stop or Ctrl-C turns torque off on every servo.
"""

from __future__ import annotations

import dataclasses
import json
import math
import os
import time
from typing import Callable, Optional

import numpy as np

from advjax.deploy import task
from advjax.deploy.reset import ResetConfig, scripted_reset
from advjax.deploy.safety import SafetyLimits, SafetyStop
from envs.dclaw import CONTROL_DT, action_to_ctrl


@dataclasses.dataclass
class EpisodeResult:
    episode: int
    steps: int  # steps completed
    episode_return: float
    success_once: bool  # the paper's success: |error| < 0.1 reached at least once
    success_final: bool  # ROBEL's per-step success at the last step
    final_error: float  # rad
    valve: list  # valve angle at steps 0..steps (rad)
    stopped: Optional[str] = None  # the safety stop's reason, if one ended the episode
    error: Optional[str] = None  # the exception that ended the episode, if any
    max_late_ms: float = 0.0  # worst delay of a goal write after its scheduled tick
    overruns: int = 0  # ticks whose write came more than half a period late
    reset: Optional[dict] = None

    def to_dict(self) -> dict:
        return dataclasses.asdict(self)


class JsonlLog:
    """steps.jsonl (one line per step), episodes.jsonl (one line per episode) in `log_dir`."""

    def __init__(self, log_dir: str):
        os.makedirs(log_dir, exist_ok=True)
        self.dir = log_dir
        self._steps = open(os.path.join(log_dir, "steps.jsonl"), "w")
        self._episodes = open(os.path.join(log_dir, "episodes.jsonl"), "w")

    def step(self, row: dict) -> None:
        self._steps.write(json.dumps(row) + "\n")
        self._steps.flush()

    def episode(self, row: dict) -> None:
        self._episodes.write(json.dumps(row) + "\n")
        self._episodes.flush()

    def close(self) -> None:
        self._steps.close()
        self._episodes.close()


def _floats(x, digits: int = 6) -> list:
    return [round(float(v), digits) for v in np.ravel(x)]


class Deployment:
    """Runs episodes of a policy on a `DClawBus`; `clock` is a RealClock or the simulated bus's VirtualClock."""

    def __init__(self, bus, clock, policy, disturbance: task.Disturbance, safety: SafetyLimits | None = None,
                 reset: ResetConfig | None = None, operator: Optional[Callable[[str], bool]] = None,
                 log: JsonlLog | None = None, episode_length: int = task.EPISODE_LENGTH,
                 target_angle: float = task.TARGET_ANGLE, say: Callable[[str], None] = lambda msg: None):
        self.bus, self.clock, self.policy, self.disturbance = bus, clock, policy, disturbance
        self.safety = safety or SafetyLimits()
        self.reset_cfg = reset or ResetConfig()
        self.operator, self.log, self.say = operator, log, say
        self.episode_length, self.target_angle = episode_length, target_angle
        self.torque_off_failed: list[int] = []

    def run(self, episodes: int) -> list[EpisodeResult]:
        """Resets and runs `episodes` episodes; a safety stop ends the run. Torque is off afterwards."""
        results = []
        try:
            for ep in range(episodes):
                report = scripted_reset(self.bus, self.clock, self.reset_cfg, self.operator, self.say)
                result = self.run_episode(ep, reset=dataclasses.asdict(report))
                results.append(result)
                self.say(f"episode {ep}: success_once={result.success_once} return={result.episode_return:.1f} "
                         f"final error={result.final_error:.3f} rad" + (f" STOPPED: {result.stopped}"
                                                                        if result.stopped else ""))
                if result.stopped:
                    break
        finally:
            self.torque_off_failed = self.bus.disable_torque()
            if self.torque_off_failed:
                self.say(f"WARNING: torque-off not confirmed by servo(s) {self.torque_off_failed}")
        return results

    def run_episode(self, index: int = 0, reset: dict | None = None) -> EpisodeResult:
        dt, clock, bus = CONTROL_DT, self.clock, self.bus
        result = EpisodeResult(index, 0, 0.0, False, False, math.nan, [], reset=reset)
        success_once = False
        try:
            state = bus.read_state()
            t0 = state.t
            self.safety.check_state(state)
            obs = task.observe(state.q, state.valve, np.zeros(9), self.target_angle)
            result.valve.append(state.valve)
            for k in range(self.episode_length):
                tick = t0 + k * dt
                c0 = time.perf_counter()
                a_pro = np.asarray(self.policy(obs), np.float64)
                a_adv, a_exec = self.disturbance.executed(a_pro, obs)
                goal = action_to_ctrl(state.q, a_exec, xp=np)
                compute_ms = 1e3 * (time.perf_counter() - c0)
                self.safety.check_command(goal)
                t_write = clock.now()
                bus.write_claw_goals(goal)
                late = t_write - tick
                result.max_late_ms = max(result.max_late_ms, 1e3 * late)
                result.overruns += int(late > 0.5 * dt)
                clock.sleep_until(tick + dt)
                prev_t = state.t
                state = bus.read_state()
                self.safety.check_state(state)
                m = task.metrics(state.q, state.qd, state.valve, success_once, self.target_angle)
                success_once = m["success_once"] > 0
                r = task.reward(m)
                obs = task.observe(state.q, state.valve, a_exec, self.target_angle)
                result.steps = k + 1
                result.episode_return += r
                result.valve.append(state.valve)
                result.success_once = success_once
                result.success_final = m["success"] > 0
                result.final_error = float(task.angle_error(state.valve, self.target_angle))
                if self.log is not None:
                    self.log.step({
                        "episode": index, "step": k, "t": round(k * dt, 6), "t_obs": round(prev_t - t0, 6),
                        "t_write": round(t_write - t0, 6), "t_next": round(state.t - t0, 6),
                        "late_ms": round(1e3 * late, 3), "compute_ms": round(compute_ms, 3),
                        "valve": round(state.valve, 6), "valve_error": round(result.final_error, 6),
                        "reward": round(r, 6), "success": bool(m["success"]), "success_once": success_once,
                        "a_pro": _floats(a_pro), "a_adv": _floats(a_adv), "a_exec": _floats(a_exec),
                        "goal": _floats(goal), "q": _floats(state.q), "qd": _floats(state.qd, 4),
                        "current": _floats(state.current, 4),
                    })
        except SafetyStop as e:
            result.stopped = e.reason
            self.torque_off_failed = bus.disable_torque()
            self.say(f"SAFETY STOP in episode {index} at step {result.steps}: {e.reason}; torque off")
        except BaseException as e:
            result.error = f"{type(e).__name__}: {e}"
            self.torque_off_failed = bus.disable_torque()
            self._log_episode(result)
            raise
        self._log_episode(result)
        return result

    def _log_episode(self, result: EpisodeResult) -> None:
        if self.log is not None:
            row = result.to_dict()
            row["valve"] = _floats(row["valve"])
            if not math.isfinite(row["final_error"]):
                row["final_error"] = None
            self.log.episode(row)


def summarize(results: list[EpisodeResult]) -> dict:
    """Success rates and returns over the episodes that ran to completion or were stopped."""
    n = len(results)
    if n == 0:
        return {"episodes": 0}
    errors = [abs(r.final_error) for r in results if math.isfinite(r.final_error)]
    return {
        "episodes": n,
        "success_once": float(np.mean([r.success_once for r in results])),
        "success_final": float(np.mean([r.success_final for r in results])),
        "mean_return": float(np.mean([r.episode_return for r in results])),
        "mean_final_abs_error": float(np.mean(errors)) if errors else None,
        "safety_stops": sum(r.stopped is not None for r in results),
        "max_late_ms": float(max(r.max_late_ms for r in results)),
        "overruns": int(sum(r.overruns for r in results)),
    }
