"""advjax.evaluation's reports on a stand-in evaluator (the sources and amplitudes each evaluates, videos and
sim-to-sim per condition, pairing, shared compiles), its statistics and what stdout and the .md show.

evaluate.py end to end is tests/cli/test_evaluate_cli.py."""

import dataclasses
import json
import os

import pytest

from advjax.errors import InputError
from advjax.evaluation import report_format
from advjax.evaluation import reports
from advjax.evaluation.exploit import ExploitBudget
from advjax.io import runs


# ---- videos, sim-to-sim and the alpha sweep per condition, the renderer and the engines stubbed out ------------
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
    # zero once at alpha 0, the others at 0.8 (DClaw) or Fig. 6's 0.2 (DoubleArmPick); the same run twice keeps both
    assert calls == [("adv-sac_a", [("zero", 0.0), ("random", 0.8), ("adversary", 0.8)]),
                     ("adv-sac_a-2", [("zero", 0.0), ("random", 0.8), ("adversary", 0.8)]),
                     ("adv-sac_r-pick", [("zero", 0.0), ("random", 0.2), ("adversary", 0.2)])]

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


def test_two_arm_entry_takes_its_alpha_from_the_table_or_evaluates_it():
    calls = []
    p = _pairing(dataclasses.replace(_policy("runs/a"), actor_params="adv"), task="DoubleArmPick")
    with_one = reports.table(_fake_evaluator(calls), p, [0.0, 1.0], seed=0)
    calls.clear()
    entry = reports.two_arm(with_one, _fake_evaluator(calls), p, seed=0, alpha=1.0)
    assert calls == []  # alpha 1 is in the table
    assert entry["alpha"] == 1.0 and entry["episodes"] == 4 and entry["random"]["return"] == 1.0
    assert list(entry)[:5] == ["run", "task", "algo", "adversary_from", "env_steps"]
    # By default Fig. 6 is at the paper's test amplitude, 0.2, which this table lacks: evaluated alone.
    entry = reports.two_arm(with_one, _fake_evaluator(calls), p, seed=0)
    assert reports.TWO_ARM_ALPHA == 0.2 and [c[1] for c in calls] == [[0.2]] * 3 and entry["alpha"] == 0.2
    calls.clear()
    without = reports.table(_fake_evaluator([]), p, [0.5], seed=0)
    entry = reports.two_arm(without, _fake_evaluator(calls), p, seed=0, alpha=1.0)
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
