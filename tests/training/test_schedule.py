"""Schedules as plans: each schedule's rows and phases, and a custom plan through the same chunk."""

import dataclasses

import jax
import numpy as np
import pytest

import envs
from advjax.training import trainer as training
from advjax.training.trainer import Plan, make_plan, make_trainer
from advjax.types import Role
from benchmarks.check_compile import rollout_scans
from tests.helpers import point_config

T = 10  # PointReach's episode length
ROLLOUT_STEPS = 16 * T  # point_config's num_envs episodes of T steps


def columns(plan):
    return plan.pro.tolist(), plan.adv.tolist()


# ---- the plans of the schedules (host data, nothing compiled) -----------------------------------------------
def test_alternating_plan_is_the_protagonist_phase_then_the_adversary_phase():
    plan = make_plan(point_config(pro_rollouts=2, adv_rollouts=3))
    assert columns(plan) == ([True, True, False, False, False], [False, False, True, True, True])
    assert plan.rows(Role.PRO).tolist() == [0, 1] and plan.rows(Role.ADV).tolist() == [2, 3, 4]
    assert plan.kinds == ((True, False), (False, True))
    xs, row = plan.scanned()  # two kinds of row: a scanned selector, and both columns traced
    assert sorted(xs) == sorted([Role.PRO, Role.ADV, "which"])
    np.testing.assert_array_equal(np.asarray(xs["which"]), plan.adv)
    # No adversary phase (adv_rollouts 0, or normal SAC): the protagonist's rows alone, every flag static.
    for cfg in (point_config(pro_rollouts=2, adv_rollouts=0), point_config(pro_rollouts=2, algo="sac")):
        plan = make_plan(cfg)
        assert columns(plan) == ([True, True], [False, False]) and plan.rows(Role.ADV).size == 0
        xs, row = plan.scanned()
        assert xs is None and (row(None).pro, row(None).adv, row(None).which) == (True, False, None)
    # No protagonist phase: the adversary's rows alone.
    assert columns(make_plan(point_config(pro_rollouts=0, adv_rollouts=2))) == ([False, False], [True, True])


def test_simultaneous_plan_has_both_agents_learn_after_every_rollout():
    plan = make_plan(point_config(schedule="simultaneous", pro_rollouts=3, adv_rollouts=7))  # adv_rollouts unused
    assert columns(plan) == ([True] * 3, [True] * 3)
    assert plan.rows(Role.PRO).tolist() == plan.rows(Role.ADV).tolist() == [0, 1, 2]
    xs, row = plan.scanned()  # one kind of row, static: no conditional, both learners traced once
    assert xs is None and (row(None).pro, row(None).adv, row(None).which) == (True, True, None)
    sac = make_plan(point_config(schedule="simultaneous", pro_rollouts=3, algo="sac"))
    assert columns(sac) == ([True] * 3, [False] * 3) and sac.scanned()[0] is None


def test_plan_columns_must_match():
    with pytest.raises(ValueError, match="one entry per rollout"):
        Plan.of(pro=[True, True], adv=[False])
    plan = Plan.of(pro=[1, 0, 1], adv=[0, 1, 1])
    assert plan.rollouts == 3 and plan.pro.dtype == bool and not plan.pro.flags.writeable
    assert plan.kinds == ((True, False), (False, True), (True, True))
    assert np.asarray(plan.scanned()[0]["which"]).tolist() == [0, 1, 2]  # three kinds: a switch's index


# ---- a custom plan through the same chunk ----------------------------------------------------------------
@pytest.fixture(scope="module")
def every_other():
    """A plan no schedule makes: the protagonist learns after all 4 rollouts, the adversary after every other."""
    env = envs.make("PointReach")
    cfg = point_config(pro_rollouts=4, adv_rollouts=0, iterations=2, iterations_per_chunk=2)
    plan = Plan.of(pro=[True] * 4, adv=[False, True, False, True])
    tr = make_trainer(env, cfg, plan=plan)
    ts = jax.jit(tr.warmup)(jax.jit(tr.init)(jax.random.key(0)))
    return env, cfg, tr, ts


def test_custom_plan_runs_through_the_same_chunk_with_both_agents_metrics_and_counters(every_other):
    env, cfg, tr, ts0 = every_other
    assert rollout_scans(jax.make_jaxpr(tr.train_chunk)(ts0).jaxpr, T) == 1  # one copy of the physics
    ts, m = jax.device_get(jax.jit(tr.train_chunk)(ts0))
    iters = cfg.iterations_per_chunk
    assert int(ts.pro_env_steps) == iters * 4 * ROLLOUT_STEPS
    assert int(ts.adv_env_steps) == iters * 2 * ROLLOUT_STEPS
    assert int(ts.env_steps) == int(ts0.env_steps) + iters * 4 * ROLLOUT_STEPS
    assert int(ts.pro.steps) == iters * 4 * cfg.updates_per_rollout
    assert int(ts.adv.steps) == iters * 2 * cfg.updates_per_rollout
    # The keys of an alternating Adv-SAC run: each agent's rollout summaries and losses under its prefix.
    alternating = make_trainer(env, dataclasses.replace(cfg, pro_rollouts=1, adv_rollouts=1))
    expected = jax.eval_shape(alternating.train_chunk, ts0)[1]
    assert sorted(m) == sorted(expected)
    assert any(k.startswith("pro/") for k in m) and any(k.startswith("adv/") for k in m)
    for k, v in m.items():
        assert np.shape(v) == (iters,) and np.isfinite(v).all(), k
    np.testing.assert_array_equal(m["iteration"], [1, 2])


def test_a_plan_with_several_kinds_of_row_equals_its_rows_run_one_at_a_time(every_other):
    """Four kinds of row (a switch): the same state as one-row plans (static learners) run in turn, and each
    agent's metrics the mean over the rows where it learned."""
    env, cfg, tr, ts0 = every_other
    p = tr.train_chunk.args[0]
    pro, adv = [True, False, False, True], [False, True, False, True]
    plan = Plan.of(pro=pro, adv=adv)
    run = jax.jit(lambda s, plan=plan: training.run_plan(p, s, plan))
    one, m = jax.device_get(run(ts0))
    ref, per_row = ts0, []
    for row in zip(pro, adv):
        ref, mr = jax.jit(lambda s, plan=Plan.of(*([f] for f in row)): training.run_plan(p, s, plan))(ref)
        per_row.append(jax.device_get(mr))
    ref = jax.device_get(ref)
    for a, b in zip(jax.tree.leaves(one.replace(key=jax.random.key_data(one.key))),
                    jax.tree.leaves(ref.replace(key=jax.random.key_data(ref.key)))):
        np.testing.assert_array_equal(a, b)
    assert int(one.pro_env_steps) - int(ts0.pro_env_steps) == 2 * ROLLOUT_STEPS
    assert int(one.adv_env_steps) - int(ts0.adv_env_steps) == 2 * ROLLOUT_STEPS
    assert int(one.env_steps) - int(ts0.env_steps) == 4 * ROLLOUT_STEPS  # the row where nobody learns counts
    assert per_row[2] == {}  # nobody learned: no metrics
    for who, col in ((Role.PRO, pro), (Role.ADV, adv)):
        rows = [per_row[i][who] for i in np.flatnonzero(col)]
        assert sorted(m[who]) == sorted(rows[0])
        for k in ("return", "critic_loss", "temperature"):
            np.testing.assert_allclose(m[who][k], np.mean([r[k] for r in rows]), rtol=1e-6, err_msg=f"{who}/{k}")
