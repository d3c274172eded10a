"""Time to target: the target check after every chunk, and when each member first reached the bar."""

from __future__ import annotations
import time
import jax
import numpy as np
from advjax.training.target import make_target_check, target_met


class TargetWatch:
    """Time to target: after every chunk, one jitted evaluation of every protagonist (`episodes` per
    condition, advjax.training.target.make_target_check), and for each member the first time it reached the
    config's bar, in seconds since `clock_start` (a time.perf_counter() value)."""

    def __init__(self, env, cfg, episodes: int, n_members: int, population: bool, clock_start: float, log=None):
        self.cfg, self.episodes, self.clock_start, self.log = cfg, episodes, clock_start, log
        self.check = make_target_check(env, cfg, episodes, population)
        self.compiled = None  # a Future of the compiled check where it compiles beside the first chunk (train())
        self.rates_from = None  # a host.ChunkProgram whose chunk runs the check (in_chunk), else None
        self.times = [None] * n_members
        self.compiles = {}  # the check's compile figures land here as "check" (train() passes its own dict)

    def in_chunk(self, program, episodes: int) -> None:
        """Reads the rates from the training chunk's program (`program.rates` after each chunk, Trainer.check)
        instead of running a program of its own; its rows hold `episodes` per condition."""
        self.rates_from, self.compiled, self.episodes = program, None, episodes

    def __call__(self, ts) -> list:
        """Each member's metrics-row fields: check/<condition> success rates and time_to_target_s (None
        until reached)."""
        if self.rates_from is not None:
            return self.reached(jax.device_get(self.rates_from.rates))
        if self.compiled is not None:  # the first check: wait for its compiled program, then always use it
            t0 = time.perf_counter()
            self.check, seconds, tally = self.compiled.result()
            self.compiled = None
            self.compiles["check"] = tally.record(seconds)
            if self.log is not None:
                self.log(f"compiled the target check in {seconds:.1f} s ({tally.describe()}; "
                         f"{time.perf_counter() - t0:.1f} s waited for it)")
        return self.reached(jax.device_get(self.check(*check_args(ts))))

    def reached(self, rates: dict) -> list:
        now = time.perf_counter() - self.clock_start
        met = np.atleast_1d(target_met(self.cfg, rates))
        self.times = [now if t is None and m else t for t, m in zip(self.times, met)]
        rows = [{f"check/{k}": float(np.atleast_1d(v)[i]) for k, v in rates.items()} for i in range(len(met))]
        return [{**row, "time_to_target_s": t} for row, t in zip(rows, self.times)]

    @property
    def all_reached(self) -> bool:
        return all(t is not None for t in self.times)


def check_args(ts) -> tuple:
    """The target check's arguments (TargetWatch) from a TrainState."""
    return ts.pro.actor_params, ts.adv.actor_params, ts.obs_stats
