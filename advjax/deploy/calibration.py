"""Servo IDs, the X-series (Protocol 2.0) control table and the tick <-> SI conversions of ROBEL's D'Claw.

    angle_rad = ticks * (2 pi / 4096) + offset     offset: -pi/2 for top joints (10, 20, 30), -pi otherwise

The nine claw servos are listed in the simulation's joint order (FF_J10 .. TH_J32, the order of
`envs.dclaw.CLAW_JOINTS` and of qpos[0:9]); the valve's encoder servo is ID 50.
"""

from __future__ import annotations

import math

import numpy as np

CLAW_IDS = (10, 11, 12, 20, 21, 22, 30, 31, 32)  # FF top/middle/bottom, MF ..., TH ... (qpos[0:9] order)
VALVE_ID = 50
ALL_IDS = CLAW_IDS + (VALVE_ID,)
TOP_IDS = (10, 20, 30)

BAUD_RATE = 1_000_000
PROTOCOL_VERSION = 2.0

# X-series control table (Protocol 2.0): address, size in bytes.
ADDR_MODEL_NUMBER = 0  # 2
ADDR_OPERATING_MODE = 11  # 1 (EEPROM: writable only with torque off)
ADDR_TORQUE_ENABLE = 64  # 1
ADDR_GOAL_CURRENT = 102  # 2
ADDR_GOAL_VELOCITY = 104  # 4
ADDR_PROFILE_VELOCITY = 112  # 4
ADDR_GOAL_POSITION = 116  # 4
ADDR_MOVING = 122  # 1
ADDR_PRESENT_CURRENT = 126  # 2, signed
ADDR_PRESENT_VELOCITY = 128  # 4, signed
ADDR_PRESENT_POSITION = 132  # 4, signed
ADDR_PRESENT_TEMPERATURE = 146  # 1
EEPROM_END = 64  # addresses below this are EEPROM
POSITION_CONTROL_MODE = 3

# One sync read covers present current, velocity and position: addresses 126 .. 135.
STATE_ADDR = ADDR_PRESENT_CURRENT
STATE_LEN = 10

TICKS_PER_REV = 4096
RAD_PER_TICK = 2 * math.pi / TICKS_PER_REV
RAD_S_PER_VEL_TICK = 0.229 * 2 * math.pi / 60  # 0.229 rev/min per tick
AMP_PER_CURRENT_TICK = 0.00269  # about 2.69 mA per tick (XH430)
GOAL_TICK_MIN, GOAL_TICK_MAX = 0, TICKS_PER_REV - 1  # goal range in position control mode


def offset_of(dxl_id: int) -> float:
    """The calibration offset in rad of servo `dxl_id`."""
    if dxl_id in TOP_IDS:
        return -math.pi / 2
    if dxl_id in ALL_IDS:
        return -math.pi
    raise ValueError(f"unknown D'Claw servo ID {dxl_id}; known IDs are {', '.join(map(str, ALL_IDS))}")


def offsets(ids=CLAW_IDS) -> np.ndarray:
    return np.array([offset_of(i) for i in ids])


def ticks_to_rad(ticks, ids=CLAW_IDS) -> np.ndarray:
    """Present/goal position ticks -> calibrated joint angles in rad (elementwise over `ids`)."""
    return np.asarray(ticks, np.float64) * RAD_PER_TICK + offsets(ids)


def rad_to_ticks(angles, ids=CLAW_IDS) -> np.ndarray:
    """Calibrated joint angles in rad -> the nearest integer position ticks."""
    return np.rint((np.asarray(angles, np.float64) - offsets(ids)) / RAD_PER_TICK).astype(np.int64)


def vel_ticks_to_rad_s(ticks) -> np.ndarray:
    return np.asarray(ticks, np.float64) * RAD_S_PER_VEL_TICK


def rad_s_to_vel_ticks(vel) -> np.ndarray:
    return np.rint(np.asarray(vel, np.float64) / RAD_S_PER_VEL_TICK).astype(np.int64)


def current_ticks_to_amp(ticks) -> np.ndarray:
    return np.asarray(ticks, np.float64) * AMP_PER_CURRENT_TICK


def amp_to_current_ticks(amp) -> np.ndarray:
    return np.rint(np.asarray(amp, np.float64) / AMP_PER_CURRENT_TICK).astype(np.int64)


def to_signed(value: int, nbytes: int) -> int:
    """An unsigned little-endian register value read from the bus as a two's-complement integer."""
    bits = 8 * nbytes
    value &= (1 << bits) - 1
    return value - (1 << bits) if value >= 1 << (bits - 1) else value


def to_unsigned(value: int, nbytes: int) -> int:
    """A signed integer as the unsigned register value written to the bus."""
    return int(value) & ((1 << (8 * nbytes)) - 1)


def le_bytes(value: int, nbytes: int) -> list[int]:
    """Little-endian bytes of a register value (negative values in two's complement)."""
    v = to_unsigned(value, nbytes)
    return [(v >> (8 * i)) & 0xFF for i in range(nbytes)]
