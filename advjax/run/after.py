"""After training: per-member configs and exports, the evaluation after training, summary.json."""

from __future__ import annotations
import dataclasses
import json
import os
from advjax.io import checkpoint
from advjax.evaluation.evaluators import device_name, evaluate_run_state
from advjax.evaluation.tables import format_table
from advjax.files import replace_file
from advjax.training.population import member, member_name


def member_config(cfg, alpha, seed):
    return dataclasses.replace(cfg, alpha=alpha, seed=seed)


def exports_missing(run_dir: str, members=None) -> bool:
    """Whether a protagonist export of the run (every member's, for a population) is missing."""
    dirs = [os.path.join(run_dir, "members", member_name(a, s)) for a, s in members] if members else [run_dir]
    return not all(os.path.isfile(os.path.join(d, "policy_protagonist.npz")) for d in dirs)


def export_all(run_dir, ts, cfg, env, members=None):
    """The run's policy exports; a population's under run_dir/members/<a..-s..>/ with their own config."""
    if not members:
        return checkpoint.export_policies(run_dir, ts, cfg, env)
    paths = []
    for i, (alpha, seed) in enumerate(members):
        d = os.path.join(run_dir, "members", member_name(alpha, seed))
        os.makedirs(d, exist_ok=True)
        paths += checkpoint.export_policies(d, member(ts, i, buffer=False), member_config(cfg, alpha, seed), env)
    return paths


def evaluate_after_training(env, trainer, ts, cfg, members, episodes, run_dir):
    """--eval-episodes: the Table I conditions for every member, printed and written to run_dir/eval.json."""
    results = []
    for i, (alpha, seed) in enumerate(members or [(cfg.alpha, cfg.seed)]):
        member_ts = member(ts, i, buffer=False) if members else ts
        res = evaluate_run_state(env, member_ts, member_config(cfg, alpha, seed), episodes=episodes)
        results.append({**res, "seed": seed})
        if members:
            print(f"## {member_name(alpha, seed)}")
        print(format_table(res))
    replace_file(os.path.join(run_dir, "eval.json"), json.dumps(results if members else results[0], indent=1))


def read_summary(run_dir: str) -> dict | None:
    """The run's summary.json, or None where it has none (or an unreadable one, which the new one replaces)."""
    try:
        with open(os.path.join(run_dir, "summary.json")) as f:
            return json.load(f)
    except (OSError, ValueError):
        return None


def run_summary(history, members, iteration, env_steps, seconds, check_episodes, previous=None) -> dict:
    """What the run reached (written to summary.json): per member the last target check's rates and the
    time to target (None if never reached in this invocation); for the run, the time at which every member
    had reached it. A member this invocation did not check keeps its row of `previous` (the summary a resumed
    run had), so a resume that trains no chunk loses nothing."""
    before = {m["name"]: m for m in (previous or {}).get("members", [])}
    rows = []
    for i, (alpha, seed) in enumerate(members):
        checks = [r for r in history if "time_to_target_s" in r and int(r.get("member", 0)) == i]
        name = member_name(alpha, seed)
        if not checks and name in before:
            rows.append(before[name])
            continue
        last = checks[-1] if checks else {}
        rows.append({"name": name, "alpha": alpha, "seed": seed, "time_to_target_s": last.get("time_to_target_s"),
                     **{k.split("/", 1)[1] + "_success": v for k, v in last.items() if k.startswith("check/")}})
    times = [r["time_to_target_s"] for r in rows]
    return {"iteration": iteration, "env_steps": env_steps, "seconds": seconds, "check_episodes": check_episodes,
            "time_to_target_s": max(times) if None not in times else None, "members": rows, "device": device_name()}
