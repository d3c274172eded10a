"""The D'Claw over the official Dynamixel SDK: ten X-series servos on one Protocol 2.0 bus.

    bus = DClawBus(PortHandler("/dev/ttyUSB0"))       # or SimPortHandler(sim) for the simulated bus
    bus.open(); bus.configure()
    state = bus.read_state()                          # one GroupSyncRead of current, velocity, position
    bus.write_claw_goals(angles)                      # one GroupSyncWrite of nine goal positions
    bus.disable_torque()                              # best effort, never raises

All angles are calibrated radians (see `calibration`), in the simulation's joint order.
"""

from __future__ import annotations

import dataclasses

import numpy as np
from dynamixel_sdk import COMM_SUCCESS, GroupSyncRead, GroupSyncWrite, PacketHandler

from advjax.deploy import calibration as cal


class BusError(RuntimeError):
    """A failed transfer or a servo that reported an error."""


@dataclasses.dataclass
class RobotState:
    """One reading of the whole robot."""

    t: float  # clock time of the read, s
    q: np.ndarray  # [9] claw joint angles, rad
    qd: np.ndarray  # [9] claw joint velocities, rad/s
    current: np.ndarray  # [9] claw servo currents, A (signed)
    valve: float  # valve angle, rad
    valve_vel: float  # valve angular velocity, rad/s


class DClawBus:
    """Reads and commands the claw servos and the valve's servo through the Dynamixel SDK."""

    def __init__(self, port, packet_handler=None, baud: int = cal.BAUD_RATE, clock=None,
                 claw_ids=cal.CLAW_IDS, valve_id: int = cal.VALVE_ID):
        self.port = port
        self.ph = packet_handler or PacketHandler(cal.PROTOCOL_VERSION)
        self.baud = baud
        self.clock = clock
        self.claw_ids = tuple(claw_ids)
        self.valve_id = valve_id
        self.ids = self.claw_ids + (valve_id,)
        self._reader = None

    # ---- connection -------------------------------------------------------------------------------------
    def open(self) -> None:
        name = self.port.getPortName()
        try:
            opened = self.port.openPort()
        except Exception as e:  # noqa: BLE001 - pyserial raises SerialException, OSError, ...
            raise BusError(f"cannot open port {name}: {e}") from None
        if not opened or not self.port.setBaudRate(self.baud):
            raise BusError(f"cannot open port {name} at {self.baud} baud")
        missing = [i for i in self.ids if not self.ping(i)]
        if missing:
            raise BusError(f"no answer from servo(s) {', '.join(map(str, missing))} on {name} at {self.baud} "
                           "baud (check power, wiring, IDs and baud rate)")
        self._reader = GroupSyncRead(self.port, self.ph, cal.STATE_ADDR, cal.STATE_LEN)
        for i in self.ids:
            self._reader.addParam(i)

    def close(self) -> None:
        try:
            self.port.closePort()
        except Exception:  # noqa: BLE001 - closing is best effort
            pass

    def ping(self, dxl_id: int) -> bool:
        _, result, error = self.ph.ping(self.port, dxl_id)
        return result == COMM_SUCCESS and error == 0

    def _check(self, what: str, dxl_id: int, result: int, error: int = 0) -> None:
        if result != COMM_SUCCESS:
            raise BusError(f"{what} servo {dxl_id}: {self.ph.getTxRxResult(result)}")
        if error:
            raise BusError(f"{what} servo {dxl_id}: {self.ph.getRxPacketError(error)} (error 0x{error:02x})")

    # ---- registers --------------------------------------------------------------------------------------
    def read1(self, dxl_id: int, addr: int) -> int:
        value, result, error = self.ph.read1ByteTxRx(self.port, dxl_id, addr)
        self._check(f"reading address {addr} of", dxl_id, result, error)
        return value

    def write1(self, dxl_id: int, addr: int, value: int) -> None:
        result, error = self.ph.write1ByteTxRx(self.port, dxl_id, addr, value)
        self._check(f"writing address {addr} of", dxl_id, result, error)

    def read4(self, dxl_id: int, addr: int) -> int:
        value, result, error = self.ph.read4ByteTxRx(self.port, dxl_id, addr)
        self._check(f"reading address {addr} of", dxl_id, result, error)
        return cal.to_signed(value, 4)

    def configure(self) -> None:
        """Torque off everywhere, then position control mode on every servo (written only if different)."""
        self.set_torque(self.ids, False)
        for i in self.ids:
            if self.read1(i, cal.ADDR_OPERATING_MODE) != cal.POSITION_CONTROL_MODE:
                self.write1(i, cal.ADDR_OPERATING_MODE, cal.POSITION_CONTROL_MODE)

    def set_torque(self, ids, on: bool) -> None:
        for i in ids:
            self.write1(i, cal.ADDR_TORQUE_ENABLE, 1 if on else 0)

    def torque_enabled(self, dxl_id: int) -> bool:
        return self.read1(dxl_id, cal.ADDR_TORQUE_ENABLE) == 1

    def disable_torque(self) -> list[int]:
        """Torque off on every servo; never raises. Returns the IDs that did not confirm."""
        failed = []
        try:
            w = GroupSyncWrite(self.port, self.ph, cal.ADDR_TORQUE_ENABLE, 1)
            for i in self.ids:
                w.addParam(i, [0])
            w.txPacket()
        except Exception:  # noqa: BLE001 - keep going to the per-servo writes
            self.port.is_using = False
        for i in self.ids:
            try:
                result, error = self.ph.write1ByteTxRx(self.port, i, cal.ADDR_TORQUE_ENABLE, 0)
                if result != COMM_SUCCESS:
                    failed.append(i)
            except Exception:  # noqa: BLE001 - a dead port must not stop the others being tried
                self.port.is_using = False
                failed.append(i)
        return failed

    # ---- the 10 Hz loop's two transfers -----------------------------------------------------------------
    def read_state(self) -> RobotState:
        if self._reader is None:
            raise BusError("the bus is not open")
        t = self.clock.now() if self.clock is not None else 0.0
        result = self._reader.txRxPacket()
        if result != COMM_SUCCESS:
            self.port.is_using = False
            silent = [i for i in self.ids if not self.ping(i)]
            where = f"; no answer from servo(s) {', '.join(map(str, silent))}" if silent else ""
            raise BusError(f"sync read of present current/velocity/position: {self.ph.getTxRxResult(result)}"
                           + where)
        pos, vel, cur = [], [], []
        for i in self.ids:
            if not self._reader.isAvailable(i, cal.STATE_ADDR, cal.STATE_LEN):
                raise BusError(f"sync read: no data from servo {i}")
            cur.append(cal.to_signed(self._reader.getData(i, cal.ADDR_PRESENT_CURRENT, 2), 2))
            vel.append(cal.to_signed(self._reader.getData(i, cal.ADDR_PRESENT_VELOCITY, 4), 4))
            pos.append(cal.to_signed(self._reader.getData(i, cal.ADDR_PRESENT_POSITION, 4), 4))
        angles = cal.ticks_to_rad(pos, self.ids)
        speeds = cal.vel_ticks_to_rad_s(vel)
        amps = cal.current_ticks_to_amp(cur)
        return RobotState(t=t, q=angles[:-1], qd=speeds[:-1], current=amps[:-1], valve=float(angles[-1]),
                          valve_vel=float(speeds[-1]))

    def write_goals(self, ids, angles) -> None:
        # Goal ticks 0..4095 and IDs <= 252 never form the byte run FF FF FD, so these packets never need
        # byte stuffing (the SDK 4.1.0's txPacket drops the stuffed copy addStuffing returns).
        ticks = cal.rad_to_ticks(angles, ids)
        bad = [(i, t) for i, t in zip(ids, ticks) if not cal.GOAL_TICK_MIN <= t <= cal.GOAL_TICK_MAX]
        if bad:
            raise BusError(f"goal position out of the servo range for servo(s) {bad}")
        w = GroupSyncWrite(self.port, self.ph, cal.ADDR_GOAL_POSITION, 4)
        for i, t in zip(ids, ticks):
            w.addParam(i, cal.le_bytes(int(t), 4))
        result = w.txPacket()
        if result != COMM_SUCCESS:
            raise BusError(f"sync write of goal positions: {self.ph.getTxRxResult(result)}")

    def write_claw_goals(self, angles) -> None:
        self.write_goals(self.claw_ids, np.asarray(angles, np.float64))

    def write_valve_goal(self, angle: float) -> None:
        self.write_goals((self.valve_id,), np.array([angle], np.float64))
