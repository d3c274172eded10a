"""The reports of advjax.evaluation.reports as Markdown (stdout and the .md beside the JSON), and the files evaluate.py
writes: the JSON of Table I with its .md and seed groups, and the figures' JSON and PNG."""

from __future__ import annotations

import json
import os
import sys

from advjax.evaluation import plots
from advjax.evaluation.stats import aggregate_seeds, aggregate_valve_angles
from advjax.evaluation.tables import cell_format, format_seed_table, format_table
from advjax.evaluation.exploit import format_exploit_seed_table, format_exploit_table
from advjax.files import replace_file
from advjax.evaluation.reports import TWO_ARM_NAMES, TWO_ARM_TASK
from advjax.io.runs import short_name
from advjax.types import Algo, Mode, Source

TABLE_SOURCES = (Source.ZERO, Source.RANDOM, Source.ADVERSARY)  # the row order of every table


# ---- Markdown ----------------------------------------------------------------------------------------------
def has_metric(entry: dict, metric: str) -> bool:
    """Whether every disturbance source of a result (or seed group) holds `metric`."""
    sources = [entry[s] for s in TABLE_SOURCES if s in entry]
    return bool(sources) and all(metric in s for s in sources)


def success_metrics(entry: dict) -> list:
    """The success metrics to tabulate for a result or seed group: success_once, then success_final (at the
    last step; success_once hides overshooting) where it was measured."""
    return ["success_once"] + (["success_final"] if has_metric(entry, "success_final") else [])


def row_names(res: dict) -> dict | None:
    """The table rows' names of a result: Fig. 6's conditions for the two-arm task, else the sources."""
    return TWO_ARM_NAMES if res["task"] == TWO_ARM_TASK else None


def success_tables(res: dict, names=None) -> list:
    """The success tables of one result, one per success_metrics(res)."""
    return [format_table(res, metric, names) for metric in success_metrics(res)]


def format_policy(res: dict, disturbance_mode: str) -> str:
    """One policy's section of stdout: a heading (run, algo, how it was trained, its env steps), its success
    and return tables, and its sim-to-sim and exploitability tables where measured."""
    algo, names = res["algo"], row_names(res)
    trained = f"trained alpha {res['train_alpha']}" if algo == Algo.ADV_SAC else "no disturbance in training"
    if algo == Algo.ADV_SAC and disturbance_mode == Mode.EXTERNAL:
        trained = "trained against the second robot at alpha 1"
    lines = [f"## {res['run']} ({algo}, {trained}, {res['env_steps']:,} env steps)", *success_tables(res, names),
             format_table(res, "return", names)]
    if "sim2sim" in res:
        lines.append(format_sim2sim_entry(res["sim2sim"]))
    if "exploit" in res:
        lines.append(format_exploit_table(res["exploit"], algo))
    return "\n".join(lines)


def format_summary(seed_groups: list, two_arms: list) -> str:
    """What stdout ends with: per seed group the mean and spread of success_once, and the two-arm table
    ("" when there is neither)."""
    lines = []
    for group in seed_groups:
        lines += [f"## mean and spread over seeds {group['seeds']}", format_seed_table(group, "success_once")]
        if "exploit" in group:
            lines.append(format_exploit_seed_table(group))
    if two_arms:
        lines.append(format_two_arm(two_arms))
    return "\n".join(lines)


def format_sim2sim_entry(entry: dict, metric: str = "success_once") -> str:
    """A Markdown table: per source and alpha, the MuJoCo C numbers (ROBEL's model, or advjax's MJCF under the
    entry's physics profile) next to the MJX evaluation's."""
    alphas, fmt = entry["alphas"], cell_format(metric)
    robel = entry.get("model") == "robel"
    if robel:
        head, c_key, c_label = (f"ROBEL's model (MuJoCo C, {entry['episodes']} ep.) vs MJX ({entry['mjx_physics']}, "
                                f"{entry['mjx_episodes']} ep.) {metric}"), "robel", "ROBEL"
    else:
        head, c_key, c_label = (f"MuJoCo C ({entry['physics']}) vs MJX ({entry['mjx_physics']}) {metric}, "
                                f"{entry['episodes']} episodes"), "mujoco_c", "C"
    lines = [f"| {head} | " + " | ".join(f"alpha={a:g}" for a in alphas) + " |", "|---|" + "---|" * len(alphas)]
    for source in TABLE_SOURCES:
        if source in entry:
            d = entry[source][metric]
            note = " (one trajectory)" if robel and source == Source.ZERO else ""
            lines.append(f"| {source}{note} | " + " | ".join(f"{c_label} {fmt(c)} / MJX {fmt(m)}"
                                                             for c, m in zip(d[c_key], d["mjx"])) + " |")
    if robel and entry.get("mean_abs_diff") is not None:
        lines.append(f"\nmean |ROBEL - MJX| over the disturbed cells: {entry['mean_abs_diff']:.1f} points")
    return "\n".join(lines)


def format_two_arm(entries: list) -> str:
    """A Markdown table: one row per policy, one column per condition (success_once, success_final)."""
    conds = [s for s in TWO_ARM_NAMES if any(s in e for e in entries)]
    alphas = "/".join(f"{a:g}" for a in sorted({e["alpha"] for e in entries}))
    lines = [f"| DoubleArmPick, second robot at alpha {alphas}, success once / final | "
             + " | ".join(TWO_ARM_NAMES[s] for s in conds) + " |", "|---|" + "---|" * len(conds)]
    for e in entries:
        cells = [f"{100 * e[s]['success_once']:.0f}% / {100 * e[s]['success_final']:.0f}%" if s in e else "-"
                 for s in conds]
        lines.append(f"| {e['algo']} {short_name(e['run'])} ({e['episodes']} episodes) | " + " | ".join(cells) + " |")
    return "\n".join(lines)


# ---- files -------------------------------------------------------------------------------------------------
def write_tables(out: str, results: list, seed_groups: list, two_arms: list) -> None:
    """The results as JSON at `out`, the Markdown tables beside it (.md) and the seed groups (_seeds.json)."""
    os.makedirs(os.path.dirname(os.path.abspath(out)), exist_ok=True)
    md = []
    for res in results:
        md.append(f"## {res['run']} ({res['algo']})\n\n"
                  + "".join(f"{t}\n\n" for t in success_tables(res, row_names(res))))
        if "sim2sim" in res:
            md.append(f"{format_sim2sim_entry(res['sim2sim'])}\n\n")
        if "exploit" in res:
            md.append(f"{format_exploit_table(res['exploit'], res['algo'])}\n\n")
    for group in seed_groups:
        md.append(f"## {group['algo']} over seeds {group['seeds']}\n\n"
                  + "".join(f"{format_seed_table(group, m)}\n\n" for m in success_metrics(group) + ["return"]))
        if "exploit" in group:
            md.append(f"{format_exploit_seed_table(group)}\n\n")
    if two_arms:
        md.append(f"## Two-arm pick (Fig. 6)\n\n{format_two_arm(two_arms)}\n\n")
    # Each file whole (advjax.files): an interrupt while writing keeps the previous policy's tables.
    replace_file(out, json.dumps(results, indent=1))
    replace_file(os.path.splitext(out)[0] + ".md", "".join(md))
    if seed_groups:
        replace_file(os.path.splitext(out)[0] + "_seeds.json", json.dumps(seed_groups, indent=1))


def write_figures(out_dir: str, sweeps: list, valves: list, mismatches: list, two_arms: list = ()) -> None:
    """sweep.json + fig4_alpha_sweep.png, valve_angle.json + fig5_valve_angle.png, mismatch.json +
    mismatch.png, two_arm.json + fig6_two_arm.png (each when computed); sweep_seeds.json +
    fig4_alpha_sweep_seeds.png and valve_angle_seeds.json + fig5_valve_angle_seeds.png when the sweep or the
    valve curves hold several training seeds of one method and budget."""
    for name, data, figure, png in (
        ("sweep", sweeps, plots.alpha_sweep_figure, "fig4_alpha_sweep.png"),
        ("sweep_seeds", aggregate_seeds(sweeps), plots.alpha_sweep_seeds_figure, "fig4_alpha_sweep_seeds.png"),
        ("valve_angle", valves, plots.valve_angle_figure, "fig5_valve_angle.png"),
        ("valve_angle_seeds", aggregate_valve_angles(valves), plots.valve_angle_seeds_figure,
         "fig5_valve_angle_seeds.png"),
        ("mismatch", mismatches, plots.mismatch_figure, "mismatch.png"),
        ("two_arm", list(two_arms), plots.two_arm_figure, "fig6_two_arm.png"),
    ):
        if not data:
            continue
        with open(os.path.join(out_dir, f"{name}.json"), "w") as f:
            json.dump(data, f, indent=1)
        png = os.path.join(out_dir, png)
        try:
            figure(data, png)
            print(f"wrote {png}")
        except ImportError:
            print(f"note: matplotlib is not installed; {name}.json written without its figure", file=sys.stderr)
