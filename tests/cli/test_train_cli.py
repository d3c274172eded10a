"""train.py's command line: flags and presets, one-line errors and exit codes, resume, Ctrl-C (also while the
libraries load), damaged checkpoints as the tools report them."""

import dataclasses
import json
import os
import re
import shutil
import time

import jax
import pytest

import train as train_cli
from advjax.config import RunOptions, SACConfig, TrainConfig
from advjax.io import checkpoint, runs
from advjax.io.policy import load_policy
from advjax.run import host
from tests.helpers import ROOT, point_config


# ---- errors and exit codes ---------------------------------------------------------------------------------
def _error(capsys, argv, code):
    assert train_cli.main(argv) == code
    err = capsys.readouterr().err.strip()
    assert err.startswith("error: ") and "\n" not in err
    return err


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
    args = ["--task", "PointReach", "--preset", "tiny", "--iterations", "2", "--num-envs", "16", "--out", d,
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
    assert re.fullmatch(r"compiling the training chunk \(it runs the target check too\) in the background \((JAX's compilation "
                        r"cache in .* (is empty|holds \d+ programs).*|no compilation cache.*)\)", printed[2]), printed[2]
    # summary.json keeps what each program's compile cost and how much of it the persistent cache held.
    assert set(summary["compiles"]) == {"startup", "warmup", "chunk", "check", "training_starts_s"}
    assert summary["compiles"]["training_starts_s"] >= summary["compiles"]["chunk"]["seconds"] > 0
    # where the time before the compile went, in the order it passed: imports (the process's start to train()),
    # the env, the programs, the initial state, then the background compile began before training started
    startup = summary["compiles"].pop("startup")
    marks = [startup[k] for k in ("train_called_s", "env_built_s", "programs_built_s", "state_ready_s",
                                  "compile_started_s")]
    assert 0 < marks[0] and marks == sorted(marks) and marks[-1] < summary["compiles"]["training_starts_s"]
    # the warm-up ran in the chunk's program: its time, and no compile of its own
    warmup = summary["compiles"].pop("warmup")
    assert set(warmup) == {"seconds", "in_chunk"} and warmup["in_chunk"] is True
    assert 0 < warmup["seconds"] < summary["compiles"]["training_starts_s"]
    # so did the target check: no program of its own
    assert summary["compiles"].pop("check") == {"in_chunk": True}
    for name, figures in summary["compiles"].items():
        if name == "training_starts_s":
            continue
        assert figures["seconds"] >= figures["xla_s"] > 0 and figures["trace_s"] > 0
        assert 0 <= figures["cache_hits"] <= figures["programs"]
    first = next(i for i, line in enumerate(printed) if line.startswith("trained to iteration"))
    out = printed[first:]
    assert out[0] == (f"trained to iteration 2 ({summary['env_steps']:,} env steps) in {summary['seconds']:.1f} s; "
                      f"the run is in {d}")
    reached = summary["time_to_target_s"] is not None
    # 8 episodes of 3 conditions take 2 of the chunk's rows of 16 envs, which hold 10 of each: the check reads 10
    assert summary["check_episodes"] == 10
    assert out[1].startswith("target reached at" if reached else "target not reached; its last check (10 episodes")
    pct = {k: f"{100 * only[k + '_success']:.0f}%" for k in ("noise", "undisturbed")}
    assert re.fullmatch(rf"  uniform noise at alpha 0\.8: +{pct['noise']} \(bar 95%: (reached|missed by \d+ points?)\)",
                        out[2]), out[2]
    assert re.fullmatch(rf"  undisturbed \(noise at alpha 0\.05\): +{pct['undisturbed']}", out[-3]), out[-3]
    assert out[-2] == f"evaluate: python evaluate.py {d} --episodes 100"
    assert out[-1] == f"continue: python train.py --resume {d} --iterations 4"
    err = _error(capsys, ["--resume", d, "--num-envs", "32"], 2)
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


# ---- exit status and Ctrl-C --------------------------------------------------------------------------------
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


# ---- resume and damaged checkpoints ------------------------------------------------------------------------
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


@pytest.mark.slow  # three train.py processes
def test_a_finished_run_resumed_exits_0_and_changes_nothing(capsys, tmp_path):
    import subprocess
    import sys

    d = str(tmp_path / "run")
    cmd = [sys.executable, os.path.join(ROOT, "train.py"), "--task", "PointReach", "--preset", "tiny",
           "--iterations", "2", "--quiet"]
    first = subprocess.run([*cmd, "--iterations-per-chunk", "1", "--out", d], capture_output=True, text=True,
                           cwd=ROOT)
    assert first.returncode == 0, first.stderr[-2000:]
    files = ("summary.json", "metrics.jsonl", "config.json")
    before = [open(os.path.join(d, f)).read() for f in files]
    # Nothing left to train: said in one line, exit 0, and nothing is compiled or rewritten (its summary kept).
    again = subprocess.run([sys.executable, os.path.join(ROOT, "train.py"), "--resume", d, "--quiet"],
                           capture_output=True, text=True, cwd=ROOT)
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
    rebuilt = subprocess.run([sys.executable, os.path.join(ROOT, "train.py"), "--resume", d, "--quiet"],
                             capture_output=True, text=True, cwd=ROOT)
    assert rebuilt.returncode == 0, rebuilt.stderr[-2000:]
    assert load_policy(os.path.join(d, "policy_protagonist.npz")).meta["env_steps"] == summary["env_steps"]
    assert json.load(open(os.path.join(d, "summary.json")))["members"] == summary["members"]
    assert "undisturbed_success" in summary["members"][0]


def test_process_age_counts_from_the_process_start_imports_included():
    import subprocess
    import sys

    code = "import time; time.sleep(0.6); from advjax.run import cli; print(cli.process_age())"
    age = float(subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, cwd=ROOT,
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


@pytest.mark.slow
def test_a_damaged_checkpoint_is_one_line_on_stderr_of_both_tools(tmp_path):
    """As processes: orbax leaves the failed restore's reads unfinished, and each would print a traceback at
    interpreter shutdown, after the one-line error; neither tool's stderr has more than that line."""
    import glob
    import subprocess
    import sys

    d = str(tmp_path / "run")
    assert train_cli.main(["--task", "PointReach", "--preset", "tiny", "--iterations", "2", "--out", d,
                           "--quiet", "--target-episodes", "0"]) == 0
    for path in glob.glob(os.path.join(d, "checkpoints", "2", "default", "ocdbt.process_0", "d", "*")):
        with open(path, "wb") as f:
            f.write(os.urandom(100))
    os.remove(os.path.join(d, "checkpoints", "2", checkpoint.MANIFEST))  # orbax's own refusal, as before records
    metrics = open(os.path.join(d, "metrics.jsonl")).read()
    for tool in (["train.py", "--resume", d, "--iterations", "4"], ["evaluate.py", d, "--episodes", "4"]):
        done = subprocess.run([sys.executable, *tool], capture_output=True, text=True, cwd=ROOT, timeout=600)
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

    # Python starts, then its imports (jax, MuJoCo, MJX) take seconds; the signal lands among them (early on
    # often inside JAX's garbage-collector callback, which would swallow it), or, on a fast disk, after them,
    # where the command's own handler says the same.
    # (Python's own Ctrl-C handler first: a runner that ignores SIGINT passes that on to its children.)
    proc = subprocess.Popen([sys.executable, "-c", "import runpy, signal, time; "
                             "signal.signal(signal.SIGINT, signal.default_int_handler); time.sleep(0.3); "
                             f"runpy.run_path({os.path.join(ROOT, script)!r}, run_name='__main__')",
                             "--out", str(tmp_path / "out")], cwd=ROOT, stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True)
    time.sleep(delay)
    proc.send_signal(signal.SIGINT)
    out, err = proc.communicate(timeout=120)
    assert proc.returncode == 130, err[-2000:]
    assert "Traceback" not in err and err.strip().splitlines()[-1].startswith("interrupted"), err[-2000:]
    assert not os.path.exists(tmp_path / "out")


# An import that fails because a Ctrl-C landed while its extension initialised (MuJoCo's `_specs` says
# "initialization failed", raised from the KeyboardInterrupt); a plain import failure is not one.
WRAPPED_INTERRUPT = ("import importlib.abc, runpy, sys\n"
                     "class Finder(importlib.abc.MetaPathFinder):\n"
                     "    def find_spec(self, name, path, target=None):\n"
                     "        if name == 'envs':\n"
                     "            {raise_it}\n"
                     "sys.meta_path.insert(0, Finder())\n"
                     "runpy.run_path({script!r}, run_name='__main__')\n")


@pytest.mark.parametrize("script", ["train.py", "evaluate.py"])
def test_an_import_error_raised_from_a_ctrl_c_is_the_interrupt_line_and_a_real_one_its_traceback(tmp_path, script):
    import subprocess
    import sys

    from advjax.run import interrupts

    wrapped = "raise ImportError('initialization failed') from KeyboardInterrupt()"
    real = "raise ImportError('initialization failed')"
    runs = {}
    for name, raise_it in (("wrapped", wrapped), ("real", real)):
        code = WRAPPED_INTERRUPT.format(raise_it=raise_it, script=os.path.join(ROOT, script))
        runs[name] = subprocess.run([sys.executable, "-c", code, "--out", str(tmp_path / "out")], cwd=ROOT,
                                    capture_output=True, text=True, timeout=300)
    assert runs["wrapped"].returncode == 130, runs["wrapped"].stderr[-2000:]
    assert runs["wrapped"].stderr.strip().splitlines() == ["interrupted before the run started; nothing was written"]
    assert runs["real"].returncode == 1 and "Traceback" in runs["real"].stderr
    assert runs["real"].stderr.strip().splitlines()[-1] == "ImportError: initialization failed"
    assert not os.path.exists(tmp_path / "out")

    try:  # the chain is followed through __context__ as well, and a loop in it ends
        try:
            raise KeyboardInterrupt
        except KeyboardInterrupt:
            raise SystemError("in a handler")
    except SystemError as error:
        assert interrupts.caused_by_interrupt(error)
    looped = ValueError("a")
    looped.__context__ = ValueError("b")
    looped.__context__.__context__ = looped
    assert not interrupts.caused_by_interrupt(looped)


def test_dclaws_cpu_preset_steps_half_the_substeps_and_runs_to_the_target_for_up_to_64_iterations():
    from envs.dclaw import PROFILES

    cpu = train_cli.build_config(train_cli.parse_args(["--preset", "cpu"]))
    coarse, fast = PROFILES["fast-10x10ms"], PROFILES["fast"]
    assert (cpu.physics, cpu.iterations, cpu.iterations % cpu.iterations_per_chunk) == ("fast-10x10ms", 64, 0)
    assert (coarse.timestep, coarse.n_substeps) == (2 * fast.timestep, fast.n_substeps // 2)
    assert abs(coarse.control_dt - fast.control_dt) < 1e-12  # the same 10 Hz control step
    assert dataclasses.replace(coarse, timestep=fast.timestep, n_substeps=fast.n_substeps) == fast  # nothing else
    assert RunOptions(run_dir="r").stop_at_target
    # The other task, and an explicit --physics, keep the fast profile.
    pick = train_cli.build_config(train_cli.parse_args(["--preset", "cpu", "--task", "DoubleArmPick"]))
    assert (pick.physics, pick.iterations) == ("fast", 32)
    assert train_cli.build_config(train_cli.parse_args(["--physics", "fast"])).physics == "fast"
