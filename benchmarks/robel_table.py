"""ROBEL's model next to an existing Table I: the MuJoCo C side of `evaluate.py --sim2sim robel`, read from
an evaluate.py JSON so that the MJX side (a GPU evaluation, say) need not be run again.

For every policy in the JSON (its `run` names the protagonist export; the adversary is the export beside it,
or `--adversary`), every disturbed cell (uniform noise and the adversary, alpha > 0) runs on ROBEL 0.1.2's model
(`python -m envs.robel` fetches it) with the same number of episodes, and the mean |ROBEL - MJX| is reported.

    python benchmarks/robel_table.py results/dclaw_pop_contacts_h200/table1_pop_sac.json \
        --runs results/dclaw_pop_contacts_h200/pop --adversary ADV.npz --out robel_vs_mjx_sac.json
"""

from __future__ import annotations

import argparse
import json
import os
import sys

import numpy as np

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("table", help="an evaluate.py JSON of DClawTurnFixed policies")
    p.add_argument("--runs", default="runs", help="the folder the JSON's run paths call runs/ (default runs)")
    p.add_argument("--adversary", default=None, help="adversary export for every policy (default: its own)")
    p.add_argument("--episodes", type=int, default=None, help="episodes per cell (default: the JSON's)")
    p.add_argument("--seed", type=int, default=0, help="seed of the disturbances")
    p.add_argument("--adversary-alphas", default="0.5,0.8",
                   help="the adversary's cells (default 0.5,0.8; noise runs at every alpha > 0 of the table)")
    p.add_argument("--out", required=True, help="JSON of the cells and the mean gap")
    args = p.parse_args(argv)
    from advjax.deploy.task import Disturbance
    from advjax.policy import load_policy
    from advjax.sim2sim import mujoco_c_episodes
    from envs import robel

    try:
        robel.reference()
    except robel.MissingReference as e:
        sys.exit(f"error: {e}")
    adv_alphas = {float(a) for a in args.adversary_alphas.split(",")}
    rows = []
    for res in json.load(open(args.table)):
        run = res["run"]
        pro_path = os.path.join(args.runs, run[len("runs/"):]) if run.startswith("runs/") else run
        adv_path = args.adversary or pro_path.replace("protagonist", "adversary")
        pro, adv = load_policy(pro_path), load_policy(adv_path) if os.path.exists(adv_path) else None
        for source in ("random", "adversary"):
            if source not in res or (source == "adversary" and adv is None):
                continue
            for i, alpha in enumerate(res["alphas"]):
                if alpha == 0 or (source == "adversary" and alpha not in adv_alphas):
                    continue
                episodes = args.episodes or res[source]["episodes"]
                dist = Disturbance(source, alpha, adv, np.random.default_rng(args.seed))
                c = mujoco_c_episodes(pro, dist, episodes, model="robel")
                rows.append({"run": res["run"], "source": source, "alpha": alpha, "episodes_robel": episodes,
                             "episodes_mjx": res[source]["episodes"], "robel": c["success_once"],
                             "mjx": res[source]["success_once"][i]})
                print(json.dumps(rows[-1]), flush=True)
    gaps = [abs(r["robel"] - r["mjx"]) for r in rows]
    out = {"table": args.table, "cells": rows, "mean_abs_diff": float(100 * np.mean(gaps)) if gaps else None}
    with open(args.out, "w") as f:
        json.dump(out, f, indent=1)
    print(f"mean |ROBEL - MJX| over {len(rows)} disturbed cells: {out['mean_abs_diff']:.1f} points")


if __name__ == "__main__":
    main()
