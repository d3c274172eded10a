"""Sim-to-sim gaps of groups of D'Claw policies: for each `evaluate.py --sim2sim` JSON, the mean |ROBEL's model -
MJX| success_once over the disturbed cells (uniform noise and the adversary at every alpha above 0), and per group
the mean, sample std, bootstrap and t intervals over its policies (advjax.evaluation.stats.spread), with each
policy's seed, env steps and MJX success under noise and its adversary at alpha 0.8.

    python benchmarks/sim2sim_gaps.py --group fast-10x10ms a.json b.json --group fast c.json d.json --out gaps.json
"""

from __future__ import annotations

import argparse
import json
import os
import sys

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))

from advjax.evaluation.stats import spread  # noqa: E402

SOURCES = ("random", "adversary")


def policy_row(entry: dict, name: str) -> dict:
    """One policy's gap over its disturbed cells and its MJX success at alpha 0.8."""
    s = entry.get("sim2sim")
    if not s:
        raise ValueError("no sim2sim entry (evaluate.py --sim2sim robel writes it)")
    alphas = s["alphas"]
    diffs = [abs(s[src]["success_once"]["robel"][i] - s[src]["success_once"]["mjx"][i])
             for src in SOURCES for i, a in enumerate(alphas) if a > 0]
    at = alphas.index(0.8) if 0.8 in alphas else None
    row = {"file": name, "seed": entry.get("seed"), "env_steps": entry.get("env_steps"), "model": s["model"],
           "episodes": s["episodes"], "mjx_physics": s.get("mjx_physics"), "cells": len(diffs),
           "gap_points": 100 * sum(diffs) / len(diffs)}
    if at is not None:
        row.update({f"mjx_{src}_0.8": s[src]["success_once"]["mjx"][at] for src in SOURCES})
    return row


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--group", nargs="+", action="append", required=True, metavar=("NAME", "JSON"),
                   help="a group's name, then its evaluate.py --sim2sim JSON files (one policy each)")
    p.add_argument("--out", help="write the result here as JSON")
    args = p.parse_args(argv)
    out = {"groups": {}}
    for name, *files in args.group:
        if not files:
            p.error(f"group {name!r} names no file")
        rows = []
        for f in files:
            try:
                with open(f) as fh:
                    rows.extend(policy_row(entry, f) for entry in json.load(fh))
            except (OSError, ValueError, KeyError, TypeError) as e:  # a missing, corrupt or foreign file
                print(f"error: {f}: {type(e).__name__}: {e}; pass evaluate.py --sim2sim's JSON", file=sys.stderr)
                return 2
        gaps = spread([r["gap_points"] for r in rows])
        out["groups"][name] = {"policies": rows, "gap_points": gaps}
        print(f"{name}: " + ", ".join(f"{r['gap_points']:.1f}" for r in rows) + f" points; mean {gaps['mean']:.1f}, "
              f"sample std {gaps['std']:.1f}, t 95 % [{gaps['ci95_t_low']:.1f}, {gaps['ci95_t_high']:.1f}] "
              f"over {gaps['n']} policies")
    if args.out:
        with open(args.out, "w") as fh:
            json.dump(out, fh, indent=1)
    return 0


if __name__ == "__main__":
    sys.exit(main())
