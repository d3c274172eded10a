"""advjax.evaluation.evaluators' one-program cell evaluation gives the numbers of the per-source evaluation, with
one compile, on threads too (tests/conftest.py's tiny PointReach run; the speed is benchmarks/eval_time.py's)."""

import numpy as np

from advjax.evaluation import reports
from advjax.evaluation.evaluators import evaluate_policies, make_evaluator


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
