"""Figures of the paper's evaluations from the JSON that evaluate.py writes (matplotlib, headless)."""

from __future__ import annotations

import math


def _pyplot():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def _label(res: dict) -> str:
    return "Adv-SAC protagonist" if res["algo"] == "adv-sac" else "SAC"


def _curve(ax, res, source, metric, **style):
    d = res[source]
    x, y = res["alphas"], d[metric]
    ax.plot(x, y, marker="o", ms=3, label=style.pop("label"), **style)
    if metric == "return" and "return_std" in d:
        lo = [m - s for m, s in zip(y, d["return_std"])]
        hi = [m + s for m, s in zip(y, d["return_std"])]
        ax.fill_between(x, lo, hi, alpha=0.15, color=ax.lines[-1].get_color())


def _sweep_figure(entries: list[dict], path: str, curve, name, ylabel: str, note: str | None = None) -> None:
    """Fig. 4's three panels: `curve(ax, entry, source, label, linestyle)` draws one entry's line for one source
    (adversary in (a), random noise in (b), both in (c)); `name(entry)` labels it."""
    plt = _pyplot()
    fig, axes = plt.subplots(1, 3, figsize=(15, 4), sharey=True)
    titles = ["(a) under the trained adversary", "(b) under uniform random noise", "(c) adversary vs noise"]
    for e in entries:
        label = name(e)
        if "adversary" in e:
            curve(axes[0], e, "adversary", label, "-")
            curve(axes[2], e, "adversary", f"{label}, adversary", "-")
        if "random" in e:
            curve(axes[1], e, "random", label, "-")
            curve(axes[2], e, "random", f"{label}, random", "--")
    for ax, title in zip(axes, titles):
        ax.set_title(title)
        ax.set_xlabel("disturbance amplitude alpha")
        ax.grid(alpha=0.3)
        ax.legend(fontsize=8)
    axes[0].set_ylabel(ylabel)
    if note:
        fig.suptitle(note, fontsize=9)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def alpha_sweep_figure(results: list[dict], path: str, metric: str = "return") -> None:
    """Fig. 4 a-c: each policy against alpha under the adversary, under random noise, and both per policy."""
    def curve(ax, res, source, label, linestyle):
        _curve(ax, res, source, metric, label=label, linestyle=linestyle)

    _sweep_figure(results, path, curve, _label,
                  "episode return (mean, band = 1 std over episodes)" if metric == "return" else metric)


def alpha_sweep_seeds_figure(groups: list[dict], path: str, metric: str = "return") -> None:
    """Fig. 4 a-c over training seeds: per group (advjax.evaluation.stats.aggregate_seeds of the sweeps) the mean
    over seeds against alpha, the band the 95 % bootstrap interval of that mean, dotted lines the worst and best
    seed."""
    def curve(ax, g, source, label, linestyle):
        s, x = g[source][metric], g["alphas"]
        ax.plot(x, s["mean"], marker="o", ms=3, linestyle=linestyle, label=label)
        color = ax.lines[-1].get_color()
        ax.fill_between(x, s["ci95_low"], s["ci95_high"], alpha=0.15, color=color)
        for bound in ("min", "max"):
            ax.plot(x, s[bound], linestyle=":", linewidth=0.8, color=color)

    _sweep_figure(groups, path, curve, lambda g: f"{_label(g)} ({len(g['seeds'])} seeds)",
                  f"episode {metric}, mean over seeds", "band: 95 % bootstrap interval of the mean over seeds; dotted: the worst and best seed")


def valve_angle_figure(results: list[dict], path: str) -> None:
    """Fig. 5's curves: valve angle against time step per policy and disturbance, with the target line."""
    plt = _pyplot()
    fig, ax = plt.subplots(figsize=(7, 4.5))
    for res in results:
        for source, style in (("random", "-"), ("adversary", "--"), ("zero", ":")):
            if source not in res or "valve_angle" not in res[source]:
                continue
            va = res[source]["valve_angle"]
            mean = [math.degrees(v) - 180 for v in va["mean"][0]]
            lo = [math.degrees(v) - 180 for v in va["min"][0]]
            hi = [math.degrees(v) - 180 for v in va["max"][0]]
            steps = range(1, len(mean) + 1)
            ax.plot(steps, mean, style, label=f"{_label(res)}, {source}")
            ax.fill_between(steps, lo, hi, alpha=0.1, color=ax.lines[-1].get_color())
    ax.axhline(0, color="red", linestyle=":", label="target (0 deg)")
    ax.set_xlabel("time step")
    ax.set_ylabel("object angle (deg; start -180)")
    ax.set_title(f"valve angle at alpha = {results[0]['alphas'][0]:g} (mean, band = min..max)")
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def valve_angle_seeds_figure(groups: list[dict], path: str) -> None:
    """Fig. 5 over training seeds: per group (advjax.evaluation.stats.aggregate_valve_angles) and disturbance the
    mean over seeds of each policy's mean distance from valve to target against time (the valve may turn either
    way to reach it), the band the 95 % bootstrap interval of that mean, dotted lines the lowest and highest seed."""
    plt = _pyplot()
    fig, ax = plt.subplots(figsize=(7, 4.5))
    deg = lambda xs: [math.degrees(v) for v in xs]  # noqa: E731
    for g in groups:
        for source, style in (("random", "-"), ("adversary", "--"), ("zero", ":")):
            if "valve_error" not in g.get(source, {}):
                continue
            s = g[source]["valve_error"]
            steps = range(1, len(s["mean"]) + 1)
            ax.plot(steps, deg(s["mean"]), style, label=f"{_label(g)} ({len(g['seeds'])} seeds), {source}")
            color = ax.lines[-1].get_color()
            ax.fill_between(steps, deg(s["ci95_low"]), deg(s["ci95_high"]), alpha=0.15, color=color)
            for bound in ("min", "max"):
                ax.plot(steps, deg(s[bound]), linestyle=":", linewidth=0.8, color=color)
    ax.axhline(math.degrees(0.1), color="red", linestyle=":", label="success (< 0.1 rad)")
    ax.set_xlabel("time step")
    ax.set_ylabel("|valve - target| (deg), mean over seeds")
    ax.set_title(f"distance to the target at alpha = {groups[0]['alphas'][0]:g}\n(band: 95 % bootstrap interval "
                 "over seeds; dotted: the lowest and highest seed)", fontsize=9)
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def mismatch_figure(results: list[dict], path: str, metric: str = "success_once") -> None:
    """Per policy: the metric against each parameter's scale (all others at 1), and a heat map of the first
    two parameters scaled jointly when the task has two or more."""
    plt = _pyplot()
    cols = 2 if any("joint" in r for r in results) else 1
    fig, axes = plt.subplots(len(results), cols, figsize=(5.5 * cols, 4.2 * len(results)), squeeze=False)
    for row, res in zip(axes, results):
        ax = row[0]
        for field, vals in res["single"].items():
            ax.plot(res["scales"], vals[metric], marker="o", label=field)
        ax.set_xscale("log", base=2)
        ax.set_xlabel("parameter scale (others at 1)")
        ax.set_ylabel(metric)
        ax.set_title(f"{_label(res)}: {res['source']} at alpha {res['alpha']:g}")
        ax.grid(alpha=0.3)
        ax.legend(fontsize=8)
        if "joint" not in res:
            continue
        ax, joint = row[1], res["joint"]
        im = ax.imshow(joint[metric], origin="lower", vmin=0, vmax=1, cmap="viridis")
        ticks = [f"{s:g}" for s in res["scales"]]
        ax.set_xticks(range(len(ticks)), ticks)
        ax.set_yticks(range(len(ticks)), ticks)
        ax.set_xlabel(f"{joint['fields'][1]} scale")
        ax.set_ylabel(f"{joint['fields'][0]} scale")
        ax.set_title(f"{metric} (%), joint scaling")
        for i, vals in enumerate(joint[metric]):
            for j, v in enumerate(vals):
                ax.text(j, i, f"{100 * v:.0f}", ha="center", va="center", color="w", fontsize=8)
        fig.colorbar(im, ax=ax, fraction=0.046)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


TWO_ARM_CONDITIONS = (("adversary", "trained adversary"), ("random", "random robot"), ("zero", "locked robot"))


def two_arm_figure(results: list[dict], path: str, metric: str = "success_once") -> None:
    """Fig. 6: DoubleArmPick success per policy (Adv-SAC protagonist, SAC) with the second robot driven by the
    trained adversary, acting uniformly at random, and locked; grouped bars, one group per condition.

    `results` are two_arm.json's entries: run, algo, alpha, episodes and per source {metric: value}."""
    plt = _pyplot()
    conds = [(s, name) for s, name in TWO_ARM_CONDITIONS if any(s in r for r in results)]
    fig, ax = plt.subplots(figsize=(7, 4.5))
    width = 0.8 / max(len(results), 1)
    for i, res in enumerate(results):
        xs = [j + (i - (len(results) - 1) / 2) * width for j in range(len(conds))]
        ys = [100 * res[s][metric] if s in res else float("nan") for s, _ in conds]
        bars = ax.bar(xs, ys, width, label=_label(res))
        for b, y in zip(bars, ys):
            if y == y:
                ax.text(b.get_x() + b.get_width() / 2, y + 1, f"{y:.0f}%", ha="center", va="bottom", fontsize=8)
    ax.set_xticks(range(len(conds)), [name for _, name in conds])
    ax.set_ylim(0, 105)
    ax.set_ylabel(f"{metric} (%)")
    episodes = sorted({r["episodes"] for r in results})
    ax.set_title(f"DoubleArmPick, second robot at alpha {results[0]['alpha']:g} "
                 f"({'/'.join(str(e) for e in episodes)} episodes per bar)")
    ax.grid(axis="y", alpha=0.3)
    ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)
