"""ROBEL's model next to an existing Table I: the MuJoCo C side of `evaluate.py --sim2sim robel`, read from
an evaluate.py JSON so that the MJX side (a GPU evaluation, say) need not be run again.

For every policy in the JSON (its `run` names the protagonist export; the adversary is the export beside it,
or `--adversary`), every disturbed cell (uniform noise and the adversary, alpha > 0) runs on ROBEL 0.1.2's model
(`python -m envs.robel` fetches it) with the same number of episodes, and the mean |ROBEL - MJX| is reported,
with each cell over the table's policies (mean, sample std, bootstrap interval, min, max; `over_runs`).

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


def run_cell(cell) -> dict:
    """One disturbed cell on ROBEL's model: the row with its `robel` success rate."""
    from advjax.disturbance import Disturbance
    from advjax.policy import load_policy
    from advjax.sim2sim import mujoco_c_episodes

    row, pro_path, adv_path, seed = cell
    adv = load_policy(adv_path) if adv_path else None
    dist = Disturbance(row["source"], row["alpha"], adv, np.random.default_rng(seed))
    c = mujoco_c_episodes(load_policy(pro_path), dist, row["episodes_robel"], model="robel")
    return {**row, "robel": c["success_once"]}


def over_runs(rows) -> list:
    """Per (source, alpha), both models' success over the table's policies (its seeds): spread() of the MJX
    and of the ROBEL rates and of each policy's gap |ROBEL - MJX|, in table order."""
    from advjax.evaluation import spread

    cells = {}
    for r in rows:
        cells.setdefault((r["source"], r["alpha"]), []).append(r)
    return [{"source": source, "alpha": alpha, "runs": len(group),
             "mjx": spread([r["mjx"] for r in group]), "robel": spread([r["robel"] for r in group]),
             "abs_diff": spread([abs(r["robel"] - r["mjx"]) for r in group])}
            for (source, alpha), group in cells.items()]


def format_over_runs(cells) -> str:
    """over_runs() as a Markdown table: MJX and ROBEL per cell, each as evaluate.py's seed cells."""
    from advjax.evaluation import SPREAD_HEADER, spread_cell

    lines = [f"| disturbance | alpha | policies | MJX: {SPREAD_HEADER} | ROBEL's model | mean abs diff |",
             "|---|---:|---:|---|---|---:|"]
    for c in cells:
        lines.append(f"| {c['source']} | {c['alpha']} | {c['runs']} | {spread_cell(c['mjx'])} | "
                     f"{spread_cell(c['robel'])} | {100 * c['abs_diff']['mean']:.1f} |")
    return "\n".join(lines)


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("table", help="an evaluate.py JSON of DClawTurnFixed policies")
    p.add_argument("--runs", default="runs", help="the folder the JSON's run paths call runs/ (default runs)")
    p.add_argument("--adversary", default=None, help="adversary export for every policy (default: its own)")
    p.add_argument("--episodes", type=int, default=None, help="episodes per cell (default: the JSON's)")
    p.add_argument("--seed", type=int, default=0, help="seed of the disturbances")
    p.add_argument("--adversary-alphas", default="0.5,0.8",
                   help="the adversary's cells (default 0.5,0.8; noise runs at every alpha > 0 of the table)")
    p.add_argument("--jobs", type=int, default=1, help="cells run at once, one process each (default 1)")
    p.add_argument("--out", required=True, help="JSON of the cells and the mean gap")
    args = p.parse_args(argv)
    from envs import robel

    try:
        robel.reference()
    except robel.MissingReference as e:
        sys.exit(f"error: {e}")
    adv_alphas = {float(a) for a in args.adversary_alphas.split(",")}
    cells = []
    for res in json.load(open(args.table)):
        run = res["run"]
        pro_path = os.path.join(args.runs, run[len("runs/"):]) if run.startswith("runs/") else run
        adv_path = args.adversary or pro_path.replace("protagonist", "adversary")
        has_adv = os.path.exists(adv_path)
        for source in ("random", "adversary"):
            if source not in res or (source == "adversary" and not has_adv):
                continue
            for i, alpha in enumerate(res["alphas"]):
                if alpha == 0 or (source == "adversary" and alpha not in adv_alphas):
                    continue
                row = {"run": res["run"], "source": source, "alpha": alpha,
                       "episodes_robel": args.episodes or res[source]["episodes"],
                       "episodes_mjx": res[source]["episodes"], "mjx": res[source]["success_once"][i]}
                cells.append((row, pro_path, adv_path if has_adv else None, args.seed))
    rows = []
    if args.jobs > 1:
        import multiprocessing

        with multiprocessing.get_context("spawn").Pool(args.jobs) as pool:
            for row in pool.imap(run_cell, cells):
                rows.append(row)
                print(json.dumps(row), flush=True)
    else:
        for cell in cells:
            rows.append(run_cell(cell))
            print(json.dumps(rows[-1]), flush=True)
    gaps = [abs(r["robel"] - r["mjx"]) for r in rows]
    out = {"table": args.table, "cells": rows, "mean_abs_diff": float(100 * np.mean(gaps)) if gaps else None,
           "over_runs": over_runs(rows)}
    with open(args.out, "w") as f:
        json.dump(out, f, indent=1)
    print(format_over_runs(out["over_runs"]))
    print(f"mean |ROBEL - MJX| over {len(rows)} disturbed cells: {out['mean_abs_diff']:.1f} points")


if __name__ == "__main__":
    main()
