"""evaluate.py shows its progress and writes a results file by default (the tiny PointReach run of
tests/conftest.py's `tiny_run`); its cells run on every CPU only where no report batches many envs.

The one-program cell evaluation itself is tests/evaluation/test_cell_evaluator.py."""

import json
import os
import shutil

import evaluate


ALPHAS = "0,0.5"  # two amplitudes: zero once, random and adversary at 0.5 (alpha 0 of each is the zero cell)


def _copy(run, tmp_path, name="run"):
    d = str(tmp_path / name)
    shutil.copytree(run, d)
    return d


def test_progress_lines_name_each_condition_before_the_table(tiny_run, tmp_path, capsys):
    out = str(tmp_path / "t.json")
    assert evaluate.main([tiny_run, "--episodes", "2", "--alphas", ALPHAS, "--out", out]) == 0
    lines = capsys.readouterr().out.splitlines()
    assert lines[0].startswith("evaluating on ")
    # The first line after the device says what is evaluated: how many cells, how many episodes each.
    assert lines[1].startswith("Table I of 1 policy: 3 cells of 2 episodes") and "zero,random,adversary" in lines[1]
    table = next(i for i, line in enumerate(lines) if line.startswith("## "))
    progress = [line for line in lines[:table] if line.startswith("[")]
    assert [line.split("]")[0] for line in progress] == ["[1/3", "[2/3", "[3/3"]  # counted as they finish
    conds = [line.split("run  ", 1)[1].split(":")[0] for line in progress]  # cells may run at once: any order
    assert sorted(conds) == ["adversary alpha=0.5", "random alpha=0.5", "zero (no disturbance)"]
    assert all("(2 ep)" in line for line in progress)
    assert "left" in progress[0] and progress[-1].endswith(", done")
    assert any(line.startswith("compiled the evaluation program") for line in lines[:table])


def test_progress_counts_the_cells_of_every_policy(tiny_run, tmp_path, capsys):
    policy = os.path.join(tiny_run, "policy_protagonist.npz")
    assert evaluate.main([tiny_run, policy, "--episodes", "2", "--alphas", "0.5", "--sources", "zero,random",
                          "--out", str(tmp_path / "t.json")]) == 0
    lines = capsys.readouterr().out.splitlines()
    assert lines[1].startswith("Table I of 2 policies: 4 cells of 2 episodes")
    assert [line.split("]")[0] for line in lines if line.startswith("[")] == ["[1/4", "[2/4", "[3/4", "[4/4"]
    first_table = next(i for i, line in enumerate(lines) if line.startswith("## "))
    assert sum(line.startswith("[") for line in lines[:first_table]) == 2  # the first policy's cells, then its table


def _printed_cells(text: str, metric: str) -> dict:
    """{source: [cell text per alpha]} of the policy's `metric` table as printed."""
    lines = text.splitlines()
    head = next(i for i, line in enumerate(lines) if line.startswith("|") and f" {metric} |" in line)
    rows = {}
    for line in lines[head + 2:]:
        if not line.startswith("| "):
            break
        cells = [c.strip() for c in line.strip("|").split("|")]
        rows[cells[0]] = cells[1:]
    return rows


def test_default_results_file_beside_the_run_holds_the_printed_numbers(tiny_run, tmp_path, capsys):
    run = _copy(tiny_run, tmp_path)
    assert evaluate.main([run, "--episodes", "2", "--alphas", ALPHAS]) == 0
    text = capsys.readouterr().out
    path = os.path.join(run, "table1.json")
    assert f"wrote {path}" in text.splitlines()[-1]
    (res,) = json.load(open(path))
    assert res["run"] == run and res["alphas"] == [0.0, 0.5]
    printed = _printed_cells(text, "success_once")
    for source in ("zero", "random", "adversary"):
        assert printed[source] == [f"{100 * v:.0f}%" for v in res[source]["success_once"]]
    returns = _printed_cells(text, "return")
    assert returns["random"] == [f"{v:.1f}" for v in res["random"]["return"]]
    assert os.path.isfile(os.path.join(run, "table1.md"))
    # Its own earlier output is replaced; the same key gives the same numbers.
    assert evaluate.main([run, "--episodes", "2", "--alphas", ALPHAS]) == 0
    assert json.load(open(path)) == [res]


def test_default_results_file_of_an_export_and_of_several_runs(tiny_run, tmp_path, capsys):
    run = _copy(tiny_run, tmp_path)
    policy = os.path.join(run, "policy_protagonist.npz")
    args = ["--episodes", "2", "--alphas", "0.5", "--sources", "zero"]
    assert evaluate.main([policy, *args]) == 0
    path = os.path.join(run, "policy_protagonist.table1.json")
    assert f"wrote {path}" in capsys.readouterr().out
    assert [r["run"] for r in json.load(open(path))] == [policy]
    assert not os.path.exists(os.path.join(run, "table1.json"))
    other = _copy(tiny_run, tmp_path, "other")
    assert evaluate.main([other, run, *args]) == 0  # several runs: the first run's location
    assert [r["run"] for r in json.load(open(os.path.join(other, "table1.json")))] == [other, run]
    assert not os.path.exists(os.path.join(run, "table1.json"))


def test_default_results_file_never_replaces_a_file_evaluate_did_not_write(tiny_run, tmp_path, capsys):
    run = _copy(tiny_run, tmp_path)
    mine = os.path.join(run, "table1.json")
    with open(mine, "w") as f:
        f.write('{"notes": "my own table"}')
    assert evaluate.main([run, "--episodes", "2", "--alphas", "0.5", "--sources", "zero"]) == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith("error: ") and "not written by evaluate.py" in err and "--out" in err and "\n" not in err
    assert open(mine).read() == '{"notes": "my own table"}'
    out = str(tmp_path / "elsewhere.json")  # --out still writes where it is told
    assert evaluate.main([run, "--episodes", "2", "--alphas", "0.5", "--sources", "zero", "--out", out]) == 0
    assert os.path.isfile(out) and open(mine).read() == '{"notes": "my own table"}'


def test_cells_run_on_every_cpu_only_where_no_report_batches_many_envs(monkeypatch):
    monkeypatch.delenv("ADVJAX_CPU_POOL", raising=False)
    parse = lambda *argv: evaluate.build_parser().parse_args(["run", *argv])  # noqa: E731
    assert evaluate.cell_threads(parse()) and evaluate.cell_threads(parse("--episodes", "256"))
    for argv in (["--episodes", "257"], ["--mismatch"], ["--exploit"], ["--video", "v", "--video-episodes", "300"]):
        assert not evaluate.cell_threads(parse(*argv)), argv
    monkeypatch.setenv("ADVJAX_CPU_POOL", "one")
    assert not evaluate.cell_threads(parse())


def test_double_arm_cells_keep_few_episodes_on_every_cpu(monkeypatch, tmp_path):
    from tests.cli.test_evaluate_cli import _export

    monkeypatch.delenv("ADVJAX_CPU_POOL", raising=False)
    pick = _export(tmp_path / "pick.npz", "DoubleArmPick", 36, 4, "sac", "protagonist", "external", 1)
    claw = _export(tmp_path / "claw.npz", "DClawTurnFixed", 21, 9, "sac", "protagonist", "internal", 2)
    run = tmp_path / "run"
    run.mkdir()
    (run / "config.json").write_text('{"config": {"task": "DoubleArmPick"}, "options": {}}')
    parse = lambda *argv: evaluate.build_parser().parse_args(list(argv))  # noqa: E731
    assert evaluate.cell_threads(parse(claw, "--episodes", "100"))
    for paths in ([pick], [str(run)], [claw, pick], [claw, "--adversary-from", pick]):
        assert evaluate.cell_threads(parse(*paths, "--episodes", "32")), paths
        assert not evaluate.cell_threads(parse(*paths, "--episodes", "100")), paths  # two such cells at once hang
    assert evaluate.cell_threads(parse(str(tmp_path / "missing"), "--episodes", "100"))  # load() reports it later
