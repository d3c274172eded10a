"""evaluate.py shows its progress and writes a results file by default; its one-program cell evaluation gives the
numbers of the per-source evaluation (tiny PointReach run; the speed is benchmarks/eval_time.py's)."""

import json
import os
import shutil

import numpy as np
import pytest

import evaluate
import train as train_cli
from advjax.evaluation import reports
from advjax.evaluation.evaluators import evaluate_policies, make_evaluator

ALPHAS = "0,0.5"  # two amplitudes: zero once, random and adversary at 0.5 (alpha 0 of each is the zero cell)


@pytest.fixture(scope="module")
def tiny_run(tmp_path_factory):
    d = str(tmp_path_factory.mktemp("progress") / "run")
    assert train_cli.main(["--task", "PointReach", "--preset", "tiny", "--iterations", "2", "--num-envs", "8",
                           "--out", d, "--quiet"]) == 0
    return d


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


def test_plan_runs_zero_once_and_alpha_zero_as_zero():
    from advjax.evaluation.evaluators import cell_of, plan_cells

    assert cell_of("random", 0.0) == cell_of("adversary", 0) == cell_of("zero", 0.8) == ("zero", 0.0)
    assert plan_cells(["zero", "random", "adversary"], [0.0, 0.05, 0.5]) == [
        ("zero", 0.0), ("random", 0.05), ("random", 0.5), ("adversary", 0.05), ("adversary", 0.5)]
    assert plan_cells(["random"], [0.5]) == [("random", 0.5)]


def test_cell_program_gives_the_per_source_evaluation_and_compiles_once(tiny_run):
    """The cells of one compiled program (source and alpha traced) against make_evaluator's per-source programs
    (the amplitudes vmapped): the same success numbers and returns, with one compile for the whole table."""
    from advjax.io import runs
    from advjax.evaluation.evaluators import CellEvaluator

    pro = runs.load(tiny_run)
    compiled = reports.Compiled(4)
    p = reports.pair(pro, pro.adversary, ["zero", "random", "adversary"], False, compiled)
    alphas, sources = [0.0, 0.5, 1.0], ["zero", "random", "adversary"]
    cells = compiled.evaluator(p)
    assert isinstance(cells, CellEvaluator)
    new = reports.table(cells, p, alphas, seed=3)
    old = evaluate_policies(make_evaluator(p.env, p.lineup, 4), p.pro.actor_params, p.adv_params, p.stats, alphas,
                            sources, seed=3)
    for source in sources:
        for metric in ("success_once", "success_final", "return", "return_std"):
            np.testing.assert_allclose(new[source][metric], old[source][metric], rtol=1e-5, atol=1e-5,
                                       err_msg=f"{source} {metric}")
        assert new[source]["success_once"] == old[source]["success_once"]
    assert len(cells.compile_seconds) == 1  # the whole table, then a sweep: one program
    reports.alpha_sweep(cells, p, [0.25, 0.75], seed=3)
    # A cell's episodes do not depend on the other amplitudes listed (one cell per call, not all vmapped).
    alone = reports.table(cells, p, [0.5], seed=3)
    assert alone["random"] == {k: [v[1]] if isinstance(v, list) else v for k, v in new["random"].items()}
    assert len(cells.compile_seconds) == 1


def test_cells_on_threads_give_the_same_numbers(tiny_run):
    from advjax.io import runs

    pro = runs.load(tiny_run)
    tables = []
    for workers in (1, 2):
        compiled = reports.Compiled(4, workers=workers)
        p = reports.pair(pro, pro.adversary, ["zero", "random", "adversary"], False, compiled)
        assert compiled.evaluator(p).workers == workers
        tables.append(reports.table(compiled.evaluator(p), p, [0.0, 0.5, 1.0], seed=3))
    assert tables[0] == tables[1]


def test_cells_run_on_every_cpu_only_where_no_report_batches_many_envs(monkeypatch):
    monkeypatch.delenv("ADVJAX_CPU_POOL", raising=False)
    parse = lambda *argv: evaluate.build_parser().parse_args(["run", *argv])  # noqa: E731
    assert evaluate.cell_threads(parse()) and evaluate.cell_threads(parse("--episodes", "256"))
    for argv in (["--episodes", "257"], ["--mismatch"], ["--exploit"], ["--video", "v", "--video-episodes", "300"]):
        assert not evaluate.cell_threads(parse(*argv)), argv
    monkeypatch.setenv("ADVJAX_CPU_POOL", "one")
    assert not evaluate.cell_threads(parse())
