"""What a new user meets first: test output with a count line, tools that print no import notice, the end of a
run in words, usage errors (exit 2) found before the run directory is looked at, and XLA's slow-compile
banner kept off the terminal. None of these compiles MJX."""

from __future__ import annotations

import ast
import glob
import os
import re
import subprocess
import sys

import pytest

import train as train_cli
from advjax.run import host_format
from advjax.config import TrainConfig
from tests.helpers import ROOT



def _run(argv, **kw):
    return subprocess.run([sys.executable, *argv], capture_output=True, text=True, cwd=ROOT, timeout=300, **kw)


# ---- test output -----------------------------------------------------------------------------------------------
@pytest.mark.parametrize("tier", [[], ["-m", "not slow"]])
def test_both_test_commands_end_with_a_count_line(tmp_path, tier):
    """`python -m pytest -q` with the project's settings (pyproject.toml) ends with "N passed" (a -q in
    pyproject's addopts on top of the command line's made it -qq, which prints none)."""
    (tmp_path / "test_probe.py").write_text("import pytest\n\ndef test_a():\n    assert True\n\n"
                                            "@pytest.mark.slow\ndef test_b():\n    assert True\n")
    done = _run(["-m", "pytest", "-q", *tier, "-c", os.path.join(ROOT, "pyproject.toml"), "--rootdir", str(tmp_path),
                 "-p", "no:cacheprovider", str(tmp_path / "test_probe.py")])
    assert done.returncode == 0, done.stdout + done.stderr
    want = r"1 passed, 1 deselected in [\d.]+s" if tier else r"2 passed in [\d.]+s"
    assert re.search(rf"^{want}$", done.stdout, re.M), done.stdout


# ---- no import notice ------------------------------------------------------------------------------------------
def _sources():
    files = glob.glob(os.path.join(ROOT, "advjax", "**", "*.py"), recursive=True)
    files += [os.path.join(ROOT, f) for f in ("train.py", "evaluate.py")]
    files += glob.glob(os.path.join(ROOT, "benchmarks", "*.py")) + glob.glob(os.path.join(ROOT, "docs", "*.py"))
    return files


def test_every_module_loads_mjx_through_envs_before_brax_can():
    """mujoco.mjx prints "Failed to import warp" on stdout when it loads without its Warp backend; envs loads it
    with that print caught. brax imports mujoco.mjx, so every module that imports brax or mujoco.mjx at its top
    must import envs first."""
    offenders = []
    for path in _sources():
        tree = ast.parse(open(path).read(), path)
        seen_envs = False
        for node in tree.body:
            names = ([a.name for a in node.names] if isinstance(node, ast.Import) else
                     [node.module] if isinstance(node, ast.ImportFrom) and node.module else [])
            for name in names:
                if name == "envs" or name.startswith("envs."):
                    seen_envs = True
                if (name == "brax" or name.startswith("brax.") or name.startswith("mujoco.mjx")
                        or (isinstance(node, ast.ImportFrom) and name == "mujoco"
                            and any(a.name == "mjx" for a in node.names))) and not seen_envs:
                    offenders.append(f"{os.path.relpath(path, ROOT)}:{node.lineno} {name}")
    assert not offenders, offenders


def test_the_tools_print_no_import_notice():
    for argv in (["evaluate.py", "--help"], ["train.py", "--help"],
                 ["-c", "import advjax.io.runs, advjax.training.acting, advjax.io.checkpoint, advjax.evaluation.reports"]):
        done = _run(argv)
        assert done.returncode == 0, done.stderr[-2000:]
        assert "Failed to import" not in done.stdout + done.stderr, argv
    refused = _run(["evaluate.py", "/nonexistent-run"])
    assert refused.returncode != 0 and "Failed to import" not in refused.stdout + refused.stderr


def test_parsing_the_command_line_leaves_jax_uninitialised():
    """train.py's parser shows the device's preset in its help without starting JAX's backends: the one-thread
    CPU pool (advjax.run.cpu_pool) and jax.distributed.initialize must come after parsing and before any backend."""
    code = ("import train; train.parse_args([]); train.make_parser(full=True).format_help(); "
            "from jax._src import xla_bridge; print(xla_bridge.backends_are_initialized())")
    done = _run(["-c", code])
    assert done.returncode == 0 and done.stdout.strip().splitlines()[-1] == "False", done.stdout + done.stderr


# ---- the end of a run ------------------------------------------------------------------------------------------
def _summary(members, t=None, episodes=16):
    return {"iteration": 32, "env_steps": 82560, "seconds": 522.04, "check_episodes": episodes,
            "time_to_target_s": t, "members": members}


def test_the_end_of_a_run_says_which_condition_missed_its_bar_and_by_how_much():
    cfg = TrainConfig(iterations=32)
    row = {"name": "a0.6-s0", "time_to_target_s": None, "undisturbed_success": 1.0, "noise_success": 0.9375,
           "adversary_success": 0.6875}
    lines = host_format.final_lines(_summary([row]), cfg, "runs/x y", population=False)
    assert lines == [
        "trained to iteration 32 (82,560 env steps) in 522.0 s; the run is in runs/x y",
        "target not reached; its last check (16 episodes each):",
        "  uniform noise at alpha 0.8:        94% (bar 95%: missed by 1 point)",
        "  own adversary at alpha 0.8:        69% (bar 60%: reached)",
        "  undisturbed (noise at alpha 0.05): 100%",
        "evaluate: python evaluate.py 'runs/x y' --episodes 100",
        "continue: python train.py --resume 'runs/x y' --iterations 64",
    ]
    reached = {**row, "time_to_target_s": 97.25, "noise_success": 1.0}
    lines = host_format.final_lines({**_summary([reached], 97.25), "iteration": 8}, cfg, "r", population=False)
    assert lines[1] == "target reached at 97.2 s; its last check (16 episodes each):"
    assert lines[2].endswith("100% (bar 95%: reached)") and lines[-1] == "continue: python train.py --resume r"


def test_a_population_says_how_many_members_missed_and_the_worst_gap():
    cfg = TrainConfig(iterations=32)
    rows = [{"name": f"a0.6-s{i}", "time_to_target_s": t, "undisturbed_success": 1.0, "noise_success": n,
             "adversary_success": a} for i, (t, n, a) in enumerate([(50.0, 1.0, 0.75), (None, 0.5, 0.25),
                                                                    (None, 0.875, 0.625)])]
    lines = host_format.final_lines(_summary(rows), cfg, "runs/pop", population=True)
    assert lines[0].startswith("trained to iteration 32 (82,560 env steps per member)")
    assert lines[1] == ("target not reached by every member (1 of 3 reached it); its last check (16 episodes "
                        "each, mean [min, max] over members):")
    assert lines[2].endswith("79% [50, 100] (bar 95%: missed by 45 points, 2 of 3 members below)")
    assert lines[3].endswith("54% [25, 75] (bar 60%: missed by 35 points, 1 of 3 members below)")


def test_a_run_without_a_check_or_without_a_bar_says_so():
    cfg = TrainConfig(target_noise_success=None)
    row = {"name": "a0.6-s0", "time_to_target_s": None}
    lines = host_format.final_lines(_summary([row]), cfg, "r", population=False)
    assert lines[1] == "no target check ran (--target-episodes 0): evaluate the run to see what it learned"
    row = {**row, "undisturbed_success": 0.5, "noise_success": 0.5, "adversary_success": 0.75}
    lines = host_format.final_lines(_summary([row]), cfg, "r", population=False)
    assert lines[2].endswith(" 50%")  # noise has no bar here: shown, not judged
    assert lines[3].endswith("75% (bar 60%: reached)")


# ---- usage errors ----------------------------------------------------------------------------------------------
def _usage_error(capsys, argv):
    assert train_cli.main(argv) == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith("error: ") and "\n" not in err
    return err


def test_an_out_the_file_system_refuses_is_a_usage_error(capsys, tmp_path):
    if not os.path.isdir("/proc"):
        pytest.skip("no /proc here")
    err = _usage_error(capsys, ["--task", "PointReach", "--preset", "tiny", "--out", "/proc/advjax-run"])
    assert "cannot create /proc/advjax-run" in err and "--out" in err
    assert not os.path.exists("/proc/advjax-run")


def test_flags_are_checked_before_the_run_directory(capsys, tmp_path, monkeypatch):
    """A bad --physics (or another bad value) is reported for what it is, also where the default run directory
    already holds a run."""
    monkeypatch.chdir(tmp_path)
    held = tmp_path / "runs" / "DClawTurnFixed-adv-sac-cpu-s0"
    held.mkdir(parents=True)
    (held / "config.json").write_text("{}")
    err = _usage_error(capsys, ["--physics", "bogus"])
    assert "unknown physics profile 'bogus'" in err and "already holds a run" not in err
    assert "already holds a run" in _usage_error(capsys, [])
    assert "--eval-episodes" in _usage_error(capsys, ["--eval-episodes", "-1"])


# ---- XLA's slow-compile banner ---------------------------------------------------------------------------------
BANNER = (b"E1223 20:11:11.123456  4242 slow_operation_alarm.cc:73] \n********************************\n"
          b"[Compiling module jit_train_chunk] Very slow compile? If you want to file a bug, run with envvar "
          b"XLA_FLAGS=--xla_dump_to=/tmp/foo and attach the results.\n********************************\n")


@pytest.mark.parametrize("end", ["exit", "os._exit", "abort"])
def test_the_slow_compile_banner_never_reaches_stderr_and_nothing_else_is_lost(end):
    """Through the filter: everything written to descriptor 2 arrives in order except the banner, which becomes
    one line naming what is compiling; also where the process ends with os._exit or dies (SIGABRT)."""
    code = f"""
import os, sys
from advjax.run import stderr_filter
stderr_filter.install()
os.write(2, b"before\\n")
os.write(2, {BANNER!r})
print("a python line", file=sys.stderr, flush=True)
os.write(2, b"W1223 other.cc:1] a warning that stays\\n")
os.write(2, b"E1223 slow_operation_alarm.cc:73] not a banner\\nafter\\n")
{'os._exit(3)' if end == 'os._exit' else 'os.abort()' if end == 'abort' else 'sys.exit(0)'}
"""
    done = _run(["-c", code])
    assert done.returncode == {"exit": 0, "os._exit": 3, "abort": -6}[end]
    assert done.stderr.splitlines() == [
        "before", "still compiling jit_train_chunk (past XLA's two-minute alarm; JAX's compilation cache lets a "
        "later run skip it)", "a python line", "W1223 other.cc:1] a warning that stays",
        "E1223 slow_operation_alarm.cc:73] not a banner", "after"]
    raw = _run(["-c", code], env={**os.environ, "ADVJAX_RAW_STDERR": "1"})
    assert "Very slow compile?" in raw.stderr


def test_train_py_routes_stderr_through_the_filter():
    """train.py installs the filter before JAX loads: its refusals still arrive, as one line."""
    done = _run(["train.py", "--task", "NoSuchTask"])
    assert done.returncode == 2 and done.stderr.strip().splitlines() == [
        done.stderr.strip()] and "unknown task 'NoSuchTask'" in done.stderr
    for tool in ("train.py", "evaluate.py"):
        source = open(os.path.join(ROOT, tool)).read()
        assert source.index("stderr_filter.install()") < source.index("import jax"), tool
