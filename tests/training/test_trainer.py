"""The Adv-SAC trainer as pure functions: the disturbance, traced alpha, no host transfers in the chunk, both
phases in one scan, learning, the target check.

The host loop around it (train_cli.train: checkpoints, resume, NaN, time budget) is tests/run/test_host.py; the
command line tests/cli/test_train_cli.py."""

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import envs
from advjax.config import TrainConfig
from advjax.evaluation.evaluators import evaluate_policies, make_evaluator
from advjax.training import disturbance
from advjax.training.players import Lineup
from advjax.training.target import make_target_check, target_met
from advjax.training.trainer import make_trainer
from tests.helpers import leaves_equal, point_config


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


# ---- the rollout and the chunk -----------------------------------------------------------------------------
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


# ---- learning (the `learned` runs of tests/conftest.py) ----------------------------------------------------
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


# ---- time to target ----------------------------------------------------------------------------------------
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


# ---- the warm-up in the training chunk's program ---------------------------------------------------------------
def _close(a, b):
    for x, y in zip(jax.tree.leaves(a), jax.tree.leaves(b)):
        if jax.dtypes.issubdtype(x.dtype, jax.dtypes.prng_key):
            x, y = jax.random.key_data(x), jax.random.key_data(y)
        np.testing.assert_allclose(np.asarray(x), np.asarray(y), rtol=1e-4, atol=1e-5)


@pytest.mark.parametrize("warmup_rollouts", [1, 11])  # less than one call's rows (4 x 2), and more: two calls
def test_chunk_runs_the_warm_up_as_warmup_does_then_trains_as_train_chunk(warmup_rollouts):
    cfg = point_config(warmup_rollouts=warmup_rollouts, pro_rollouts=3, adv_rollouts=1)
    env = envs.make("PointReach")
    tr = make_trainer(env, cfg)
    ts0 = jax.jit(tr.init)(jax.random.key(0))
    chunk, per_call = jax.jit(tr.chunk), cfg.iterations_per_chunk * 4
    warmed = jax.jit(tr.warmup)(ts0)
    ts = ts0
    for left in range(warmup_rollouts, 0, -per_call):
        ts, _ = chunk(ts, jnp.int32(left))
    # the same rollouts into the buffer, the same keys and counts; nothing trained, no iteration counted (the
    # programs differ, so XLA's float rounding may too)
    assert int(ts.env_steps) == int(warmed.env_steps) == warmup_rollouts * cfg.num_envs * env.episode_length
    assert int(ts.iteration) == int(ts.pro_env_steps) == int(ts.adv_env_steps) == 0
    assert leaves_equal(jax.random.key_data(ts.key), jax.random.key_data(warmed.key))
    assert leaves_equal(ts.pro, ts0.pro) and leaves_equal(ts.adv, ts0.adv)
    _close(ts.buffer, warmed.buffer)
    # with none left it is a training chunk
    trained, m = chunk(warmed, jnp.int32(0))
    want, m_want = jax.jit(tr.train_chunk)(warmed)
    assert int(trained.iteration) == cfg.iterations_per_chunk and not leaves_equal(trained.pro, warmed.pro)
    assert int(trained.pro_env_steps) == int(want.pro_env_steps) > 0
    _close(trained, want)
    _close(m, m_want)


def test_interleaved_updates_keep_a_warm_up_program_of_their_own():
    tr = make_trainer(envs.make("PointReach"), point_config(update_every=5, updates_per_rollout=16))
    assert tr.chunk is None and tr.warmup is not None


# ---- the target check in the training chunk's rows ---------------------------------------------------------------
def test_chunk_runs_the_target_check_in_rows_that_leave_training_as_it_was():
    cfg = point_config(warmup_rollouts=2, pro_rollouts=3, adv_rollouts=1)
    env = envs.make("PointReach")
    plain, checked = make_trainer(env, cfg), make_trainer(env, cfg, check_episodes=8)
    # 3 conditions x 8 episodes in rows of 16 envs: 2 check rows (which hold 10 episodes of each), one more
    # iteration of the plan's 4 rows
    assert checked.check.names == ("undisturbed", "noise", "adversary")
    assert (checked.check.rows, checked.check.iterations, checked.check.episodes) == (2, 1, 10)
    assert plain.check is None
    ts0 = jax.jit(plain.init)(jax.random.key(0))
    run_plain, run_checked = jax.jit(plain.chunk), jax.jit(checked.chunk)
    warmed, _ = run_plain(ts0, jnp.int32(2))
    warmed_c = run_checked(ts0, jnp.int32(2))[0]  # a warm-up call runs no check and counts no iteration
    assert int(warmed_c.iteration) == 0 and int(warmed_c.env_steps) == int(warmed.env_steps)
    _close(warmed_c, warmed)
    trained, m = run_plain(warmed, jnp.int32(0))
    trained_c, m_c, rates = run_checked(warmed, jnp.int32(0))
    # the check rows store nothing, update nothing, count nothing and leave the run's key as it was
    assert int(trained_c.iteration) == cfg.iterations_per_chunk
    assert int(trained_c.env_steps) == int(trained.env_steps) and int(trained_c.pro_env_steps) == int(trained.pro_env_steps)
    assert leaves_equal(jax.random.key_data(trained_c.key), jax.random.key_data(trained.key))
    _close(trained_c, trained)
    assert jax.tree.structure(m_c) == jax.tree.structure(m)
    _close(m_c, m)
    assert set(rates) == set(checked.check.names)
    for v in rates.values():  # each a share of 10 episodes
        assert 0 <= float(v) <= 1 and float(v) * 10 == pytest.approx(round(float(v) * 10), abs=1e-5)


def test_check_rows_only_where_the_chunk_can_run_them_cheaply():
    env = envs.make("PointReach")
    assert make_trainer(env, point_config(), check_episodes=0).check is None
    assert make_trainer(env, point_config(num_envs=128), check_episodes=16).check is None  # 128 envs for 48 episodes
    assert make_trainer(env, point_config(update_every=5, updates_per_rollout=16), check_episodes=16).check is None
    sac = make_trainer(env, point_config(algo="sac", num_envs=8), check_episodes=16).check
    # SAC's plan is one row an iteration (no adversary phase): the 4 check rows take 4 more iterations
    assert sac.names == ("undisturbed", "noise") and (sac.rows, sac.iterations) == (4, 4)
    layout = [np.asarray(x).tolist() for x in sac.layout(8, jnp.int32(3))]  # slots 24..31: noise, episodes 8..15
    assert layout == [[1] * 8, list(range(8, 16)), [True] * 8]
    # 16 episodes of 3 conditions in one row of 64 envs: the row holds 21 of each (the 64th env idles)
    full = make_trainer(env, point_config(num_envs=64), check_episodes=16).check
    assert (full.episodes, full.rows) == (21, 1)
    cond, episode, used = [np.asarray(x) for x in full.layout(64, jnp.int32(0))]
    assert used.sum() == 63 and not used[63] and cond[:63].tolist() == [0] * 21 + [1] * 21 + [2] * 21
    assert episode[:63].tolist() == list(range(21)) * 3


@pytest.mark.slow
def test_chunk_check_replays_the_target_checks_episodes_where_num_envs_is_its_episodes(learned):
    for algo in ("adv-sac", "sac"):
        cfg, ts, env = learned[algo]
        cfg = dataclasses.replace(cfg, target_alpha=1.0, iterations_per_chunk=1)
        tr = make_trainer(env, cfg, check_episodes=cfg.num_envs)
        out, _, rates = jax.jit(tr.chunk)(ts, jnp.int32(0))
        want = jax.device_get(make_target_check(env, cfg, episodes=cfg.num_envs)(
            out.pro.actor_params, out.adv.actor_params, out.obs_stats))
        assert set(rates) == set(want)
        assert any(0 < want[k] < 1 for k in want), want  # some condition with episodes either way to match
        for k in want:  # the same episodes (a success may flip where the programs' float rounding differs)
            assert float(rates[k]) == pytest.approx(float(want[k]), abs=1.01 / cfg.num_envs), (algo, k, rates, want)
