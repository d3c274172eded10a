"""benchmarks/time_to_target.py: its recipe variants are valid train.py configs, the best variant is the one
closest to the bar, a recipe run keeps its exports but not its checkpoints; benchmarks/sim2sim_gaps.py's gaps."""

import dataclasses
import json

import pytest

import train as train_cli


def test_every_recipe_variant_of_the_time_to_target_benchmark_is_a_valid_train_py_config():
    from benchmarks.time_to_target import COMMON, VARIANTS

    for name, flags in VARIANTS.items():
        cfg = train_cli.build_config(train_cli.parse_args(COMMON + flags))  # a typo in a flag exits here
        assert cfg.alpha == 0.6 or cfg.task != "DClawTurnFixed", name
    small64 = train_cli.build_config(train_cli.parse_args(COMMON + VARIANTS["small64"]))
    cpu = train_cli.build_config(train_cli.parse_args(COMMON + ["--preset", "cpu"]))
    assert (small64.num_envs, small64.updates_per_rollout, small64.protagonist.batch_size) == (64, 2560, 512)
    assert small64.protagonist.layer_norm and small64.protagonist.actor_lr == cpu.protagonist.actor_lr == 1e-3
    recipe = train_cli.build_config(train_cli.parse_args(COMMON + VARIANTS["cpu-recipe"]))
    assert dataclasses.replace(recipe, iterations=cpu.iterations, iterations_per_chunk=cpu.iterations_per_chunk) == cpu


def test_the_best_recipe_variant_is_the_one_closest_to_the_bar(tmp_path):
    from benchmarks import time_to_target as ttt

    def row(name, steps=None, noise=0.0, adversary=0.0):
        return {"variant": name, "env_steps_at_target": steps, "best_check": {"noise": noise, "adversary": adversary}}
    rows = [row("gpu", 10), row("a", noise=1.0, adversary=0.3), row("b", noise=0.6, adversary=0.55),
            {"variant": "c", "error": "no summary"}]
    assert ttt.best_variant(rows) == "b"  # min(0.6/0.95, 0.55/0.6) beats min(1.0/0.95, 0.3/0.6); gpu is the baseline
    assert ttt.best_variant(rows + [row("d", 900), row("e", 800)]) == "e"  # reached: fewest env steps
    with pytest.raises(ValueError):
        ttt.best_variant(rows[:1])
    (tmp_path / "summary.json").write_text(json.dumps(rows[:1]))
    assert ttt.main(["--best-of", str(tmp_path), "--out", str(tmp_path / "o")]) == 2


def test_a_recipe_run_keeps_its_exports_and_members_but_not_checkpoints(tmp_path):
    from benchmarks import time_to_target as ttt

    run, keep = tmp_path / "run", tmp_path / "keep"
    for rel in ("config.json", "metrics.jsonl", "policy_protagonist.npz", "checkpoints/1/state", "notes.txt",
                "members/a0.6-s0/policy_adversary.npz", "members/a0.6-s0/config.json",
                "members/a0.6-s0/checkpoints/x"):
        (run / rel).parent.mkdir(parents=True, exist_ok=True)
        (run / rel).write_text(rel)
    keep.mkdir()
    ttt.keep_run_files(str(run), str(keep))
    kept = sorted(str(p.relative_to(keep)) for p in keep.rglob("*") if p.is_file())
    assert kept == ["config.json", "members/a0.6-s0/config.json", "members/a0.6-s0/policy_adversary.npz",
                    "metrics.jsonl", "policy_protagonist.npz"]
    ttt.keep_run_files(str(tmp_path / "absent"), str(keep))  # a run that wrote nothing keeps nothing, no error


def test_sim2sim_gaps_average_the_disturbed_cells_and_spread_over_policies(tmp_path, capsys):
    from benchmarks import sim2sim_gaps

    def entry(seed, robel, mjx):  # random and adversary rows over alphas 0, 0.5, 0.8
        rows = {src: {"success_once": {"robel": [1.0, *robel[i]], "mjx": [1.0, *mjx[i]]}}
                for i, src in enumerate(("random", "adversary"))}
        return {"seed": seed, "env_steps": 100 * seed, "sim2sim": {"model": "robel", "episodes": 10,
                                                                    "alphas": [0.0, 0.5, 0.8], **rows}}
    a = tmp_path / "a.json"
    a.write_text(json.dumps([entry(0, [[0.9, 0.8], [0.5, 0.2]], [[1.0, 0.8], [0.7, 0.2]])]))
    b = tmp_path / "b.json"
    b.write_text(json.dumps([entry(1, [[1.0, 1.0], [0.5, 0.5]], [[0.6, 1.0], [0.5, 0.5]])]))
    out = tmp_path / "gaps.json"
    assert sim2sim_gaps.main(["--group", "g", str(a), str(b), "--out", str(out)]) == 0
    g = json.loads(out.read_text())["groups"]["g"]
    # (0.1 + 0 + 0.2 + 0) / 4 cells and (0.4 + 0 + 0 + 0) / 4: the alpha-0 cells never count
    assert [round(r["gap_points"], 6) for r in g["policies"]] == [7.5, 10.0]
    assert [r["cells"] for r in g["policies"]] == [4, 4] and g["policies"][1]["mjx_random_0.8"] == 1.0
    assert abs(g["gap_points"]["mean"] - 8.75) < 1e-9 and abs(g["gap_points"]["std"] - 1.7677669) < 1e-6
    assert "g: 7.5, 10.0 points; mean 8.8" in capsys.readouterr().out
    bad = tmp_path / "bad.json"
    bad.write_text(json.dumps([{"seed": 0}]))
    assert sim2sim_gaps.main(["--group", "g", str(bad)]) == 2  # one line, no traceback
    assert "no sim2sim entry" in capsys.readouterr().err
    assert sim2sim_gaps.main(["--group", "g", str(tmp_path / "missing.json")]) == 2
