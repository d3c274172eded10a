"""Clocks for the 10 Hz loop: wall time on hardware, a virtual clock in simulation.

The virtual clock keeps integer microseconds, so a tick of exactly 0.1 s advances the simulated bus's
physics by exactly 40 steps of 2.5 ms, however many ticks have passed.
"""

from __future__ import annotations

import time


class RealClock:
    """Monotonic wall time; `sleep_until` blocks."""

    virtual = False

    def now(self) -> float:
        return time.monotonic()

    def sleep_until(self, t: float) -> None:
        while True:
            left = t - time.monotonic()
            if left <= 0:
                return
            time.sleep(min(left, 0.05))

    def sleep(self, dt: float) -> None:
        self.sleep_until(self.now() + dt)


class VirtualClock:
    """Simulated time that moves only when the loop sleeps; the simulated bus reads it."""

    virtual = True

    def __init__(self, start: float = 0.0):
        self._us = round(start * 1e6)

    def now(self) -> float:
        return self._us / 1e6

    def sleep_until(self, t: float) -> None:
        self._us = max(self._us, round(t * 1e6))

    def sleep(self, dt: float) -> None:
        self._us += max(0, round(dt * 1e6))
