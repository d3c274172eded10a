"""Statistics over training seeds: the spread of a metric (mean, sample std, bootstrap and t intervals) and the
aggregation of per-policy results (Table I, exploitability, valve curves) into per-group spreads."""

from __future__ import annotations

import numpy as np

BOOTSTRAP_RESAMPLES = 10_000  # resamples of the seeds behind every 95 % interval of spread()


def spread(values, axis=None) -> dict:
    """The spread of `values` over `axis` (all of them by default), as floats or lists: mean, std (the SAMPLE
    std, ddof 1; 0 for a single value), ci95_low / ci95_high (a 95 % percentile bootstrap interval of the mean:
    BOOTSTRAP_RESAMPLES resamples with replacement along `axis`, a fixed generator), ci95_t_low / ci95_t_high
    (Student's t interval of the mean, t_interval), min, max and n (how many values each statistic is over).

    At a few seeds the percentile bootstrap is narrower than its name: for normal values it covers the mean
    about 75 % of the time at 3 values, 86 % at 5 and 91 % at 10 (tests/evaluation/test_reports.py simulates it), since
    it never reaches outside [min, max]. The t interval keeps 95 % there; compare methods with it."""
    v = np.asarray(values, np.float64)
    if axis is None:
        v, axis = v.reshape(-1), 0
    v = np.moveaxis(v, axis, 0)
    n = v.shape[0]
    picks = np.random.default_rng(0).integers(0, n, size=(BOOTSTRAP_RESAMPLES, n))
    means = v[picks].mean(axis=1)  # [resamples, ...]
    std = v.std(0, ddof=1) if n > 1 else np.zeros(v.shape[1:])
    t_low, t_high = t_interval(v.mean(0), std, n)
    out = {"mean": v.mean(0), "std": std,
           "ci95_low": np.percentile(means, 2.5, axis=0), "ci95_high": np.percentile(means, 97.5, axis=0),
           "ci95_t_low": t_low, "ci95_t_high": t_high, "min": v.min(0), "max": v.max(0)}
    return {**{k: np.asarray(x).tolist() for k, x in out.items()}, "n": int(n)}


def t_interval(mean, std, n: int, level: float = 0.95):
    """Student's t interval of the mean of n values with this mean and sample std: mean -+ t_(n-1) std / sqrt(n);
    a single value is its own interval. Works from a spread() dict's mean, std and n alone."""
    from scipy import stats

    mean, std = np.asarray(mean, np.float64), np.asarray(std, np.float64)
    if n < 2:
        return mean, mean
    half = stats.t.ppf(0.5 + level / 2, n - 1) * std / np.sqrt(n)
    return mean - half, mean + half


def aggregate_seeds(results: list, metrics=("success_once", "success_final", "return")) -> list:
    """Mean and spread over training seeds: results of the same task, algo, training alpha and training budget
    (env steps; e.g. the members of a population run) grouped, and per source and alpha the spread() of each
    metric over the group's policies (sample std, bootstrap interval). Only groups of two or more policies are
    returned."""
    groups = {}
    for res in results:
        key = (res.get("task"), res.get("algo"), res.get("train_alpha"), res.get("env_steps"))
        groups.setdefault(key, []).append(res)
    out = []
    for (task, algo, alpha, env_steps), members in groups.items():
        if len(members) < 2 or any(m["alphas"] != members[0]["alphas"] for m in members):
            continue
        episodes = {m[s]["episodes"] for m in members for s in ("zero", "random", "adversary")
                    if "episodes" in m.get(s, {})}
        entry = {"task": task, "algo": algo, "train_alpha": alpha, "env_steps": env_steps,
                 "alphas": members[0]["alphas"], "seeds": [m.get("seed") for m in members],
                 "runs": [m.get("run") for m in members],
                 "episodes": episodes.pop() if len(episodes) == 1 else sorted(episodes) or None,  # per cell
                 "device": members[0].get("device"),
                 "deterministic_reset": any(m.get("deterministic_reset") for m in members),
                 "adversary_deterministic": any(m.get("adversary_deterministic") for m in members)}
        for source in ("zero", "random", "adversary"):
            if not all(source in m for m in members):
                continue
            entry[source] = {}
            for metric in metrics:
                if all(metric in m[source] for m in members):
                    entry[source][metric] = spread([m[source][metric] for m in members], axis=0)  # per alpha
        exploit = aggregate_exploit([m.get("exploit") for m in members])
        if exploit:
            entry["exploit"] = exploit
        out.append(entry)
    return out


EXPLOIT_METRICS = ("success_once", "greedy_success_once")  # under the sampling and the greedy fresh adversary


def aggregate_exploit(exploits: list) -> dict | None:
    """Exploitability over training seeds: per alpha, the spread() over the group's protagonists of each one's
    mean success under its fresh adversaries (sampling and greedy), and of its success under uniform noise of
    the same alpha. None unless every protagonist was attacked at the same alphas with the same budget."""
    if not exploits or any(e is None for e in exploits):
        return None
    rows = [{r["alpha"]: r for r in e["per_alpha"]} for e in exploits]
    if any(r.keys() != rows[0].keys() for r in rows) or any(e["budget"] != exploits[0]["budget"] for e in exploits):
        return None
    per_alpha = []
    for a in sorted(rows[0]):
        cell = {"alpha": a, "adversaries": sorted({len(r[a]["seeds"]) for r in rows})}
        for metric in EXPLOIT_METRICS:
            cell[metric] = spread([r[a][metric]["mean"] for r in rows])
        cell["random_success_once"] = spread([r[a]["random_success_once"] for r in rows])
        per_alpha.append(cell)
    return {"budget": exploits[0]["budget"], "episodes": exploits[0]["episodes"], "per_alpha": per_alpha,
            "greedy_one_trajectory": any(e.get("greedy_one_trajectory") for e in exploits)}


def aggregate_valve_angles(valves: list) -> list:
    """Fig. 5 over training seeds: aggregate_seeds of each policy's mean distance-to-target curve (radians, one
    value per step of the first alpha; the angle itself would average valves turned either way), so that per
    group and source `valve_error` holds the spread over seeds per step."""
    curves = [{**res, **{s: {"valve_error": res[s]["valve_error"]["mean"][0], "episodes": res[s].get("episodes")}
                         for s in ("zero", "random", "adversary") if "valve_error" in res.get(s, {})}}
              for res in valves]
    return aggregate_seeds(curves, metrics=("valve_error",))
