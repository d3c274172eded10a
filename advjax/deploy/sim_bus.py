"""A simulated Dynamixel bus: ten Protocol 2.0 servos backed by MuJoCo C physics of the claw and valve.

`SimPortHandler` stands where the SDK's serial `PortHandler` stands: the SDK's packet handler writes
instruction packets into it and reads status packets back, so the deploy code runs unchanged, byte for
byte, against it. `SimDClaw` holds the servos' control tables and the physics (the `faithful` profile of
DClawTurnFixed: 2.5 ms steps). Physics advances lazily to the clock's time whenever a packet arrives, so
with a `VirtualClock` a 0.1 s tick is exactly 40 physics steps and a whole episode runs in milliseconds.

Servo model: claw servos with torque on are the MJCF's position actuators (kp = 2 N m/rad) tracking the
goal position; with torque off they are limp. The valve has no actuator in the MJCF; its servo (ID 50),
when torque is on, applies a bounded PD torque towards its goal. Present current is the actuator torque
over a nominal torque constant.

Sim-to-real rehearsal options (`SimOptions`): `write_latency` (seconds before a written goal position
reaches the physics), `read_latency` (present values are that old: stale reads) and `position_noise`
(Gaussian noise in rad on every present position read). Faults for tests: `silent_ids` (servos that stop
answering) and `valve_motor_dead` (the valve servo produces no torque).
"""

from __future__ import annotations

import bisect
import collections
import dataclasses
import math

import mujoco
import numpy as np
from dynamixel_sdk import PortHandler

from advjax.deploy import calibration as cal
from advjax.deploy import protocol as pr
from envs.core import apply_profile
from envs.dclaw import CLAW_JOINTS, PROFILES, RESET_POSE, XML_PATH

SIM_MODEL_NUMBER = 1020  # the model number the simulated servos report on ping
SIM_FIRMWARE = 45
TORQUE_PER_AMP = 1.5  # N m/A: nominal torque constant for the simulated present current
VALVE_KP, VALVE_KD, VALVE_MAX_TORQUE = 1.0, 0.05, 0.3  # the simulated valve servo (N m/rad, N m s/rad, N m)
TEMPERATURE_C = 35
MOVING_THRESHOLD = 0.05  # rad/s

_ADDR_ID, _ADDR_BAUD = 7, 8
_ADDR_MAX_POS, _ADDR_MIN_POS = 48, 52
_ADDR_HW_ERROR = 70
_BAUD_CODES = {9600: 0, 57600: 1, 115200: 2, 1_000_000: 3, 2_000_000: 4, 3_000_000: 5, 4_000_000: 6}
_WRITABLE = [(cal.ADDR_OPERATING_MODE, 1), (_ADDR_MAX_POS, 8), (cal.ADDR_TORQUE_ENABLE, 122 - 64)]
_PRESENT = (120, 147)  # the read-only block refreshed from physics before a read


@dataclasses.dataclass
class SimOptions:
    """Options of the simulated bus."""

    write_latency: float = 0.0  # s from a written goal position to the physics using it
    read_latency: float = 0.0  # s: present position/velocity/current are this old (stale reads)
    position_noise: float = 0.0  # rad: std of Gaussian noise added to each present position read
    valve_start: float | None = None  # initial valve angle in rad; None: uniform in [-pi, pi) from seed
    claw_start: tuple | None = None  # initial claw angles [9]; None: the reset pose
    seed: int = 0
    baud_rate: int = cal.BAUD_RATE  # the servos' baud rate; a port at another rate hears nothing

    def __post_init__(self):
        for name in ("write_latency", "read_latency", "position_noise"):
            v = getattr(self, name)
            if not (math.isfinite(v) and v >= 0):
                raise ValueError(f"simulated bus: {name} must be finite and >= 0, got {v}")


class _Servo:
    def __init__(self, dxl_id: int, kind: str, index: int, baud_rate: int):
        self.id, self.kind, self.index = dxl_id, kind, index
        t = bytearray(256)
        t[0:2] = cal.le_bytes(SIM_MODEL_NUMBER, 2)
        t[6] = SIM_FIRMWARE
        t[_ADDR_ID] = dxl_id
        t[_ADDR_BAUD] = _BAUD_CODES.get(baud_rate, 3)
        t[cal.ADDR_OPERATING_MODE] = cal.POSITION_CONTROL_MODE
        t[_ADDR_MAX_POS:_ADDR_MAX_POS + 4] = cal.le_bytes(cal.GOAL_TICK_MAX, 4)
        t[_ADDR_MIN_POS:_ADDR_MIN_POS + 4] = cal.le_bytes(cal.GOAL_TICK_MIN, 4)
        self.table = t

    def get(self, addr: int, n: int, signed: bool = False) -> int:
        v = int.from_bytes(self.table[addr:addr + n], "little")
        return cal.to_signed(v, n) if signed else v

    def set(self, addr: int, n: int, value: int) -> None:
        self.table[addr:addr + n] = cal.le_bytes(value, n)

    @property
    def torque(self) -> bool:
        return self.table[cal.ADDR_TORQUE_ENABLE] == 1

    @property
    def position_mode(self) -> bool:
        return self.table[cal.ADDR_OPERATING_MODE] == cal.POSITION_CONTROL_MODE


class SimDClaw:
    """The simulated robot: servo control tables plus MuJoCo physics, advanced to `clock.now()`."""

    def __init__(self, clock, options: SimOptions | None = None):
        self.clock = clock
        self.options = options or SimOptions()
        o = self.options
        self.rng = np.random.default_rng(o.seed)
        m = apply_profile(mujoco.MjModel.from_xml_path(XML_PATH), PROFILES["faithful"])
        self.model, self.data = m, mujoco.MjData(m)
        self.dt = float(m.opt.timestep)
        jnt = [m.joint(n).id for n in CLAW_JOINTS]
        self.claw_qpos = np.array([m.jnt_qposadr[j] for j in jnt])
        self.claw_dof = np.array([m.jnt_dofadr[j] for j in jnt])
        self.claw_act = np.array([m.actuator(n).id for n in CLAW_JOINTS])
        valve = m.joint("valve").id
        self.valve_qpos, self.valve_dof = int(m.jnt_qposadr[valve]), int(m.jnt_dofadr[valve])
        self._kp = m.actuator_gainprm[self.claw_act, 0].copy()
        self.servos = {i: _Servo(i, "claw", k, o.baud_rate) for k, i in enumerate(cal.CLAW_IDS)}
        self.servos[cal.VALVE_ID] = _Servo(cal.VALVE_ID, "valve", 0, o.baud_rate)
        self.silent_ids: set[int] = set()
        self.valve_motor_dead = False
        self.instructions: list[tuple[int, int]] = []  # (instruction, id) of every packet heard
        self._valve_goal = 0.0
        self._valve_torque = 0.0
        self._pending: list = []  # sorted (effective time, sequence, servo index or -1 for the valve, angle)
        self._seq = 0
        self._history: collections.deque = collections.deque()  # (time, qpos, qvel, act force, valve torque)
        self._t0 = clock.now()
        self._steps = 0
        claw = RESET_POSE if o.claw_start is None else np.asarray(o.claw_start, np.float64)
        valve_start = self.rng.uniform(-math.pi, math.pi) if o.valve_start is None else o.valve_start
        for k in range(9):
            self._apply_torque(k, False)
        self.set_state(claw, valve_start)

    # ---- physics ----------------------------------------------------------------------------------------
    @property
    def time(self) -> float:
        """Simulated time in seconds since the bus was built (a multiple of the physics step)."""
        return self._steps * self.dt

    def set_state(self, claw_angles, valve_angle: float) -> None:
        """Puts the claw and valve at the given angles, at rest (a test's or an operator's hand)."""
        d = self.data
        d.qpos[self.claw_qpos] = claw_angles
        d.qpos[self.valve_qpos] = valve_angle
        d.qvel[:] = 0.0
        mujoco.mj_forward(self.model, d)
        self._history.clear()
        self._record()

    def set_valve(self, angle: float) -> None:
        self.set_state(self.data.qpos[self.claw_qpos].copy(), angle)

    @property
    def claw_angles(self) -> np.ndarray:
        return self.data.qpos[self.claw_qpos].copy()

    @property
    def valve_angle(self) -> float:
        return float(self.data.qpos[self.valve_qpos])

    def torque_on(self, dxl_id: int) -> bool:
        return self.servos[dxl_id].torque

    def _apply_torque(self, k: int, on: bool) -> None:
        a = self.claw_act[k]
        self.model.actuator_gainprm[a, 0] = self._kp[k] if on else 0.0
        self.model.actuator_biasprm[a, 1] = -self._kp[k] if on else 0.0

    def _record(self) -> None:
        d = self.data
        self._history.append((self.time, d.qpos.copy(), d.qvel.copy(), d.actuator_force.copy(),
                              self._valve_torque))
        keep = int(math.ceil(self.options.read_latency / self.dt)) + 2
        while len(self._history) > keep:
            self._history.popleft()

    def advance(self) -> None:
        """Steps the physics up to the clock's present time."""
        target = int(math.floor((self.clock.now() - self._t0) / self.dt + 1e-6))
        d, m = self.data, self.model
        valve = self.servos[cal.VALVE_ID]
        while self._steps < target:
            self.advance_pending()
            if valve.torque and valve.position_mode and not self.valve_motor_dead:
                q, qd = d.qpos[self.valve_qpos], d.qvel[self.valve_dof]
                tau = VALVE_KP * (self._valve_goal - q) - VALVE_KD * qd
                self._valve_torque = float(np.clip(tau, -VALVE_MAX_TORQUE, VALVE_MAX_TORQUE))
            else:
                self._valve_torque = 0.0
            d.qfrc_applied[self.valve_dof] = self._valve_torque
            mujoco.mj_step(m, d)
            self._steps += 1
            self._record()

    def _present(self):
        """(qpos, qvel, actuator force, valve torque) as the sensors report them now (maybe stale)."""
        lag = self.options.read_latency
        if lag <= 0:
            return self._history[-1][1:]
        when = self.time - lag
        chosen = self._history[0]
        for h in self._history:
            if h[0] <= when + 1e-9:
                chosen = h
        return chosen[1:]

    def _refresh(self, servo: _Servo) -> None:
        qpos, qvel, force, valve_tau = self._present()
        if servo.kind == "claw":
            k = servo.index
            q, qd, tau = qpos[self.claw_qpos[k]], qvel[self.claw_dof[k]], force[self.claw_act[k]]
        else:
            q, qd, tau = qpos[self.valve_qpos], qvel[self.valve_dof], valve_tau
        if self.options.position_noise > 0:
            q = q + self.rng.normal(0.0, self.options.position_noise)
        servo.set(cal.ADDR_PRESENT_POSITION, 4, int(cal.rad_to_ticks(q, [servo.id])[0]))
        servo.set(cal.ADDR_PRESENT_VELOCITY, 4, int(cal.rad_s_to_vel_ticks(qd)))
        servo.set(cal.ADDR_PRESENT_CURRENT, 2, int(cal.amp_to_current_ticks(tau / TORQUE_PER_AMP)))
        servo.table[cal.ADDR_MOVING] = int(abs(qd) > MOVING_THRESHOLD)
        servo.table[cal.ADDR_PRESENT_TEMPERATURE] = TEMPERATURE_C

    # ---- control table access (what a servo does with an instruction) ------------------------------------
    def read(self, servo: _Servo, addr: int, n: int) -> tuple[int, bytes]:
        if n < 1 or addr + n > len(servo.table):
            return pr.ERR_DATA_LENGTH, b""
        if addr < _PRESENT[1] and addr + n > _PRESENT[0]:
            self._refresh(servo)
        return pr.ERR_NONE, bytes(servo.table[addr:addr + n])

    def write(self, servo: _Servo, addr: int, data: bytes) -> int:
        n = len(data)
        if not any(lo <= addr and addr + n <= lo + size for lo, size in _WRITABLE):
            return pr.ERR_ACCESS
        if addr < cal.EEPROM_END and servo.torque:
            return pr.ERR_ACCESS  # EEPROM is locked while torque is on
        if addr <= cal.ADDR_TORQUE_ENABLE < addr + n:
            torque = data[cal.ADDR_TORQUE_ENABLE - addr]
            if torque not in (0, 1):
                return pr.ERR_DATA_RANGE
        if addr <= cal.ADDR_GOAL_POSITION and cal.ADDR_GOAL_POSITION + 4 <= addr + n:
            off = cal.ADDR_GOAL_POSITION - addr
            goal = cal.to_signed(int.from_bytes(data[off:off + 4], "little"), 4)
            if not servo.get(_ADDR_MIN_POS, 4, True) <= goal <= servo.get(_ADDR_MAX_POS, 4, True):
                return pr.ERR_DATA_LIMIT
        was_on = servo.torque
        servo.table[addr:addr + n] = data
        if servo.torque != was_on:
            self._torque_changed(servo)
        if addr <= cal.ADDR_GOAL_POSITION and cal.ADDR_GOAL_POSITION + 4 <= addr + n:
            self._goal_written(servo)
        return pr.ERR_NONE

    def _torque_changed(self, servo: _Servo) -> None:
        if servo.torque:  # a servo holds where it really is (not a stale or noisy reading) when torque comes on
            q = self.data.qpos[self.claw_qpos[servo.index] if servo.kind == "claw" else self.valve_qpos]
            servo.set(cal.ADDR_GOAL_POSITION, 4, int(cal.rad_to_ticks(q, [servo.id])[0]))
            self._goal_written(servo, immediate=True)
        if servo.kind == "claw":
            self._apply_torque(servo.index, servo.torque and servo.position_mode)
        mujoco.mj_forward(self.model, self.data)  # present current reflects the change at once
        self._history[-1] = self._history[-1][:3] + (self.data.actuator_force.copy(), self._valve_torque)

    def _goal_written(self, servo: _Servo, immediate: bool = False) -> None:
        angle = float(cal.ticks_to_rad(servo.get(cal.ADDR_GOAL_POSITION, 4, True), [servo.id])[0])
        k = servo.index if servo.kind == "claw" else -1
        lag = 0.0 if immediate else self.options.write_latency
        self._seq += 1
        bisect.insort(self._pending, (self.time + lag, self._seq, k, angle))
        self.advance_pending()

    def advance_pending(self) -> None:
        """Applies goals that are due now (those written with no latency)."""
        d = self.data
        while self._pending and self._pending[0][0] <= self.time + 1e-9:
            _, _, k, angle = self._pending.pop(0)
            if k < 0:
                self._valve_goal = angle
            else:
                d.ctrl[self.claw_act[k]] = angle

    # ---- packets ----------------------------------------------------------------------------------------
    def handle(self, packet: pr.Packet) -> bytes:
        """The status packets the servos send back for one instruction packet."""
        self.advance()
        self.instructions.append((packet.instruction, packet.dxl_id))
        unicast = packet.dxl_id in self.servos and packet.dxl_id not in self.silent_ids
        if not packet.crc_ok:
            return pr.build_status(packet.dxl_id, pr.ERR_CRC) if unicast else b""
        p, inst = packet.params, packet.instruction
        live = [s for i, s in sorted(self.servos.items()) if i not in self.silent_ids]
        if packet.dxl_id == pr.BROADCAST_ID:
            if inst == pr.INST_PING:
                return b"".join(self._ping_reply(s) for s in live)
            if inst == pr.INST_SYNC_READ and len(p) >= 4:
                addr, n = p[0] | p[1] << 8, p[2] | p[3] << 8
                out = []
                for dxl_id in p[4:]:
                    s = self.servos.get(dxl_id)
                    if s is not None and dxl_id not in self.silent_ids:
                        err, data = self.read(s, addr, n)
                        out.append(pr.build_status(dxl_id, err, data))
                return b"".join(out)
            if inst == pr.INST_SYNC_WRITE and len(p) >= 4:
                addr, n = p[0] | p[1] << 8, p[2] | p[3] << 8
                for j in range(4, len(p) - n + 1, n + 1):
                    s = self.servos.get(p[j])
                    if s is not None and p[j] not in self.silent_ids:
                        self.write(s, addr, p[j + 1:j + 1 + n])
                return b""
            if inst == pr.INST_BULK_READ:
                out = []
                for j in range(0, len(p) - 4, 5):
                    dxl_id, addr, n = p[j], p[j + 1] | p[j + 2] << 8, p[j + 3] | p[j + 4] << 8
                    s = self.servos.get(dxl_id)
                    if s is not None and dxl_id not in self.silent_ids:
                        err, data = self.read(s, addr, n)
                        out.append(pr.build_status(dxl_id, err, data))
                return b"".join(out)
            if inst == pr.INST_BULK_WRITE:
                j = 0
                while j + 5 <= len(p):
                    dxl_id, addr, n = p[j], p[j + 1] | p[j + 2] << 8, p[j + 3] | p[j + 4] << 8
                    s = self.servos.get(dxl_id)
                    if s is not None and dxl_id not in self.silent_ids:
                        self.write(s, addr, p[j + 5:j + 5 + n])
                    j += 5 + n
                return b""
            if inst == pr.INST_WRITE and len(p) >= 2:
                for s in live:
                    self.write(s, p[0] | p[1] << 8, p[2:])
            return b""
        if not unicast:
            return b""
        s = self.servos[packet.dxl_id]
        if inst == pr.INST_PING:
            return self._ping_reply(s)
        if inst == pr.INST_READ and len(p) == 4:
            err, data = self.read(s, p[0] | p[1] << 8, p[2] | p[3] << 8)
            return pr.build_status(s.id, err, data)
        if inst == pr.INST_WRITE and len(p) >= 3:
            return pr.build_status(s.id, self.write(s, p[0] | p[1] << 8, p[2:]))
        if inst == pr.INST_REBOOT:
            if s.torque:
                s.table[cal.ADDR_TORQUE_ENABLE] = 0
                self._torque_changed(s)
            return pr.build_status(s.id)
        return pr.build_status(s.id, pr.ERR_INSTRUCTION)

    def _ping_reply(self, s: _Servo) -> bytes:
        return pr.build_status(s.id, pr.ERR_NONE, bytes(s.table[0:2]) + bytes([s.table[6]]))


class SimPortHandler(PortHandler):
    """The SDK's port interface over `SimDClaw` instead of a serial device.

    Status packets are answered as soon as the instruction is written, so a read that finds nothing left
    has timed out (no device answered), and no call ever waits on wall time.
    """

    def __init__(self, sim: SimDClaw, port_name: str = "sim"):
        super().__init__(port_name)
        self.sim = sim
        self._heard = bytearray()  # bytes written, not yet parsed into packets
        self._rx = bytearray()  # status bytes waiting to be read
        self.written: list[bytes] = []  # every write, for tests
        self.replies: list[bytes] = []  # every non-empty answer, for tests

    def openPort(self):
        return self.setBaudRate(self.baudrate)

    def closePort(self):
        self.is_open = False

    def clearPort(self):
        self._rx.clear()

    def setBaudRate(self, baudrate):
        if self.getCFlagBaud(baudrate) <= 0:
            return False
        self.baudrate = baudrate
        self.tx_time_per_byte = (1000.0 / baudrate) * 10.0
        self.is_open = True
        return True

    def setupPort(self, cflag_baud):
        return self.setBaudRate(cflag_baud)

    def getBytesAvailable(self):
        return len(self._rx)

    def readPort(self, length):
        out = bytes(self._rx[:length])
        del self._rx[:length]
        return out

    def writePort(self, packet):
        if not self.is_open:
            return 0
        raw = bytes(packet)
        self.written.append(raw)
        if self.baudrate != self.sim.options.baud_rate:
            return len(raw)  # the servos hear noise at a wrong baud rate
        self._heard.extend(raw)
        for p in pr.parse_packets(self._heard):
            reply = self.sim.handle(p)
            if reply:
                self.replies.append(reply)
                self._rx.extend(reply)
        return len(raw)

    def isPacketTimeout(self):
        if self._rx:
            return False
        self.packet_timeout = 0
        return True
