"""evaluate.py: Table I, the alpha sweep and the valve-angle figure from a tiny trained run; clear errors."""

import json
import os

import pytest

import envs
import evaluate
import train as train_cli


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
    table = json.load(open(out))
    assert [r["run"] for r in table] == [tiny_run, policy]
    for r in table:
        assert r["alphas"] == [0.0, 0.5, 0.8, 1.0]
        for source in ("zero", "random", "adversary"):
            assert len(r[source]["success_once"]) == 4 and r[source]["episodes"] == 8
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
    assert sweep[0]["random"]["return"][5] == pytest.approx(table[0]["random"]["return"][1], rel=1e-5)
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
    assert ">= 0" in _error(capsys, [tiny_run, "--alphas", "-1"])
    assert "not a run directory" in _error(capsys, [str(tmp_path)])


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

    from advjax.policy import export_policy
    from advjax.sac import SACConfig, make_sac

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
    return evaluate.Policy(source, task, "fast", algo, 0.5, "internal", (16, 16), None, None, 0)


def test_video_and_sim2sim_conditions_per_source(tmp_path, monkeypatch):
    import types

    from advjax import sim2sim, video

    calls = []
    monkeypatch.setattr(video, "write_condition_videos",
                        lambda out, env, cfg, pro, adv, stats, conditions, **kw: calls.append((kw["label"], conditions))
                        or [])
    args = types.SimpleNamespace(video=str(tmp_path), video_alpha=None, video_episodes=1, video_size=(64, 48),
                                 video_format="gif", seed=0, sim2sim_physics="faithful", sim2sim_episodes=3,
                                 deterministic_adversary=False)
    env, sources = types.SimpleNamespace(mj_model=object()), ["zero", "random", "adversary"]
    labels = set()
    for task, path in (("DClawTurnFixed", "r/a"), ("DClawTurnFixed", "r/a/policy_protagonist.npz"),
                       ("DoubleArmPick", "r/pick.npz")):
        cfg = types.SimpleNamespace(task=task, algo="adv-sac")
        evaluate.write_videos(args, env, cfg, _policy(path, task), None, None, sources, False, labels)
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
    entry = evaluate.run_sim2sim(args, _policy(pro_npz), adv, sources, [0.5, 1.0])
    assert runs == [("none", 0.0, None, "faithful", "fast"), ("random", 0.5, None, "faithful", "fast"),
                    ("random", 1.0, None, "faithful", "fast"), ("adversary", 0.5, adv.source, "faithful", "fast"),
                    ("adversary", 1.0, adv.source, "faithful", "fast")]
    assert entry["zero"]["success_once"] == {"mujoco_c": [0.0, 0.0], "mjx": [0.0, 0.0]}  # alpha-free, repeated
    assert entry["adversary"]["success_once"] == {"mujoco_c": [0.25, 0.5], "mjx": [0.125, 0.25]}
    assert entry["adversary_policy"] == adv.source
    # A run directory without exports: no sim-to-sim; without an adversary export: that source is skipped.
    assert evaluate.run_sim2sim(args, _policy(str(tmp_path)), None, sources, [0.5]) is None
    runs.clear()
    assert "adversary" not in evaluate.run_sim2sim(args, _policy(pro_npz), None, sources, [0.5])
    assert [r[0] for r in runs] == ["none", "random"]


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
