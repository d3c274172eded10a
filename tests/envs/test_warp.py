"""MJX's Warp backend against its JAX backend, on the CPU (Warp's CPU device): the same physics, and a training run
through train.py --impl warp. Skipped where warp-lang is not installed (the test extra installs it)."""

import json
import subprocess
import sys

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import envs
from tests.helpers import ROOT

pytestmark = [pytest.mark.slow,
              pytest.mark.skipif(__import__("importlib").util.find_spec("warp") is None, reason="needs warp-lang")]
B, STEPS = 2, 5


def _rollout(task, impl):
    env = envs.make(task, impl=impl, **({"warp_naconmax": 64 * B} if impl == "warp" else {}))
    actions = jax.random.uniform(jax.random.key(1), (STEPS, B, env.action_size), minval=-1.0, maxval=1.0)

    @jax.jit
    def run(key):
        s = jax.vmap(env.reset)(jax.random.split(key, B))

        def body(s, a):
            s = jax.vmap(env.step)(s, a)
            return s, (s.data.qpos, s.reward)

        return jax.lax.scan(body, s, actions)[1]

    qpos, reward = run(jax.random.key(0))
    return np.asarray(qpos), np.asarray(reward)


@pytest.mark.parametrize("task", ["DClawTurnFixed", "DoubleArmPick"])
def test_warp_steps_the_same_physics_as_jax(task):
    q_jax, r_jax = _rollout(task, "jax")
    q_warp, r_warp = _rollout(task, "warp")
    assert np.all(np.isfinite(q_warp))
    moved = np.abs(q_jax[-1] - q_jax[0]).max()
    assert moved > 1e-2  # the random actions move the robots: a frozen backend could not pass
    # float32 solvers with different reduction orders: apart by rounding, not by physics
    np.testing.assert_allclose(q_warp, q_jax, atol=2e-3)
    np.testing.assert_allclose(r_warp, r_jax, atol=2e-2)


def test_train_cli_runs_on_warp_and_says_which_backend(tmp_path):
    out = tmp_path / "w"
    proc = subprocess.run([sys.executable, "train.py", "--preset", "tiny", "--task", "DClawTurnFixed", "--impl", "warp",
                           "--num-envs", "2", "--iterations", "1", "--target-episodes", "2", "--out", str(out)],
                          capture_output=True, text=True, cwd=ROOT, timeout=900)
    assert proc.returncode == 0, proc.stderr[-2000:]
    text = proc.stdout + proc.stderr
    line = next(ln for ln in text.splitlines() if ln.startswith("physics:"))
    assert "MJX's Warp backend (warp-lang 1.19.0) on cpu (asked for, Warp's CPU device" in line
    assert "contact capacity" in line and "iterations limit reached" not in text
    rows = [json.loads(ln) for ln in open(out / "metrics.jsonl")]
    assert np.isfinite(rows[-1]["pro/return"]) and rows[-1]["env_steps"] > 0
    assert json.load(open(out / "config.json"))["options"]["impl"] == "warp"


def test_kernel_count_counts_the_solver_iterations_and_skips_empty_launches():
    from benchmarks import kernel_count

    five = kernel_count.count("DClawTurnFixed", "fast-10x10ms", "profile", num_envs=3)
    three = kernel_count.count("DClawTurnFixed", "fast-10x10ms", "iterations-3", num_envs=3)
    # each env starts in contact with the valve, so the Newton loop runs to its limit: each iteration is the
    # same kernels, and only the solver's stage changes
    assert min(five["contacts_c"]) > 0 and five["contacts_in_batch"] > 0
    per_iteration = (five["by_stage"]["solve"] - three["by_stage"]["solve"]) / 2
    assert per_iteration == int(per_iteration) > 0
    assert {k: v for k, v in five["by_stage"].items() if k != "solve"} == \
        {k: v for k, v in three["by_stage"].items() if k != "solve"}
    assert five["kernels_per_control_step"] == 10 * five["kernels_per_substep"]
    assert five["kernels_per_substep"] == sum(five["by_stage"].values()) == sum(five["by_issuer"].values())
    # D'Claw has no sensors: their kernels launch over no work and Warp skips them, so the count has none
    assert not any(k.startswith("sensor") for k in five["by_stage"])
    # without contacts the collision and constraint work that depends on them drops
    assert kernel_count.count("DClawTurnFixed", "fast-10x10ms", "no-contact", num_envs=3)["kernels_per_substep"] \
        < three["kernels_per_substep"]
