"""advjax.deploy: calibration, Protocol 2.0 packets through the real SDK against the simulated bus, the
10 Hz loop end to end, safety stops, torque-off on errors, the scripted reset, disturbances, latency and
the NumPy observation/reward against the env."""

import builtins
import json
import math
import os
import subprocess
import sys
import types

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
import pytest
from dynamixel_sdk import (COMM_RX_TIMEOUT, COMM_SUCCESS, GroupBulkRead, GroupSyncRead, GroupSyncWrite,
                           PacketHandler)

import envs
from advjax.training import disturbance as jax_disturbance
from advjax.deploy import calibration as cal
from advjax.deploy import plot, protocol, task
from advjax.deploy.__main__ import DISTURBANCES, main
from advjax.deploy.bus import BusError, DClawBus
from advjax.deploy.clock import VirtualClock
from advjax.deploy.reset import ResetConfig, ResetFailed, scripted_reset
from advjax.deploy.runner import Deployment, JsonlLog, summarize
from advjax.deploy.safety import SafetyLimits, SafetyStop
from advjax.deploy.sim_bus import SIM_MODEL_NUMBER, SimDClaw, SimOptions, SimPortHandler
from advjax.agents.networks import Actor
from advjax.io.policy import export_policy, load_policy
from envs.core import apply_profile
from envs.dclaw import HALF_RANGE, PROFILES, RESET_POSE, XML_PATH, action_to_ctrl
from tests.helpers import ROOT

HOLD = RESET_POSE / HALF_RANGE  # the action whose targets are the reset pose


# ---- fixtures ---------------------------------------------------------------------------------------------
def _export(path, seed, task_name="DClawTurnFixed", role="protagonist"):
    params = Actor(9, (32, 32)).init(jax.random.key(seed), jnp.zeros((1, 21)))
    meta = {"task": task_name, "role": role, "physics": "fast", "alpha": 0.6, "disturbance_mode": "internal"}
    export_policy(str(path), jax.device_get(params), np.zeros(21), np.ones(21), meta)
    return str(path)


@pytest.fixture(scope="module")
def exports(tmp_path_factory):
    d = tmp_path_factory.mktemp("policies")
    return {"pro": _export(d / "pro.npz", 0), "adv": _export(d / "adv.npz", 1, role="adversary"),
            "other": _export(d / "other.npz", 2, task_name="PointReach")}


def make_robot(**options):
    clock = VirtualClock()
    options.setdefault("valve_start", 0.0)
    sim = SimDClaw(clock, SimOptions(**options))
    port = SimPortHandler(sim)
    bus = DClawBus(port, clock=clock)
    bus.open()
    bus.configure()
    return clock, sim, port, bus


class Scripted:
    """A policy that plays a fixed action sequence (optionally raising at one step)."""

    def __init__(self, actions, raise_at=None, on_call=None):
        self.actions, self.k, self.raise_at, self.on_call = np.asarray(actions), 0, raise_at, on_call

    def __call__(self, obs):
        if self.on_call is not None:
            self.on_call(self.k)
        if self.raise_at is not None and self.k == self.raise_at:
            raise RuntimeError("policy failure")
        a = self.actions[min(self.k, len(self.actions) - 1)]
        self.k += 1
        return a


def open_loop_actions(n=40, seed=0):
    rng = np.random.default_rng(seed)
    return np.clip(HOLD + 0.6 * rng.uniform(-1, 1, (n, 9)), -1, 1)


def all_torque_off(sim):
    return not any(sim.torque_on(i) for i in cal.ALL_IDS)


# ---- calibration ------------------------------------------------------------------------------------------
def test_calibration_known_values_and_round_trip():
    assert cal.ticks_to_rad([2048], [11])[0] == pytest.approx(0.0)  # middle joint: offset -pi
    assert cal.ticks_to_rad([1024], [10])[0] == pytest.approx(0.0)  # top joint: offset -pi/2
    assert cal.ticks_to_rad([2048], [20])[0] == pytest.approx(math.pi / 2)
    assert cal.ticks_to_rad([0], [32])[0] == pytest.approx(-math.pi)
    assert cal.ticks_to_rad([2048], [cal.VALVE_ID])[0] == pytest.approx(0.0)
    assert cal.rad_to_ticks(RESET_POSE).tolist() == [1024, 1365, 2731] * 3
    ticks = np.random.default_rng(0).integers(0, 4096, (50, 9))
    for t in ticks:
        assert np.array_equal(cal.rad_to_ticks(cal.ticks_to_rad(t)), t)
    angles = np.random.default_rng(1).uniform(-1.5, 1.5, (50, 9))
    for a in angles:
        assert np.max(np.abs(cal.ticks_to_rad(cal.rad_to_ticks(a)) - a)) <= cal.RAD_PER_TICK / 2 + 1e-12
    assert cal.vel_ticks_to_rad_s(100) == pytest.approx(100 * 0.229 * 2 * math.pi / 60)
    assert cal.rad_s_to_vel_ticks(cal.vel_ticks_to_rad_s(-37)) == -37
    assert cal.amp_to_current_ticks(cal.current_ticks_to_amp(-123)) == -123
    assert cal.to_signed(0xFFFFFFFF, 4) == -1 and cal.to_signed(0x8000, 2) == -32768
    assert cal.le_bytes(-2, 4) == [0xFE, 0xFF, 0xFF, 0xFF]
    with pytest.raises(ValueError):
        cal.offset_of(13)


# ---- protocol ---------------------------------------------------------------------------------------------
def test_crc_and_packets_match_protocol_and_sdk():
    ping = bytes.fromhex("FF FF FD 00 01 03 00 01 19 4E")
    assert protocol.crc16(ping[:-2]) == 0x4E19
    assert protocol.build_packet(1, protocol.INST_PING) == ping
    ph = PacketHandler(2.0)
    rng = np.random.default_rng(0)
    for _ in range(100):  # CRC and byte stuffing against the SDK's own implementation
        data = [int(b) for b in rng.choice([0xFF, 0xFD, 0x00, 0x55, 0x07], rng.integers(0, 24))]
        assert protocol.crc16(data) == ph.updateCRC(0, data, len(data))
        tx = [0] * (len(data) + 48)
        tx[4], tx[5], tx[6], tx[7] = 3, (len(data) + 3) & 0xFF, 0, protocol.INST_WRITE
        tx[8:8 + len(data)] = data
        tx = ph.addStuffing(tx)
        total = (tx[5] | tx[6] << 8) + 7
        tx[0:4] = [0xFF, 0xFF, 0xFD, 0x00]
        crc = ph.updateCRC(0, tx, total - 2)
        tx[total - 2], tx[total - 1] = crc & 0xFF, crc >> 8
        packet = protocol.build_packet(3, protocol.INST_WRITE, bytes(data))
        assert packet == bytes(tx[:total])
        buf = bytearray(b"\x00\xff" + packet + packet[:6])  # junk before, a partial packet after
        (parsed,) = protocol.parse_packets(buf)
        assert parsed.crc_ok and parsed.params == bytes(data) and parsed.dxl_id == 3
        assert bytes(buf) == packet[:6]
    bad = bytearray(ping[:-1] + b"\x00")
    assert not protocol.parse_packets(bad)[0].crc_ok


def test_sdk_ping_read_write_against_simulated_port():
    clock = VirtualClock()
    sim = SimDClaw(clock, SimOptions(valve_start=0.5))
    port = SimPortHandler(sim)
    ph = PacketHandler(2.0)
    assert port.openPort()
    model, result, error = ph.ping(port, 10)
    assert (model, result, error) == (SIM_MODEL_NUMBER, COMM_SUCCESS, 0)
    assert port.written[-1] == protocol.build_packet(10, protocol.INST_PING)
    _, result, _ = ph.ping(port, 1)  # no servo with ID 1
    assert result == COMM_RX_TIMEOUT
    ticks, result, error = ph.read4ByteTxRx(port, 50, cal.ADDR_PRESENT_POSITION)
    assert result == COMM_SUCCESS and error == 0 and ticks == cal.rad_to_ticks([0.5], [50])[0]
    ticks, _, _ = ph.read4ByteTxRx(port, 12, cal.ADDR_PRESENT_POSITION)
    assert cal.ticks_to_rad([ticks], [12])[0] == pytest.approx(RESET_POSE[2], abs=cal.RAD_PER_TICK)
    assert ph.write1ByteTxRx(port, 11, cal.ADDR_TORQUE_ENABLE, 1) == (COMM_SUCCESS, 0)
    assert ph.read1ByteTxRx(port, 11, cal.ADDR_TORQUE_ENABLE)[0] == 1 and sim.torque_on(11)
    # EEPROM is locked with torque on; goals outside 0..4095 are refused; torque values must be 0/1
    assert ph.write1ByteTxRx(port, 11, cal.ADDR_OPERATING_MODE, 3)[1] == protocol.ERR_ACCESS
    assert ph.write4ByteTxRx(port, 11, cal.ADDR_GOAL_POSITION, 5000)[1] == protocol.ERR_DATA_LIMIT
    assert ph.write1ByteTxRx(port, 11, cal.ADDR_TORQUE_ENABLE, 7)[1] == protocol.ERR_DATA_RANGE
    assert ph.write4ByteTxRx(port, 11, cal.ADDR_PRESENT_POSITION, 1)[1] == protocol.ERR_ACCESS
    # a value whose bytes are FF FF FD: the servo's reply is stuffed and the SDK unstuffs it
    assert ph.write4ByteTxRx(port, 11, cal.ADDR_PROFILE_VELOCITY, 0x00FDFFFF) == (COMM_SUCCESS, 0)
    assert ph.read4ByteTxRx(port, 11, cal.ADDR_PROFILE_VELOCITY)[:2] == (0x00FDFFFF, COMM_SUCCESS)
    assert b"\xff\xff\xfd\xfd" in port.replies[-1]
    # a port at the wrong baud rate hears nothing
    port.setBaudRate(57600)
    assert ph.ping(port, 10)[1] == COMM_RX_TIMEOUT


def test_sdk_sync_read_sync_write_and_bulk_read():
    clock = VirtualClock()
    sim = SimDClaw(clock, SimOptions(valve_start=-1.0))
    port = SimPortHandler(sim)
    port.openPort()
    ph = PacketHandler(2.0)
    reader = GroupSyncRead(port, ph, cal.ADDR_PRESENT_POSITION, 4)
    for i in cal.ALL_IDS:
        assert reader.addParam(i)
    assert reader.txRxPacket() == COMM_SUCCESS
    ticks = [cal.to_signed(reader.getData(i, cal.ADDR_PRESENT_POSITION, 4), 4) for i in cal.ALL_IDS]
    expected = cal.rad_to_ticks(np.append(sim.claw_angles, sim.valve_angle), cal.ALL_IDS)
    assert ticks == expected.tolist()
    torque = GroupSyncWrite(port, ph, cal.ADDR_TORQUE_ENABLE, 1)
    for i in cal.CLAW_IDS:
        torque.addParam(i, [1])
    assert torque.txPacket() == COMM_SUCCESS
    assert all(sim.torque_on(i) for i in cal.CLAW_IDS) and not sim.torque_on(50)
    goal = RESET_POSE + np.array([0.1, -0.1, 0.1] * 3)
    writer = GroupSyncWrite(port, ph, cal.ADDR_GOAL_POSITION, 4)
    for i, t in zip(cal.CLAW_IDS, cal.rad_to_ticks(goal)):
        writer.addParam(i, cal.le_bytes(int(t), 4))
    assert writer.txPacket() == COMM_SUCCESS
    goals = [ph.read4ByteTxRx(port, i, cal.ADDR_GOAL_POSITION)[0] for i in cal.CLAW_IDS]
    assert goals == cal.rad_to_ticks(goal).tolist()
    clock.sleep(1.0)
    bulk = GroupBulkRead(port, ph)
    assert bulk.addParam(10, cal.ADDR_PRESENT_POSITION, 4) and bulk.addParam(50, cal.ADDR_TORQUE_ENABLE, 1)
    assert bulk.txRxPacket() == COMM_SUCCESS
    assert sim.time == pytest.approx(1.0)  # physics caught up with the clock when the packet arrived
    q10 = cal.ticks_to_rad([cal.to_signed(bulk.getData(10, cal.ADDR_PRESENT_POSITION, 4), 4)], [10])[0]
    assert q10 == pytest.approx(goal[0], abs=0.02) and bulk.getData(50, cal.ADDR_TORQUE_ENABLE, 1) == 0
    assert np.max(np.abs(sim.claw_angles - goal)) < 0.06  # the servos tracked the goals (gravity sag)


def test_bus_reports_missing_servo_and_disables_torque_best_effort():
    clock = VirtualClock()
    sim = SimDClaw(clock, SimOptions(valve_start=0.0))
    sim.silent_ids.add(21)
    bus = DClawBus(SimPortHandler(sim), clock=clock)
    with pytest.raises(BusError, match="21"):
        bus.open()
    sim.silent_ids.clear()
    bus.open()
    bus.set_torque(cal.ALL_IDS, True)
    sim.silent_ids.add(21)
    assert bus.disable_torque() == [21]
    assert not any(sim.torque_on(i) for i in cal.ALL_IDS if i != 21)


# ---- observation, reward, disturbance ---------------------------------------------------------------------
def test_numpy_observation_and_reward_match_env():
    env = envs.make("DClawTurnFixed", physics="faithful")
    m = apply_profile(mujoco.MjModel.from_xml_path(XML_PATH), PROFILES["faithful"])
    d = mujoco.MjData(m)
    d.qpos[:9] = RESET_POSE
    d.ctrl[:] = RESET_POSE
    mujoco.mj_forward(m, d)
    as_data = lambda: types.SimpleNamespace(qpos=jnp.asarray(d.qpos, jnp.float32),  # noqa: E731
                                            qvel=jnp.asarray(d.qvel, jnp.float32))
    last, success = np.zeros(9), False
    np.testing.assert_allclose(task.observe(d.qpos[:9], d.qpos[9], last), np.asarray(env._observe(as_data(), last)),
                               atol=1e-6)
    rng = np.random.default_rng(0)
    for k in range(8):
        a = np.clip(rng.uniform(-1, 1, 9), -1, 1)
        d.ctrl[:] = action_to_ctrl(d.qpos[:9].copy(), a, xp=np)
        for _ in range(40):
            mujoco.mj_step(m, d)
        if k == 5:
            d.qpos[9] = math.pi - 0.05  # put the valve inside the success zone once
            mujoco.mj_forward(m, d)
        ref_obs = np.asarray(env._observe(as_data(), jnp.asarray(a, jnp.float32)))
        ref_m = {key: float(v) for key, v in env._metrics(as_data(), jnp.asarray(success)).items()}
        mine = task.metrics(d.qpos[:9], d.qvel[:9], d.qpos[9], success)
        np.testing.assert_allclose(task.observe(d.qpos[:9], d.qpos[9], a), ref_obs, atol=1e-4)
        for key, v in ref_m.items():
            assert mine[key] == pytest.approx(v, abs=1e-4), key
        ref_reward = sum(ref_m[t] for t in envs.dclaw.REWARD_TERMS)
        assert task.reward(mine) == pytest.approx(ref_reward, abs=1e-3)
        success = mine["success_once"] > 0
    assert success  # the success flags were exercised


def test_disturbance_is_injected_as_in_training(exports):
    adv = load_policy(exports["adv"])
    obs = np.random.default_rng(5).normal(size=(4, 21)).astype(np.float32)
    a_pro = np.random.default_rng(6).uniform(-1, 1, (4, 9))
    for source in ("zero", "random", "adversary"):  # alpha 0: executed == protagonist's (clipped) action
        d = task.Disturbance(source, 0.0, adv, np.random.default_rng(0))
        np.testing.assert_allclose(d.executed(a_pro, obs)[1], a_pro)
    d = task.Disturbance("random", 0.7, rng=np.random.default_rng(3))
    a_adv, a_exec = d.executed(a_pro, obs)
    np.testing.assert_allclose(a_adv, np.random.default_rng(3).uniform(-1, 1, (4, 9)))
    ref = np.asarray(jax_disturbance.combine("internal", jnp.asarray(a_pro, jnp.float32),
                                             jnp.asarray(a_adv, jnp.float32), 0.7))
    np.testing.assert_allclose(a_exec, ref, atol=1e-6)
    samples = task.Disturbance("random", 1.0, rng=np.random.default_rng(0)).adversary_action(np.zeros((4000, 21)))
    assert samples.min() >= -1 and samples.max() <= 1
    assert abs(samples.mean()) < 0.02 and samples.var() == pytest.approx(1 / 3, abs=0.02)
    det = task.Disturbance("adversary", 1.0, adv, deterministic=True)
    np.testing.assert_allclose(det.adversary_action(obs), adv(obs), atol=1e-6)
    sto = task.Disturbance("adversary", 1.0, adv, rng=np.random.default_rng(0))
    s1, s2 = sto.adversary_action(obs), sto.adversary_action(obs)
    assert not np.allclose(s1, s2) and np.all(np.abs(s1) <= 1)
    adv.log_std_head = None  # an old export: sampling falls back to the mean
    np.testing.assert_allclose(task.sample_policy(adv, obs, np.random.default_rng(0)), adv(obs), atol=1e-6)
    far = 50.0 * obs
    unclipped = adv(far)
    adv.obs_clip = 0.5  # an export with a clipped input: sampling sees the clipped input, as the mean does
    assert not np.allclose(adv(far), unclipped, atol=1e-3)
    np.testing.assert_allclose(task.sample_policy(adv, far, np.random.default_rng(0)), adv(far), atol=1e-6)
    with pytest.raises(ValueError):
        task.Disturbance("adversary", 0.5)
    with pytest.raises(ValueError):
        task.Disturbance("random", -0.1)
    assert sorted(DISTURBANCES) == sorted(jax_disturbance.SOURCES)  # the CLI spells the sources as the library


# ---- the loop ---------------------------------------------------------------------------------------------
def test_episode_end_to_end_logs_and_ends_with_torque_off(exports, tmp_path):
    clock, sim, port, bus = make_robot(valve_start=0.8)
    policy = load_policy(exports["pro"])
    log = JsonlLog(str(tmp_path))
    dist = task.Disturbance("random", 0.5, rng=np.random.default_rng(0))
    dep = Deployment(bus, clock, policy, dist, log=log)
    t_sim = []
    dep.run_episode = (lambda orig: lambda *a, **k: (t_sim.append(sim.time), orig(*a, **k))[1])(dep.run_episode)
    (result,) = dep.run(1)
    log.close()
    rows = [json.loads(line) for line in open(tmp_path / "steps.jsonl")]
    assert len(rows) == 40 and result.steps == 40 and result.stopped is None
    assert [r["step"] for r in rows] == list(range(40))
    for r in rows:
        assert r["t_next"] - r["t_obs"] == pytest.approx(0.1, abs=1e-9) and r["late_ms"] < 1e-6
        assert len(r["a_pro"]) == len(r["a_adv"]) == len(r["a_exec"]) == len(r["goal"]) == 9
        np.testing.assert_allclose(r["a_exec"], np.clip(np.array(r["a_pro"]) + 0.5 * np.array(r["a_adv"]), -1, 1),
                                   atol=1e-5)
        assert math.isfinite(r["valve"]) and math.isfinite(r["reward"])
    assert sim.time - t_sim[0] == pytest.approx(4.0)  # physics advanced exactly 0.1 s per tick
    assert [r["valve"] for r in rows] == pytest.approx(result.valve[1:], abs=1e-6)
    assert abs(result.valve[0]) < 0.1  # the reset put the valve at its start
    assert all_torque_off(sim)
    (ep,) = [json.loads(line) for line in open(tmp_path / "episodes.jsonl")]
    assert ep["steps"] == 40 and len(ep["valve"]) == 41 and ep["reset"]["attempts"] == 1
    s = summarize([result])
    assert s["episodes"] == 1 and s["safety_stops"] == 0 and 0 <= s["success_once"] <= 1


def test_bus_loop_reproduces_mujoco_rollout():
    """Open-loop actions through the bus give the C rollout's trajectory (up to tick quantisation)."""
    clock, sim, port, bus = make_robot()
    bus.set_torque(bus.claw_ids, True)
    bus.write_claw_goals(RESET_POSE)
    clock.sleep(1.0)
    m = apply_profile(mujoco.MjModel.from_xml_path(XML_PATH), PROFILES["faithful"])
    d = mujoco.MjData(m)
    d.qpos[:], d.qvel[:], d.ctrl[:] = sim.data.qpos, sim.data.qvel, sim.data.ctrl
    mujoco.mj_forward(m, d)
    actions = open_loop_actions(20)
    dep = Deployment(bus, clock, Scripted(actions), task.Disturbance("zero", 0.0), episode_length=20)
    result = dep.run_episode()
    ref = [d.qpos[9]]
    for a in actions:
        d.ctrl[:] = action_to_ctrl(d.qpos[:9].copy(), a, xp=np)
        for _ in range(40):
            mujoco.mj_step(m, d)
        ref.append(d.qpos[9])
    assert np.max(np.abs(sim.claw_angles - d.qpos[:9])) < 0.01
    assert np.max(np.abs(np.array(result.valve) - np.array(ref))) < 0.02


def test_safety_stop_on_joint_limit_speed_and_current():
    slam = Scripted(np.ones((40, 9)))  # every joint to the top of its range
    clock, sim, port, bus = make_robot()
    tight = SafetyLimits(joint_low=-HALF_RANGE - 0.2, joint_high=HALF_RANGE - 0.1)
    dep = Deployment(bus, clock, slam, task.Disturbance("zero", 0.0), safety=tight)
    results = dep.run(3)
    assert len(results) == 1 and results[0].stopped and "goal" in results[0].stopped
    assert 0 < results[0].steps < 40 and all_torque_off(sim)
    # the goal check is made before the goal goes out: no joint got past the limit
    assert np.all(sim.claw_angles < tight.joint_high)
    for limits, word in ((SafetyLimits(max_speed=0.3), "speed"), (SafetyLimits(max_current=0.01), "current")):
        clock, sim, port, bus = make_robot()
        (r,) = Deployment(bus, clock, Scripted(open_loop_actions()), task.Disturbance("zero", 0.0),
                          safety=limits).run(1)
        assert r.stopped and word in r.stopped and r.steps < 40 and all_torque_off(sim)
    clock, sim, port, bus = make_robot()  # a measured angle outside the limits (a pushed joint)
    bus.set_torque(bus.claw_ids, True)
    sim.set_state(RESET_POSE + np.array([0, 0, 0.8, 0, 0, 0, 0, 0, 0]), 0.0)
    with pytest.raises(SafetyStop, match="angle .* FF_J12"):
        SafetyLimits().check_state(bus.read_state())


def test_exception_in_loop_disables_torque(tmp_path):
    clock, sim, port, bus = make_robot()
    log = JsonlLog(str(tmp_path))
    dep = Deployment(bus, clock, Scripted(open_loop_actions(), raise_at=5), task.Disturbance("zero", 0.0), log=log)
    with pytest.raises(RuntimeError, match="policy failure"):
        dep.run(2)
    log.close()
    assert all_torque_off(sim)
    (ep,) = [json.loads(line) for line in open(tmp_path / "episodes.jsonl")]
    assert ep["steps"] == 5 and "policy failure" in ep["error"]
    # a servo dropping off the bus mid-episode: BusError, torque off on every servo that still answers
    clock, sim, port, bus = make_robot()
    drop = Scripted(open_loop_actions(), on_call=lambda k: sim.silent_ids.add(31) if k == 3 else None)
    dep = Deployment(bus, clock, drop, task.Disturbance("zero", 0.0))
    with pytest.raises(BusError, match="31"):
        dep.run(1)
    assert dep.torque_off_failed == [31]
    assert not any(sim.torque_on(i) for i in cal.ALL_IDS if i != 31)
    clock, sim, port, bus = make_robot()  # Ctrl-C
    dep = Deployment(bus, clock, Scripted(open_loop_actions(), on_call=lambda k: (_ for _ in ()).throw(
        KeyboardInterrupt) if k == 2 else None), task.Disturbance("zero", 0.0))
    with pytest.raises(KeyboardInterrupt):
        dep.run(1)
    assert all_torque_off(sim)


# ---- reset ------------------------------------------------------------------------------------------------
def test_reset_drives_valve_and_claw_to_start():
    start = RESET_POSE + np.array([0.2, 0.3, -0.3, -0.2, 0.2, -0.2, 0.1, 0.3, -0.3])
    clock, sim, port, bus = make_robot(valve_start=2.0, claw_start=tuple(start))
    messages = []
    report = scripted_reset(bus, clock, ResetConfig(), log=messages.append)
    assert report.attempts == 1 and report.operator_calls == 0 and not messages
    assert abs(sim.valve_angle) < 0.1 and np.max(np.abs(sim.claw_angles - RESET_POSE)) < 0.1
    assert not sim.torque_on(cal.VALVE_ID) and all(sim.torque_on(i) for i in cal.CLAW_IDS)
    vel = sim.data.qvel[sim.valve_dof]
    clock.sleep(1.0)  # the valve is free and at rest: it stays
    assert abs(vel) < 0.2 and abs(sim.valve_angle) < 0.1


def test_reset_retries_then_asks_operator():
    clock, sim, port, bus = make_robot(valve_start=1.5)
    sim.valve_motor_dead = True  # the valve servo no longer turns the valve
    asked, messages = [], []
    with pytest.raises(ResetFailed):
        scripted_reset(bus, clock, ResetConfig(attempts=2), operator=lambda msg: asked.append(msg) or False,
                       log=messages.append)
    assert len(asked) == 1 and len(messages) == 2 and "valve" in asked[0]

    def fix(msg):  # the operator turns the valve by hand and answers "retry"
        asked.append(msg)
        sim.set_valve(0.02)
        return True

    asked.clear()
    report = scripted_reset(bus, clock, ResetConfig(attempts=2), operator=fix)
    assert report.operator_calls == 1 and report.attempts == 3 and len(asked) == 1
    assert report.valve_error < 0.1


# ---- the simulated bus as a rehearsal ---------------------------------------------------------------------
def _trajectory(**options):
    clock, sim, port, bus = make_robot(**options)
    bus.set_torque(bus.claw_ids, True)
    dep = Deployment(bus, clock, Scripted(open_loop_actions()), task.Disturbance("zero", 0.0))
    result = dep.run_episode()
    return np.array(result.valve), sim.claw_angles


def test_latency_stale_reads_and_noise_change_the_trajectory():
    base_valve, base_q = _trajectory()
    again_valve, again_q = _trajectory()
    np.testing.assert_array_equal(base_valve, again_valve)  # deterministic without the options
    np.testing.assert_array_equal(base_q, again_q)
    lat_valve, lat_q = _trajectory(write_latency=0.05)
    assert np.max(np.abs(lat_q - base_q)) > 1e-3 or np.max(np.abs(lat_valve - base_valve)) > 1e-3
    # latency: a goal written now has not reached the servo 40 ms later, and has 60 ms later
    clock, sim, port, bus = make_robot(write_latency=0.05)
    bus.set_torque(bus.claw_ids, True)
    before = sim.data.ctrl.copy()
    bus.write_claw_goals(RESET_POSE + 0.1)
    clock.sleep(0.04)
    bus.read_state()
    np.testing.assert_array_equal(sim.data.ctrl, before)
    clock.sleep(0.02)
    bus.read_state()
    np.testing.assert_allclose(sim.data.ctrl, RESET_POSE + 0.1, atol=cal.RAD_PER_TICK)
    # stale reads: the reading lags the physics
    clock, sim, port, bus = make_robot(read_latency=0.1)
    bus.set_torque(bus.claw_ids, True)
    bus.write_claw_goals(RESET_POSE + 0.2)
    clock.sleep(0.1)
    s = bus.read_state()
    assert np.max(np.abs(s.q - RESET_POSE)) < 0.04 < np.max(np.abs(sim.claw_angles - RESET_POSE))
    # sensor noise: readings scatter around the true angle
    clock, sim, port, bus = make_robot(position_noise=0.02)
    reads = np.array([bus.read_state().q for _ in range(50)])
    assert 0.01 < reads.std(axis=0).mean() < 0.03
    assert np.max(np.abs(reads.mean(axis=0) - sim.claw_angles)) < 0.015


# ---- CLI and plot -----------------------------------------------------------------------------------------
def test_cli_rejects_bad_input_with_one_line(exports, capsys, tmp_path):
    cases = [
        (["--disturb", "storm"], "unknown --disturb"),
        (["--disturb", "none"], "unknown --disturb"),  # no disturbance is spelled "zero"
        (["--disturb", "random", "--alpha", "-0.5"], "--alpha"),
        (["--disturb", "random", "--alpha", "2.5"], "--alpha must be an amplitude in [0, 2]"),
        (["--disturb", "adversary"], "--adversary"),
        (["--sim-latency", "0.1"], "need --sim"),
        (["--sim", "--sim-noise", "-1"], "--sim-noise"),
        (["--episodes", "0"], "--episodes"),
        (["--mjx", "maybe"], "--mjx"),
        (["--log-dir", os.path.abspath(__file__)], "is a file, not a directory"),
        (["--log-dir", os.path.join(os.path.abspath(__file__), "logs")], "is not a writable directory"),
    ]
    for extra, words in cases:
        assert main(["--policy", exports["pro"]] + extra) == 2
        err = capsys.readouterr().err
        assert words in err and err.count("\n") == 1, (extra, err)
    for argv, words in ((["--policy", str(tmp_path / "nope.npz")], "not found"),
                        (["--policy", exports["other"]], "PointReach"),
                        (["--policy", exports["adv"]], "protagonist"),
                        (["--policy", exports["pro"], "--disturb", "adversary", "--adversary", exports["other"]],
                         "PointReach"),
                        (["--policy", exports["pro"], "--disturb", "adversary", "--adversary", exports["pro"]],
                         "pass the adversary")):
        assert main(argv) == 2
        err = capsys.readouterr().err
        assert words in err and err.count("\n") == 1, (argv, err)
    with pytest.raises(SystemExit) as e:
        main(["--alpha", "x", "--policy", exports["pro"]])
    assert e.value.code == 2 and capsys.readouterr().err.count("\n") == 1
    bad = tmp_path / "bad.npz"
    bad.write_bytes(b"not a policy")
    assert main(["--policy", str(bad)]) == 2 and "not a readable" in capsys.readouterr().err


def test_cli_help_runs_as_module():
    out = subprocess.run([sys.executable, "-m", "advjax.deploy", "--help"], capture_output=True, text=True,
                         cwd=ROOT, timeout=60)
    assert out.returncode == 0
    for flag in ("--port", "--baud", "--policy", "--adversary", "--disturb", "--alpha", "--episodes", "--log-dir",
                 "--sim", "--sim-latency", "--sim-noise", "--seed"):
        assert flag in out.stdout


def test_plot_is_optional(tmp_path, monkeypatch):
    traces = {"bus 0": [0.0, 0.5, 1.0], "mjx 0": [0.0, 0.4]}
    csv_path = plot.write_valve_csv(traces, str(tmp_path / "v.csv"))
    lines = open(csv_path).read().splitlines()
    assert lines[0] == "step,bus 0,mjx 0" and lines[3].endswith(",") and len(lines) == 4
    real_import = builtins.__import__

    def no_matplotlib(name, *args, **kwargs):
        if name.startswith("matplotlib"):
            raise ImportError("no matplotlib")
        return real_import(name, *args, **kwargs)

    monkeypatch.setattr(builtins, "__import__", no_matplotlib)
    assert plot.plot_valve(traces, str(tmp_path / "v.png")) is None and not (tmp_path / "v.png").exists()
    monkeypatch.setattr(builtins, "__import__", real_import)
    try:
        import matplotlib  # noqa: F401
    except ImportError:
        return
    assert plot.plot_valve(traces, str(tmp_path / "v.png")) == str(tmp_path / "v.png")
    assert (tmp_path / "v.png").stat().st_size > 0


@pytest.mark.slow
def test_cli_sim_run_reports_bus_and_mjx_success(exports, tmp_path, capsys):
    """The one MJX compile of this file: the CLI on the simulated bus with latency, noise and an adversary."""
    log_dir = tmp_path / "logs"
    code = main(["--policy", exports["pro"], "--adversary", exports["adv"], "--disturb", "adversary",
                 "--alpha", "0.3", "--sim", "--sim-latency", "0.01", "--sim-noise", "0.002", "--episodes", "1",
                 "--log-dir", str(log_dir), "--mjx", "on", "--seed", "3"])
    out = capsys.readouterr().out
    assert code == 0, out
    summary = json.load(open(log_dir / "summary.json"))
    assert summary["bus"]["episodes"] == 1 and summary["mjx"]["episodes"] == 1
    assert 0 <= summary["bus"]["success_once"] <= 1 and 0 <= summary["mjx"]["success_once"] <= 1
    assert summary["sim"]["latency"] == 0.01 and summary["alpha"] == 0.3
    assert "success_once: bus" in out and "MJX" in out
    assert len(open(log_dir / "steps.jsonl").read().splitlines()) == 40
    header = open(log_dir / "valve_angle.csv").readline().strip()
    assert header == "step,bus 0,mjx 0"


def test_library_does_not_import_the_deploy_application():
    """advjax.deploy sits on top of the library: no module of advjax/ outside it (nor of envs/) imports it."""
    import ast
    import pathlib

    root = pathlib.Path(ROOT)
    deploy = root / "advjax" / "deploy"
    checked = 0
    for path in sorted([*(root / "advjax").rglob("*.py"), *(root / "envs").rglob("*.py")]):
        if deploy in path.parents:
            continue
        checked += 1
        for node in ast.walk(ast.parse(path.read_text())):
            if isinstance(node, ast.Import):
                names = [a.name for a in node.names]
            elif isinstance(node, ast.ImportFrom) and node.module:
                names = [node.module] + [f"{node.module}.{a.name}" for a in node.names]
            else:
                continue
            assert not any(n == "advjax.deploy" or n.startswith("advjax.deploy.") for n in names), (path, names)
    assert checked > 10


def test_cli_sim_run_without_mjx_defaults_to_zero_disturbance_and_the_policys_alpha(exports, tmp_path, capsys):
    """The CLI on the simulated bus without the MJX comparison: no disturbance is "zero" (alpha 0, a_adv all
    zeros), and a disturbance without --alpha takes the policy's training alpha."""
    for disturb, want_alpha in ((None, 0.0), ("random", 0.6)):
        log_dir = tmp_path / f"logs-{disturb}"
        argv = ["--policy", exports["pro"], "--sim", "--episodes", "1", "--log-dir", str(log_dir), "--mjx", "off"]
        code = main(argv + (["--disturb", disturb] if disturb else []))
        out = capsys.readouterr().out
        assert code == 0, out
        summary = json.load(open(log_dir / "summary.json"))
        assert summary["disturb"] == (disturb or "zero") and summary["alpha"] == want_alpha
        assert "mjx" not in summary and summary["bus"]["episodes"] == 1 and "MJX" not in out
        rows = [json.loads(line) for line in open(log_dir / "steps.jsonl")]
        assert len(rows) == 40
        adv = np.array([r["a_adv"] for r in rows])
        assert (not adv.any()) if disturb is None else (np.abs(adv).max() > 0.5)
        assert open(log_dir / "valve_angle.csv").readline().strip() == "step,bus 0"
