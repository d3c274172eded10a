"""Which cheaper D'Claw physics keeps the task: trained protagonists replayed in MuJoCo C under each candidate
solver setting, next to ROBEL's settings on the same MJCF (`faithful`) and ROBEL's original model.

    python benchmarks/physics_fidelity.py results/h200_warp_plain_command/s*_fast10 --episodes 100 \
        --out results/physics_fidelity_cpu

Each policy (a run directory or members/ folder with policy_protagonist.npz) is replayed in its cells: uniform
noise at 0.05 and 0.8 and a common adversary at 0.8 (`--adversary`, default the first policy's own
policy_adversary.npz), every physics on the same episodes (one disturbance seed per cell, so the random numbers
agree). Per candidate: the mean |success_once difference| against `faithful` and against ROBEL's model over all
cells (the sampling floor is in benchmarks/robel_table.py), and the kernel launches a control step under MJX's
Warp backend (benchmarks/kernel_count.py; what sets its GPU latency at 64 envs). A MuJoCo C replay is what
MJX under that profile steps, up to float rounding (tests/envs/test_dclaw.py compares them); it does not show
what a policy trained under a cheaper profile would learn to exploit: for that, train under it and replay.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import multiprocessing
import os
import sys
import time

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
if ROOT not in sys.path:
    sys.path.insert(0, ROOT)

CELLS = (("random", 0.05), ("random", 0.8), ("adversary", 0.8))


def candidates() -> dict:
    """name -> PhysicsProfile (or "robel": ROBEL's own model and settings). `faithful` is the reference."""
    from envs.dclaw import PROFILES

    fast = PROFILES["fast"]
    return {
        "faithful": PROFILES["faithful"],
        "robel": "robel",
        "fast": fast,
        "fast-10x10ms": PROFILES["fast-10x10ms"],
        "10x10ms-3it": dataclasses.replace(PROFILES["fast-10x10ms"], iterations=3),
        "12.5x8ms": PROFILES["fast-12.5x8ms"],
        "12.5x8ms-4it": dataclasses.replace(fast, timestep=0.0125, n_substeps=8, iterations=4),
        "12.5x8ms-3it": dataclasses.replace(fast, timestep=0.0125, n_substeps=8, iterations=3),
        "20x5ms": dataclasses.replace(fast, timestep=0.02, n_substeps=5),
    }


def _policy_dir(path: str) -> str:
    if os.path.isfile(os.path.join(path, "policy_protagonist.npz")):
        return path
    raise SystemExit(f"error: {path} has no policy_protagonist.npz")


def replay(job) -> dict:
    """One policy under one physics: success_once per cell."""
    policy_dir, name, adversary_path, episodes, seed = job
    from advjax.evaluation import sim2sim
    from advjax.io.policy import load_policy
    from advjax.training.disturbance import Disturbance
    import numpy as np

    physics = candidates()[name]
    policy = load_policy(os.path.join(policy_dir, "policy_protagonist.npz"))
    adversary = load_policy(adversary_path)
    t0 = time.perf_counter()
    rates = []
    for i, (source, alpha) in enumerate(CELLS):
        dist = Disturbance(source, alpha, adversary if source == "adversary" else None,
                           np.random.default_rng(seed + i))
        if physics == "robel":
            out = sim2sim.mujoco_c_episodes(policy, dist, episodes, model="robel")
        else:
            out = sim2sim.mujoco_c_episodes(policy, dist, episodes, physics=physics)
        rates.append(out["success_once"])
    return {"policy": policy_dir, "physics": name, "success_once": rates, "seconds": time.perf_counter() - t0}


def kernels_per_control_step(name: str) -> int | None:
    """Warp launches a control step of the candidate (benchmarks/kernel_count.py)."""
    physics = candidates()[name]
    if physics == "robel":
        return None
    from benchmarks import kernel_count

    return kernel_count.count("DClawTurnFixed", physics, "profile")["kernels_per_control_step"]


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0],
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("policies", nargs="+", help="run directories (or members/<name>/) with policy_protagonist.npz")
    p.add_argument("--physics", nargs="+", default=list(candidates()), choices=list(candidates()),
                   metavar="NAME", help=f"default: all of {', '.join(candidates())}")
    p.add_argument("--adversary", help="the common adversary (default: the first policy's policy_adversary.npz)")
    p.add_argument("--episodes", type=int, default=100, help="episodes per cell (default 100)")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--workers", type=int, default=os.cpu_count() or 1)
    p.add_argument("--out", help="directory for fidelity.json")
    args = p.parse_args(argv)
    dirs = [_policy_dir(d) for d in args.policies]
    adversary = args.adversary or os.path.join(dirs[0], "policy_adversary.npz")
    if not os.path.isfile(adversary):
        p.error(f"no adversary export at {adversary}; give --adversary")
    for ref in ("faithful", "robel"):
        if ref not in args.physics:
            args.physics.insert(0, ref)
    jobs = [(d, name, adversary, args.episodes, args.seed) for name in args.physics for d in dirs]
    print(f"device: MuJoCo C on the CPU ({os.cpu_count()} cores, {args.workers} workers); {len(dirs)} policies x "
          f"{len(CELLS)} cells x {len(args.physics)} physics, {args.episodes} episodes a cell", flush=True)
    results = []
    t0 = time.perf_counter()
    with multiprocessing.get_context("spawn").Pool(args.workers) as pool:
        for r in pool.imap_unordered(replay, jobs):
            results.append(r)
            print(f"  {r['physics']:14s} {os.path.relpath(r['policy'])}: "
                  + " ".join(f"{100 * x:3.0f}%" for x in r["success_once"])
                  + f"  ({r['seconds']:.0f} s; {len(results)}/{len(jobs)} at {time.perf_counter() - t0:.0f} s)",
                  flush=True)
    by = {(r["policy"], r["physics"]): r["success_once"] for r in results}
    summary = {}
    for name in args.physics:
        row = {"kernels_per_control_step": kernels_per_control_step(name)}
        for ref in ("faithful", "robel"):
            diffs = [abs(a - b) for d in dirs for a, b in zip(by[(d, name)], by[(d, ref)])]
            row[f"gap_vs_{ref}_points"] = 100 * sum(diffs) / len(diffs)
            row["cells"] = len(diffs)
        summary[name] = row
    print(f"{'physics':14s} {'kernels/step':>12s} {'|vs faithful|':>14s} {'|vs ROBEL|':>11s}  ({len(dirs) * len(CELLS)} cells)")
    for name, row in summary.items():
        k = row["kernels_per_control_step"]
        print(f"{name:14s} {k if k is not None else '-':>12} {row['gap_vs_faithful_points']:13.1f}  "
              f"{row['gap_vs_robel_points']:10.1f}")
    if args.out:
        os.makedirs(args.out, exist_ok=True)
        out = {"device": "MuJoCo C, CPU", "episodes": args.episodes, "seed": args.seed, "cells": CELLS,
               "adversary": adversary, "policies": dirs,
               "profiles": {n: (dataclasses.asdict(v) if v != "robel" else v) for n, v in candidates().items()
                            if n in args.physics},
               "summary": summary, "results": results}
        with open(os.path.join(args.out, "fidelity.json"), "w") as f:
            json.dump(out, f, indent=1)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
