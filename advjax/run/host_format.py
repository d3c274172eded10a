"""The lines a training run prints (advjax.run.host): per iteration, per target check, and the final line."""

from __future__ import annotations

import shlex

import numpy as np

from advjax.training.target import UNDISTURBED_ALPHA


def format_line(m: dict, steps_per_s: float, episode_length: int) -> str:
    """One iteration of a lone run."""
    def g(k, fmt="{:.1f}"):
        return fmt.format(m[k]) if k in m else "-"

    parts = [f"it {int(m['iteration']):4d}", f"env steps {int(m['env_steps']):9d}",
             f"episodes {int(m['env_steps']) // episode_length:7d}",
             f"pro return {g('pro/return')}", f"pro success {g('pro/success_once', '{:.2f}')}",
             f"pro Qloss {g('pro/critic_loss', '{:.3g}')}", f"pro T {g('pro/temperature', '{:.3g}')}"]
    if "adv/return" in m:
        parts += [f"adv return {g('adv/return')}", f"adv Qloss {g('adv/critic_loss', '{:.3g}')}"]
    parts.append(f"{steps_per_s:,.0f} steps/s")
    return " | ".join(parts)


def format_population_line(m: dict, steps_per_s: float) -> str:
    """One iteration of a population: mean [min, max] over members of the key metrics."""
    def g(k, fmt="{:.1f}"):
        if k not in m:
            return "-"
        v = np.asarray(m[k])
        return f"{fmt.format(v.mean())} [{fmt.format(v.min())}, {fmt.format(v.max())}]"

    parts = [f"it {int(np.asarray(m['iteration'])[0]):4d}",
             f"env steps/member {int(np.asarray(m['env_steps'])[0]):9d}",
             f"pro return {g('pro/return')}", f"pro success {g('pro/success_once', '{:.2f}')}"]
    if "adv/return" in m:
        parts.append(f"adv return {g('adv/return')}")
    parts.append(f"{steps_per_s:,.0f} steps/s (all members)")
    return " | ".join(parts)


def format_check_line(rows: list, episodes: int, target_alpha: float) -> str:
    """The target check of one chunk: each condition's success (mean [min, max] over a population's
    members) and how many members have reached the bar."""
    names = {"check/undisturbed": "undisturbed", "check/noise": f"noise a{target_alpha:g}",
             "check/adversary": f"adversary a{target_alpha:g}"}
    parts = []
    for key, name in names.items():
        if key in rows[0]:
            v = 100 * np.asarray([r[key] for r in rows])
            parts.append(f"{name} {v.mean():.0f}%" + (f" [{v.min():.0f}, {v.max():.0f}]" if len(rows) > 1 else ""))
    times = [r["time_to_target_s"] for r in rows]
    if len(rows) == 1:
        state = f"target reached at {times[0]:.1f} s" if times[0] is not None else "target not reached"
    else:
        state = f"{sum(t is not None for t in times)}/{len(rows)} members at target"
    return f"check ({episodes} episodes each): " + " | ".join(parts) + f"; {state}"


def seconds_or_never(t) -> str:
    return "not reached" if t is None else f"{t:.1f} s"


def _condition_words(values, bar) -> str:
    """One check condition of the verdict: its success (mean [min, max] over members) and whether it reached
    its bar, or by how many points it missed (the worst member's, for a population)."""
    v = 100 * np.asarray(values, float)
    shown = f"{v.mean():.0f}%" + (f" [{v.min():.0f}, {v.max():.0f}]" if v.size > 1 else "")
    if bar is None:
        return shown
    below = v < 100 * bar - 1e-9
    if not below.any():
        return f"{shown} (bar {100 * bar:.0f}%: reached)"
    short = 100 * bar - v.min()
    who = f", {int(below.sum())} of {v.size} members below" if v.size > 1 else ""
    return f"{shown} (bar {100 * bar:.0f}%: missed by {short:.0f} point{'s' if round(short) != 1 else ''}{who})"


def final_lines(summary: dict, cfg, run_dir: str, population: bool) -> list[str]:
    """The last lines of a run: how far it got; the verdict of its last target check in words (each condition
    against its bar: reached, or missed by how many points); the commands to evaluate and to continue it."""
    d = shlex.quote(run_dir)
    members = summary["members"]
    lines = [f"trained to iteration {summary['iteration']} ({summary['env_steps']:,} env steps"
             f"{' per member' if population else ''}) in {summary['seconds']:.1f} s; the run is in {run_dir}"]
    rows = [m for m in members if "undisturbed_success" in m]
    if rows:
        t = summary["time_to_target_s"]
        if t is not None:
            state = f"target reached at {t:.1f} s" + (" by every member" if population else "")
        elif population:
            state = (f"target not reached by every member ({sum(m['time_to_target_s'] is not None for m in members)}"
                     f" of {len(members)} reached it)")
        else:
            state = "target not reached"
        conditions = [("noise", f"uniform noise at alpha {cfg.target_alpha:g}", cfg.target_noise_success),
                      ("adversary", f"own adversary at alpha {cfg.target_alpha:g}", cfg.target_adversary_success),
                      ("undisturbed", f"undisturbed (noise at alpha {UNDISTURBED_ALPHA:g})", None)]
        shown = [(label, _condition_words([m[f"{key}_success"] for m in rows], bar))
                 for key, label, bar in conditions if all(f"{key}_success" in m for m in rows)]
        width = max(len(label) for label, _ in shown) + 1
        lines.append(f"{state}; its last check ({summary['check_episodes']} episodes each"
                     f"{', mean [min, max] over members' if population else ''}):")
        lines += [f"  {label + ':':<{width}} {words}" for label, words in shown]
    else:
        lines.append("no target check ran (--target-episodes 0): evaluate the run to see what it learned")
    more = "" if summary["iteration"] < cfg.iterations else f" --iterations {2 * cfg.iterations}"
    lines.append(f"evaluate: python evaluate.py {d} --episodes 100")
    lines.append(f"continue: python train.py --resume {d}{more}")
    return lines
