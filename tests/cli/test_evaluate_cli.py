"""evaluate.py: Table I, the alpha sweep and the valve-angle figure from a tiny trained run (tests/conftest.py's
`tiny_run`), --mismatch, --video, --sim2sim and the two-arm figure end to end, its options, clear errors.

The report functions it calls, on a stand-in evaluator, are tests/evaluation/test_reports.py."""

import dataclasses
import json
import os

import pytest

import envs
import evaluate
from advjax.evaluation.exploit import ExploitBudget


def _error(capsys, argv):
    assert evaluate.main(argv) == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith("error: ") and "\n" not in err
    return err


def test_table_sweep_and_figures_hold_the_conditions(tiny_run, tmp_path, capsys):
    out = str(tmp_path / "res" / "table1.json")
    policy = os.path.join(tiny_run, "policy_protagonist.npz")
    args = [tiny_run, policy, "--adversary-from", tiny_run, "--episodes", "8", "--sweep", "--valve-alpha", "0.8",
            "--out", out]
    assert evaluate.main(args) == 0
    import jax
    assert capsys.readouterr().out.startswith(f"evaluating on {jax.devices()[0].device_kind}\n")
    table = json.load(open(out))
    assert [r["run"] for r in table] == [tiny_run, policy]
    for r in table:
        assert r["alphas"] == [0.0, 0.05, 0.5, 0.8, 1.0]  # Table I's and the undisturbed read
        for source in ("zero", "random", "adversary"):
            assert len(r[source]["success_once"]) == 5 and r[source]["episodes"] == 8
        # alpha 0 is no disturbance, whatever the source
        assert r["random"]["return"][0] == pytest.approx(r["zero"]["return"][0])
        assert r["adversary"]["return"][0] == pytest.approx(r["zero"]["return"][0])
        for source in ("zero", "random", "adversary"):  # within the target at the end implies once
            assert all(f <= o for f, o in zip(r[source]["success_final"], r[source]["success_once"]))
    # The run directory and its export are the same protagonist: same episodes, same numbers.
    assert table[0]["random"]["return"] == pytest.approx(table[1]["random"]["return"], abs=1e-4)
    sweep = json.load(open(tmp_path / "res" / "sweep.json"))
    assert sweep[0]["alphas"][0] == 0.0 and sweep[0]["alphas"][-1] == pytest.approx(1.4)
    assert len(sweep[0]["alphas"]) == 15 and {"random", "adversary"} <= set(sweep[0])
    # The sweep's alpha 0.5 lane equals the table's alpha 0.5 evaluation (same key, one vmapped call each).
    half = table[0]["alphas"].index(0.5)
    assert sweep[0]["random"]["return"][5] == pytest.approx(table[0]["random"]["return"][half], rel=1e-5)
    md = open(tmp_path / "res" / "table1.md").read()
    assert "| random |" in md and "| adversary |" in md and "alpha=0.8" in md
    assert md.count(" success_once |") == 2 and md.count(" success_final |") == 2  # both tables, per policy
    for png in ("fig4_alpha_sweep.png", "fig5_valve_angle.png"):
        with open(tmp_path / "res" / png, "rb") as f:
            assert f.read(8) == b"\x89PNG\r\n\x1a\n"
    # Fixed keys: the same command gives the same numbers.
    out2 = str(tmp_path / "res2" / "table1.json")
    assert evaluate.main(args[:-1] + [out2]) == 0
    assert json.load(open(out2))[0]["random"] == table[0]["random"]


def test_mismatch_grid_is_one_call_and_scale_one_is_the_default_model(tiny_run, tmp_path):
    out = str(tmp_path / "mm" / "table1.json")
    assert evaluate.main([tiny_run, "--episodes", "8", "--alphas", "0", "--sources", "zero", "--mismatch",
                          "--out", out]) == 0
    mm = json.load(open(tmp_path / "mm" / "mismatch.json"))[0]
    table = json.load(open(out))[0]
    assert mm["fields"] == ["speed"] and mm["scales"] == [0.5, 0.75, 1.0, 1.5, 2.0]
    returns = mm["single"]["speed"]["return"]
    assert returns[2] == pytest.approx(table["zero"]["return"][0], rel=1e-5)
    assert len(set(round(r, 4) for r in returns)) > 1, "scaling the point's speed changes the episodes"


def test_bad_input_one_line_errors(tiny_run, tmp_path, capsys):
    assert "does not exist" in _error(capsys, [str(tmp_path / "nope")])
    assert "unknown condition" in _error(capsys, [tiny_run, "--sources", "zero,wind"])
    assert "empty" in _error(capsys, [tiny_run, "--alphas", ","])
    assert "--alphas must be an amplitude in [0, 2], got -1" in _error(capsys, [tiny_run, "--alphas", "-1"])
    assert "not a run directory" in _error(capsys, [str(tmp_path)])
    assert "config.json is a file, not a run directory or a policy_*.npz export" in _error(
        capsys, [os.path.join(tiny_run, "config.json")])
    assert "--alphas must be comma-separated numbers, got '0.5,,1'" in _error(capsys, [tiny_run, "--alphas", "0.5,,1"])
    assert "empty item in 'zero,,random'" in _error(capsys, [tiny_run, "--sources", "zero,,random"])
    assert "is given twice" in _error(capsys, [tiny_run, os.path.join(tiny_run, "..", os.path.basename(tiny_run))])
    assert "is given twice" in _error(capsys, [tiny_run, tiny_run])
    # An adversary taken from a protagonist export is refused, not played as the adversary.
    assert "is a protagonist export; give an Adv-SAC run" in _error(
        capsys, [tiny_run, "--adversary-from", os.path.join(tiny_run, "policy_protagonist.npz")])
    # Output paths are checked before the first (long) evaluation, not when its tables are written.
    assert f"--out {tmp_path} is a directory; give a file" in _error(capsys, [tiny_run, "--out", str(tmp_path)])
    assert "pick another --out" in _error(capsys, [tiny_run, "--out", os.path.join(tiny_run, "config.json", "e.json")])
    assert "--video" in _error(capsys, [tiny_run, "--video", os.path.join(tiny_run, "config.json")])
    with pytest.raises(SystemExit) as e:  # argparse's own refusals: one line too (advjax.run.cli.Parser)
        evaluate.main([])
    err = capsys.readouterr().err
    assert e.value.code == 2 and "required: runs" in err and err.count("\n") == 1
    broken = tmp_path / "broken"
    broken.mkdir()
    (broken / "config.json").write_text('{"config": {')  # a damaged file: exit 1, one line
    assert evaluate.main([str(broken)]) == 1
    err = capsys.readouterr().err.strip()
    assert err.startswith("error: ") and "corrupt" in err and "\n" not in err


def test_run_copied_without_checkpoints_evaluates_its_exports(tiny_run, tmp_path, capsys):
    import shutil

    copy = str(tmp_path / "exports_only")
    shutil.copytree(tiny_run, copy, ignore=shutil.ignore_patterns("checkpoints"))
    args = ["--episodes", "8", "--alphas", "0.8", "--sources", "random,adversary"]
    full, exports = (str(tmp_path / name / "t.json") for name in ("full", "exports"))
    assert evaluate.main([tiny_run, *args, "--out", full]) == 0
    assert evaluate.main([copy, *args, "--out", exports]) == 0
    a, b = json.load(open(full))[0], json.load(open(exports))[0]
    # Its own exported adversary attacks it, as the checkpoint's adversary does: the same episodes.
    for source in ("random", "adversary"):
        assert b[source]["return"] == pytest.approx(a[source]["return"], abs=1e-3)
    os.remove(os.path.join(copy, "policy_protagonist.npz"))
    assert "neither checkpoints nor a policy export" in _error(capsys, [copy])
    os.makedirs(os.path.join(copy, "checkpoints"))
    assert "no checkpoint" in _error(capsys, [copy])


# ---- --video, --sim2sim and the two-arm figure: random-initialised actors exported as policies  ----------------
# MJX compiles dominate (each source costs one compile of the table, one of the video recorder and one of the
# sim-to-sim MJX step): one DClawTurnFixed call with one source runs videos and sim-to-sim end to end; the
# per-condition bookkeeping is checked in tests/evaluation/test_reports.py with the renderer and the engines
# stubbed out.
# MJX compiles dominate (each source costs one compile of the table, one of the video recorder and one of the
# sim-to-sim MJX step): one DClawTurnFixed call with one source runs videos and sim-to-sim end to end; the
# per-condition bookkeeping is checked below with the renderer and the engines stubbed out.
def _export(path, task, obs_size, action_size, algo, role, mode, seed):
    import jax
    import numpy as np

    from advjax.io.policy import export_policy
    from advjax.config import SACConfig
    from advjax.agents.sac import make_sac

    params = make_sac(obs_size, action_size, SACConfig(hidden=(16, 16), critic_hidden=(16, 16))).init(
        jax.random.key(seed)).actor_params
    meta = {"task": task, "role": role, "physics": "fast", "alpha": 0.5, "algo": algo, "disturbance_mode": mode,
            "env_steps": 0}
    export_policy(str(path), jax.device_get(params), np.zeros(obs_size), np.ones(obs_size), meta)
    return str(path)


@pytest.fixture(scope="module")
def dclaw_eval(tmp_path_factory):
    d = tmp_path_factory.mktemp("dclaw") / "run"
    d.mkdir()
    policy = _export(d / "policy_protagonist.npz", "DClawTurnFixed", 21, 9, "sac", "protagonist", "internal", 3)
    out, videos = str(d.parent / "res" / "table1.json"), str(d.parent / "videos")
    argv = [policy, "--sources", "random", "--alphas", "0.5", "--episodes", "2", "--video", videos,
            "--video-episodes", "2", "--video-size", "64x48", "--sim2sim", "--sim2sim-episodes", "2", "--out", out]
    assert evaluate.main(argv) == 0
    return out, videos


@pytest.mark.slow
def test_video_writes_one_gif_per_condition_and_episode(dclaw_eval):
    from PIL import Image

    _, videos = dclaw_eval
    names = ["sac_run_random_a0.8_ep0.gif", "sac_run_random_a0.8_ep1.gif"]  # DClaw's default video alpha: 0.8
    assert sorted(os.listdir(videos)) == names
    for name in names:
        with Image.open(os.path.join(videos, name)) as im:
            assert im.size == (64, 48)
            # episode_length + 1 states (the reset, then every step); the caption's step counter keeps
            # Pillow from merging identical consecutive frames
            assert im.n_frames == envs.make("DClawTurnFixed").episode_length + 1 == 41


@pytest.mark.slow
def test_sim2sim_entry_has_both_engines_per_condition(dclaw_eval):
    out, _ = dclaw_eval
    entry = json.load(open(out))[0]["sim2sim"]
    assert entry["physics"] == "faithful" and entry["mjx_physics"] == "fast" and entry["episodes"] == 2
    assert entry["alphas"] == [0.5] and entry["adversary_policy"] is None and set(entry) & {"zero", "adversary"} == set()
    for metric in ("success_once", "success_final"):
        for engine in ("mujoco_c", "mjx"):
            vals = entry["random"][metric][engine]
            assert len(vals) == 1 and all(0 <= v <= 1 for v in vals)
    assert entry["random"]["mean_return"]["mujoco_c"][0] < 0 and entry["random"]["mean_return"]["mjx"][0] < 0
    md = open(os.path.splitext(out)[0] + ".md").read()
    assert "MuJoCo C (faithful) vs MJX (fast)" in md and "| random | C " in md


@pytest.mark.slow
def test_two_arm_figure_and_json_hold_the_three_conditions(tmp_path, capsys):
    pro = _export(tmp_path / "policy_protagonist.npz", "DoubleArmPick", 36, 4, "adv-sac", "protagonist",
                  "external", 5)
    adv = _export(tmp_path / "policy_adversary.npz", "DoubleArmPick", 36, 4, "adv-sac", "adversary", "external", 6)
    out = str(tmp_path / "res" / "table.json")
    assert evaluate.main([pro, "--adversary-from", adv, "--alphas", "0.2", "--episodes", "2", "--sim2sim",
                          "--out", out]) == 0
    assert "sim-to-sim covers DClawTurnFixed only" in capsys.readouterr().err
    (entry,) = json.load(open(tmp_path / "res" / "two_arm.json"))
    assert entry["algo"] == "adv-sac" and entry["alpha"] == 0.2 and entry["episodes"] == 2  # the paper's amplitude
    for source in ("adversary", "random", "zero"):
        assert 0 <= entry[source]["success_once"] <= 1 and entry[source]["episodes"] == 2
    with open(tmp_path / "res" / "fig6_two_arm.png", "rb") as f:
        assert f.read(8) == b"\x89PNG\r\n\x1a\n"
    md = open(tmp_path / "res" / "table.md").read()
    for name in ("| trained adversary |", "| random robot |", "| locked robot |", "Two-arm pick (Fig. 6)",
                 "second robot at alpha 0.2,"):
        assert name in md
    assert "sim2sim" not in json.load(open(out))[0]


def test_bad_video_and_sim2sim_flags_one_line_errors(tmp_path, capsys):
    run = str(tmp_path)  # flags are checked before any run is loaded
    assert "--video-episodes must be >= 1" in _error(capsys, [run, "--video-episodes", "0"])
    assert "--sim2sim-episodes must be >= 1" in _error(capsys, [run, "--sim2sim-episodes", "0"])
    assert "unknown --video-format 'avi'" in _error(capsys, [run, "--video-format", "avi"])
    assert "not a physics profile" in _error(capsys, [run, "--sim2sim-physics", "turbo"])
    assert "--video-size" in _error(capsys, [run, "--video-size", "big"])
    assert "--two-arm-alpha" in _error(capsys, [run, "--two-arm-alpha", "-0.5"])


# ---- the command line: options parsed once, defaults from EvalOptions ------------------------------------------
def _options(*argv):
    return evaluate.options(evaluate.build_parser().parse_args(["run", *argv]))


def test_options_parse_each_text_once_and_default_to_the_dataclass():
    assert _options() == dataclasses.replace(evaluate.EvalOptions(), runs=("run",), sim2sim_episodes=20)
    opts = _options("--alphas", "0, 0.25,1", "--sources", "random, zero", "--video-size", "64X48",
                    "--video-format", ".GIF", "--sim2sim", "--episodes", "7")
    assert opts.alphas == (0.0, 0.25, 1.0) and opts.sources == ("random", "zero")
    assert opts.video_size == (64, 48) and opts.video_format == "gif"
    assert opts.sim2sim == "advjax" and opts.sim2sim_episodes == 20 and opts.episodes == 7
    assert _options("--sim2sim", "robel", "--episodes", "7").sim2sim_episodes == 7  # robel: --episodes
    assert _options("--sim2sim-episodes", "5").sim2sim_episodes == 5
    paths = _options("--out", "none", "--adversary-from", "a/b", "--video", "v")  # paths as given
    assert (paths.out, paths.adversary_from, paths.video) == ("none", "a/b", "v")
    # --exploit: the fresh adversaries' amplitudes default to the non-zero --alphas; the budget from its flags
    opts = _options("--exploit", "--alphas", "0,0.5,0.8", "--exploit-envs", "8", "--exploit-hidden", "16,16")
    assert opts.exploit_alphas == (0.5, 0.8)
    assert opts.exploit_budget == dataclasses.replace(ExploitBudget(), num_envs=8, hidden=(16, 16))
    assert _options("--exploit", "--exploit-alphas", "0.3").exploit_alphas == (0.3,)
    assert _options("--exploit-envs", "8").exploit_budget == ExploitBudget()  # without --exploit: unused


def test_help_shows_each_default_as_written_on_the_command_line(capsys):
    with pytest.raises(SystemExit):
        evaluate.main(["--help"])
    text = " ".join(capsys.readouterr().out.split())
    for shown in ("(default: 0,0.05,0.5,0.8,1)", "(default: zero,random,adversary)", "(default: 320x240)",
                  "episodes per condition (default: 100)", "(fresh adversaries; default: 256,256)"):
        assert shown in text


def test_bad_exploit_and_sweep_flags_one_line_errors(tmp_path, capsys):
    run = str(tmp_path)
    assert "--exploit-seeds must be >= 1" in _error(capsys, [run, "--exploit", "--exploit-seeds", "0"])
    assert "bad --exploit-* setting" in _error(capsys, [run, "--exploit", "--exploit-hidden", "a,b"])
    assert "bad --exploit-* setting" in _error(capsys, [run, "--exploit", "--exploit-iterations", "0"])
    assert "--exploit needs non-zero amplitudes" in _error(capsys, [run, "--exploit", "--alphas", "0"])
    assert "--sweep-step must be > 0" in _error(capsys, [run, "--sweep", "--sweep-step", "0"])
    assert "for --mismatch-source" in _error(capsys, [run, "--mismatch", "--mismatch-source", "wind"])
    assert "--valve-alpha must be an amplitude in [0, 2], got -1" in _error(capsys, [run, "--valve-alpha", "-1"])
    assert "got 2.5" in _error(capsys, [run, "--alphas", "0,2.5"])
    for flag in ("--video-alpha", "--valve-alpha", "--mismatch-alpha"):
        assert f"{flag} must be an amplitude in [0, 2], got 3" in _error(capsys, [run, flag, "3"])
    assert "--sweep-max must be an amplitude" in _error(capsys, [run, "--sweep", "--sweep-max", "5"])
    assert "--exploit-alphas must be" in _error(capsys, [run, "--exploit", "--exploit-alphas", "0.5,4"])
    assert "non-zero amplitudes" in _error(capsys, [run, "--exploit", "--exploit-alphas", "0,0.5"])
    assert "lists an amplitude twice: 0.5,0.5" in _error(capsys, [run, "--exploit", "--exploit-alphas", "0.5,0.5"])
    assert "empty item" in _error(capsys, [run, "--exploit", "--exploit-hidden", "64,,64"])
    # checked in the order of the flags' help: --alphas before --sources before --episodes
    assert "--alphas" in _error(capsys, [run, "--episodes", "0", "--sources", "wind", "--alphas", ","])
    assert "unknown condition 'wind'" in _error(capsys, [run, "--episodes", "0", "--sources", "wind"])
