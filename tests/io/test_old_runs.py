"""Runs written before the package's layer folders (commit ded1b22: a tiny PointReach Adv-SAC run of 2 iterations,
no buffer in its checkpoint, kept in tests/data/run_ded1b22) still load, evaluate and resume."""

import json
import os
import shutil
import subprocess
import sys

import numpy as np
import pytest

from advjax.io import runs

ROOT = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
OLD = os.path.join(ROOT, "tests", "data", "run_ded1b22")


def test_an_old_run_and_its_exports_load_as_policies():
    pro = runs.load(OLD)
    assert (pro.task, pro.algo, pro.env_steps) == ("PointReach", "adv-sac", 800)
    assert pro.adversary is not None and pro.adversary.role == "adversary"
    exported = runs.load(os.path.join(OLD, "policy_protagonist.npz"))
    # the export and the checkpoint hold the same actor
    kernel = lambda p: np.asarray(p.actor_params["params"]["Dense_0"]["kernel"])  # noqa: E731
    np.testing.assert_allclose(kernel(exported), kernel(pro), rtol=1e-6)


@pytest.mark.slow
def test_an_old_run_evaluates_and_resumes(tmp_path):
    out = tmp_path / "t.json"
    done = subprocess.run([sys.executable, "evaluate.py", OLD, "--episodes", "4", "--alphas", "0,0.5", "--sources",
                           "zero,random,adversary", "--out", str(out)], cwd=ROOT, capture_output=True, text=True,
                          timeout=600)
    assert done.returncode == 0, done.stderr[-2000:]
    table = json.load(open(out))
    assert table[0]["random"]["episodes"] == 4 and table[0]["run"] == OLD
    run = tmp_path / "run"
    shutil.copytree(OLD, run)
    done = subprocess.run([sys.executable, "train.py", "--resume", str(run), "--iterations", "4", "--quiet"], cwd=ROOT,
                          capture_output=True, text=True, timeout=600)
    assert done.returncode == 0, done.stderr[-2000:]
    rows = [json.loads(line) for line in open(run / "metrics.jsonl")]
    assert [r["iteration"] for r in rows][-2:] == [3.0, 4.0]
