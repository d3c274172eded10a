"""evaluate.py: Table I, the alpha sweep and the valve-angle figure from a tiny trained run; clear errors."""

import json
import os

import pytest

import evaluate
import train as train_cli


@pytest.fixture(scope="module")
def tiny_run(tmp_path_factory):
    d = str(tmp_path_factory.mktemp("eval") / "run")
    assert train_cli.main(["--task", "PointReach", "--iterations", "2", "--num-envs", "8", "--out", d,
                           "--quiet"]) == 0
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
    # The run directory and its export are the same protagonist: same episodes, same numbers.
    assert table[0]["random"]["return"] == pytest.approx(table[1]["random"]["return"], abs=1e-4)
    sweep = json.load(open(tmp_path / "res" / "sweep.json"))
    assert sweep[0]["alphas"][0] == 0.0 and sweep[0]["alphas"][-1] == pytest.approx(1.4)
    assert len(sweep[0]["alphas"]) == 15 and {"random", "adversary"} <= set(sweep[0])
    # The sweep's alpha 0.5 lane equals the table's alpha 0.5 evaluation (same key, one vmapped call each).
    assert sweep[0]["random"]["return"][5] == pytest.approx(table[0]["random"]["return"][1], rel=1e-5)
    md = open(tmp_path / "res" / "table1.md").read()
    assert "| random |" in md and "| adversary |" in md and "alpha=0.8" in md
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
