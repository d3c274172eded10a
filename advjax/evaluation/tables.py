"""Markdown of evaluation results: Table I cells, tables of one policy and of a group of seeds."""

from __future__ import annotations



def cell_format(metric: str):
    """How a table cell shows `metric`: success rates as whole percent, everything else with one decimal."""
    return (lambda v: f"{100 * v:.0f}%") if metric.startswith("success") else (lambda v: f"{v:.1f}")


SPREAD_HEADER = ("mean +- sample std (95 % bootstrap interval of the mean; narrow at few seeds, the JSON has the t "
                 "interval) [min, max]")


def format_spread(mean, std, lo, hi, percent: bool = True, ci=None) -> str:
    """`mean +- std (ci_low-ci_high) [min, max]` (the interval only where `ci` is given), rates in whole
    percent."""
    if percent:
        interval = f" ({100 * ci[0]:.0f}-{100 * ci[1]:.0f})" if ci is not None else ""
        return f"{100 * mean:.0f}% +- {100 * std:.0f}{interval} [{100 * lo:.0f}, {100 * hi:.0f}]"
    interval = f" ({ci[0]:.1f} to {ci[1]:.1f})" if ci is not None else ""
    return f"{mean:.1f} +- {std:.1f}{interval} [{lo:.1f}, {hi:.1f}]"


def spread_cell(s: dict, percent: bool = True) -> str:
    """format_spread of a spread() dict of floats (its interval where it has one)."""
    ci = (s["ci95_low"], s["ci95_high"]) if "ci95_low" in s else None
    return format_spread(s["mean"], s["std"], s["min"], s["max"], percent, ci)


def spread_cells(s: dict, percent: bool = True) -> list[str]:
    """spread_cell of every entry of a spread() dict of lists (one cell per alpha)."""
    keys = [k for k in ("mean", "std", "min", "max", "ci95_low", "ci95_high") if k in s]
    return [spread_cell({k: s[k][i] for k in keys}, percent) for i in range(len(s["mean"]))]


def one_trajectory_note(results: dict) -> str:
    """The line under a table of a fixed-reset task ('' otherwise) naming its cells that are one trajectory
    repeated (the protagonist acts deterministically; nothing else draws a random number there)."""
    if not results.get("deterministic_reset"):
        return ""
    cells = ["the zero row"] + (["every alpha=0 cell"] if 0 in results.get("alphas", ()) else [])
    if results.get("adversary_deterministic") and "adversary" in results:
        cells.append("the adversary row (a deterministic adversary)")
    named = f"{', '.join(cells[:-1])} and {cells[-1]}" if len(cells) > 1 else cells[0]
    return (f"\n{named}: one trajectory repeated per policy (fixed reset, "
            "deterministic protagonist), its episodes apart only by batch rounding; alpha 0.05 is the undisturbed read")


def format_table(results: dict, metric: str = "success_once", row_names: dict | None = None) -> str:
    """A Markdown table: one row per disturbance source (named by `row_names` where given), one column per
    alpha, and one_trajectory_note."""
    alphas = results["alphas"]
    lines = [f"| {results.get('algo', '')} {metric} | " + " | ".join(f"alpha={a:g}" for a in alphas) + " |",
             "|---|" + "---|" * len(alphas)]
    for source in ("zero", "random", "adversary"):
        if source in results and metric in results[source]:
            vals = results[source][metric]
            fmt = cell_format(metric)
            name = (row_names or {}).get(source, source)
            lines.append(f"| {name} | " + " | ".join(fmt(v) for v in vals) + " |")
    return "\n".join(lines) + one_trajectory_note(results)


def format_seed_table(entry: dict, metric: str = "success_once") -> str:
    """Markdown: per source and alpha, SPREAD_HEADER over the group's seeds, one row per source."""
    cells = f", {entry['episodes']} episodes per cell" if entry.get("episodes") else ""
    device = f" on {entry['device']}" if entry.get("device") else ""
    head = (f"| {entry['algo']} (train alpha {entry['train_alpha']:g}) {metric}, {len(entry['seeds'])} seeds"
            f"{cells}{device}: {SPREAD_HEADER} | " + " | ".join(f"alpha={a:g}" for a in entry["alphas"]) + " |")
    lines = [head, "|---|" + "---|" * len(entry["alphas"])]
    for source in ("zero", "random", "adversary"):
        if source in entry:
            lines.append(f"| {source} | " + " | ".join(spread_cells(entry[source][metric],
                                                                   metric.startswith("success"))) + " |")
    return "\n".join(lines) + one_trajectory_note(entry)
