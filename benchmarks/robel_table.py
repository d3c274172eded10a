"""ROBEL's model next to an existing Table I: the MuJoCo C side of `evaluate.py --sim2sim robel`, read from
an evaluate.py JSON so that the MJX side (a GPU evaluation, say) need not be run again.

For every policy in the JSON (its `run` names the protagonist export; the adversary is the export beside it,
or `--adversary`), every disturbed cell (uniform noise and the adversary, alpha > 0) runs on ROBEL 0.1.2's model
(`python -m envs.robel` fetches it) with the same number of episodes, and the mean |ROBEL - MJX| is reported,
with each cell over the table's policies (mean, sample std, bootstrap interval, min, max; `over_runs`), and
next to it the gap that sampling alone would give (`sampling_floor`): the expected |ROBEL - MJX| of each cell
if both models had the cell's pooled success rate, with each side's number of episodes. `--summarise OUT`
prints an earlier output's table and both figures again without running anything.

    python benchmarks/robel_table.py results/dclaw_pop_contacts_h200/table1_pop_sac.json \
        --runs results/dclaw_pop_contacts_h200/pop --adversary ADV.npz --out robel_vs_mjx_sac.json
"""

from __future__ import annotations

import argparse
import json
import math
import os
import sys

import numpy as np

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))


def run_cell(cell) -> dict:
    """One disturbed cell on ROBEL's model: the row with its `robel` success rate."""
    from advjax.training.disturbance import Disturbance
    from advjax.io.policy import load_policy
    from advjax.evaluation.sim2sim import mujoco_c_episodes

    row, pro_path, adv_path, seed, adv_deterministic = cell
    adv = load_policy(adv_path) if adv_path else None
    dist = Disturbance(row["source"], row["alpha"], adv, np.random.default_rng(seed), deterministic=adv_deterministic)
    c = mujoco_c_episodes(load_policy(pro_path), dist, row["episodes_robel"], model="robel")
    return {**row, "robel": c["success_once"]}


def local_path(path: str, runs: str) -> str:
    """A path of the JSON on this machine: its leading runs/ read as the --runs folder."""
    return os.path.join(runs, path[len("runs/"):]) if path.startswith("runs/") else path


def adversary_of(res: dict, pro_path: str, runs: str) -> str:
    """The adversary export the MJX cells of `res` ran against: its adversary_from (an export, or a run
    directory's policy_adversary.npz), else the export beside the protagonist's."""
    source = res.get("adversary_from")
    if not source:
        return pro_path.replace("protagonist", "adversary")
    source = local_path(source, runs)
    return source if source.endswith(".npz") else os.path.join(source, "policy_adversary.npz")


def sampling_floor(rate: float, n_a: int, n_b: int) -> float:
    """E|A/n_a - B/n_b| for independent A ~ Binomial(n_a, rate) and B ~ Binomial(n_b, rate): the mean gap of a
    cell between two models that have the same success rate, from their finite episodes alone."""
    def pmf(n):
        k = np.arange(n + 1)
        if rate <= 0 or rate >= 1:
            return (k == (n if rate >= 1 else 0)).astype(float)
        log_choose = np.array([math.lgamma(n + 1) - math.lgamma(i + 1) - math.lgamma(n - i + 1) for i in k])
        return np.exp(log_choose + k * math.log(rate) + (n - k) * math.log1p(-rate))
    a, b = pmf(n_a), pmf(n_b)
    gap = np.abs(np.arange(n_a + 1)[:, None] / n_a - np.arange(n_b + 1)[None, :] / n_b)
    return float(a @ gap @ b)


def floor_of(rows) -> float:
    """The mean sampling_floor over `rows` (each at its pooled rate and both sides' episodes), in points."""
    floors = []
    for r in rows:
        n_a, n_b = r["episodes_mjx"], r["episodes_robel"]
        rate = (round(r["mjx"] * n_a) + round(r["robel"] * n_b)) / (n_a + n_b)
        floors.append(sampling_floor(rate, n_a, n_b))
    return float(100 * np.mean(floors))


def over_runs(rows) -> list:
    """Per (source, alpha), both models' success over the table's policies (its seeds): spread() of the MJX
    and of the ROBEL rates and of each policy's gap |ROBEL - MJX|, in table order."""
    from advjax.evaluation.stats import spread

    cells = {}
    for r in rows:
        cells.setdefault((r["source"], r["alpha"]), []).append(r)
    return [{"source": source, "alpha": alpha, "runs": len(group),
             "mjx": spread([r["mjx"] for r in group]), "robel": spread([r["robel"] for r in group]),
             "abs_diff": spread([abs(r["robel"] - r["mjx"]) for r in group])}
            for (source, alpha), group in cells.items()]


def format_over_runs(cells) -> str:
    """over_runs() as a Markdown table: MJX and ROBEL per cell, each as evaluate.py's seed cells."""
    from advjax.evaluation.tables import SPREAD_HEADER, spread_cell

    lines = [f"| disturbance | alpha | policies | MJX: {SPREAD_HEADER} | ROBEL's model | mean abs diff |",
             "|---|---:|---:|---|---|---:|"]
    for c in cells:
        lines.append(f"| {c['source']} | {c['alpha']} | {c['runs']} | {spread_cell(c['mjx'])} | "
                     f"{spread_cell(c['robel'])} | {100 * c['abs_diff']['mean']:.1f} |")
    return "\n".join(lines)


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("table", nargs="?", help="an evaluate.py JSON of DClawTurnFixed policies")
    p.add_argument("--summarise", metavar="OUT", default=None,
                   help="print the table, the mean gap and its sampling floor of an earlier --out JSON; run nothing")
    p.add_argument("--runs", default="runs", help="the folder the JSON's run paths call runs/ (default runs)")
    p.add_argument("--adversary", default=None, help="adversary export for every policy (default: its own)")
    p.add_argument("--episodes", type=int, default=None, help="episodes per cell (default: the JSON's)")
    p.add_argument("--seed", type=int, default=0, help="seed of the disturbances")
    p.add_argument("--adversary-alphas", default="0.5,0.8",
                   help="the adversary's cells (default 0.5,0.8; noise runs at every alpha > 0 of the table)")
    p.add_argument("--jobs", type=int, default=1, help="cells run at once, one process each (default 1)")
    p.add_argument("--out", help="JSON of the cells and the mean gap")
    args = p.parse_args(argv)
    if args.summarise:
        try:
            saved = json.load(open(args.summarise))
            rows = saved["cells"] if isinstance(saved, dict) else saved  # older outputs: the list of cells
            missing = {k for r in rows for k in ("source", "alpha", "mjx", "robel", "episodes_mjx", "episodes_robel")
                       if k not in r}
        except (OSError, ValueError, KeyError, TypeError) as e:
            sys.exit(f"error: {args.summarise} is not a robel_table.py output ({e}); give the JSON its --out wrote")
        if missing:
            sys.exit(f"error: {args.summarise}'s cells lack {', '.join(sorted(missing))}; give the JSON its --out "
                     "wrote")
        return summarise(rows)
    if not args.table or not args.out:
        p.error("give an evaluate.py JSON and --out (or --summarise OUT)")
    from envs import robel

    try:
        robel.reference()
    except robel.MissingReference as e:
        sys.exit(f"error: {e}")
    adv_alphas = {float(a) for a in args.adversary_alphas.split(",")}
    cells = []
    for res in json.load(open(args.table)):
        pro_path = local_path(res["run"], args.runs)
        adv_path = args.adversary or adversary_of(res, pro_path, args.runs)
        has_adv = os.path.exists(adv_path)
        adv_deterministic = bool(res.get("adversary_deterministic", False))  # as the MJX cell acted
        for source in ("random", "adversary"):
            if source not in res or (source == "adversary" and not has_adv):
                continue
            for i, alpha in enumerate(res["alphas"]):
                if alpha == 0 or (source == "adversary" and alpha not in adv_alphas):
                    continue
                row = {"run": res["run"], "source": source, "alpha": alpha,
                       "episodes_robel": args.episodes or res[source]["episodes"],
                       "episodes_mjx": res[source]["episodes"], "mjx": res[source]["success_once"][i]}
                cells.append((row, pro_path, adv_path if has_adv else None, args.seed, adv_deterministic))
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
    figures = gap_figures(rows)
    every = figures.get("all", {})
    out = {"table": args.table, "cells": rows, "mean_abs_diff": every.get("mean_abs_diff"),
           "sampling_floor": every.get("sampling_floor"), "over_runs": over_runs(rows)}
    with open(args.out, "w") as f:
        json.dump(out, f, indent=1)
    summarise(rows, figures)


BAR_CELLS = {("random", 0.5), ("random", 0.8), ("random", 1.0), ("adversary", 0.5), ("adversary", 0.8)}  # Table I's
WHICH = {"all": "disturbed cells", "table1": "cells of Table I's bar (noise 0.5 / 0.8 / 1.0, adversary 0.5 / 0.8)"}


def gap_figures(rows) -> dict:
    """{"all": ..., "table1": ...}: the cells, mean |ROBEL - MJX| (points), its sampling floor (floor_of) and
    the (MJX, ROBEL) episode counts, over all `rows` and over Table I's disturbed cells (BAR_CELLS); a group
    without rows is left out."""
    figures = {}
    for name, group in (("all", rows), ("table1", [r for r in rows if (r["source"], r["alpha"]) in BAR_CELLS])):
        if group:
            figures[name] = {"cells": len(group),
                             "mean_abs_diff": float(100 * np.mean([abs(r["robel"] - r["mjx"]) for r in group])),
                             "sampling_floor": floor_of(group),
                             "episodes": sorted({(r["episodes_mjx"], r["episodes_robel"]) for r in group})}
    return figures


def summarise(rows, figures: dict | None = None) -> dict:
    """Prints over_runs(rows) as a table, then `figures` (default gap_figures(rows)) one line per group;
    returns the figures."""
    if not rows:
        sys.exit("error: no disturbed cells to summarise")
    print(format_over_runs(over_runs(rows)))
    figures = gap_figures(rows) if figures is None else figures
    for name, f in figures.items():
        print(f"mean |ROBEL - MJX| over {f['cells']} {WHICH[name]}: {f['mean_abs_diff']:.1f} points (episodes per "
              f"cell, MJX / ROBEL: {', '.join(f'{a} / {b}' for a, b in f['episodes'])}; sampling alone, at each "
              f"cell's pooled rate: {f['sampling_floor']:.1f} points)")
    return figures


if __name__ == "__main__":
    main()
