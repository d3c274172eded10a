"""benchmarks/step_latency.py: its records on the CPU (2 envs, 2 steps, the JAX backend), its time limit and
its profile variants."""

import json
import os
import subprocess
import sys

import pytest

from tests.helpers import ROOT

SCRIPT = os.path.join(ROOT, "benchmarks", "step_latency.py")
FIELDS = ("device", "task", "impl", "profile", "num_envs", "ms_per_step", "env_steps_per_s", "compile_s",
          "timestep", "substeps", "iterations", "ls_iterations")


def run(tmp_path, *args, timeout=300):
    env = {**os.environ, "PYTHONUNBUFFERED": "1"}
    p = subprocess.run([sys.executable, SCRIPT, "--out", str(tmp_path), *args], capture_output=True, text=True,
                       timeout=timeout, env=env, cwd=ROOT)
    assert p.returncode == 0, p.stdout[-2000:] + p.stderr[-4000:]
    records = [json.loads(line) for line in (tmp_path / "records.jsonl").read_text().splitlines()]
    return p.stdout, records


def test_profile_variants_keep_the_control_period():
    sys.path.insert(0, os.path.join(ROOT, "benchmarks"))
    import step_latency

    fast = step_latency.resolve_profile("fast")
    coarse = step_latency.resolve_profile("fast-10x10ms")
    newton3 = step_latency.resolve_profile("fast-newton3")
    assert (coarse.timestep, coarse.n_substeps) == (0.01, 10)
    assert abs(coarse.control_dt - fast.control_dt) < 1e-12
    assert newton3.iterations == 3 and newton3.ls_iterations == fast.ls_iterations
    assert step_latency.resolve_profile("fast+iterations=3+ls_iterations=4").ls_iterations == 4
    with pytest.raises(ValueError, match="unknown profile"):
        step_latency.resolve_profile("quick")
    # The other task's profiles, and mujoco_warp's launch options kept apart from the profile's fields.
    pick = step_latency.resolve_profile("fast+iterations=4", "DoubleArmPick")
    assert (pick.timestep, pick.n_substeps, pick.iterations) == (0.004, 10, 4)
    with pytest.raises(ValueError, match="unknown profile 'fast-10x10ms' of DoubleArmPick"):
        step_latency.resolve_profile("fast-10x10ms", "DoubleArmPick")
    text = "fast-10x10ms+warp.graph_conditional=0+iterations=3+warp.graph_mode=WARP_STAGED"
    assert step_latency.split_profile(text) == ("fast-10x10ms+iterations=3",
                                                {"graph_conditional": False, "graph_mode": "WARP_STAGED"})
    assert step_latency.resolve_profile(text).iterations == 3
    with pytest.raises(ValueError, match="unknown Warp option 'graph'"):
        step_latency.split_profile("fast+warp.graph=1")
    with pytest.raises(ValueError, match="unknown graph mode 'CUDA'"):
        step_latency.split_profile("fast+warp.graph_mode=CUDA")
    args = step_latency.main.__globals__["argparse"].Namespace(
        cases=["warp:fast:64", "DoubleArmPick/jax:fast+iterations=4:8"], task="DClawTurnFixed")
    assert step_latency.parse_cases(args) == [
        {"task": "DClawTurnFixed", "impl": "warp", "profile": "fast", "num_envs": 64},
        {"task": "DoubleArmPick", "impl": "jax", "profile": "fast+iterations=4", "num_envs": 8}]


def test_time_limit_skips_cases_and_writes_them(tmp_path):
    out, records = run(tmp_path, "--num-envs", "2", "4", "--time-limit", "0", timeout=120)
    assert out.startswith("device: cpu")
    assert [r["num_envs"] for r in records] == [2, 4]
    assert all("skipped" in r and "ms_per_step" not in r for r in records)


@pytest.mark.slow  # compiles D'Claw's MJX step: ~40-90 s on 2 CPU cores
def test_records_on_cpu(tmp_path):
    out, records = run(tmp_path, "--steps", "2", "--repeats", "2", "--time-limit", "600", "--cases", "jax:fast:2",
                       "DoubleArmPick/jax:fast:2")
    assert out.startswith("device: cpu")
    assert len(records) == 2
    rec, pick = records
    assert (pick["task"], pick["substeps"], pick["num_envs"]) == ("DoubleArmPick", 10, 2) and pick["ms_per_step"] > 0
    for field in FIELDS:
        assert field in rec, field
    assert (rec["device"], rec["task"], rec["impl"], rec["profile"], rec["num_envs"]) == (
        "cpu", "DClawTurnFixed", "jax", "fast", 2)
    assert rec["ms_per_step"] > 0 and rec["env_steps_per_s"] > 0 and rec["compile_s"] > 0
    assert (rec["timestep"], rec["substeps"], rec["iterations"], rec["ls_iterations"]) == (0.005, 20, 5, 8)
    assert rec["finite"] and len(rec["call_s"]) == 2
