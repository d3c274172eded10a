"""The host loop (train_cli.train, advjax.run.host): determinism and resume, NaN checks, the target check and
time to target, the time limit, compiling in the background, populations."""

import dataclasses
import json
import os
import re
import time

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import envs
import train as train_cli
from advjax.io import checkpoint
from advjax.io.policy import load_policy
from advjax.run import host
from advjax.training.trainer import make_trainer
from tests.helpers import leaves_equal, point_config


# ---- determinism and resume --------------------------------------------------------------------------------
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
    ts_a, hist_a, env, tr, _ = train_cli.train(cfg, str(tmp_path / "a"), quiet=True, log=lambda *a: None)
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


# ---- NaN ---------------------------------------------------------------------------------------------------
def test_nan_stops_training_naming_agent_and_keeps_last_checkpoint(tmp_path, monkeypatch):
    cfg = point_config()
    d = str(tmp_path / "nan")
    good, *_ = train_cli.train(cfg, d, max_chunks=1, quiet=True, log=lambda *a: None)
    import advjax.training.trainer as training

    real = training.make_trainer

    def poisoned(env, c, **kw):
        tr = real(env, c, **kw)

        def chunk(ts, warm_left):  # the training chunk (no warm-up left) poisons the adversary's critic
            out, *rest = tr.chunk(ts, warm_left)
            bad = jax.tree.map(lambda x: jnp.where(warm_left > 0, x, x * jnp.nan), out.adv.critic_params)
            return (out.replace(adv=out.adv.replace(critic_params=bad)), *rest)

        return tr._replace(chunk=chunk)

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


# ---- time to target, compiles, the time limit --------------------------------------------------------------
def test_time_to_target_is_logged_and_stop_at_target_ends_the_run(tmp_path):
    quiet = dict(quiet=True, log=lambda *a: None, target_episodes=8)
    always = point_config(target_noise_success=0.0, target_adversary_success=None)
    lines = []
    ts, hist, *_ = train_cli.train(always, str(tmp_path / "a"), stop_at_target=True, target_episodes=8,
                                   log=lines.append)
    # The chunk compiled in the background, and the warm-up and the check ran in its program (no program of their
    # own, no second compile for the state the warm-up made).
    compiled = [ln for ln in lines if "compiled" in ln]
    # Each with its own figures: tracing, lowering, XLA and what the persistent cache held of it.
    pattern = (r"compiled the (training chunk|target check) in [\d.]+ s \(tracing [\d.]+ s, lowering [\d.]+ s, "
               r"XLA [\d.]+ s; (no persistent cache|no program asked the persistent cache|\d+ of \d+ programs from the persistent cache[^;]*(; \d+ written "
               r"to it)?)(; it runs the warm-up( and the target check)? too)?; [\d.]+ s waited for it\)")
    assert len(compiled) == 1 and re.fullmatch(pattern, compiled[0]), compiled
    assert "it runs the warm-up and the target check too" in compiled[0] and "training starts" not in compiled[0]
    assert "(it runs the target check too)" in next(ln for ln in lines if ln.startswith("compiling"))
    # A check of 2 episodes a condition would idle 10 of a row's 16 envs: it compiles a program of its own.
    lines_own = []
    train_cli.train(always, str(tmp_path / "own"), stop_at_target=True, target_episodes=2, log=lines_own.append)
    compiled_own = [ln for ln in lines_own if "compiled" in ln]
    assert len(compiled_own) == 2 and all(re.fullmatch(pattern, ln) for ln in compiled_own), compiled_own
    assert "compiled the target check" in compiled_own[1] and "target check too" not in compiled_own[0]
    warm = [ln for ln in lines if ln.startswith("warmup:")]
    assert len(warm) == 1 and lines.index(warm[0]) > lines.index(compiled[0])
    assert re.fullmatch(r"warmup: [\d,]+ random env steps in [\d.]+ s, in the training chunk's program; training "
                        r"starts ([\d.]+) s after the start \(its compile began at ([\d.]+) s\)", warm[0]), warm[0]
    starts, began = (float(x) for x in re.search(r"starts ([\d.]+) s.*began at ([\d.]+) s", warm[0]).groups())
    assert 0 < began < starts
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
    compiled, seconds, tally = futures[0].result(timeout=120)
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


# ---- populations -------------------------------------------------------------------------------------------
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
