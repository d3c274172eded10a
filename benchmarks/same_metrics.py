"""Same seed, same numbers: tiny D'Claw and DoubleArmPick runs through the CLIs, reduced to what they compute.

    python benchmarks/same_metrics.py --out before.json                # record (e.g. on the old commit)
    python benchmarks/same_metrics.py --out after.json --compare before.json

Each run is `train.py --preset tiny` (Adv-SAC; D'Claw for 2 iterations, DoubleArmPick at its own tiny
preset) followed by `evaluate.py` on its exports. Kept: every metrics row of metrics.jsonl without the
wall-clock fields, the evaluation JSON, and a SHA-256 of every array in the exported policies. `--compare`
lists every value that differs (floats compared exactly, as their repr) and exits 1 if any does; metric names
that were renamed (RENAMED: the SAC temperature's loss was `alpha_loss`) are read under their new names.
`--no-run` compares an existing `--out` instead of running again.
"""

from __future__ import annotations

import argparse
import glob
import hashlib
import json
import os
import subprocess
import sys
import tempfile

import numpy as np

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
WALL_CLOCK = ("chunk_seconds", "steps_per_s", "time_to_target_s")
RUNS = {
    "dclaw": ["--task", "DClawTurnFixed", "--iterations", "2", "--target-episodes", "4"],
    "double_arm": ["--task", "DoubleArmPick", "--target-episodes", "4"],
}
RENAMED = {"alpha_loss": "temperature_loss"}
EVALUATE = ["--episodes", "4", "--alphas", "0,0.8", "--sources", "zero,random,adversary"]


def digest(npz_path: str) -> dict:
    with np.load(npz_path) as f:
        return {k: hashlib.sha256(np.ascontiguousarray(f[k]).tobytes()).hexdigest()[:16] for k in sorted(f.files)
                if k != "header"}


def strip_eval(res):
    """The evaluation JSON without the run's path (a temporary directory)."""
    if isinstance(res, list):
        return [strip_eval(r) for r in res]
    if isinstance(res, dict):
        return {k: strip_eval(v) for k, v in res.items() if k not in ("run", "adversary_from")}
    return res


def run_one(name: str, flags: list, work: str) -> dict:
    run_dir = os.path.join(work, name)
    cmd = [sys.executable, os.path.join(ROOT, "train.py"), "--preset", "tiny", "--quiet", "--out", run_dir, *flags]
    subprocess.run(cmd, check=True, cwd=ROOT)
    rows = [json.loads(line) for line in open(os.path.join(run_dir, "metrics.jsonl"))]
    rows = [{k: v for k, v in r.items() if k not in WALL_CLOCK} | {"reached": r.get("time_to_target_s") is not None}
            for r in rows]
    out = os.path.join(work, f"{name}_eval.json")
    subprocess.run([sys.executable, os.path.join(ROOT, "evaluate.py"), run_dir, *EVALUATE, "--out", out],
                   check=True, cwd=ROOT, stdout=subprocess.DEVNULL)
    exports = {os.path.basename(p): digest(p) for p in sorted(glob.glob(os.path.join(run_dir, "policy_*.npz")))}
    return {"metrics": rows, "evaluation": strip_eval(json.load(open(out))), "exports": exports}


def renamed(tree):
    """`tree` with the RENAMED metric names (a key's last path part) under their new names."""
    if isinstance(tree, dict):
        return {"/".join(RENAMED.get(p, p) for p in k.split("/")): renamed(v) for k, v in tree.items()}
    if isinstance(tree, list):
        return [renamed(v) for v in tree]
    return tree


def differences(a, b, path="") -> list:
    if isinstance(a, dict) and isinstance(b, dict):
        out = [f"{path}/{k}: only in one" for k in sorted(set(a) ^ set(b))]
        return out + [d for k in sorted(set(a) & set(b)) for d in differences(a[k], b[k], f"{path}/{k}")]
    if isinstance(a, list) and isinstance(b, list):
        if len(a) != len(b):
            return [f"{path}: {len(a)} vs {len(b)} items"]
        return [d for i, (x, y) in enumerate(zip(a, b)) for d in differences(x, y, f"{path}[{i}]")]
    return [] if repr(a) == repr(b) else [f"{path}: {a!r} vs {b!r}"]


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--out", required=True, help="JSON to write")
    p.add_argument("--compare", default=None, help="an earlier --out to compare with, exactly")
    p.add_argument("--runs", default=",".join(RUNS), help=f"which runs (default {','.join(RUNS)})")
    p.add_argument("--no-run", action="store_true", help="compare the existing --out with --compare")
    args = p.parse_args(argv)
    if args.no_run:
        result = json.load(open(args.out))
    else:
        with tempfile.TemporaryDirectory() as work:
            result = {name: run_one(name, RUNS[name], work) for name in args.runs.split(",")}
        with open(args.out, "w") as f:
            json.dump(result, f, indent=1)
    if args.compare:
        diff = differences(renamed(json.load(open(args.compare))), renamed(result))
        print("\n".join(diff) if diff else f"identical to {args.compare}: every metric, evaluation and export")
        return 1 if diff else 0
    return 0


if __name__ == "__main__":
    sys.exit(main())
