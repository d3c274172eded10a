"""evaluate.py: Table I, the alpha sweep and the valve-angle figure from a tiny trained run; clear errors."""

import dataclasses
import json
import os

import pytest

import envs
import evaluate
import train as train_cli
from advjax.evaluation import report_format
from advjax.evaluation import reports
from advjax.io import runs
from advjax.errors import InputError
from advjax.evaluation.exploit import ExploitBudget


@pytest.fixture(scope="module")
def tiny_run(tmp_path_factory):
    d = str(tmp_path_factory.mktemp("eval") / "run")
    assert train_cli.main(["--task", "PointReach", "--preset", "tiny", "--iterations", "2", "--num-envs", "8",
                           "--out", d, "--quiet"]) == 0
    return d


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


# ---- --video, --sim2sim and the two-arm figure: random-initialised actors exported as policies ----------------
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


def _policy(source, task="DClawTurnFixed", algo="adv-sac"):
    return runs.Policy(source, task, "fast", algo, 0.5, "internal", (16, 16), None, None, 0)


def test_video_and_sim2sim_conditions_per_source(tmp_path, monkeypatch):
    import types

    from advjax.evaluation import sim2sim
    from advjax.evaluation import video

    calls = []
    monkeypatch.setattr(video, "write_condition_videos",
                        lambda out, env, cfg, pro, adv, stats, conditions, **kw: calls.append((kw["label"], conditions))
                        or [])
    env, sources = types.SimpleNamespace(mj_model=object()), ["zero", "random", "adversary"]
    labels = set()
    for task, path in (("DClawTurnFixed", "r/a"), ("DClawTurnFixed", "r/a/policy_protagonist.npz"),
                       ("DoubleArmPick", "r/pick.npz")):
        cfg = types.SimpleNamespace(task=task, algo="adv-sac")
        pairing = reports.Pairing(_policy(path, task), None, cfg, env, None, False, tuple(sources))
        reports.videos(pairing, str(tmp_path), labels, alpha=None, episodes=1, fmt="gif", size=(64, 48), seed=0)
    # zero once at alpha 0, the others at 0.8 (DClaw) or 1.0 (DoubleArmPick); the same run twice keeps both
    assert calls == [("adv-sac_a", [("zero", 0.0), ("random", 0.8), ("adversary", 0.8)]),
                     ("adv-sac_a-2", [("zero", 0.0), ("random", 0.8), ("adversary", 0.8)]),
                     ("adv-sac_r-pick", [("zero", 0.0), ("random", 1.0), ("adversary", 1.0)])]

    runs = []

    def fake_compare(policy, source, alpha, episodes, adversary=None, **kw):
        runs.append((source, alpha, adversary, kw["physics"], kw["mjx_physics"]))
        v = {"mujoco_c": alpha / 2, "mjx": alpha / 4}
        return {"success_once": v, "success_final": v, "mean_return": v}

    monkeypatch.setattr(sim2sim, "compare", fake_compare)
    pro_npz = str(tmp_path / "policy_protagonist.npz")
    adv = _policy(str(tmp_path / "policy_adversary.npz"))
    kw = dict(episodes=3, physics="faithful", seed=0, deterministic_adversary=False)
    entry = reports.sim2sim(_policy(pro_npz), adv, sources, [0.5, 1.0], **kw)
    assert runs == [("zero", 0.0, None, "faithful", "fast"), ("random", 0.5, None, "faithful", "fast"),
                    ("random", 1.0, None, "faithful", "fast"), ("adversary", 0.5, adv.source, "faithful", "fast"),
                    ("adversary", 1.0, adv.source, "faithful", "fast")]
    assert entry["zero"]["success_once"] == {"mujoco_c": [0.0, 0.0], "mjx": [0.0, 0.0]}  # alpha-free, repeated
    assert entry["adversary"]["success_once"] == {"mujoco_c": [0.25, 0.5], "mjx": [0.125, 0.25]}
    assert entry["adversary_policy"] == adv.source
    # A run directory without exports: no sim-to-sim; without an adversary export: that source is skipped.
    assert reports.sim2sim(_policy(str(tmp_path)), None, sources, [0.5], **kw) is None
    runs.clear()
    assert "adversary" not in reports.sim2sim(_policy(pro_npz), None, sources, [0.5], **kw)
    assert [r[0] for r in runs] == ["zero", "random"]


@pytest.mark.slow
def test_two_arm_figure_and_json_hold_the_three_conditions(tmp_path, capsys):
    pro = _export(tmp_path / "policy_protagonist.npz", "DoubleArmPick", 36, 4, "adv-sac", "protagonist",
                  "external", 5)
    adv = _export(tmp_path / "policy_adversary.npz", "DoubleArmPick", 36, 4, "adv-sac", "adversary", "external", 6)
    out = str(tmp_path / "res" / "table.json")
    assert evaluate.main([pro, "--adversary-from", adv, "--alphas", "1.0", "--episodes", "2", "--sim2sim",
                          "--out", out]) == 0
    assert "sim-to-sim covers DClawTurnFixed only" in capsys.readouterr().err
    (entry,) = json.load(open(tmp_path / "res" / "two_arm.json"))
    assert entry["algo"] == "adv-sac" and entry["alpha"] == 1.0 and entry["episodes"] == 2
    for source in ("adversary", "random", "zero"):
        assert 0 <= entry[source]["success_once"] <= 1 and entry[source]["episodes"] == 2
    with open(tmp_path / "res" / "fig6_two_arm.png", "rb") as f:
        assert f.read(8) == b"\x89PNG\r\n\x1a\n"
    md = open(tmp_path / "res" / "table.md").read()
    for name in ("| trained adversary |", "| random robot |", "| locked robot |", "Two-arm pick (Fig. 6)"):
        assert name in md
    assert "sim2sim" not in json.load(open(out))[0]


def test_bad_video_and_sim2sim_flags_one_line_errors(tmp_path, capsys):
    run = str(tmp_path)  # flags are checked before any run is loaded
    assert "--video-episodes must be >= 1" in _error(capsys, [run, "--video-episodes", "0"])
    assert "--sim2sim-episodes must be >= 1" in _error(capsys, [run, "--sim2sim-episodes", "0"])
    assert "unknown --video-format 'avi'" in _error(capsys, [run, "--video-format", "avi"])
    assert "not a physics profile" in _error(capsys, [run, "--sim2sim-physics", "turbo"])
    assert "--video-size" in _error(capsys, [run, "--video-size", "big"])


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


def test_sweep_alphas_step_from_zero_to_the_max():
    assert reports.sweep_alphas(0.4, 0.2) == [0.0, 0.2, 0.4]
    alphas = reports.sweep_alphas(1.4, 0.1)
    assert len(alphas) == 15 and alphas[3] == 0.3 and alphas[-1] == 1.4
    assert reports.sweep_alphas(1.0, 0.6) == [0.0, 0.6]  # a step that does not divide the max stops below it
    assert reports.sweep_alphas(0.3, 0.1) == [0.0, 0.1, 0.2, 0.3]  # 0.3 / 0.1 = 2.9999999999999996


# ---- the report functions, on a stand-in evaluator -------------------------------------------------------------
def _fake_evaluator(calls):
    import numpy as np

    def ev(pro_params, adv_params, obs_stats, alphas, key, source):
        calls.append((source, [round(float(a), 6) for a in alphas], adv_params))
        a = np.asarray(alphas)[:, None] * np.ones((1, 4))  # [A, episodes]: every episode's return is alpha
        out = {"return": a, "success_once": (a < 0.6).astype(float), "success_final": (a < 0.3).astype(float)}
        out["valve_angle"] = np.ones((len(alphas), 4, 3)) * np.arange(3)  # [A, episodes, T]
        out["valve_error"] = np.ones((len(alphas), 4, 3)) * np.arange(3)[::-1]
        return out

    return ev


def _pairing(adv=None, task="PointReach", algo="adv-sac", sources=("zero", "random", "adversary")):
    import types

    from advjax.training.players import Lineup

    pro = dataclasses.replace(_policy("runs/p", task, algo), actor_params="pro", env_steps=400, seed=3)
    return reports.Pairing(pro, adv, Lineup(), types.SimpleNamespace(), None, False, tuple(sources))


def test_table_sweep_and_valve_reports_evaluate_their_sources_and_amplitudes():
    calls = []
    adv = dataclasses.replace(_policy("runs/a"), actor_params="adv")
    p = _pairing(adv)
    res = reports.table(_fake_evaluator(calls), p, [0.0, 0.5], seed=1)
    assert [c[0] for c in calls] == ["zero", "random", "adversary"] and {c[2] for c in calls} == {"adv"}
    assert res["alphas"] == [0.0, 0.5] and res["random"]["return"] == [0.0, 0.5]
    assert res["random"]["success_once"] == [1.0, 1.0] and res["random"]["episodes"] == 4
    assert {k: res[k] for k in ("run", "task", "algo", "train_alpha", "adversary_from", "env_steps", "seed")} == dict(
        run="runs/p", task="PointReach", algo="adv-sac", train_alpha=0.5, adversary_from="runs/a", env_steps=400,
        seed=3)
    calls.clear()
    sweep = reports.alpha_sweep(_fake_evaluator(calls), p, [0.0, 0.7], seed=1)
    assert [c[0] for c in calls] == ["random", "adversary"] and "zero" not in sweep  # zero does not depend on alpha
    assert sweep["adversary"]["success_once"] == [1.0, 0.0] and sweep["run"] == "runs/p"
    valve = reports.valve_curves(_fake_evaluator([]), p, 0.8, seed=1)
    assert valve["alphas"] == [0.8] and valve["zero"]["valve_angle"]["mean"] == [[0.0, 1.0, 2.0]]
    assert valve["zero"]["valve_error"]["max"] == [[2.0, 1.0, 0.0]]
    assert "valve_angle" not in res["zero"] and "valve_error" not in res["zero"]  # only the valve report keeps traces
    # Without an adversary, the protagonist's params fill the unused slot.
    calls.clear()
    reports.table(_fake_evaluator(calls), _pairing(None, sources=("zero",)), [0.0], seed=1)
    assert calls == [("zero", [0.0], "pro")]


def test_two_arm_entry_takes_alpha_one_from_the_table_or_evaluates_it():
    calls = []
    p = _pairing(dataclasses.replace(_policy("runs/a"), actor_params="adv"), task="DoubleArmPick")
    with_one = reports.table(_fake_evaluator(calls), p, [0.0, 1.0], seed=0)
    calls.clear()
    entry = reports.two_arm(with_one, _fake_evaluator(calls), p, seed=0)
    assert calls == []  # alpha 1 is in the table
    assert entry["alpha"] == 1.0 and entry["episodes"] == 4 and entry["random"]["return"] == 1.0
    assert list(entry)[:5] == ["run", "task", "algo", "adversary_from", "env_steps"]
    without = reports.table(_fake_evaluator([]), p, [0.5], seed=0)
    entry = reports.two_arm(without, _fake_evaluator(calls), p, seed=0)
    assert [c[1] for c in calls] == [[1.0]] * 3 and entry["adversary"]["success_once"] == 0.0


def test_pair_drops_the_missing_adversary_and_checks_the_pairing(capsys):
    import types

    compiled = types.SimpleNamespace(env=lambda task, physics: ("env", task, physics))
    pro = _policy("runs/p", "PointReach", "sac")
    p = reports.pair(pro, None, ["zero", "random", "adversary"], False, compiled)
    assert p.sources == ("zero", "random") and "has no trained adversary" in capsys.readouterr().err
    assert p.env == ("env", "PointReach", "fast") and p.lineup.protagonist.hidden == (16, 16)
    greedy = dataclasses.replace(_policy("runs/a", "PointReach"), can_sample=False)
    p = reports.pair(pro, greedy, ["adversary"], False, compiled)
    assert p.adversary_deterministic and "acts deterministically" in capsys.readouterr().err
    assert p.sources == ("adversary",)
    with pytest.raises(InputError, match="is a DClawTurnFixed policy"):
        reports.pair(pro, _policy("runs/a"), ["zero"], False, compiled)
    with pytest.raises(InputError, match="needs an adversary"):
        reports.mismatch(_pairing(None), 2, 0.5, "adversary", seed=0)


def test_compiled_shares_evaluators_and_exploiters_across_training_alphas(monkeypatch):
    from advjax.config import TrainConfig
    from advjax.training.players import Lineup

    made = []
    monkeypatch.setattr(reports, "make_cell_evaluator", lambda env, lineup, episodes, adversary_deterministic, workers: made.append(
        (lineup, episodes, adversary_deterministic)) or len(made))
    monkeypatch.setattr(reports, "Exploiter", lambda env, cfg, budget, episodes: made.append(("x", cfg)) or "x")
    compiled = reports.Compiled(episodes=6)
    a, b = _pairing(), _pairing()
    b = dataclasses.replace(b, pro=dataclasses.replace(b.pro, train_alpha=0.9))
    assert compiled.evaluator(a) == compiled.evaluator(b) == 1  # alpha is the evaluator's argument
    assert compiled.evaluator(dataclasses.replace(a, adversary_deterministic=True)) == 2
    assert made == [(Lineup(), 6, False), (Lineup(), 6, True)]
    assert compiled.evaluator(dataclasses.replace(a, lineup=Lineup(normalize_obs=True))) == 3  # other networks
    budget = ExploitBudget(iterations=2)
    assert compiled.exploiter(a, budget) == compiled.exploiter(b, budget) == "x" and len(made) == 4
    assert isinstance(made[-1][1], TrainConfig) and made[-1][1].task == "PointReach"
    calls = []
    fake = lambda pro, alphas, seeds, eval_seed, log: calls.append((pro, alphas, seeds, eval_seed)) or {}  # noqa: E731
    assert reports.exploitability(fake, a, [0.5, 0.8], 3, seed=7) == {}
    assert calls == [("pro", [0.5, 0.8], [0, 1, 2], 7)]


def test_sim2sim_robel_runs_each_cell_next_to_the_table(tmp_path, monkeypatch):
    from advjax.evaluation import sim2sim

    episodes = []

    def fake_episodes(policy, disturbance, n, model):
        episodes.append((disturbance.source, disturbance.alpha, n, model, disturbance.deterministic))
        v = 1.0 if disturbance.source == "zero" else 0.5 - disturbance.alpha / 2
        return {"success_once": v, "success_final": v, "mean_return": -v}

    monkeypatch.setattr(sim2sim, "mujoco_c_episodes", fake_episodes)
    monkeypatch.setattr(reports, "load_policy", lambda path: path)
    pro_npz = str(tmp_path / "policy_protagonist.npz")
    mjx = {s: {"success_once": [1.0, 0.4], "success_final": [1.0, 0.4], "return": [-1.0, -2.0], "episodes": 9}
           for s in ("zero", "random")}
    entry = reports.sim2sim_robel(_policy(pro_npz), None, mjx, ["zero", "random", "adversary"], [0.0, 0.2],
                                  episodes=5, mjx_episodes=9, seed=0, deterministic_adversary=False)
    # zero is one trajectory (repeated per alpha); "adversary" without an export is skipped
    assert episodes == [("zero", 0.0, 1, "robel", False), ("random", 0.0, 5, "robel", False),
                        ("random", 0.2, 5, "robel", False)]
    assert entry["zero"]["success_once"] == {"robel": [1.0, 1.0], "mjx": [1.0, 0.4]} and "adversary" not in entry
    assert entry["random"]["mean_return"] == {"robel": [-0.5, -0.4], "mjx": [-1.0, -2.0]}
    assert entry["mean_abs_diff"] == pytest.approx(100 * abs(0.4 - 0.4))  # only the disturbed cell at 0.2
    assert entry["episodes"] == 5 and entry["mjx_episodes"] == 9 and entry["policy"] == pro_npz
    table = report_format.format_sim2sim_entry(entry)
    assert "| zero (one trajectory) | ROBEL 100% / MJX 100% | ROBEL 100% / MJX 40% |" in table
    assert "MuJoCo C, 5 ep.) vs MJX (fast, 9 ep.)" in table


# ---- what stdout and the .md show ------------------------------------------------------------------------------
def _result(algo="adv-sac", task="PointReach"):
    cell = {"success_once": [1.0, 0.5], "success_final": [1.0, 0.25], "return": [-1.0, -2.5]}
    return {"alphas": [0.0, 0.8], "zero": cell, "random": cell, "run": "runs/p", "task": task, "algo": algo,
            "train_alpha": 0.6, "env_steps": 12345}


def test_policy_section_says_how_it_was_trained_and_holds_its_tables():
    text = report_format.format_policy(_result(), "internal")
    lines = text.splitlines()
    assert lines[0] == "## runs/p (adv-sac, trained alpha 0.6, 12,345 env steps)"
    assert "| adv-sac success_once | alpha=0 | alpha=0.8 |" in lines and "| random | 100% | 50% |" in lines
    assert "| adv-sac success_final | alpha=0 | alpha=0.8 |" in lines and "| random | -1.0 | -2.5 |" in lines
    assert report_format.format_policy(_result("sac"), "internal").startswith("## runs/p (sac, no disturbance in")
    pick = report_format.format_policy(_result(task="DoubleArmPick"), "external")
    assert "trained against the second robot at alpha 1" in pick and "| random robot | 100% | 50% |" in pick
    assert report_format.format_summary([], []) == ""
    assert report_format.success_metrics({"zero": {"success_once": [1.0]}}) == ["success_once"]


def test_spread_is_the_sample_std_with_a_bootstrap_interval_and_its_cells_say_so():
    import numpy as np

    from advjax.evaluation.tables import format_seed_table
    from advjax.evaluation.stats import spread

    seeds = np.array([[0.4, 1.0], [0.6, 1.0], [0.8, 1.0], [1.0, 1.0]])  # [seeds, alphas]
    s = spread(seeds, axis=0)
    assert s["n"] == 4 and s["mean"] == pytest.approx([0.7, 1.0])
    assert s["std"] == pytest.approx([np.std(seeds[:, 0], ddof=1), 0.0])  # ddof 1: 0.258, not ddof 0's 0.224
    assert s["ci95_low"][0] < 0.7 < s["ci95_high"][0] and 0.4 <= s["ci95_low"][0] and s["ci95_high"][0] <= 1.0
    assert s["ci95_low"][1] == s["ci95_high"][1] == 1.0  # every resample of a constant has its mean
    assert spread([0.5])["std"] == 0.0 and spread([0.5])["n"] == 1
    assert spread(seeds)["n"] == 8  # axis None: over every value
    entry = {"algo": "adv-sac", "train_alpha": 0.6, "seeds": [0, 1, 2, 3], "alphas": [0.5, 0.8],
             "episodes": 100, "device": "cpu", "random": {"success_once": s}}
    head, _, row = format_seed_table(entry).splitlines()
    assert "4 seeds, 100 episodes per cell on cpu" in head and "sample std" in head and "bootstrap" in head
    lo, hi = round(100 * s["ci95_low"][0]), round(100 * s["ci95_high"][0])
    assert row.startswith(f"| random | 70% +- 26 ({lo}-{hi}) [40, 100] | 100% +- 0 (100-100) [100, 100]")


def test_tables_of_a_fixed_reset_task_name_their_one_trajectory_cells():
    from advjax.evaluation.stats import aggregate_seeds
    from advjax.evaluation.tables import format_seed_table, format_table

    def result(seed, **kw):
        cells = {"success_once": [1.0, 0.5], "success_final": [1.0, 0.5], "return": [1.0, 0.0], "episodes": 10}
        return {"task": "DClawTurnFixed", "algo": "sac", "train_alpha": 0.0, "env_steps": 5, "seed": seed,
                "alphas": [0.0, 0.8], "zero": cells, "random": cells, "adversary": cells, **kw}
    table = format_table(result(0, deterministic_reset=True, adversary_deterministic=True))
    assert table.splitlines()[-1].startswith("the zero row, every alpha=0 cell and the adversary row (a "
                                             "deterministic adversary): one trajectory repeated per policy")
    sampled = format_table(result(0, deterministic_reset=True, adversary_deterministic=False, alphas=[0.5, 0.8]))
    assert sampled.splitlines()[-1].startswith("the zero row: one trajectory")
    assert "one trajectory" not in format_table(result(0, deterministic_reset=False))  # e.g. a random reset
    group = aggregate_seeds([result(0, deterministic_reset=True), result(1, deterministic_reset=True)])[0]
    assert "the zero row and every alpha=0 cell: one trajectory" in format_seed_table(group)


def test_t_interval_keeps_its_coverage_at_few_seeds_where_the_percentile_bootstrap_does_not():
    import numpy as np

    from advjax.evaluation.stats import spread, t_interval

    s = spread([0.2, 0.5, 0.8])
    half = 4.302652729911275 * 0.3 / np.sqrt(3)  # t_(0.975, 2) * sample std / sqrt(n)
    assert s["ci95_t_low"] == pytest.approx(0.5 - half) and s["ci95_t_high"] == pytest.approx(0.5 + half)
    assert s["ci95_t_low"] < s["min"] and s["ci95_t_high"] > s["max"]  # wider than the values at 3 seeds
    assert spread([0.5])["ci95_t_low"] == spread([0.5])["ci95_t_high"] == 0.5
    lo, hi = t_interval([0.5, 0.7], [0.1, 0.0], 5)  # from a saved cell's mean, std and n alone
    assert lo[1] == hi[1] == 0.7 and lo[0] < 0.5 < hi[0]
    rng = np.random.default_rng(1)
    for n, boot_below in ((3, 0.82), (5, 0.9)):  # coverage of the true mean 0 over 400 normal samples
        boot = t = 0
        for _ in range(400):
            c = spread(rng.normal(size=n))
            boot += c["ci95_low"] <= 0 <= c["ci95_high"]
            t += c["ci95_t_low"] <= 0 <= c["ci95_t_high"]
        assert boot / 400 < boot_below and 0.92 < t / 400 <= 1.0, (n, boot, t)


def test_valve_curves_over_seeds_average_the_distance_to_the_target(tmp_path):
    import math

    import numpy as np

    from advjax.evaluation.stats import aggregate_valve_angles
    from envs import dclaw

    def valve(seed, error, algo="adv-sac"):
        trace = {"mean": [error], "std": [[0.0] * 3], "min": [error], "max": [error]}
        return {"run": f"r{seed}", "task": "DClawTurnFixed", "algo": algo, "train_alpha": 0.6, "env_steps": 10,
                "seed": seed, "alphas": [0.8], "random": {"valve_error": trace, "valve_angle": trace, "episodes": 4}}
    # Two seeds turning opposite ways are equally far from the target: their mean distance is what is plotted.
    groups = aggregate_valve_angles([valve(0, [3.0, 2.0, 0.0]), valve(1, [3.0, 1.0, 0.5]), valve(2, [1.0] * 3, "sac")])
    assert len(groups) == 1 and groups[0]["seeds"] == [0, 1]  # one seed of SAC makes no group
    s = groups[0]["random"]["valve_error"]
    np.testing.assert_allclose(s["mean"], [3.0, 1.5, 0.25])
    np.testing.assert_allclose(s["min"], [3.0, 1.0, 0.0])
    np.testing.assert_allclose(s["max"], [3.0, 2.0, 0.5])
    report_format.write_figures(str(tmp_path), [], [valve(0, [3.0, 2.0, 0.0]), valve(1, [3.0, 1.0, 0.5])], [])
    assert json.load(open(tmp_path / "valve_angle_seeds.json"))[0]["seeds"] == [0, 1]
    with open(tmp_path / "fig5_valve_angle_seeds.png", "rb") as f:
        assert f.read(8) == b"\x89PNG\r\n\x1a\n"
    # The evaluator's distance, pi * (1 - points), is the wrapped |target - valve| either way round.
    valves = np.array([0.0, 1.0, math.pi - 0.05, math.pi + 0.05, -math.pi + 0.2, 2.5 * math.pi])
    m = dclaw.task_metrics(np.zeros((6, 9)), np.zeros((6, 9)), valves, np.zeros(6, bool), math.pi, 0.1, xp=np)
    np.testing.assert_allclose(math.pi * (1 - m["points"]), [math.pi, math.pi - 1, 0.05, 0.05, 0.2, 0.5 * math.pi],
                               atol=1e-5)


def test_tables_and_exports_are_written_whole_an_interrupted_write_keeps_the_previous(tmp_path, monkeypatch):
    import numpy as np

    from advjax import files
    from advjax.io.policy import export_policy, load_policy

    out = str(tmp_path / "t.json")
    report_format.write_tables(out, [], [], [])
    assert json.load(open(out)) == [] and not os.path.exists(out + ".tmp")
    files.replace_file(out, '["the previous policy\'s tables"]')
    params = {"params": {"MLP_0": {"Dense_0": {"kernel": np.ones((3, 4), np.float32), "bias": np.zeros(4, np.float32)}},
                         "Dense_0": {"kernel": np.ones((4, 2), np.float32), "bias": np.zeros(2, np.float32)},
                         "Dense_1": {"kernel": np.ones((4, 2), np.float32), "bias": np.zeros(2, np.float32)}}}
    npz = str(tmp_path / "policy_protagonist.npz")
    export_policy(npz, params, np.zeros(3), np.ones(3), {"seed": 1})

    def interrupted(src, dst):
        raise KeyboardInterrupt

    monkeypatch.setattr(files.os, "replace", interrupted)
    with pytest.raises(KeyboardInterrupt):
        report_format.write_tables(out, [], [], [])
    with pytest.raises(KeyboardInterrupt):
        export_policy(npz, params, np.zeros(3), np.ones(3), {"seed": 2})
    assert json.load(open(out)) == ["the previous policy's tables"] and load_policy(npz).meta["seed"] == 1
