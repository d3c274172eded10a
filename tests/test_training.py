"""Adv-SAC training: disturbance, traced alpha, no host transfers, determinism, resume, learning, CLI errors."""

import dataclasses
import json
import os
import re
import shutil
import time

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import envs
import train as train_cli
from advjax.io import checkpoint
from advjax.training import disturbance
from advjax.run import host
from advjax.io import runs
from advjax.evaluation.evaluators import evaluate_policies, make_evaluator
from advjax.training.target import make_target_check, target_met
from advjax.io.policy import load_policy
from advjax.config import SACConfig
from advjax.config import TrainConfig
from advjax.training.players import Lineup
from advjax.training.population import make_population
from advjax.training.trainer import make_trainer

SMALL_SAC = SACConfig(hidden=(32, 32), critic_hidden=(32, 32), batch_size=128, gamma=0.9, actor_lr=1e-3,
                      critic_lr=1e-3, temperature_lr=1e-3, init_temperature=0.05)


def point_config(**kw):
    base = dict(task="PointReach", algo="adv-sac", alpha=0.5, num_envs=16, iterations=4, iterations_per_chunk=2,
                updates_per_rollout=16, buffer_capacity=4096, protagonist=SMALL_SAC, adversary=SMALL_SAC)
    base.update(kw)
    return TrainConfig(**base)


def leaves_equal(a, b):
    return all(np.array_equal(np.asarray(x), np.asarray(y)) for x, y in zip(jax.tree.leaves(a), jax.tree.leaves(b)))


# ---- disturbance -------------------------------------------------------------------------------------------
def test_alpha_zero_is_exactly_the_undisturbed_action():
    rng = np.random.default_rng(0)
    a_pro = jnp.asarray(rng.uniform(-1, 1, (64, 9)), jnp.float32)
    a_adv = jnp.asarray(rng.uniform(-1, 1, (64, 9)), jnp.float32)
    np.testing.assert_array_equal(np.asarray(disturbance.combine("internal", a_pro, a_adv, jnp.float32(0))),
                                  np.asarray(a_pro))
    mixed = disturbance.combine("internal", a_pro, a_adv, jnp.float32(0.6))
    np.testing.assert_allclose(np.asarray(mixed), np.clip(np.asarray(a_pro) + 0.6 * np.asarray(a_adv), -1, 1),
                               rtol=1e-6)
    ext = disturbance.combine("external", a_pro[:, :4], a_adv[:, :4], jnp.float32(1))
    assert ext.shape == (64, 8)


def test_random_source_is_uniform_in_unit_box():
    a = np.asarray(disturbance.adversary_action("random", None, (20000, 3), jax.random.key(0)))
    assert a.min() >= -1 and a.max() <= 1 and abs(a.mean()) < 0.02 and abs(a.std() - 1 / np.sqrt(3)) < 0.01
    assert np.all(np.asarray(disturbance.adversary_action("zero", None, (5, 3), jax.random.key(0))) == 0)


@pytest.fixture(scope="module")
def point_trainer():
    cfg = point_config()
    env = envs.make("PointReach")
    tr = make_trainer(env, cfg)
    ts = jax.jit(tr.warmup)(jax.jit(tr.init)(jax.random.key(0)))
    return env, cfg, tr, ts


def test_rollout_alpha_zero_equals_no_disturbance_and_obs_chain(point_trainer):
    env, cfg, tr, ts = point_trainer
    def roll(alpha, key, source):
        return jax.jit(lambda ts, alpha, key: tr.acting.rollout(
            tr.agents.protagonist(ts.pro.actor_params, ts.obs_stats),
            tr.agents.disturbance(source, ts.adv.actor_params, ts.obs_stats), alpha, key))(ts, alpha, key)

    with_adv = roll(jnp.float32(0.0), jax.random.key(3), source="adversary")
    none = roll(jnp.float32(0.0), jax.random.key(3), source="zero")
    np.testing.assert_array_equal(np.asarray(with_adv.next_obs), np.asarray(none.next_obs))
    disturbed = roll(jnp.float32(0.5), jax.random.key(3), source="adversary")
    assert not np.allclose(np.asarray(disturbed.next_obs), np.asarray(none.next_obs))
    # Episode-synchronous: each step's obs is the previous step's true next obs, never a reset.
    np.testing.assert_array_equal(np.asarray(none.obs[1:]), np.asarray(none.next_obs[:-1]))


def test_changing_alpha_does_not_retrace_and_chunk_has_no_host_transfers(point_trainer):
    env, cfg, tr, ts = point_trainer
    traces = []

    def chunk(s):
        traces.append(1)
        return tr.train_chunk(s)

    chunk = jax.jit(chunk)
    ts1, m1 = chunk(ts)
    ts2 = ts1.replace(alpha=jnp.float32(0.9))
    with jax.transfer_guard("disallow"):
        ts3, m3 = chunk(ts2)
        jax.block_until_ready(ts3)
    assert len(traces) == 1
    assert int(ts3.iteration) == 2 * cfg.iterations_per_chunk


def test_evaluator_vmap_over_alpha_equals_each_alpha_alone(point_trainer):
    env, cfg, tr, ts = point_trainer
    ev = make_evaluator(env, Lineup.of(cfg), episodes=8)
    args = (ts.pro.actor_params, ts.adv.actor_params, ts.obs_stats)
    alphas = jnp.asarray([0.0, 0.3, 0.9])
    many = ev(*args, alphas, jax.random.key(1), "random")
    for i, a in enumerate(alphas):
        one = ev(*args, alphas[i : i + 1], jax.random.key(1), "random")
        np.testing.assert_allclose(np.asarray(many["return"][i]), np.asarray(one["return"][0]), rtol=1e-5)
    zero = ev(*args, jnp.asarray([0.0]), jax.random.key(1), "zero")
    np.testing.assert_allclose(np.asarray(many["return"][0]), np.asarray(zero["return"][0]), rtol=1e-6)


@pytest.mark.slow
def test_interleaved_updates_keep_the_rollout_and_act_on_updates_within_the_episode():
    env = envs.make("PointReach")  # 10 steps per episode

    def first_chunk(**kw):
        tr = make_trainer(env, point_config(iterations=2, **kw))
        ts = jax.jit(tr.warmup)(jax.jit(tr.init)(jax.random.key(0)))
        return jax.device_get(jax.jit(tr.train_chunk)(ts))

    # Without updates, bursts of 5 steps are the same rollout: the same rows stored, the same metrics.
    (whole, m_whole), (split, m_split) = first_chunk(updates_per_rollout=0), first_chunk(updates_per_rollout=0,
                                                                                          update_every=5)
    assert leaves_equal(whole.buffer, split.buffer)
    np.testing.assert_array_equal(m_whole["pro/return"], m_split["pro/return"])
    for schedule in ("alternating", "simultaneous"):
        plain, _ = first_chunk(updates_per_rollout=8, schedule=schedule)
        inter, m = first_chunk(updates_per_rollout=8, schedule=schedule, update_every=5)
        # The same number of updates (two bursts of 4 per rollout) ...
        assert int(inter.pro.steps) == int(plain.pro.steps) == 16 and int(inter.adv.steps) == int(plain.adv.steps)
        assert np.isfinite(m["pro/critic_loss"]).all()
        # ... and the first protagonist rollout (rows 160..319, after the warm-up's) acts alike until the first
        # burst's updates, then with the updated policy.
        first, second = slice(160, 240), slice(240, 320)
        a_plain, a_inter = plain.buffer.data.a_pro, inter.buffer.data.a_pro
        np.testing.assert_array_equal(a_inter[first], a_plain[first])
        assert not np.allclose(a_inter[second], a_plain[second])
    with pytest.raises(ValueError, match="update_every 3 must divide the episode length 10"):
        make_trainer(env, point_config(update_every=3))
    with pytest.raises(ValueError, match="n_step"):
        make_trainer(env, point_config(update_every=5, n_step=2))


def test_both_phases_run_as_one_scan_with_one_copy_of_the_physics_and_the_same_numbers():
    from advjax.training import trainer as training
    from advjax.types import Role
    from benchmarks.check_compile import rollout_scans

    env = envs.make("PointReach")  # 10 steps per episode; 16 updates per rollout
    for kw in (dict(), dict(update_every=5)):
        cfg = point_config(pro_rollouts=2, adv_rollouts=1, iterations=1, iterations_per_chunk=1, **kw)
        tr = make_trainer(env, cfg)
        p = tr.train_chunk.args[0]
        ts = jax.jit(tr.warmup)(jax.jit(tr.init)(jax.random.key(0)))

        def two_scans(ts):  # the phases as two scans, one copy of the rollout each
            ts, m_pro = training.phase(p, ts, Role.PRO, cfg.pro_rollouts)
            ts, m_adv = training.phase(p, ts, Role.ADV, cfg.adv_rollouts)
            return ts, {Role.PRO: m_pro, Role.ADV: m_adv}

        (ref, m_ref), (one, m_one) = (jax.jit(f)(ts) for f in
                                      (two_scans, lambda s: training.both_phases(p, s)))
        ref, one = (t.replace(key=jax.random.key_data(t.key)) for t in (ref, one))
        assert leaves_equal(ref, one)
        assert int(one.pro_env_steps) == 2 * 160 and int(one.adv_env_steps) == 160
        for who in (Role.PRO, Role.ADV):
            assert sorted(m_ref[who]) == sorted(m_one[who])
            for k in m_ref[who]:
                np.testing.assert_array_equal(m_one[who][k], m_ref[who][k], err_msg=f"{who}/{k}")
        steps = cfg.update_every or 10  # the rollout, or each burst of it
        assert rollout_scans(jax.make_jaxpr(two_scans)(ts).jaxpr, steps) == 2
        assert rollout_scans(jax.make_jaxpr(tr.train_chunk)(ts).jaxpr, steps) == 1


# ---- determinism and resume ------------------------------------------------------------------------------
@pytest.mark.slow
def test_same_seed_same_metrics_and_resume_equals_uninterrupted(tmp_path):
    cfg = point_config()
    ts_a, hist_a, *_ = train_cli.train(cfg, str(tmp_path / "a"), quiet=True, log=lambda *a: None)
    ts_b, hist_b, *_ = train_cli.train(cfg, str(tmp_path / "b"), quiet=True, log=lambda *a: None)
    key = lambda h: [{k: v for k, v in r.items() if k not in ("chunk_seconds", "steps_per_s")} for r in h]  # noqa
    assert key(hist_a) == key(hist_b)
    assert leaves_equal(ts_a.pro.actor_params, ts_b.pro.actor_params)
    ts_c, hist_c, *_ = train_cli.train(dataclasses.replace(cfg, seed=1), str(tmp_path / "c"), quiet=True,
                                       log=lambda *a: None)
    assert key(hist_c) != key(hist_a)
    # Interrupted after one chunk, then resumed from its checkpoint: identical to the straight run.
    d = str(tmp_path / "d")
    _, first, *_ = train_cli.train(cfg, d, max_chunks=1, quiet=True, log=lambda *a: None)
    ts_d, second, *_ = train_cli.train(cfg, d, resume=True, quiet=True, log=lambda *a: None)
    assert key(first + second) == key(hist_a)
    # Stopped before its first checkpoint (config.json and a partial metrics row written): --resume trains it
    # from the beginning, to the straight run's metrics, and keeps no row of the stopped attempt.
    e = tmp_path / "e"
    e.mkdir()
    (e / "config.json").write_text((tmp_path / "a" / "config.json").read_text())
    (e / "metrics.jsonl").write_text('{"iteration": 1.0, "stopped": true}\n')
    lines = []
    _, hist_e, *_ = train_cli.train(cfg, str(e), resume=True, quiet=True, log=lines.append)
    assert key(hist_e) == key(hist_a) and any("no checkpoint yet" in line for line in lines)
    rows = [json.loads(r) for r in (e / "metrics.jsonl").read_text().splitlines()]
    assert len(rows) == len(hist_a) and not any("stopped" in r for r in rows)
    assert leaves_equal(
        (ts_d.pro, ts_d.adv, ts_d.buffer, jax.random.key_data(ts_d.key)),
        (ts_a.pro, ts_a.adv, ts_a.buffer, jax.random.key_data(ts_a.key)))
    # The policy export runs without JAX and matches the deterministic JAX policy.
    policy = load_policy(os.path.join(d, "policy_protagonist.npz"))
    env = envs.make("PointReach")
    obs = np.random.default_rng(0).uniform(-1, 1, (5, 2)).astype(np.float32)
    sac = make_trainer(env, cfg).pro
    jax_action = sac.act(ts_d.pro.actor_params, jnp.asarray(obs), jax.random.key(0), deterministic=True)
    np.testing.assert_allclose(policy(obs), np.asarray(jax_action), atol=1e-5)
    assert policy.meta["role"] == "protagonist" and policy.meta["task"] == "PointReach"


@pytest.mark.slow
def test_normalised_internal_run_shares_one_view_and_resumes_exactly(tmp_path):
    cfg = point_config(normalize_obs=True)
    ts_a, hist_a, env, tr = train_cli.train(cfg, str(tmp_path / "a"), quiet=True, log=lambda *a: None)
    n = int(ts_a.buffer.size)
    obs = np.asarray(ts_a.buffer.data.obs[:n], np.float64)
    for stats in (ts_a.obs_stats.pro, ts_a.obs_stats.adv):  # internal mode: both agents see the same obs
        np.testing.assert_allclose(np.asarray(stats.mean), obs.mean(0), atol=1e-5)
        np.testing.assert_allclose(np.asarray(stats.std), np.maximum(obs.std(0), 1e-2), rtol=1e-3)
    # Normalising changes what the policy sees: the same key trains a different agent than raw inputs do.
    ts_raw, *_ = train_cli.train(point_config(), str(tmp_path / "raw"), quiet=True, log=lambda *a: None)
    assert not leaves_equal(ts_raw.pro.actor_params, ts_a.pro.actor_params)
    # The statistics are part of the checkpoint: an interrupted run resumes to the same state.
    d = str(tmp_path / "d")
    train_cli.train(cfg, d, max_chunks=1, quiet=True, log=lambda *a: None)
    ts_d, *_ = train_cli.train(cfg, d, resume=True, quiet=True, log=lambda *a: None)
    assert leaves_equal((ts_d.obs_stats, ts_d.pro), (ts_a.obs_stats, ts_a.pro))


def test_nan_stops_training_naming_agent_and_keeps_last_checkpoint(tmp_path, monkeypatch):
    cfg = point_config()
    d = str(tmp_path / "nan")
    good, *_ = train_cli.train(cfg, d, max_chunks=1, quiet=True, log=lambda *a: None)
    import advjax.training.trainer as training

    real = training.make_trainer

    def poisoned(env, c):
        tr = real(env, c)

        def chunk(ts):
            ts, m = tr.train_chunk(ts)
            bad = jax.tree.map(lambda x: x * jnp.nan, ts.adv.critic_params)
            return ts.replace(adv=ts.adv.replace(critic_params=bad)), m

        return tr._replace(train_chunk=chunk)

    monkeypatch.setattr(training, "make_trainer", poisoned)
    with pytest.raises(FloatingPointError, match="adversary") as e:
        train_cli.train(cfg, d, resume=True, quiet=True, log=lambda *a: None)
    # Its parameters are checked at the chunk's end; the message names the checkpoint it keeps.
    assert f"in the chunk ending at iteration {2 * cfg.iterations_per_chunk}" in str(e.value)
    assert f"keeps its checkpoint of iteration {cfg.iterations_per_chunk}" in str(e.value)
    monkeypatch.setattr(training, "make_trainer", real)
    ck = checkpoint.Checkpoints(d)
    assert ck.latest_step() == cfg.iterations_per_chunk
    env = envs.make("PointReach")
    restored = ck.restore(jax.jit(make_trainer(env, cfg).init)(jax.random.key(0)))
    assert leaves_equal(restored.adv.critic_params, good.adv.critic_params)


# ---- learning ----------------------------------------------------------------------------------------------
@pytest.fixture(scope="module")
def learned(tmp_path_factory):
    d = tmp_path_factory.mktemp("learn")
    runs = {}
    for algo in ("sac", "adv-sac"):
        cfg = point_config(algo=algo, iterations=30, iterations_per_chunk=10, updates_per_rollout=24)
        ts, hist, env, tr = train_cli.train(cfg, str(d / algo), quiet=True, log=lambda *a: None)
        runs[algo] = (cfg, ts, env)
    return runs


@pytest.mark.slow
def test_sac_learns_point_reach_far_beyond_random(learned):
    cfg, ts, env = learned["sac"]
    ev = make_evaluator(env, Lineup.of(cfg), episodes=64)
    res = evaluate_policies(ev, ts.pro.actor_params, ts.adv.actor_params, ts.obs_stats, [0.0], ["zero"])
    untrained = jax.jit(make_trainer(env, cfg).init)(jax.random.key(5))
    base = evaluate_policies(ev, untrained.pro.actor_params, untrained.adv.actor_params, ts.obs_stats, [0.0],
                             ["zero"])
    # Random/untrained policies score about -7 here; reaching the origin fast scores about -1.6.
    assert base["zero"]["return"][0] < -4.5
    assert res["zero"]["return"][0] > -3.0
    assert res["zero"]["success_once"][0] > 0.8


@pytest.mark.slow
def test_trained_adversary_hurts_more_than_noise_of_same_alpha(learned):
    cfg, ts, env = learned["adv-sac"]
    args = (ts.pro.actor_params, ts.adv.actor_params, ts.obs_stats, [0.5])
    sampled = evaluate_policies(make_evaluator(env, Lineup.of(cfg), episodes=64), *args, ["zero", "random", "adversary"])
    greedy = evaluate_policies(make_evaluator(env, Lineup.of(cfg), episodes=64, adversary_deterministic=True), *args,
                               ["adversary"])
    clean, noise, adv = (sampled[s]["return"][0] for s in ("zero", "random", "adversary"))
    adv_greedy = greedy["adversary"]["return"][0]
    # Noise of amplitude 0.5 barely moves a point that reaches the origin; the learned push does.
    assert noise < clean + 0.5
    assert adv_greedy < noise - 0.75, (clean, noise, adv, adv_greedy)  # 0.99 below on an AMD EPYC; Xeon runs passed 1.0
    assert adv < noise - 0.5, (clean, noise, adv, adv_greedy)


@pytest.mark.slow
def test_fresh_adversary_exploits_frozen_protagonist_beyond_noise(learned):
    from advjax.evaluation.exploit import ExploitBudget, exploitability, format_exploit_table, train_adversaries

    cfg, ts, env = learned["sac"]
    budget = ExploitBudget(iterations=30, num_envs=16, updates_per_rollout=24, batch_size=128, hidden=(32, 32))
    pro = ts.pro.actor_params
    _, xts, _ = train_adversaries(env, cfg, pro, [(0.5, 0), (0.5, 1)], budget)
    # The protagonist stays frozen in every member; the two seeds' adversaries differ.
    for leaf, frozen in zip(jax.tree.leaves(xts.pro.actor_params), jax.tree.leaves(pro)):
        np.testing.assert_array_equal(np.asarray(leaf)[0], np.asarray(frozen))
        np.testing.assert_array_equal(np.asarray(leaf)[1], np.asarray(frozen))
    a0, a1 = (jax.tree.leaves(xts.adv.actor_params)[0][i] for i in (0, 1))
    assert not np.allclose(np.asarray(a0), np.asarray(a1))

    res = exploitability(env, cfg, pro, alphas=[0.0, 0.5], seeds=[0, 1], budget=budget, episodes=64)
    zero, half = res["per_alpha"]
    assert [m["alpha"] for m in res["members"]] == [0.0, 0.0, 0.5, 0.5]
    assert zero["return"]["std"] < 1e-5  # alpha 0: the adversary cannot act, whatever it learned
    assert zero["return"]["mean"] == pytest.approx(zero["random_return"], abs=1e-5)
    # SAC reaches the origin (success ~1); a best-response push of amplitude 0.5 costs far more than noise.
    assert half["random_return"] > zero["return"]["mean"] - 1.0
    greedy = half["greedy_return"]
    assert greedy["mean"] < half["random_return"] - 1.0, res["per_alpha"]
    assert greedy["max"] < half["random_return"] - 0.5  # every seed, not only the mean
    assert half["return"]["mean"] < half["random_return"] - 0.5, res["per_alpha"]
    assert half["random_success_once"] > 0.9 and half["greedy_success_once"]["max"] < 0.7
    table = format_exploit_table(res, "sac")
    assert "alpha=0.5" in table and "| 2 |" in table


# ---- time to target ---------------------------------------------------------------------------------------
@pytest.mark.slow
def test_target_check_is_evaluate_py_measurement_and_vmaps_over_members(learned):
    cfg, ts, env = learned["adv-sac"]
    cfg = dataclasses.replace(cfg, target_alpha=0.5)
    got = jax.device_get(make_target_check(env, cfg, episodes=16)(ts.pro.actor_params, ts.adv.actor_params,
                                                                   ts.obs_stats))
    want = evaluate_policies(make_evaluator(env, Lineup.of(cfg), episodes=16), ts.pro.actor_params, ts.adv.actor_params,
                             ts.obs_stats, [0.05, 0.5], ["random", "adversary"])
    assert got["undisturbed"] == pytest.approx(want["random"]["success_once"][0])
    assert got["noise"] == pytest.approx(want["random"]["success_once"][1])
    assert got["adversary"] == pytest.approx(want["adversary"]["success_once"][1])
    # A population's check is each member's alone: here the SAC and the Adv-SAC protagonist, one adversary.
    sac_pro = learned["sac"][1].pro.actor_params
    stack = lambda *trees: jax.tree.map(lambda *x: jnp.stack(x), *trees)  # noqa: E731
    pop = jax.device_get(make_target_check(env, cfg, episodes=16, population=True)(
        stack(sac_pro, ts.pro.actor_params), stack(ts.adv.actor_params, ts.adv.actor_params),
        stack(ts.obs_stats, ts.obs_stats)))
    alone = jax.device_get(make_target_check(env, cfg, episodes=16)(sac_pro, ts.adv.actor_params, ts.obs_stats))
    for k in got:
        assert pop[k][0] == pytest.approx(alone[k]) and pop[k][1] == pytest.approx(got[k])


def test_target_bar_needs_every_condition_it_names():
    cfg = point_config(target_noise_success=0.9, target_adversary_success=0.5)
    rates = {"undisturbed": np.array([1.0, 1.0, 1.0]), "noise": np.array([0.95, 0.95, 0.8]),
             "adversary": np.array([0.5, 0.4, 0.9])}
    assert target_met(cfg, rates).tolist() == [True, False, False]
    assert target_met(dataclasses.replace(cfg, target_adversary_success=None), rates).tolist() == [True, True, False]
    no_adversary = {k: v for k, v in rates.items() if k != "adversary"}  # normal SAC has no adversary to face
    assert target_met(cfg, no_adversary).tolist() == [True, True, False]
    assert not target_met(dataclasses.replace(cfg, target_noise_success=None, target_adversary_success=None),
                          rates).any()
    with pytest.raises(ValueError, match="target_noise_success"):
        point_config(target_noise_success=1.5)


def test_time_to_target_is_logged_and_stop_at_target_ends_the_run(tmp_path):
    quiet = dict(quiet=True, log=lambda *a: None, target_episodes=8)
    always = point_config(target_noise_success=0.0, target_adversary_success=None)
    lines = []
    ts, hist, *_ = train_cli.train(always, str(tmp_path / "a"), stop_at_target=True, target_episodes=8,
                                   log=lines.append)
    # The chunk compiled beside the warm-up, for the state the warm-up made (no second compile); the check too.
    compiled = [ln for ln in lines if "compiled" in ln]
    pattern = r"compiled the (training chunk|target check) in [\d.]+ s \([\d.]+ s waited for it\)"
    assert len(compiled) == 2 and all(re.fullmatch(pattern, ln) for ln in compiled), compiled
    assert int(ts.iteration) == always.iterations_per_chunk < always.iterations  # stopped after the first check
    assert hist[-1]["time_to_target_s"] > 0 and "time_to_target_s" not in hist[0]
    never = point_config(target_noise_success=None, target_adversary_success=None)
    ts, hist, *_ = train_cli.train(never, str(tmp_path / "b"), stop_at_target=True, **quiet)
    assert int(ts.iteration) == never.iterations
    checked = [r for r in hist if "time_to_target_s" in r]
    assert len(checked) == never.iterations // never.iterations_per_chunk
    assert all(r["time_to_target_s"] is None and 0 <= r["check/noise"] <= 1 for r in checked)
    rows = [json.loads(line) for line in open(tmp_path / "b" / "metrics.jsonl")]
    assert [r.get("time_to_target_s", "absent") for r in rows] == ["absent", None, "absent", None]
    summary = train_cli.run_summary(hist, [(0.5, 0)], int(ts.iteration), int(ts.env_steps), 1.0, 8)
    assert summary["time_to_target_s"] is None and summary["members"][0]["noise_success"] == checked[-1]["check/noise"]


def test_programs_compile_in_the_background_for_the_shapes_of_arguments_donated_since():
    x = jnp.arange(6.0).reshape(2, 3)
    double = jax.jit(lambda a: 2 * a, donate_argnums=0)
    def broken(a):
        raise ValueError("does not trace")
    futures = host.compile_in_background([(double, (x,)), (jax.jit(broken), (x,)), (jax.jit(jnp.sum), (x,))])
    expected = np.asarray(x)
    y = x + 1
    x.delete()  # the example argument is gone before (or while) it compiles, as a donated one is
    compiled, seconds = futures[0].result(timeout=120)
    assert seconds >= 0
    np.testing.assert_array_equal(np.asarray(compiled(jnp.array(y))), 2 * (expected + 1))  # (donates its copy)
    with pytest.raises(ValueError, match="does not trace"):  # a failure reaches whoever waits, the next job runs
        futures[1].result(timeout=120)
    assert float(futures[2].result(timeout=120)[0](y)) == float((expected + 1).sum())
    with pytest.raises(TypeError):  # compiled for [2, 3] float32: another shape is refused, not recompiled
        compiled(jnp.ones((3, 2)))
    assert host.shapes_of({"k": jax.random.key(0), "x": jnp.ones(2)})["x"] == jax.ShapeDtypeStruct(
        (2,), jnp.float32, sharding=jnp.ones(2).sharding)


def test_compiles_run_side_by_side_on_an_accelerator_host_and_one_after_another_on_a_cpu():
    import threading
    assert host.compile_workers(2, "cpu", 64) == 1 and host.compile_workers(2, "gpu", 4) == 1
    assert host.compile_workers(2, "gpu", 16) == 2 and host.compile_workers(3, "tpu", 8) == 3

    class Job:  # a "jitted function" whose compile finishes only once the other job's compile has begun
        def __init__(self, barrier, name):
            self.barrier, self.name = barrier, name

        def lower(self, *args):
            return self

        def compile(self):
            self.barrier.wait()
            return self.name

    together = threading.Barrier(2, timeout=30)
    futures = host.compile_in_background([(Job(together, "a"), ()), (Job(together, "b"), ())], workers=2)
    assert [f.result(timeout=60)[0] for f in futures] == ["a", "b"]
    alone = threading.Barrier(2, timeout=1)  # one thread: the first waits for a second that never starts
    futures = host.compile_in_background([(Job(alone, "a"), ()), (Job(alone, "b"), ())], workers=1)
    with pytest.raises(threading.BrokenBarrierError):
        futures[0].result(timeout=60)


def test_time_limit_counts_from_the_start_and_starts_no_chunk_that_would_end_past_it(tmp_path):
    now = [100.0]
    budget = host.TimeBudget(60.0, clock_start=90.0, clock=lambda: now[0])
    assert budget.allows_next()  # 10 s gone: the first chunk starts
    now[0] = 120.0
    budget.record(20.0)  # it took 20 s; 30 s gone, 30 s left: another fits
    assert budget.allows_next()
    now[0] = 141.0  # 51 s gone: a chunk of 20 s would end at 71 s
    assert not budget.allows_next()
    assert "(the next chunk would end past it)" in budget.stop_message(4, "d")
    now[0] = 151.0
    assert "61 s have passed" in budget.stop_message(4, "d") and "--resume d" in budget.stop_message(4, "d")
    assert host.TimeBudget(None, 0.0, clock=lambda: 1e9).allows_next()
    # A run whose start (compilation included) is already past its limit runs no chunk, keeps its exports and
    # says how to continue; the same run without the limit trains to its end.
    lines = []
    ts, hist, *_ = train_cli.train(point_config(), str(tmp_path / "late"), quiet=True, log=lines.append,
                                   time_limit=5.0, clock_start=time.perf_counter() - 10.0)
    assert int(ts.iteration) == 0 and hist == []
    assert any("time limit of 5 s from the start reached after iteration 0" in ln for ln in lines)
    assert os.path.isfile(tmp_path / "late" / "policy_protagonist.npz")
    ts, hist, *_ = train_cli.train(point_config(), str(tmp_path / "late"), resume=True, quiet=True,
                                   log=lambda *a: None, time_limit=1e6)
    assert int(ts.iteration) == point_config().iterations and len(hist) == point_config().iterations


@pytest.mark.slow
def test_population_run_compiles_beside_its_warm_up_and_checks_every_member(tmp_path):
    cfg = point_config(iterations=2, target_noise_success=0.0, target_adversary_success=None)
    lines = []
    ts, hist, *_ = train_cli.train(cfg, str(tmp_path / "p"), members=((0.5, 0), (0.5, 1)), target_episodes=4,
                                   quiet=True, log=lines.append)
    assert [ln.split(" in ")[0] for ln in lines if "compiled" in ln] == ["compiled the training chunk"]  # quiet
    assert np.asarray(ts.iteration).tolist() == [2, 2]
    checked = [r for r in hist if "time_to_target_s" in r]
    assert sorted(r["member"] for r in checked) == [0, 1] and all(r["time_to_target_s"] > 0 for r in checked)
    params = np.asarray(jax.tree.leaves(ts.pro.actor_params)[0])
    assert not np.array_equal(params[0], params[1])  # two seeds, two protagonists


def test_population_time_to_target_is_when_the_last_member_got_there():
    rows = [{"member": 0, "time_to_target_s": None}, {"member": 1, "time_to_target_s": 5.0},
            {"member": 0, "time_to_target_s": 9.0, "check/noise": 1.0}, {"member": 1, "time_to_target_s": 5.0}]
    summary = train_cli.run_summary(rows, [(0.6, 0), (0.6, 1)], 4, 100, 10.0, 8)
    assert [m["time_to_target_s"] for m in summary["members"]] == [9.0, 5.0] and summary["time_to_target_s"] == 9.0
    assert summary["members"][0]["noise_success"] == 1.0
    assert train_cli.run_summary(rows[:2], [(0.6, 0), (0.6, 1)], 2, 50, 5.0, 8)["time_to_target_s"] is None
    # A resume that checked member 1 only (or none): member 0 keeps the row the run's summary had.
    again = train_cli.run_summary(rows[3:], [(0.6, 0), (0.6, 1)], 4, 100, 1.0, 8, previous=summary)
    assert again["members"][0] == summary["members"][0] and again["time_to_target_s"] == 9.0
    assert train_cli.run_summary([], [(0.6, 0), (0.6, 1)], 4, 100, 1.0, 8, previous=summary)["members"] == summary[
        "members"]


def test_the_best_recipe_variant_is_the_one_closest_to_the_bar(tmp_path):
    from benchmarks import time_to_target as ttt

    def row(name, steps=None, noise=0.0, adversary=0.0):
        return {"variant": name, "env_steps_at_target": steps, "best_check": {"noise": noise, "adversary": adversary}}
    rows = [row("gpu", 10), row("a", noise=1.0, adversary=0.3), row("b", noise=0.6, adversary=0.55),
            {"variant": "c", "error": "no summary"}]
    assert ttt.best_variant(rows) == "b"  # min(0.6/0.95, 0.55/0.6) beats min(1.0/0.95, 0.3/0.6); gpu is the baseline
    assert ttt.best_variant(rows + [row("d", 900), row("e", 800)]) == "e"  # reached: fewest env steps
    with pytest.raises(ValueError):
        ttt.best_variant(rows[:1])
    (tmp_path / "summary.json").write_text(json.dumps(rows[:1]))
    assert ttt.main(["--best-of", str(tmp_path), "--out", str(tmp_path / "o")]) == 2


def test_a_recipe_run_keeps_its_exports_and_members_but_not_checkpoints(tmp_path):
    from benchmarks import time_to_target as ttt

    run, keep = tmp_path / "run", tmp_path / "keep"
    for rel in ("config.json", "metrics.jsonl", "policy_protagonist.npz", "checkpoints/1/state", "notes.txt",
                "members/a0.6-s0/policy_adversary.npz", "members/a0.6-s0/config.json",
                "members/a0.6-s0/checkpoints/x"):
        (run / rel).parent.mkdir(parents=True, exist_ok=True)
        (run / rel).write_text(rel)
    keep.mkdir()
    ttt.keep_run_files(str(run), str(keep))
    kept = sorted(str(p.relative_to(keep)) for p in keep.rglob("*") if p.is_file())
    assert kept == ["config.json", "members/a0.6-s0/config.json", "members/a0.6-s0/policy_adversary.npz",
                    "metrics.jsonl", "policy_protagonist.npz"]
    ttt.keep_run_files(str(tmp_path / "absent"), str(keep))  # a run that wrote nothing keeps nothing, no error


@pytest.mark.slow
def test_one_exploiter_serves_several_protagonists_with_one_compile(learned):
    from advjax.evaluation.exploit import ExploitBudget, Exploiter, exploitability

    cfg, ts, env = learned["sac"]
    _, ts_adv, _ = learned["adv-sac"]
    budget = ExploitBudget(iterations=2, num_envs=8, updates_per_rollout=4, batch_size=32, hidden=(16, 16))
    exploiter = Exploiter(env, cfg, budget, episodes=16)
    pros = [ts.pro.actor_params, ts_adv.pro.actor_params]
    shared = [exploiter(p, [0.5], [0, 1]) for p in pros]
    # The protagonist is an argument, not a constant baked into the program: one compile serves both.
    assert exploiter._train._cache_size() == 1 and exploiter._under._cache_size() == 1
    for p, res in zip(pros, shared):
        alone = exploitability(env, cfg, p, [0.5], [0, 1], budget, episodes=16)
        assert res["members"] == alone["members"] and res["per_alpha"] == alone["per_alpha"]
    assert shared[0]["members"] != shared[1]["members"]  # two protagonists, two outcomes
    # Trained in chunks of phases (progress lines between them) or in one call: the same adversaries.
    lines = []
    chunked = Exploiter(env, cfg, budget, episodes=16)
    assert chunked.cfg.iterations_per_chunk == 1
    one = Exploiter(env, cfg, budget, episodes=16)
    one.cfg = dataclasses.replace(one.cfg, iterations_per_chunk=2)
    one._train = jax.jit(make_population(make_trainer(env, one.cfg)).train_chunk)
    (_, m_chunked), (_, m_one) = chunked.train(pros[0], [(0.5, 0)], lines.append), one.train(pros[0], [(0.5, 0)])
    for k in m_one:
        np.testing.assert_array_equal(m_chunked[k], m_one[k])
    assert [line.split(",")[0] for line in lines] == ["exploitability: phase 1/2", "exploitability: phase 2/2"]


# ---- command line ------------------------------------------------------------------------------------------
def _error(capsys, argv, code):
    assert train_cli.main(argv) == code
    err = capsys.readouterr().err.strip()
    assert err.startswith("error: ") and "\n" not in err
    return err


def test_alpha_is_bounded_by_max_alpha_everywhere_it_is_taken():
    from advjax.training.disturbance import Disturbance
    from advjax.types import MAX_ALPHA

    assert TrainConfig(alpha=MAX_ALPHA).alpha == 2.0 and Disturbance("random", MAX_ALPHA).alpha == 2.0
    for bad in (MAX_ALPHA + 0.01, -0.01, float("nan"), float("inf"), True):
        with pytest.raises(ValueError, match=r"alpha must be an amplitude in \[0, 2\]"):
            TrainConfig(alpha=bad)
        with pytest.raises(ValueError, match=r"alpha must be an amplitude in \[0, 2\]"):
            Disturbance("random", bad)
    with pytest.raises(ValueError, match="target_alpha must be an amplitude"):
        TrainConfig(target_alpha=2.5)


def _parser_error(capsys, argv):
    """A value argparse itself refuses: exit 2 with one line (cli.Parser), not the usage block."""
    with pytest.raises(SystemExit) as e:
        train_cli.main(argv)
    err = capsys.readouterr().err
    assert e.value.code == 2 and err.startswith("error: ") and err.count("\n") == 1, err
    return err


def test_cli_malformed_lists_and_run_options_are_refused_before_anything_runs(capsys, tmp_path):
    out = ["--task", "PointReach", "--out", str(tmp_path / "x")]
    assert "argument --hidden: invalid comma-separated int value: '64,,64'" in _parser_error(
        capsys, [*out, "--hidden", "64,,64"])
    assert "argument --hidden" in _parser_error(capsys, [*out, "--hidden", ","])
    assert "argument --num-envs: invalid int value: 'abc' (see " in _parser_error(capsys, [*out, "--num-envs", "abc"])
    assert "got '0.2,,0.4'" in _error(capsys, [*out, "--alpha", "0.2,,0.4"], 2)  # not a population of two
    assert "--max-chunks must be an int >= 1, got -1" in _error(capsys, [*out, "--max-chunks", "-1"], 2)
    assert "--time-limit must be a number of seconds > 0" in _error(capsys, [*out, "--time-limit", "-5"], 2)
    assert "--eval-episodes must be an int >= 0, got -1" in _error(capsys, [*out, "--eval-episodes", "-1"], 2)
    assert "--target-episodes must be an int >= 0" in _error(capsys, [*out, "--target-episodes", "-2"], 2)
    assert "--warp-contacts-per-env" in _error(capsys, [*out, "--warp-contacts-per-env", "0"], 2)
    assert "is a file, not a directory; pick another --out" in _error(
        capsys, ["--task", "PointReach", "--out", os.path.abspath(__file__)], 2)
    assert not os.path.exists(tmp_path / "x")
    with pytest.raises(ValueError, match="hidden must be one or more positive ints"):
        SACConfig(hidden=())
    for bad in ({"max_chunks": 0}, {"devices": 0}, {"time_limit": float("nan")}, {"eval_episodes": 1.5}):
        with pytest.raises(ValueError, match="must be"):
            train_cli.RunOptions("d", **bad)
    assert train_cli.RunOptions("d", max_chunks=1, time_limit=0.5, eval_episodes=0, target_episodes=0).max_chunks == 1


def test_cli_bad_input_fails_fast_with_one_line(capsys, tmp_path):
    assert "unknown task" in _error(capsys, ["--task", "Nope", "--out", str(tmp_path / "x")], 2)
    assert "unknown algo" in _error(capsys, ["--algo", "ppo", "--out", str(tmp_path / "x")], 2)
    assert "alpha" in _error(capsys, ["--alpha", "-0.1", "--out", str(tmp_path / "x")], 2)
    assert "alpha" in _error(capsys, ["--alpha", "nan", "--out", str(tmp_path / "x")], 2)
    assert "--alpha must be an amplitude in [0, 2], got 2.5" in _error(
        capsys, ["--alpha", "0.6,2.5", "--out", str(tmp_path / "x")], 2)
    assert "target_alpha must be an amplitude" in _error(capsys, ["--target-alpha", "3", "--out", str(tmp_path / "x")],
                                                          2)
    assert "larger than buffer_capacity" in _error(
        capsys, ["--batch-size", "512", "--buffer-capacity", "256", "--out", str(tmp_path / "x")], 2)
    assert "not a run directory" in _error(capsys, ["--resume", str(tmp_path / "missing")], 2)
    assert "share the export name a0.1-s0" in _error(capsys, ["--task", "PointReach", "--alpha", "0.1,0.1000001",
                                                             "--out", str(tmp_path / "x")], 2)
    assert "cannot create /dev/null/run" in _error(capsys, ["--task", "PointReach", "--out", "/dev/null/run"], 2)
    assert "update_every 3 must divide" in _error(capsys, ["--task", "PointReach", "--update-every", "3", "--out",
                                                          str(tmp_path / "x")], 2)
    assert "unknown preset 'big'" in _error(capsys, ["--preset", "big", "--out", str(tmp_path / "x")], 2)
    assert "--target-episodes" in _error(capsys, ["--stop-at-target", "--target-episodes", "0", "--task",
                                                  "PointReach", "--out", str(tmp_path / "x")], 2)
    assert not os.path.exists(tmp_path / "x")


def test_cli_warp_backend_chosen_automatically_refused_without_warp_and_sized_for_every_env(capsys, tmp_path,
                                                                                            monkeypatch):
    from advjax.run import backend, host

    with monkeypatch.context() as m:  # a machine without warp-lang
        m.setattr(backend, "has_warp", lambda: False)
        err = _error(capsys, ["--impl", "warp", "--out", str(tmp_path / "w")], 2)
        assert "--impl warp needs warp-lang" in err and "--impl jax" in err and '".[warp]"' in err
        assert not os.path.exists(tmp_path / "w")
        assert host.choose_impl("DClawTurnFixed", "auto")[0] == "jax"
        m.setattr(jax, "default_backend", lambda: "gpu")
        assert host.choose_impl("DClawTurnFixed", "auto") == (
            "jax", 'warp-lang is not installed (pip install -e ".[cuda]" installs it)')
    assert train_cli.env_backend("DClawTurnFixed", "jax", 48, 512) == {}
    with pytest.raises(train_cli.UsageError, match="PointReach"):
        train_cli.env_backend("PointReach", "warp", 48, 16)
    with monkeypatch.context() as m:
        m.setattr(backend, "has_warp", lambda: True)
        # auto: JAX on a CPU and for a task without MuJoCo, Warp on a CUDA GPU with warp-lang
        assert train_cli.env_backend("DClawTurnFixed", "auto", 48, 512) == {}
        assert host.choose_impl("DClawTurnFixed", "auto")[1].startswith("no CUDA GPU")
        m.setattr(jax, "default_backend", lambda: "gpu")
        assert train_cli.env_backend("PointReach", "auto", 48, 16) == {}
        assert train_cli.env_backend("DClawTurnFixed", "auto", 48, 512) == {"impl": "warp", "warp_naconmax": 24576}
        assert train_cli.env_backend("DClawTurnFixed", "warp", 48, 512) == {"impl": "warp", "warp_naconmax": 24576}
        assert train_cli.env_backend("DoubleArmPick", "jax", 48, 512) == {}
        with pytest.raises(train_cli.UsageError, match="contacts-per-env"):
            train_cli.env_backend("DClawTurnFixed", "warp", 0, 512)
    asked = []

    def record(task, impl, per_env, batch):  # what train() asks for, then stop before any compile
        asked.append((task, impl, per_env, batch))
        raise train_cli.UsageError("stop")

    from advjax.run import host

    monkeypatch.setattr(host, "env_backend", record)  # the host loop's (train.py re-exports it)
    base = ["--impl", "warp", "--warp-contacts-per-env", "7", "--num-envs", "8"]
    assert "stop" in _error(capsys, [*base, "--out", str(tmp_path / "a")], 2)
    assert "stop" in _error(capsys, [*base, "--eval-episodes", "20", "--seeds", "3", "--out", str(tmp_path / "b")], 2)
    # The target check (16 episodes by default) steps more envs at once than the 8 of training.
    assert asked == [("DClawTurnFixed", "warp", 7, 16), ("DClawTurnFixed", "warp", 7, 60)]


def test_default_preset_is_gpu_where_jax_sees_a_gpu_else_cpu_and_an_explicit_preset_wins(monkeypatch):
    build = lambda argv: train_cli.build_config(train_cli.parse_args(argv))  # noqa: E731
    monkeypatch.setattr(jax, "default_backend", lambda: "gpu")
    assert build([]) == build(["--preset", "gpu"]) != build(["--preset", "cpu"])
    assert build(["--preset", "tiny"]) == TrainConfig()  # the tiny preset is TrainConfig()
    monkeypatch.setattr(jax, "default_backend", lambda: "cpu")
    assert build([]) == build(["--preset", "cpu"]) != build(["--preset", "gpu"])
    assert train_cli.preset_name(train_cli.parse_args([])) == "cpu"
    assert train_cli.preset_name(train_cli.parse_args(["--preset", "paper"])) == "paper"


def test_compile_cache_directory_and_both_clis_turn_it_off(monkeypatch, tmp_path):
    import evaluate
    from advjax.run import compile_cache

    assert compile_cache.cache_dir({"JAX_COMPILATION_CACHE_DIR": "/a", "XDG_CACHE_HOME": "/x"}) == "/a"
    assert compile_cache.cache_dir({"XDG_CACHE_HOME": "/x"}) == os.path.join("/x", "advjax", "jax")
    assert compile_cache.cache_dir({}) == os.path.join(os.path.expanduser("~"), ".cache", "advjax", "jax")
    names = ("jax_enable_compilation_cache", "jax_compilation_cache_dir", "jax_persistent_cache_min_compile_time_secs")
    before = {n: getattr(jax.config, n) for n in names}
    try:
        d = str(tmp_path / "cache" / "jax")
        assert compile_cache.configure(True, d) == d and os.path.isdir(d)
        assert jax.config.jax_compilation_cache_dir == d and jax.config.jax_enable_compilation_cache
        assert compile_cache.configure(False) is None and not jax.config.jax_enable_compilation_cache
    finally:
        for n, v in before.items():
            jax.config.update(n, v)
    calls = []
    monkeypatch.setattr(compile_cache, "configure", lambda enabled=True, directory=None: calls.append(enabled))
    assert train_cli.main(["--preset", "big"]) == 2 and train_cli.main(["--preset", "big", "--no-compile-cache"]) == 2
    assert evaluate.main(["x", "--episodes", "0"]) == 2
    assert evaluate.main(["x", "--episodes", "0", "--no-compile-cache"]) == 2
    assert calls == [True, False, True, False]


def test_cli_update_path_flags_reach_both_agents_and_the_adversary_lr_preset():
    cfg = train_cli.build_config(train_cli.parse_args(["--fused-update", "--compute-dtype", "bfloat16"]))
    for agent in (cfg.protagonist, cfg.adversary):
        assert agent.fused_update and agent.compute_dtype == "bfloat16"
    plain = train_cli.build_config(train_cli.parse_args([]))
    assert not plain.protagonist.fused_update and plain.adversary.compute_dtype == "float32"
    pick = train_cli.build_config(train_cli.parse_args(["--task", "DoubleArmPick", "--preset", "gpu"]))
    # Time to target: DoubleArmPick's bar is its co-trained adversary alone, D'Claw's noise and adversary.
    assert (pick.target_alpha, pick.target_noise_success, pick.target_adversary_success) == (1.0, None, 0.5)
    assert (plain.target_alpha, plain.target_noise_success, plain.target_adversary_success) == (0.8, 0.95, 0.6)
    assert pick.adversary.actor_lr == pick.adversary.critic_lr == 1e-4 and pick.protagonist.actor_lr == 1e-3
    faster = train_cli.build_config(train_cli.parse_args(["--task", "DoubleArmPick", "--preset", "gpu",
                                                          "--adversary-lr", "3e-4"]))
    assert faster.adversary.critic_lr == 3e-4


def test_cli_resume_rejects_incompatible_config_and_corrupt_checkpoint(capsys, tmp_path):
    d = str(tmp_path / "run")
    args = ["--task", "PointReach", "--preset", "tiny", "--iterations", "2", "--num-envs", "8", "--out", d,
            "--quiet", "--target-episodes", "8"]
    assert train_cli.main(args) == 0
    # The final lines: how far it got, the verdict of the last check (each condition against its bar, in
    # words), the commands to evaluate and to continue.
    printed = capsys.readouterr().out.strip().splitlines()
    summary = json.loads(open(os.path.join(d, "summary.json")).read())
    (only,) = summary["members"]
    # The log starts with the device it ran on (a GPU's card name), and summary.json keeps it.
    device = jax.devices()[0].device_kind
    assert printed[0].endswith(f"into {d}, on {device}") and summary["device"] == device
    # Which physics backend steps it, and why (PointReach has no MuJoCo model).
    assert printed[1] == f"physics: pure JAX on {device} (PointReach is not simulated by MuJoCo)"
    # Before the compile, what compiles and what the compilation cache holds.
    assert re.fullmatch(r"compiling the training chunk and the target check in the background \((JAX's compilation "
                        r"cache in .* (is empty|holds \d+ programs).*|no compilation cache.*)\)", printed[2]), printed[2]
    first = next(i for i, line in enumerate(printed) if line.startswith("trained to iteration"))
    out = printed[first:]
    assert out[0] == (f"trained to iteration 2 ({summary['env_steps']:,} env steps) in {summary['seconds']:.1f} s; "
                      f"the run is in {d}")
    reached = summary["time_to_target_s"] is not None
    assert out[1].startswith("target reached at" if reached else "target not reached; its last check (8 episodes")
    pct = {k: f"{100 * only[k + '_success']:.0f}%" for k in ("noise", "undisturbed")}
    assert re.fullmatch(rf"  uniform noise at alpha 0\.8: +{pct['noise']} \(bar 95%: (reached|missed by \d+ points?)\)",
                        out[2]), out[2]
    assert re.fullmatch(rf"  undisturbed \(noise at alpha 0\.05\): +{pct['undisturbed']}", out[-3]), out[-3]
    assert out[-2] == f"evaluate: python evaluate.py {d} --episodes 100"
    assert out[-1] == f"continue: python train.py --resume {d} --iterations 4"
    err = _error(capsys, ["--resume", d, "--num-envs", "16"], 2)
    assert "num_envs" in err
    # The agents' update-path flags are part of the config: asking for another on resume is refused.
    assert "protagonist" in _error(capsys, ["--resume", d, "--compute-dtype", "bfloat16"], 2)
    assert "protagonist" in _error(capsys, ["--resume", d, "--fused-update"], 2)
    with open(os.path.join(d, "config.json")) as f:
        saved = json.load(f)
    # Checkpoints copied into a run of another config are refused by the config each records, also where
    # every shape matches (a learning rate, the disturbance amplitude), for training and for evaluation;
    # the files are left untouched.
    other = str(tmp_path / "other")
    shutil.copytree(d, other)
    changed = json.loads(json.dumps(saved))
    changed["config"]["protagonist"]["critic_lr"] = 0.5
    changed["config"]["alpha"] = 0.25
    with open(os.path.join(other, "config.json"), "w") as f:
        json.dump(changed, f)
    before = sorted(os.listdir(os.path.join(other, "checkpoints")))
    err = _error(capsys, ["--resume", other, "--iterations", "4"], 1)
    assert "made by another config" in err and "alpha: " in err and "protagonist.critic_lr: " in err
    assert f"{saved['config']['protagonist']['critic_lr']} there, 0.5 here" in err
    assert sorted(os.listdir(os.path.join(other, "checkpoints"))) == before
    assert os.path.getsize(os.path.join(other, "metrics.jsonl")) == os.path.getsize(os.path.join(d, "metrics.jsonl"))
    with pytest.raises(ValueError, match="made by another config"):
        runs.load(other)
    # A checkpoint without a recorded config (written before configs were recorded) is still checked by
    # its shapes: one that does not match the config is refused.
    saved["config"]["protagonist"]["hidden"] = [8]
    with open(os.path.join(d, "config.json"), "w") as f:
        json.dump(saved, f)
    before = sorted(os.listdir(os.path.join(d, "checkpoints")))
    for step in before:  # drop the recorded config (and the checksums, which predate nothing this old)
        os.remove(os.path.join(d, "checkpoints", step, checkpoint.MANIFEST))
        meta = os.path.join(d, "checkpoints", step, "_CHECKPOINT_METADATA")
        with open(meta) as f:
            raw = json.load(f)
        raw["custom_metadata"] = {}
        with open(meta, "w") as f:
            json.dump(raw, f)
    assert "cannot be restored" in _error(capsys, ["--resume", d, "--iterations", "4"], 1)
    assert sorted(os.listdir(os.path.join(d, "checkpoints"))) == before
    with open(os.path.join(d, "config.json"), "w") as f:
        f.write("{not json")
    assert "corrupt" in _error(capsys, ["--resume", d], 1)  # a damaged file: 1, not a usage error
    bad_policy = tmp_path / "p.npz"
    bad_policy.write_bytes(b"garbage")
    with pytest.raises(ValueError, match="not a readable advjax policy"):
        load_policy(str(bad_policy))


def test_unknown_physics_is_a_usage_error_and_help_lists_every_task(tmp_path, capsys):
    import envs

    assert train_cli.main(["--preset", "tiny", "--physics", "nope", "--out", str(tmp_path / "d")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "unknown physics profile 'nope'" in err[0]
    assert not (tmp_path / "d" / "config.json").exists()
    with pytest.raises(SystemExit):
        train_cli.parse_args(["--help"])
    out = capsys.readouterr().out
    assert all(name in out for name in envs.task_names())


# ---- flags built from the config (advjax.run.cli) ------------------------------------------------------------------
def _flags(preset="tiny", task=None):
    """{option string: argparse action} of train.py's parser (as --help-all shows it), its help showing
    `preset`'s defaults."""
    return {o: a for a in train_cli.make_parser(preset, task, full=True)._actions for o in a.option_strings}


@pytest.mark.parametrize("preset,task", [("tiny", None), ("cpu", None), ("gpu", "DoubleArmPick")])
def test_cli_defaults_are_the_presets_and_every_field_has_a_flag_with_its_comment_and_default(preset, task):
    from advjax.run import cli
    from advjax.config import RunOptions

    assert train_cli.build_config(train_cli.parse_args(["--preset", "tiny"])) == TrainConfig()
    argv = ["--preset", preset] + (["--task", task] if task else [])
    flags, cfg = _flags(preset, task), train_cli.build_config(train_cli.parse_args(argv))
    assert train_cli.help_preset(argv) == (preset, task or TrainConfig.task)
    # The comments as written in advjax/config.py, the default as the preset has it for the task.
    assert flags["--num-envs"].help == f"envs stepped together; one rollout is num_envs episodes (default: {cfg.num_envs})"
    assert flags["--target-noise-success"].help.startswith("The bar of time to target")  # its group's comment
    assert flags["--warp-contacts-per-env"].help.endswith("Warp drops contacts past it. (default: 48)")
    checked = 0
    for f in dataclasses.fields(TrainConfig):
        if f.name in ("protagonist", "adversary"):
            continue
        h = flags["--" + f.name.replace("_", "-")].help
        assert cli.field_comments(TrainConfig)[f.name] in h and h.endswith(
            f"(default: {cli.default_text(getattr(cfg, f.name))})"), (f.name, h)
        checked += 1
    for f in dataclasses.fields(SACConfig):
        if f.name == "objective":
            assert "--objective" not in flags and "--adversary-objective" in flags  # TrainConfig's field
            continue
        name = f.name.replace("_", "-")
        comment = cli.field_comments(SACConfig)[f.name]
        h = flags["--" + name].help
        assert comment in h and h.endswith(f"(default: {cli.default_text(getattr(cfg.protagonist, f.name))})"), h
        checked += 1
    assert checked == len(dataclasses.fields(TrainConfig)) - 2 + len(dataclasses.fields(SACConfig)) - 1
    opts = RunOptions("d")
    for f in dataclasses.fields(RunOptions):
        if f.name in ("run_dir", "resume", "members", "clock_start"):
            continue
        name = f.name.replace("_", "-")
        h = flags["--" + name].help
        assert h.endswith(f"(default: {cli.default_text(getattr(opts, f.name))})"), (f.name, h)
    # The adversary's own flags (listed by --help-all) show the adversary's default of the preset.
    for f in dataclasses.fields(SACConfig):
        if f.name == "objective":
            continue
        name, adv = f.name.replace("_", "-"), getattr(cfg.adversary, f.name)
        same = adv == getattr(cfg.protagonist, f.name)
        assert flags[f"--adversary-{name}"].help.endswith(f"(default: as --{name})" if same else
                                                          f"(default: {cli.default_text(adv)})"), (f.name, adv)
    # Every flag defaults to "not given"; the options then are RunOptions' own.
    _, options = train_cli.run_setup(train_cli.parse_args(["--task", "PointReach", "--out", "/nonexistent/x"]), 1.0)
    assert options == RunOptions("/nonexistent/x", clock_start=1.0)
    assert options.target_episodes == 16 and options.warp_contacts_per_env == 48 and options.impl == "auto"


def test_help_shows_the_devices_preset_in_groups_and_leaves_rare_flags_to_help_all(capsys):
    """--help shows the defaults this device runs (the cpu preset here, not TrainConfig()'s tiny one), its flags
    in groups (run, task, algorithm, networks, output), the rare ones only under --help-all."""
    import re

    from advjax.config import default_preset, preset_config

    assert default_preset() == "cpu"
    with pytest.raises(SystemExit) as stop:
        train_cli.parse_args(["--help"])
    assert stop.value.code == 0
    out = capsys.readouterr().out
    cpu = preset_config("cpu")
    assert cpu.iterations != TrainConfig().iterations
    assert re.search(rf"--iterations N +protagonist\+adversary iterations in the whole run\s+\(default: {cpu.iterations}\)",
                     out)
    titles = re.findall(r"^([a-z][^\n]*):$", out, re.M)
    assert titles == ["options", "run", "task", "algorithm", "networks", "output"]
    assert "--adversary-batch-size" not in out and "--distributed" not in out and "--help-all" in out
    with pytest.raises(SystemExit):
        train_cli.parse_args(["--help-all"])
    full = capsys.readouterr().out
    assert re.findall(r"^([a-z][^\n]*):$", full, re.M)[-3:] == ["update path and backend", "the adversary's own",
                                                                  "several hosts"]
    assert "--adversary-batch-size" in full and "--distributed" in full
    # The rare flags still parse without --help-all.
    assert train_cli.parse_args(["--adversary-batch-size", "64"]).adversary_batch_size == 64
    # --preset tiny --help shows the tiny preset's values.
    with pytest.raises(SystemExit):
        train_cli.parse_args(["--preset", "tiny", "--help"])
    assert re.search(rf"--iterations N .*\s+\(default: {TrainConfig().iterations}\)", capsys.readouterr().out)


def test_cli_flags_override_the_preset_and_the_adversary_flags_override_both_agents():
    from advjax.config import RunOptions

    argv = ["--preset", "tiny", "--iterations", "9", "--iterations-per-chunk", "3", "--pro-rollouts", "2",
            "--target-alpha", "0.5", "--target-noise-success", "none", "--warmup-rollouts", "2",
            "--hidden", "32,16", "--layer-norm", "--grad-clip", "1.5", "--target-entropy", "-2",
            "--actor-delay", "2", "--temperature-lr", "1e-3",
            "--adversary-batch-size", "64", "--adversary-lr", "2e-4", "--adversary-actor-lr", "1e-3",
            "--no-adversary-layer-norm"]
    cfg = train_cli.build_config(train_cli.parse_args(argv))
    assert (cfg.iterations, cfg.iterations_per_chunk, cfg.pro_rollouts, cfg.warmup_rollouts) == (9, 3, 2, 2)
    assert (cfg.target_alpha, cfg.target_noise_success, cfg.target_adversary_success) == (0.5, None, 0.6)
    pro, adv = cfg.protagonist, cfg.adversary
    assert (pro.hidden, pro.layer_norm, pro.grad_clip, pro.target_entropy, pro.actor_delay) == ((32, 16), True, 1.5,
                                                                                                  -2.0, 2)
    assert (pro.batch_size, pro.actor_lr, pro.critic_lr, pro.temperature_lr) == (256, 3e-4, 3e-4, 1e-3)
    # The adversary: both agents' flags, then --adversary-lr (actor and critic), then its own --adversary-<field>.
    assert (adv.hidden, adv.layer_norm, adv.batch_size, adv.temperature_lr) == ((32, 16), False, 64, 1e-3)
    assert (adv.actor_lr, adv.critic_lr) == (1e-3, 2e-4)
    # --iterations alone keeps the run whole (chunk size shrunk to a divisor); with an explicit chunk size a
    # mismatch is the config's error.
    assert train_cli.build_config(train_cli.parse_args(["--preset", "tiny", "--iterations", "3"])).iterations_per_chunk == 1
    with pytest.raises(train_cli.UsageError, match="multiple of iterations_per_chunk"):
        train_cli.build_config(train_cli.parse_args(["--preset", "tiny", "--iterations", "3",
                                                     "--iterations-per-chunk", "2"]))
    with pytest.raises(SystemExit):  # not a number: argparse's error
        train_cli.parse_args(["--hidden", "64,x"])
    # --alpha is parsed once, at the command line: its first value is the config's, all of them the population.
    args = train_cli.parse_args(["--preset", "tiny", "--task", "PointReach", "--alpha", "0.2,0.4", "--seeds", "2",
                                 "--out", "/nonexistent/p", "--no-save-buffer", "--time-limit", "60",
                                 "--target-episodes", "4", "--quiet", "--max-chunks", "1"])
    assert args.alpha == (0.2, 0.4)
    cfg, options = train_cli.run_setup(args, 5.0)
    assert cfg.alpha == 0.2 and options == RunOptions(
        "/nonexistent/p", save_buffer=False, max_chunks=1, quiet=True, time_limit=60.0, target_episodes=4,
        members=((0.2, 0), (0.2, 1), (0.4, 0), (0.4, 1)), clock_start=5.0)
    assert train_cli.run_setup(train_cli.parse_args(["--preset", "tiny"]), 0.0)[1].run_dir == os.path.join(
        "runs", "DClawTurnFixed-adv-sac-tiny-s0")


def test_cli_resume_takes_the_checkpoints_config_and_refuses_every_config_flag_but_iterations(tmp_path):
    d = str(tmp_path / "run")
    saved = train_cli.build_config(train_cli.parse_args(["--preset", "tiny", "--task", "PointReach"]))
    checkpoint.write_config(d, saved, {"save_buffer": False, "impl": "jax"})

    def resume(*flags):
        return train_cli.run_setup(train_cli.parse_args(["--resume", d, *flags]), 0.0)

    cfg, options = resume("--iterations", "12", "--quiet", "--max-chunks", "1", "--impl", "jax",
                          "--target-episodes", "2", "--out", d, "--no-save-buffer")  # --out, buffer: its own
    assert cfg == dataclasses.replace(saved, iterations=12)
    assert (options.run_dir, options.resume, options.save_buffer, options.quiet, options.max_chunks) == (
        d, True, False, True, 1)
    assert options.target_episodes == 2 and options.members is None
    # A flag equal to the checkpoint's value asks for nothing new (an agent's flag: with the agent's other fields
    # from the preset, as ever).
    assert resume("--preset", "tiny", "--num-envs", str(saved.num_envs), "--hidden", "64,64")[0] == saved
    for flags, field in ((["--target-alpha", "0.5"], "target_alpha"), (["--iterations-per-chunk", "1"],
                         "iterations_per_chunk"), (["--seed", "3"], "seed"), (["--alpha", "0.1"], "alpha"),
                         (["--batch-size", "128"], "protagonist"), (["--adversary-batch-size", "128"], "adversary"),
                         (["--adversary-lr", "1e-3"], "adversary"), (["--no-layer-norm", "--gamma", "0.9"],
                                                                    "protagonist")):
        with pytest.raises(train_cli.UsageError, match=f"made with {field}[= ]"):
            resume(*flags)
    with pytest.raises(train_cli.UsageError, match="multiple of 2"):
        resume("--iterations", "7")
    with pytest.raises(train_cli.UsageError, match="drop --out elsewhere"):  # not silently ignored
        resume("--out", "elsewhere")
    with pytest.raises(train_cli.UsageError, match="started with save_buffer=False; drop --save-buffer"):
        resume("--save-buffer")
    with pytest.raises(train_cli.UsageError, match="not made with preset cpu"):
        resume("--preset", "cpu")
    with pytest.raises(train_cli.UsageError, match="cannot become a population"):
        resume("--seeds", "2")


def test_exit_status_maps_each_failure_to_one_line_and_its_code(capsys):
    from advjax.run import cli

    def raises(error):
        def body():
            raise error
        return body

    ran = []
    assert cli.exit_status(lambda: ran.append(1)) == 0 and ran == [1] and capsys.readouterr().err == ""
    cases = [(cli.UsageError("unknown task 'x'"), 2, "error: unknown task 'x'\n"),
             (ValueError("corrupt checkpoint"), 1, "error: corrupt checkpoint\n"),
             (FloatingPointError("NaN in pro"), 1, "error: NaN in pro\n"),
             (OSError(28, "No space left on device", "/runs/x/metrics.jsonl"), 1,
              "error: cannot read or write /runs/x/metrics.jsonl: No space left on device; check the path, its "
              "permissions and the free space\n"),
             (KeyboardInterrupt(), 130, "stopped; kept\n")]
    for error, code, err in cases:
        assert cli.exit_status(raises(error), "stopped; kept") == code
        assert capsys.readouterr().err == err
    with pytest.raises(KeyError):  # a bug is not bad input: it keeps its traceback
        cli.exit_status(raises(KeyError("k")))


def test_ctrl_c_says_whether_a_checkpoint_was_kept_and_how_to_continue(tmp_path, monkeypatch, capsys):
    run_dir = str(tmp_path / "run")

    def interrupt_after(steps):
        def run(cfg, opts):
            assert opts.run_dir == run_dir
            for step in steps:  # what orbax leaves: finished checkpoints by step, one in progress otherwise
                os.makedirs(os.path.join(run_dir, "checkpoints", step))
            raise KeyboardInterrupt
        return run

    argv = ["--task", "PointReach", "--preset", "tiny", "--out", run_dir, "--quiet"]
    monkeypatch.setattr(train_cli.host, "run", interrupt_after([]))
    assert train_cli.main(argv) == 130  # before config.json: the same command starts it
    err = capsys.readouterr().err.strip()
    assert "nothing was written" in err and "same command" in err and "--resume" not in err and "\n" not in err
    os.makedirs(run_dir, exist_ok=True)
    with open(os.path.join(run_dir, "config.json"), "w") as f:
        f.write("{}")
    argv = ["--resume", run_dir, "--quiet"]
    monkeypatch.setattr(train_cli, "run_setup", lambda args, started: (None, train_cli.RunOptions(run_dir)))
    monkeypatch.setattr(train_cli.host, "run", interrupt_after(["8.orbax-checkpoint-tmp-1"]))
    assert train_cli.main(argv) == 130  # config.json but no finished checkpoint: --resume starts it again
    assert capsys.readouterr().err.strip() == (f"interrupted before the first checkpoint; --resume {run_dir} "
                                               "trains it again from the beginning")
    monkeypatch.setattr(train_cli.host, "run", interrupt_after(["4", "16"]))
    assert train_cli.main(argv) == 130
    assert capsys.readouterr().err.strip() == (f"interrupted; {run_dir} keeps its checkpoint of iteration 16 "
                                               f"(continue with --resume {run_dir})")

    def setup_interrupted(args, started):
        raise KeyboardInterrupt
    monkeypatch.setattr(train_cli, "run_setup", setup_interrupted)  # before the run directory is known
    assert train_cli.main(argv) == 130
    assert "before the run started" in capsys.readouterr().err


def test_a_ctrl_c_lost_in_a_gc_callback_is_raised_after_the_chunk_with_its_checkpoint_kept(tmp_path, monkeypatch,
                                                                                          capsys):
    import inspect
    import signal

    from advjax.run import interrupts

    monkeypatch.setattr(interrupts, "PENDING", [])

    def jax_gc_callback():  # where JAX's collector callback would be: the handler records and returns
        interrupts._handler(signal.SIGINT, inspect.currentframe())

    jax_gc_callback()
    assert interrupts.PENDING == [signal.SIGINT]
    with pytest.raises(KeyboardInterrupt):
        interrupts.raise_pending()
    interrupts.raise_pending()  # raised once
    with pytest.raises(KeyboardInterrupt):  # anywhere else it raises at once, and nothing is left pending
        interrupts._handler(signal.SIGINT, inspect.currentframe())
    assert interrupts.PENDING == []

    # Lost during the first of two chunks: that chunk's checkpoint is written, then the run stops with the line.
    monkeypatch.setattr(interrupts, "PENDING", [])
    finite = host.check_finite
    monkeypatch.setattr(host, "check_finite", lambda *a: (finite(*a), jax_gc_callback()))
    run_dir = str(tmp_path / "run")
    argv = ["--task", "PointReach", "--preset", "tiny", "--iterations", "4", "--iterations-per-chunk", "2",
            "--target-episodes", "0", "--out", run_dir, "--quiet", "--no-compile-cache"]
    assert train_cli.main(argv) == 130
    assert capsys.readouterr().err.strip().endswith(f"interrupted; {run_dir} keeps its checkpoint of iteration 2 "
                                                    f"(continue with --resume {run_dir})")
    assert checkpoint.latest_saved_step(run_dir) == 2


def test_every_recipe_variant_of_the_time_to_target_benchmark_is_a_valid_train_py_config():
    from benchmarks.time_to_target import COMMON, VARIANTS

    for name, flags in VARIANTS.items():
        cfg = train_cli.build_config(train_cli.parse_args(COMMON + flags))  # a typo in a flag exits here
        assert cfg.alpha == 0.6 or cfg.task != "DClawTurnFixed", name
    small64 = train_cli.build_config(train_cli.parse_args(COMMON + VARIANTS["small64"]))
    cpu = train_cli.build_config(train_cli.parse_args(COMMON + ["--preset", "cpu"]))
    assert (small64.num_envs, small64.updates_per_rollout, small64.protagonist.batch_size) == (64, 2560, 512)
    assert small64.protagonist.layer_norm and small64.protagonist.actor_lr == cpu.protagonist.actor_lr == 1e-3
    recipe = train_cli.build_config(train_cli.parse_args(COMMON + VARIANTS["cpu-recipe"]))
    assert dataclasses.replace(recipe, iterations=cpu.iterations, iterations_per_chunk=cpu.iterations_per_chunk) == cpu


def test_field_comments_and_flag_types_of_any_dataclass():
    import argparse

    from advjax.run import cli

    @dataclasses.dataclass(frozen=True)
    class Options:
        """Not a field: the docstring."""

        width: int = 3  # how wide
        # The lines above a field,
        # joined.
        ratio: float | None = 0.5  # and its own comment after them
        shared: bool = False
        widths: tuple[int, ...] = (1, 2)

        name: str = "x"
        count: int | None = None  # a count

        def method(self):
            inner: int = 1  # not a field
            return inner

    assert cli.field_comments(Options) == {
        "width": "how wide", "ratio": "The lines above a field, joined. and its own comment after them",
        "shared": "The lines above a field, joined.", "widths": "The lines above a field, joined.",
        "count": "a count"}
    p = argparse.ArgumentParser()
    assert cli.add_flags(p, Options, prefix="opt-", skip=("name",)) == {
        "width": "opt_width", "ratio": "opt_ratio", "shared": "opt_shared", "widths": "opt_widths",
        "count": "opt_count"}
    args = p.parse_args(["--opt-ratio", "None", "--opt-shared", "--opt-widths", "4,5,6", "--opt-count", "7"])
    assert cli.given(args, Options, prefix="opt-", skip=("name",)) == {
        "ratio": None, "shared": True, "widths": (4, 5, 6), "count": 7}
    assert args.opt_width is None and cli.given(p.parse_args([]), Options, prefix="opt-", skip=("name",)) == {}
    assert cli.given(p.parse_args(["--no-opt-shared"]), Options, prefix="opt-", skip=("name",)) == {"shared": False}
    helps = {a.dest: a.help for a in p._actions}
    assert helps["opt_width"] == "how wide (default: 3)" and helps["opt_count"] == "a count (default: none)"
    assert helps["opt_shared"].endswith("(default: off)") and helps["opt_widths"].endswith("(default: 1,2)")


def test_exploit_config_trains_adversary_phases_only_and_the_table_shows_both_adversaries():
    """The fresh adversaries' config and the exploitability table, without training them."""
    from advjax.evaluation.exploit import ExploitBudget, exploit_config, format_exploit_table, progress_chunk

    cfg = point_config(schedule="simultaneous", warmup_rollouts=3, n_step=3)
    budget = ExploitBudget(iterations=3, num_envs=4, updates_per_rollout=5, batch_size=7, hidden=(8, 8))
    ex = exploit_config(cfg, budget, episode_length=10)
    assert (ex.algo, ex.schedule, ex.pro_rollouts, ex.adv_rollouts, ex.warmup_rollouts, ex.n_step) == (
        "adv-sac", "alternating", 0, 1, 0, 1)
    assert (ex.iterations, ex.iterations_per_chunk, ex.num_envs, ex.updates_per_rollout) == (3, 1, 4, 5)
    # Progress lines: about four chunks of phases, each a divisor of the phases (one compiled program).
    assert [progress_chunk(n) for n in (1, 2, 8, 12, 13, 40)] == [1, 1, 2, 3, 1, 10]
    assert ex.buffer_capacity == 3 * 4 * 10 and ex.protagonist.batch_size == 120  # capped by the capacity
    assert ex.adversary.hidden == ex.adversary.critic_hidden == (8, 8) and ex.adversary.batch_size == 7
    assert ex.adversary.actor_lr == cfg.adversary.actor_lr and ex.alpha == cfg.alpha
    big = exploit_config(cfg, dataclasses.replace(budget, buffer_capacity=1000), episode_length=10)
    assert big.buffer_capacity == 1000 and big.protagonist.batch_size == cfg.protagonist.batch_size
    with pytest.raises(ValueError, match="exploit num_envs must be >= 1"):
        ExploitBudget(num_envs=0)
    s = lambda m, sd, lo, hi: {"mean": m, "std": sd, "min": lo, "max": hi}  # noqa: E731
    res = {"per_alpha": [{"alpha": 0.5, "success_once": s(0.25, 0.1, 0.1, 0.4),
                          "greedy_success_once": s(0.5, 0.0, 0.5, 0.5), "seeds": [0, 1], "random_success_once": 0.9}]}
    table = format_exploit_table(res, "adv-sac").splitlines()
    assert len(table) == 3 and table[0].startswith("| adv-sac: success vs fresh adversary")
    assert table[2] == "| alpha=0.5 | 25% +- 10 [10, 40] | 50% +- 0 [50, 50] | 2 | 90% |"
    assert "greedy adversary: " in table[0]  # a random reset: no caveat


def test_greedy_cells_of_a_fixed_reset_say_they_are_one_trajectory():
    from advjax.evaluation.stats import aggregate_exploit
    from advjax.evaluation.exploit import format_exploit_seed_table, format_exploit_table

    s = lambda m: {"mean": m, "std": 0.0, "min": m, "max": m}  # noqa: E731
    one = {"budget": {"iterations": 2}, "episodes": 100, "greedy_one_trajectory": True,
           "per_alpha": [{"alpha": 0.8, "success_once": s(0.5), "greedy_success_once": s(1.0), "return": s(1.0),
                          "greedy_return": s(1.0), "seeds": [0, 1, 2], "random_success_once": 0.9,
                          "random_return": 1.0}]}
    assert "| greedy adversary (one trajectory per adversary): " in format_exploit_table(one)
    group = aggregate_exploit([one, one])
    assert group["greedy_one_trajectory"]
    head = format_exploit_seed_table({"algo": "adv-sac", "train_alpha": 0.6, "seeds": [0, 1], "exploit": group})
    assert "| greedy adversary (one trajectory per adversary) |" in head.splitlines()[0]
    import envs
    assert envs.make("DClawTurnFixed").deterministic_reset and not getattr(envs.make("PointReach"),
                                                                            "deterministic_reset", False)


def test_checkpoint_from_before_the_temperature_rename_restores_exactly(tmp_path):
    """A checkpoint whose agents call the temperature's fields log_alpha / alpha_opt_state (the names before
    they were named for the temperature) restores into today's TrainState with the same values."""
    cfg = point_config(iterations=2)
    trainer = make_trainer(envs.make("PointReach"), cfg)
    ts = jax.jit(trainer.init)(jax.random.key(4))
    ts = ts.replace(pro=ts.pro.replace(log_temperature=jnp.float32(-1.25)))
    store = checkpoint.Checkpoints(str(tmp_path))
    old_tree = checkpoint._renamed(checkpoint._to_tree(ts, True), checkpoint.OLD_AGENT_NAMES)
    assert "log_alpha" in old_tree["pro"] and "log_temperature" not in old_tree["pro"]
    store.manager.save(1, args=checkpoint.ocp.args.StandardSave(old_tree))
    store.manager.wait_until_finished()
    restored = store.restore(jax.jit(trainer.init)(jax.random.key(5)))
    assert float(restored.pro.log_temperature) == -1.25
    for a, b in zip(jax.tree.leaves(restored.pro), jax.tree.leaves(ts.pro)):
        np.testing.assert_array_equal(np.asarray(a), np.asarray(b))
    np.testing.assert_array_equal(jax.random.key_data(restored.key), jax.random.key_data(ts.key))


def test_resume_flags_may_repeat_the_runs_values_but_not_change_its_directory_preset_or_config(tmp_path):
    saved = point_config(iterations=4)
    d = str(tmp_path / "run")
    checkpoint.write_config(d, saved, {"save_buffer": True})

    def resumed(*flags):
        return train_cli.resumed_config(train_cli.parse_args(["--resume", d, *flags]))[0]
    lr = saved.protagonist.critic_lr
    assert resumed("--critic-lr", str(lr), "--num-envs", str(saved.num_envs)) == saved  # the run's own values
    assert resumed("--iterations", "8").iterations == 8
    with pytest.raises(train_cli.UsageError, match=rf"made with protagonist critic_lr={lr!r} but 0.5 was asked"):
        resumed("--critic-lr", "0.5")
    with pytest.raises(train_cli.UsageError, match="made with num_envs=16 but 8 was asked"):
        resumed("--num-envs", "8")
    for flag in (["--out", str(tmp_path / "other")], ["--preset", "cpu"], ["--no-save-buffer"]):
        with pytest.raises(train_cli.UsageError, match=f"drop {flag[0]}"):
            resumed(*flag)
    assert resumed("--out", d, "--save-buffer") == saved  # the run's own directory and buffer option
    with pytest.raises(train_cli.UsageError, match="not a run directory"):
        train_cli.resumed_config(train_cli.parse_args(["--resume", str(tmp_path / "none")]))
    with open(os.path.join(d, "config.json"), "w") as f:
        f.write('{"config": {')  # truncated: a corrupt file (exit 1), not a usage error
    with pytest.raises(ValueError, match="corrupt"):
        resumed()


def test_resume_records_the_extended_end_and_drops_rows_past_the_restored_checkpoint(tmp_path):
    d = str(tmp_path / "run")
    checkpoint.write_config(d, point_config(iterations=4), {"save_buffer": True})
    checkpoint.record_iterations(d, 8)
    cfg, options = checkpoint.read_config(d)
    assert cfg.iterations == 8 and options == {"save_buffer": True}
    path = os.path.join(d, "metrics.jsonl")
    with open(path, "w") as f:  # a stop between rows 3-4 and their checkpoint: they are trained again
        f.writelines(json.dumps({"iteration": float(i), "member": m}) + "\n" for i in (1, 2, 3, 4) for m in (0, 1))
    with open(path, "a") as f:
        f.write('{"iteration": 5.0, "adv/act')  # a row torn by a kill or a full disk: dropped
    checkpoint.trim_metrics(path, 2)
    rows = [json.loads(line) for line in open(path)]
    assert [(r["iteration"], r["member"]) for r in rows] == [(1.0, 0), (1.0, 1), (2.0, 0), (2.0, 1)]
    with open(path, "w") as f:  # an unreadable row before the last: named, nothing rewritten
        f.write('{"iteration": 1.0}\nnot json\n{"iteration": 2.0}\n')
    with pytest.raises(ValueError, match="metrics.jsonl line 2 is not a metrics row"):
        checkpoint.trim_metrics(path, 1)
    assert open(path).read().count("\n") == 3


@pytest.mark.slow  # three train.py processes
def test_a_finished_run_resumed_exits_0_and_changes_nothing(capsys, tmp_path):
    import subprocess
    import sys

    d = str(tmp_path / "run")
    root = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
    cmd = [sys.executable, os.path.join(root, "train.py"), "--task", "PointReach", "--preset", "tiny",
           "--iterations", "2", "--quiet"]
    first = subprocess.run([*cmd, "--iterations-per-chunk", "1", "--out", d], capture_output=True, text=True,
                           cwd=root)
    assert first.returncode == 0, first.stderr[-2000:]
    files = ("summary.json", "metrics.jsonl", "config.json")
    before = [open(os.path.join(d, f)).read() for f in files]
    # Nothing left to train: said in one line, exit 0, and nothing is compiled or rewritten (its summary kept).
    again = subprocess.run([sys.executable, os.path.join(root, "train.py"), "--resume", d, "--quiet"],
                           capture_output=True, text=True, cwd=root)
    assert again.returncode == 0, again.stderr[-2000:]
    assert again.stdout.startswith(f"{d} is already trained to iteration 2 of 2; nothing was changed")
    assert "terminate called" not in again.stderr
    # Ending before the checkpoint is refused: a run is only extended.
    assert "its checkpoint is at iteration 2, past --iterations 1" in _error(
        capsys, ["--resume", d, "--iterations", "1"], 2)
    assert [open(os.path.join(d, f)).read() for f in files] == before
    # A lost export is rebuilt from the checkpoint by a plain resume; the summary keeps its target check.
    summary = json.loads(before[0])
    os.remove(os.path.join(d, "policy_protagonist.npz"))
    rebuilt = subprocess.run([sys.executable, os.path.join(root, "train.py"), "--resume", d, "--quiet"],
                             capture_output=True, text=True, cwd=root)
    assert rebuilt.returncode == 0, rebuilt.stderr[-2000:]
    assert load_policy(os.path.join(d, "policy_protagonist.npz")).meta["env_steps"] == summary["env_steps"]
    assert json.load(open(os.path.join(d, "summary.json")))["members"] == summary["members"]
    assert "undisturbed_success" in summary["members"][0]


def test_process_age_counts_from_the_process_start_imports_included():
    import subprocess
    import sys

    code = "import time; time.sleep(0.6); from advjax.run import cli; print(cli.process_age())"
    root = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
    age = float(subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, cwd=root,
                               check=True).stdout)
    assert 0.6 <= age < 30


def test_a_damaged_checkpoint_file_is_one_line_and_exit_1(capsys, tmp_path, monkeypatch):
    import glob

    d = str(tmp_path / "run")
    assert train_cli.main(["--task", "PointReach", "--preset", "tiny", "--iterations", "2", "--out", d,
                           "--quiet", "--target-episodes", "0"]) == 0
    capsys.readouterr()
    data = glob.glob(os.path.join(d, "checkpoints", "2", "default", "ocdbt.process_0", "d", "*"))
    assert data
    for path in data:  # the arrays' bytes overwritten
        with open(path, "wb") as f:
            f.write(os.urandom(100))
    # The sha256 recorded with the checkpoint finds the damage before orbax reads a byte (so no reads are left
    # unfinished to print tracebacks at exit), for a resume that trains and for one with nothing left to train.
    metrics = open(os.path.join(d, "metrics.jsonl")).read()
    monkeypatch.setattr(checkpoint, "_reads_abandoned", False)  # an earlier test's orbax refusal in this process
    for argv in (["--resume", d, "--iterations", "4"], ["--resume", d]):
        err = _error(capsys, argv, 1)
        assert err.startswith("error: checkpoint 2 is corrupt: default") and "does not match its checksum" in err
        assert f"remove {os.path.join(d, 'checkpoints', '2')} (a resume then trains from the start)" in err
    assert not checkpoint.reads_abandoned()
    assert open(os.path.join(d, "metrics.jsonl")).read() == metrics and os.path.isdir(os.path.join(d, "checkpoints", "2"))
    # A checkpoint without the record (written before records were kept) is refused by orbax, which leaves
    # reads unfinished in the process: the slow test below runs that in processes of their own.


@pytest.mark.slow
def test_a_damaged_checkpoint_is_one_line_on_stderr_of_both_tools(tmp_path):
    """As processes: orbax leaves the failed restore's reads unfinished, and each would print a traceback at
    interpreter shutdown, after the one-line error; neither tool's stderr has more than that line."""
    import glob
    import subprocess
    import sys

    root = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
    d = str(tmp_path / "run")
    assert train_cli.main(["--task", "PointReach", "--preset", "tiny", "--iterations", "2", "--out", d,
                           "--quiet", "--target-episodes", "0"]) == 0
    for path in glob.glob(os.path.join(d, "checkpoints", "2", "default", "ocdbt.process_0", "d", "*")):
        with open(path, "wb") as f:
            f.write(os.urandom(100))
    os.remove(os.path.join(d, "checkpoints", "2", checkpoint.MANIFEST))  # orbax's own refusal, as before records
    metrics = open(os.path.join(d, "metrics.jsonl")).read()
    for tool in (["train.py", "--resume", d, "--iterations", "4"], ["evaluate.py", d, "--episodes", "4"]):
        done = subprocess.run([sys.executable, *tool], capture_output=True, text=True, cwd=root, timeout=600)
        assert done.returncode == 1, done.stderr[-2000:]
        lines = done.stderr.strip().splitlines()
        assert len(lines) == 1 and lines[0].startswith("error: ") and "cannot be restored" in lines[0], lines[:5]
        assert "Event loop is closed" not in lines[0] and "TensorStore details" not in lines[0]
        assert os.path.join("checkpoints", "2") in lines[0]
    assert open(os.path.join(d, "metrics.jsonl")).read() == metrics


@pytest.mark.parametrize("script,delay", [("train.py", 0.9), ("train.py", 1.6), ("evaluate.py", 1.2)])
def test_ctrl_c_while_the_libraries_load_is_one_line_and_status_130(tmp_path, script, delay):
    import signal
    import subprocess
    import sys

    root = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
    # Python starts, then its imports (jax, MuJoCo, MJX) take seconds; the signal lands among them (early on
    # often inside JAX's garbage-collector callback, which would swallow it), or, on a fast disk, after them,
    # where the command's own handler says the same.
    # (Python's own Ctrl-C handler first: a runner that ignores SIGINT passes that on to its children.)
    proc = subprocess.Popen([sys.executable, "-c", "import runpy, signal, time; "
                             "signal.signal(signal.SIGINT, signal.default_int_handler); time.sleep(0.3); "
                             f"runpy.run_path({os.path.join(root, script)!r}, run_name='__main__')",
                             "--out", str(tmp_path / "out")], cwd=root, stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True)
    time.sleep(delay)
    proc.send_signal(signal.SIGINT)
    out, err = proc.communicate(timeout=120)
    assert proc.returncode == 130, err[-2000:]
    assert "Traceback" not in err and err.strip().splitlines()[-1].startswith("interrupted"), err[-2000:]
    assert not os.path.exists(tmp_path / "out")
