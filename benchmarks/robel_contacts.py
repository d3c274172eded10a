"""Which contacts occur in ROBEL's own D'Claw model, and how often: the measurement behind the env's pairs.

Runs DClawTurnFixed's task logic on ROBEL 0.1.2's original model in MuJoCo C (`advjax.evaluation.sim2sim`, model
"robel"; fetch it with `python -m envs.robel`) under uniform random actions and under exported protagonists
with uniform noise and their co-trained adversaries, and counts after every physics substep which pairs of
collision geoms are in contact (MuJoCo's contact list, which includes pairs within the 0.5 mm margin).
Geoms are labelled by finger, link and part (`FF.L2.tip`, `MF.L1.side`, `valve.arm`, ...), so the table reads
as parts of the hand; a pair is reported as the fraction of substeps and of episodes in which it touches.

    python benchmarks/robel_contacts.py --out results/robel_contacts             # the policies under results/
    python benchmarks/robel_contacts.py --policy run/policy_protagonist.npz --episodes 20
"""

from __future__ import annotations

import argparse
import collections
import glob
import json
import os
import sys
import time

import mujoco
import numpy as np

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))

FINGERS = {"FF": "FF", "MF": "MF", "TH": "TH"}
# A collision geom of a finger link is named by its height in the link frame (ROBEL's layout).
_PARTS = [("capsule", None, "tip"), ("box", 0.056, "servo"), ("box", 0.026, "plate"), ("box", 0.013, "side"),
          ("box", 0.033, "clamp"), ("box", 0.030, "tipbox"), ("box", 0.014, "base")]


def _link(body: str) -> str | None:
    """'FF10' -> 'FF.L0', 'MFL21' -> 'MF.L1', 'THbase' -> 'TH.base'."""
    f = body[:2]
    if f not in FINGERS:
        return None
    rest = body[2:].lstrip("L")
    return f"{f}.base" if rest == "base" else f"{f}.L{rest[-1]}"


def geom_label(m: mujoco.MjModel, g: int) -> str:
    body = m.body(m.geom_bodyid[g]).name
    kind = mujoco.mjtGeom(m.geom_type[g]).name.replace("mjGEOM_", "").lower()
    link = _link(body)
    if link is not None:
        if link.endswith("base"):
            return link
        z = float(m.geom_pos[g][2])
        for t, height, part in _PARTS:
            if kind == t and (height is None or abs(z - height) < 2e-3):
                return f"{link}.{part}"
        return f"{link}.{kind}"
    if body == "valve":
        return "valve.arm" if kind == "capsule" else "valve.hub"
    if body in ("valve_base",):
        return "valve.motor"
    return m.geom(g).name or f"{body}.{kind}"


class ContactCounter:
    """A substep hook: per label pair, substeps with a contact, and episodes with any."""

    def __init__(self, m: mujoco.MjModel):
        self.labels = [geom_label(m, g) for g in range(m.ngeom)]
        self.substeps = collections.Counter()
        self.episodes = collections.Counter()
        self.n_substeps = 0
        self._this_episode: set = set()

    def __call__(self, m, d):
        self.n_substeps += 1
        seen = set()
        for i in range(d.ncon):
            c = d.contact[i]
            seen.add(tuple(sorted((self.labels[c.geom1], self.labels[c.geom2]))))
        for key in seen:
            self.substeps[key] += 1
        self._this_episode |= seen

    def end_episode(self):
        for key in self._this_episode:
            self.episodes[key] += 1
        self._this_episode = set()


class CullingRanks:
    """A substep hook on advjax's own model: for every pair in contact, its rank among the pairs of its
    geom-type group by MJX's culling distance (centre distance minus bounding radii, nearest first). A
    profile's `max_geom_pairs` keeps every contact that happened iff it is larger than the worst rank seen."""

    def __init__(self, m: mujoco.MjModel):
        types = [tuple(sorted((int(m.geom_type[a]), int(m.geom_type[b])))) for a, b in zip(m.pair_geom1, m.pair_geom2)]
        self.groups = {t: np.array([i for i, u in enumerate(types) if u == t]) for t in sorted(set(types))}
        self.names = {t: "-".join(mujoco.mjtGeom(x).name.replace("mjGEOM_", "").lower() for x in t)
                      for t in self.groups}
        self.pair_index = {tuple(sorted((int(a), int(b)))): i for i, (a, b) in enumerate(zip(m.pair_geom1,
                                                                                            m.pair_geom2))}
        self.worst = collections.Counter()
        self.max_ncon = 0  # the most contacts at once (what max_contact_points must reach)

    def __call__(self, m, d):
        self.max_ncon = max(self.max_ncon, int(d.ncon))
        touching = {self.pair_index.get(tuple(sorted((int(d.contact[i].geom1), int(d.contact[i].geom2)))))
                    for i in range(d.ncon)} - {None}
        if not touching:
            return
        for t, idx in self.groups.items():
            hit = [i for i in idx if i in touching]
            if not hit:
                continue
            g1, g2 = m.pair_geom1[idx], m.pair_geom2[idx]
            dist = np.linalg.norm(d.geom_xpos[g1] - d.geom_xpos[g2], axis=1) - m.geom_rbound[g1] - m.geom_rbound[g2]
            rank = {int(p): r + 1 for r, p in enumerate(idx[np.argsort(dist, kind="stable")])}
            self.worst[self.names[t]] = max(self.worst[self.names[t]], max(rank[i] for i in hit))

    def end_episode(self):
        pass


def run_condition(policy, source, alpha, adversary, episodes, seed, counter, model="robel"):
    from advjax.evaluation import sim2sim
    from advjax.training.disturbance import Disturbance

    results = []
    for e in range(episodes):
        dist = Disturbance(source, alpha, adversary, np.random.default_rng(seed + e))
        out = sim2sim.mujoco_c_episodes(policy, dist, 1, model=model, substep_hook=counter)
        counter.end_episode()
        results.append(out["success_once"])
    return float(np.mean(results))


def generic(label: str) -> str:
    """'FF.L2.tip' -> 'L2.tip' (the part, whichever finger)."""
    return label.split(".", 1)[1] if label[:2] in FINGERS and "." in label else label


def pair_class(a: str, b: str) -> str:
    """A label pair as parts: same finger or two fingers, e.g. 'L2.tip x other L1.side'."""
    fa, fb = a[:2], b[:2]
    if fa in FINGERS and fb in FINGERS:
        rel = "same" if fa == fb else "other"
        x, y = sorted((generic(a), generic(b)))
        return f"{x} x {rel} {y}"
    x, y = sorted((generic(a), generic(b)))
    return f"{x} x {y}"


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--policy", action="append", default=None,
                   help="exported protagonist(s) (default: every D'Claw protagonist under results/)")
    p.add_argument("--episodes", type=int, default=10, help="episodes per condition (default 10)")
    p.add_argument("--random-episodes", type=int, default=20, help="episodes of uniform random actions")
    p.add_argument("--noise", default="0.5,1.0", help="uniform-noise alphas (default 0.5,1.0)")
    p.add_argument("--adversary-alpha", type=float, default=0.8, help="alpha with the co-trained adversary")
    p.add_argument("--out", default="results/robel_contacts", help="output folder")
    p.add_argument("--culling", action="store_true",
                   help="instead: on advjax's model (faithful, MuJoCo C), the worst culling rank of a touching "
                        "pair per geom-type group (what the fast profile's max_geom_pairs must exceed)")
    args = p.parse_args(argv)
    from advjax.io.policy import load_policy
    from envs import robel

    try:
        m = robel.load_model()
    except robel.MissingReference as e:
        sys.exit(f"error: {e}")
    policies = args.policy or sorted(
        f for f in glob.glob("results/dclaw*/**/*policy_protagonist.npz", recursive=True))
    counter = ContactCounter(m)
    model = "robel"
    if args.culling:
        import envs

        counter, model = CullingRanks(envs.make("DClawTurnFixed", physics="faithful").c_model()), "advjax"
    conditions = []
    t0 = time.time()
    zero = lambda obs: np.zeros(9)  # noqa: E731
    s = run_condition(zero, "random", 1.0, None, args.random_episodes, 0, counter, model)
    conditions.append({"policy": "uniform random actions", "source": "random", "alpha": 1.0,
                       "episodes": args.random_episodes, "success_once": s})
    for path in policies:
        pro = load_policy(path)
        adv_path = path.replace("protagonist", "adversary")
        runs = [("random", float(a), None) for a in args.noise.split(",")]
        if os.path.exists(adv_path):
            runs.append(("adversary", args.adversary_alpha, load_policy(adv_path)))
        for source, alpha, adv in runs:
            s = run_condition(pro, source, alpha, adv, args.episodes, 1000, counter, model)
            conditions.append({"policy": path, "source": source, "alpha": alpha, "episodes": args.episodes,
                               "success_once": s})
            print(f"{time.time() - t0:6.0f} s  {path} {source} {alpha}: success {s:.2f}", flush=True)
    n_ep = sum(c["episodes"] for c in conditions)
    os.makedirs(args.out, exist_ok=True)
    if args.culling:
        out = {"model": "advjax faithful (MuJoCo C)", "episodes": n_ep, "conditions": conditions,
               "groups": {counter.names[t]: len(i) for t, i in counter.groups.items()},
               "worst_rank": dict(counter.worst), "max_contacts_at_once": counter.max_ncon}
        with open(os.path.join(args.out, "culling.json"), "w") as f:
            json.dump(out, f, indent=1)
        print(json.dumps({k: out[k] for k in ("groups", "worst_rank", "max_contacts_at_once")}))
        return
    pairs = [{"pair": list(k), "class": pair_class(*k), "substep_fraction": v / counter.n_substeps,
              "episode_fraction": counter.episodes[k] / n_ep} for k, v in counter.substeps.most_common()]
    classes = collections.defaultdict(lambda: [0.0, 0.0])
    for row in pairs:
        classes[row["class"]][0] += row["substep_fraction"]
        classes[row["class"]][1] = max(classes[row["class"]][1], row["episode_fraction"])
    os.makedirs(args.out, exist_ok=True)
    out = {"model": f"ROBEL {robel.VERSION} dclaw3xh_valve3_v0 (MuJoCo C, its own settings)",
           "substeps": counter.n_substeps, "episodes": n_ep, "conditions": conditions, "pairs": pairs}
    with open(os.path.join(args.out, "contacts.json"), "w") as f:
        json.dump(out, f, indent=1)
    lines = [f"# Contacts in ROBEL's D'Claw model: {n_ep} episodes, {counter.n_substeps} substeps", "",
             "| pair class | summed substep fraction | max episode fraction of one pair |", "|---|---:|---:|"]
    for k, (sf, ef) in sorted(classes.items(), key=lambda kv: -kv[1][0]):
        lines.append(f"| {k} | {100 * sf:.3f} % | {100 * ef:.1f} % |")
    lines += ["", "| geom pair | substeps | episodes |", "|---|---:|---:|"]
    lines += [f"| {a} x {b} | {100 * r['substep_fraction']:.3f} % | {100 * r['episode_fraction']:.1f} % |"
              for r in pairs for a, b in [r["pair"]]]
    with open(os.path.join(args.out, "contacts.md"), "w") as f:
        f.write("\n".join(lines) + "\n")
    print("\n".join(lines[:40]))


if __name__ == "__main__":
    main()
