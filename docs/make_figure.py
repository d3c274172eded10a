"""Draw docs/table1.png: Table I of DClawTurnFixed as success against disturbance amplitude, SAC vs Adv-SAC.

Data: the two 5-seed populations trained on one H200 (`gpu` preset, Adv-SAC at alpha 0.6, equal protagonist
budgets), every protagonist evaluated on the CPU against Adv-SAC seed 0's adversary and under uniform noise,
100 episodes per cell (results/dclaw_pop_contacts_h200/, benchmarks/RESULTS.md). Alpha 0 is left out: with the
deterministic reset and policy its episodes are copies of one trajectory.

    python docs/make_figure.py            # writes docs/table1.png
"""

from __future__ import annotations

import json
import os
import sys

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
sys.path.insert(0, ROOT)

from advjax.evaluation.plots import alpha_sweep_seeds_figure  # noqa: E402

SOURCES = [
    "results/dclaw_pop_contacts_h200/common_adv_cpu/table1_pop_adv_sac_cpu100_seeds.json",
    "results/dclaw_pop_contacts_h200/table1_pop_sac_cpu100_seeds.json",
]
OUT = os.path.join(ROOT, "docs", "table1.png")


def drop_alpha_zero(group: dict) -> dict:
    keep = [i for i, a in enumerate(group["alphas"]) if a > 0]
    g = dict(group, alphas=[group["alphas"][i] for i in keep])
    for source in ("zero", "random", "adversary"):
        if source in g:
            g[source] = {m: {k: ([v[i] for i in keep] if isinstance(v, list) else v) for k, v in s.items()}
                         for m, s in g[source].items()}
    return g


def shrink(path: str, colours: int = 256) -> None:
    """Rewrite the PNG with a palette of `colours` (the figure's flat colours survive; the file stays small)."""
    from PIL import Image

    with Image.open(path) as im:
        small = im.convert("RGB").quantize(colors=colours, method=Image.Quantize.MEDIANCUT)
    small.save(path, optimize=True)


def main() -> None:
    groups = []
    for path in SOURCES:
        with open(os.path.join(ROOT, path)) as f:
            groups += [drop_alpha_zero(g) for g in json.load(f)]
    alpha_sweep_seeds_figure(groups, OUT, metric="success_once")
    shrink(OUT)
    print(f"wrote {os.path.relpath(OUT, ROOT)} ({os.path.getsize(OUT) / 1024:.0f} kB)")


if __name__ == "__main__":
    main()
