"""Evaluate trained runs under disturbances: the paper's Table I (success rate against amplitude).

    python evaluate.py runs/adv runs/sac --adversary-from runs/adv --episodes 100 --out results/table1.json

Each run's protagonist (its latest checkpoint) is evaluated with a fixed key, so every policy sees the same
episodes and the same noise, under: no disturbance (`zero`), uniform noise U(-1, 1) scaled by alpha
(`random`), and a trained adversary scaled by alpha (`adversary`: the run's own for Adv-SAC runs, or the one
of --adversary-from). All amplitudes of a source are one vmapped, compiled call. Success is the paper's
("the valve reached the target at least once in the episode"); ROBEL's final-step success is saved too.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import os
import sys

import numpy as np

from advjax import compile_cache
from advjax.compile_cache import NO_CACHE_HELP
from advjax.plots import TWO_ARM_CONDITIONS


class UsageError(Exception):
    pass


def parse_floats(text: str, what: str) -> list[float]:
    try:
        values = [float(x) for x in text.split(",") if x.strip()]
    except ValueError:
        raise UsageError(f"{what} must be comma-separated numbers, got {text!r}") from None
    if not values:
        raise UsageError(f"{what} is empty; give at least one value, e.g. 0,0.5,0.8,1.0")
    return values


@dataclasses.dataclass
class Policy:
    """A protagonist or adversary actor loaded from a run directory or a policy export."""

    source: str  # the path it came from
    task: str
    physics: str
    algo: str
    train_alpha: float
    disturbance_mode: str
    hidden: tuple  # actor hidden widths
    actor_params: object
    obs_mean_std: object  # brax NestedMeanStd, or None when training did not normalise
    env_steps: int
    adversary: "Policy | None" = None  # the run's own adversary (Adv-SAC runs)
    can_sample: bool = True  # False for exports without a log-std head: use them deterministically
    seed: int | None = None  # the training seed, where known


def load(path: str) -> Policy:
    """A run directory (its latest checkpoint) or an exported `policy_*.npz`."""
    import jax
    import numpy as np
    from brax.training.acme.running_statistics import NestedMeanStd

    from advjax import checkpoint
    from advjax.policy import actor_params_from_export, load_policy

    if path.endswith(".npz"):
        if not os.path.isfile(path):
            raise UsageError(f"policy export {path} does not exist")
        pol = load_policy(path)
        m = pol.meta
        stats = None
        if np.any(pol.obs_mean != 0) or np.any(pol.obs_std != 1):
            stats = NestedMeanStd(mean=pol.obs_mean, std=pol.obs_std)
        return Policy(path, m["task"], m["physics"], m["algo"], m["alpha"], m["disturbance_mode"],
                      tuple(k.shape[1] for k, _ in pol.hidden), actor_params_from_export(pol), stats,
                      m.get("env_steps", -1), can_sample=pol.log_std_head is not None, seed=m.get("seed"))
    if not os.path.isdir(path):
        raise UsageError(f"run directory {path} does not exist")
    import envs
    from advjax.training import make_trainer

    try:
        cfg, options = checkpoint.read_config(path)
    except ValueError as e:
        raise UsageError(str(e)) from None
    env = envs.make(cfg.task, **({"physics": cfg.physics} if cfg.task != "PointReach" else {}))
    template = jax.jit(make_trainer(env, cfg).init)(jax.random.key(cfg.seed))
    try:
        ts = checkpoint.Checkpoints(path, include_buffer=options.get("save_buffer", True)).restore(template)
    except ValueError as e:
        raise UsageError(f"{path}: {e}") from None
    stats = lambda s: NestedMeanStd(mean=s.mean, std=s.std) if cfg.normalize_obs else None  # noqa: E731
    common = (cfg.task, cfg.physics, cfg.algo, cfg.alpha, cfg.disturbance_mode)
    pro = Policy(path, *common, cfg.protagonist.hidden, ts.pro.actor_params, stats(ts.obs_stats.pro),
                 int(ts.env_steps), seed=cfg.seed)
    if cfg.algo == "adv-sac":
        pro.adversary = Policy(path, *common, cfg.adversary.hidden, ts.adv.actor_params, stats(ts.obs_stats.adv),
                               int(ts.env_steps), seed=cfg.seed)
    return pro


def load_all(path: str) -> list:
    """The policies of `path`: one for a run directory or export, every member's for a population run (from
    the members' exports, each protagonist with its own adversary)."""
    from advjax import checkpoint
    from advjax.population import member_name

    if not (os.path.isdir(path) and os.path.isfile(os.path.join(path, "config.json"))):
        return [load(path)]
    try:
        _, options = checkpoint.read_config(path)
    except ValueError as e:
        raise UsageError(str(e)) from None
    pop = options.get("population")
    if not pop:
        if os.path.isdir(os.path.join(path, "checkpoints")):
            return [load(path)]
        # A run directory copied without its checkpoints (as in results/): its policy exports.
        return [load_exports(path, f"run {path} has neither checkpoints nor a policy export; pass an exported "
                                   f"policy_*.npz or a complete run directory")]
    policies = []
    for alpha, seed in zip(pop["alphas"], pop["seeds"]):
        d = os.path.join(path, "members", member_name(alpha, seed))
        pro = load_exports(d, f"population member {d} has no policy export yet; let the run finish a chunk "
                              f"(or --resume {path})")
        pro.seed = seed
        policies.append(pro)
    return policies


def load_exports(d: str, missing: str) -> Policy:
    """The protagonist exported in directory d, with the adversary exported beside it if there is one."""
    pro_npz, adv_npz = (os.path.join(d, f"policy_{r}.npz") for r in ("protagonist", "adversary"))
    if not os.path.isfile(pro_npz):
        raise UsageError(missing)
    pro = load(pro_npz)
    if os.path.isfile(adv_npz):
        pro.adversary = load(adv_npz)
    return pro


def pair_stats(pro: Policy, adv: Policy | None):
    """The evaluator's ObsStats for `pro` against `adv` (None when neither normalises its observations)."""
    from advjax.training import ObsStats

    pro_s = pro.obs_mean_std
    adv_s = adv.obs_mean_std if adv is not None else pro_s  # without an adversary the slot is unused
    if pro_s is None and adv_s is None:
        return None
    if pro_s is None or adv_s is None:
        raise UsageError(f"{pro.source} and its adversary {adv.source} differ in observation normalisation (one "
                         "was trained with normalize_obs, the other not); pair policies trained alike")
    return ObsStats(pro=pro_s, adv=adv_s)


def evaluation_config(pro: Policy, adv: Policy | None, stats):
    """The TrainConfig that evaluates `pro` against `adv`; `stats` is their pair_stats."""
    from advjax.sac import SACConfig
    from advjax.training import TrainConfig

    return TrainConfig(task=pro.task, physics=pro.physics, algo=pro.algo, alpha=pro.train_alpha,
                       disturbance_mode=pro.disturbance_mode, normalize_obs=stats is not None,
                       protagonist=SACConfig(hidden=pro.hidden),
                       adversary=SACConfig(hidden=adv.hidden if adv else pro.hidden))


def has_metric(entry: dict, metric: str) -> bool:
    """Whether every disturbance source of a result (or seed group) holds `metric`."""
    sources = [entry[s] for s in ("zero", "random", "adversary") if s in entry]
    return bool(sources) and all(metric in s for s in sources)


def success_metrics(entry: dict) -> list:
    """The success metrics to tabulate for a result or seed group: success_once, then success_final (at the
    last step; success_once hides overshooting) where it was measured."""
    return ["success_once"] + (["success_final"] if has_metric(entry, "success_final") else [])


def success_tables(res: dict, names=None) -> list:
    """The success tables of one result, one per success_metrics(res)."""
    from advjax.evaluation import format_table

    return [format_table(res, metric, names) for metric in success_metrics(res)]


def write_tables(out: str, results: list, seed_groups: list, two_arms: list) -> None:
    """The results as JSON at `out`, the Markdown tables beside it (.md) and the seed groups (_seeds.json)."""
    from advjax.evaluation import format_seed_table
    from advjax.exploit import format_exploit_table

    os.makedirs(os.path.dirname(os.path.abspath(out)), exist_ok=True)
    with open(out, "w") as f:
        json.dump(results, f, indent=1)
    with open(os.path.splitext(out)[0] + ".md", "w") as f:
        for res in results:
            names = TWO_ARM_NAMES if res["task"] == TWO_ARM_TASK else None
            f.write(f"## {res['run']} ({res['algo']})\n\n" + "".join(f"{t}\n\n" for t in success_tables(res, names)))
            if "sim2sim" in res:
                f.write(f"{format_sim2sim_entry(res['sim2sim'])}\n\n")
            if "exploit" in res:
                f.write(f"{format_exploit_table(res['exploit'], res['algo'])}\n\n")
        for group in seed_groups:
            f.write(f"## {group['algo']} over seeds {group['seeds']}\n\n"
                    + "".join(f"{format_seed_table(group, m)}\n\n" for m in success_metrics(group) + ["return"]))
        if two_arms:
            f.write(f"## Two-arm pick (Fig. 6)\n\n{format_two_arm(two_arms)}\n\n")
    if seed_groups:
        with open(os.path.splitext(out)[0] + "_seeds.json", "w") as f:
            json.dump(seed_groups, f, indent=1)


def write_figures(out_dir: str, sweeps: list, valves: list, mismatches: list, two_arms: list = ()) -> None:
    """sweep.json + fig4_alpha_sweep.png, valve_angle.json + fig5_valve_angle.png, mismatch.json +
    mismatch.png, two_arm.json + fig6_two_arm.png (each when computed); sweep_seeds.json +
    fig4_alpha_sweep_seeds.png when the sweep holds several training seeds of one method and budget."""
    from advjax import plots
    from advjax.evaluation import aggregate_seeds

    for name, data, figure, png in (
        ("sweep", sweeps, plots.alpha_sweep_figure, "fig4_alpha_sweep.png"),
        ("sweep_seeds", aggregate_seeds(sweeps), plots.alpha_sweep_seeds_figure, "fig4_alpha_sweep_seeds.png"),
        ("valve_angle", valves, plots.valve_angle_figure, "fig5_valve_angle.png"),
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


TWO_ARM_TASK = "DoubleArmPick"  # Fig. 6: the second robot as trained adversary, random robot, locked robot
TWO_ARM_ALPHA = 1.0
TWO_ARM_NAMES = dict(TWO_ARM_CONDITIONS)  # source -> condition name, in Fig. 6's order
SIM2SIM_TASK = "DClawTurnFixed"
VIDEO_FORMATS = ("gif", "mp4")


def short_name(path: str) -> str:
    """A short run name for labels: a run directory's name, or an export's directory name (plus the file's
    stem unless it is policy_protagonist)."""
    path = os.path.normpath(os.path.abspath(path))
    if not path.endswith(".npz"):
        return os.path.basename(path)
    stem = os.path.splitext(os.path.basename(path))[0]
    run = os.path.basename(os.path.dirname(path))
    return run if stem == "policy_protagonist" else f"{run}-{stem}"


def export_path(pol: Policy, role: str) -> str | None:
    """The policy export of `pol`: its own .npz, or its run directory's policy_<role>.npz (None if absent)."""
    if pol.source.endswith(".npz"):
        return pol.source
    path = os.path.join(pol.source, f"policy_{role}.npz")
    return path if os.path.isfile(path) else None


def write_videos(args, env, cfg, pro: Policy, adv_params, stats, sources, adv_det: bool, used: set) -> list:
    """--video: one video per evaluated source (zero once, at alpha 0) and episode of this policy."""
    if getattr(env, "mj_model", None) is None:
        print(f"note: {cfg.task} has no MuJoCo model to render; no video of {pro.source}", file=sys.stderr)
        return []
    from advjax import video

    alpha = args.video_alpha if args.video_alpha is not None else (TWO_ARM_ALPHA if cfg.task == TWO_ARM_TASK
                                                                   else 0.8)
    conditions = ([("zero", 0.0)] if "zero" in sources else []) + [(s, alpha) for s in sources if s != "zero"]
    label = base = f"{cfg.algo}_{short_name(pro.source)}"
    n = 2
    while label in used:  # the same run twice (e.g. a run directory and its export): keep both
        label, n = f"{base}-{n}", n + 1
    used.add(label)
    width, height = args.video_size
    return video.write_condition_videos(args.video, env, cfg, pro.actor_params, adv_params, stats,
                                        conditions, episodes=args.video_episodes, label=label, seed=args.seed,
                                        fmt=args.video_format, width=width, height=height,
                                        adversary_deterministic=adv_det)


def run_sim2sim(args, pro: Policy, adv: Policy | None, sources, alphas) -> dict | None:
    """--sim2sim: the protagonist's export in MuJoCo C (--sim2sim-physics) and MJX (its training physics),
    same disturbance and seed, per source and alpha. zero does not depend on alpha: run once, repeated."""
    from advjax.sim2sim import compare

    pro_npz = export_path(pro, "protagonist")
    if pro_npz is None:
        print(f"note: {pro.source} has no policy_protagonist.npz export; no sim-to-sim", file=sys.stderr)
        return None
    adv_npz = export_path(adv, "adversary") if adv is not None else None
    out = {"physics": args.sim2sim_physics, "mjx_physics": pro.physics, "episodes": args.sim2sim_episodes,
           "seed": args.seed, "policy": pro_npz, "adversary_policy": None, "alphas": [float(a) for a in alphas]}
    metrics = ("success_once", "success_final", "mean_return")
    for source in sources:
        if source == "adversary":
            if adv_npz is None or not adv.can_sample:
                why = "no policy_adversary.npz export" if adv_npz is None else "its export has no log-std head"
                print(f"note: sim-to-sim skips the adversary of {pro.source} ({why})", file=sys.stderr)
                continue
            if args.deterministic_adversary:
                print("note: sim-to-sim samples the adversary (compare has no deterministic mode)", file=sys.stderr)
            out["adversary_policy"] = adv_npz
        c_source = {"zero": "none"}.get(source, source)
        runs = [compare(pro_npz, c_source, a, args.sim2sim_episodes, adv_npz if source == "adversary" else None,
                        seed=args.seed, physics=args.sim2sim_physics, mjx_physics=pro.physics)
                for a in ([0.0] if source == "zero" else alphas)]
        if source == "zero":
            runs = runs * len(alphas)
        out[source] = {m: {e: [r[m][e] for r in runs] for e in ("mujoco_c", "mjx")} for m in metrics}
    return out


ROBEL_METRICS = ("success_once", "success_final", "mean_return")


def _sim2sim_policies(pro: Policy, adv: Policy | None, adv_det: bool):
    """The NumPy exports of protagonist and adversary (None where absent or where it cannot be sampled and
    sampling is asked for), with notes on what is skipped."""
    from advjax.policy import load_policy

    pro_npz = export_path(pro, "protagonist")
    if pro_npz is None:
        print(f"note: {pro.source} has no policy_protagonist.npz export; no sim-to-sim", file=sys.stderr)
        return None, None, None
    adv_npz = export_path(adv, "adversary") if adv is not None else None
    if adv_npz is not None and not (adv.can_sample or adv_det):
        adv_npz = None
    return pro_npz, load_policy(pro_npz), (load_policy(adv_npz) if adv_npz else None)


def run_robel(args, pro: Policy, adv: Policy | None, res: dict, sources, alphas) -> dict | None:
    """--sim2sim robel: each Table I cell (source, alpha) of this protagonist on ROBEL 0.1.2's own model in
    MuJoCo C (its meshes, contacts and settings; the env's task logic), next to the cell's MJX evaluation.
    zero (no disturbance, deterministic reset and policy) is one trajectory: run once and repeated."""
    from advjax.deploy.task import Disturbance
    from advjax.sim2sim import mujoco_c_episodes

    adv_det = bool(args.deterministic_adversary)
    pro_npz, policy, adversary = _sim2sim_policies(pro, adv, adv_det)
    if policy is None:
        return None
    out = {"model": "robel", "episodes": args.sim2sim_episodes, "mjx_episodes": args.episodes,
           "mjx_physics": pro.physics, "seed": args.seed, "policy": pro_npz, "adversary_deterministic": adv_det,
           "alphas": [float(a) for a in alphas]}
    for source in sources:
        if source == "adversary" and adversary is None:
            print(f"note: --sim2sim robel skips the adversary of {pro.source} (no usable export)", file=sys.stderr)
            continue
        c_source = {"zero": "none"}.get(source, source)
        cells = [0.0] if source == "zero" else alphas
        runs = [mujoco_c_episodes(policy, Disturbance(c_source, a, adversary, np.random.default_rng(args.seed),
                                                      deterministic=adv_det),
                                  1 if source == "zero" else args.sim2sim_episodes, model="robel")
                for a in cells]
        runs = runs * len(alphas) if source == "zero" else runs
        out[source] = {m: {"robel": [r[m] for r in runs], "mjx": list(res[source][m if m != "mean_return" else
                                                                                   "return"])}
                       for m in ROBEL_METRICS}
    out["mean_abs_diff"] = robel_gap(out)
    return out


def robel_gap(entry: dict, metric: str = "success_once") -> float | None:
    """Mean |ROBEL - MJX| over the disturbed cells (noise and adversary at alpha > 0), in success points."""
    gaps = [abs(r - m) for source in ("random", "adversary") if source in entry
            for a, r, m in zip(entry["alphas"], entry[source][metric]["robel"], entry[source][metric]["mjx"])
            if a > 0]
    return float(100 * np.mean(gaps)) if gaps else None


def format_robel(entry: dict, metric: str = "success_once") -> str:
    """A Markdown table: per source and alpha, ROBEL's model next to the MJX evaluation."""
    from advjax.evaluation import cell_format

    alphas, fmt = entry["alphas"], cell_format(metric)
    lines = [f"| ROBEL's model (MuJoCo C, {entry['episodes']} ep.) vs MJX ({entry['mjx_physics']}, "
             f"{entry['mjx_episodes']} ep.) {metric} | " + " | ".join(f"alpha={a:g}" for a in alphas) + " |",
             "|---|" + "---|" * len(alphas)]
    for source in ("zero", "random", "adversary"):
        if source in entry:
            d = entry[source][metric]
            note = " (one trajectory)" if source == "zero" else ""
            lines.append(f"| {source}{note} | " + " | ".join(f"ROBEL {fmt(c)} / MJX {fmt(m)}"
                                                             for c, m in zip(d["robel"], d["mjx"])) + " |")
    if entry.get("mean_abs_diff") is not None:
        lines.append(f"\nmean |ROBEL - MJX| over the disturbed cells: {entry['mean_abs_diff']:.1f} points")
    return "\n".join(lines)


def format_sim2sim_entry(entry: dict) -> str:
    return format_robel(entry) if entry.get("model") == "robel" else format_sim2sim(entry)


def format_sim2sim(entry: dict, metric: str = "success_once") -> str:
    """A Markdown table: per source and alpha, the MuJoCo C and MJX numbers side by side."""
    alphas = entry["alphas"]
    lines = [f"| MuJoCo C ({entry['physics']}) vs MJX ({entry['mjx_physics']}) {metric}, "
             f"{entry['episodes']} episodes | " + " | ".join(f"alpha={a:g}" for a in alphas) + " |",
             "|---|" + "---|" * len(alphas)]
    from advjax.evaluation import cell_format

    fmt = cell_format(metric)
    for source in ("zero", "random", "adversary"):
        if source in entry:
            d = entry[source][metric]
            lines.append(f"| {source} | " + " | ".join(f"C {fmt(c)} / MJX {fmt(m)}"
                                                        for c, m in zip(d["mujoco_c"], d["mjx"])) + " |")
    return "\n".join(lines)


def two_arm_entry(res: dict, at_one) -> dict:
    """Fig. 6's numbers of one DoubleArmPick policy: each source at alpha 1 (from the table when it has
    alpha 1, else from `at_one()`, an evaluation at alpha 1 alone)."""
    src = res if TWO_ARM_ALPHA in res["alphas"] else at_one()
    i = src["alphas"].index(TWO_ARM_ALPHA)
    out = {k: res[k] for k in ("run", "task", "algo", "adversary_from", "env_steps")}
    out.update(alpha=TWO_ARM_ALPHA, episodes=0)
    for source in TWO_ARM_NAMES:
        if source in src:
            out[source] = {k: (v[i] if isinstance(v, list) else v) for k, v in src[source].items()}
            out["episodes"] = src[source]["episodes"]
    return out


def format_two_arm(entries: list) -> str:
    """A Markdown table: one row per policy, one column per condition (success_once, success_final)."""
    conds = [s for s in TWO_ARM_NAMES if any(s in e for e in entries)]
    lines = [f"| DoubleArmPick at alpha {TWO_ARM_ALPHA:g}, success once / final | "
             + " | ".join(TWO_ARM_NAMES[s] for s in conds) + " |", "|---|" + "---|" * len(conds)]
    for e in entries:
        cells = [f"{100 * e[s]['success_once']:.0f}% / {100 * e[s]['success_final']:.0f}%" if s in e else "-"
                 for s in conds]
        lines.append(f"| {e['algo']} {short_name(e['run'])} ({e['episodes']} episodes) | " + " | ".join(cells) + " |")
    return "\n".join(lines)


def parse_size(text: str) -> tuple[int, int]:
    try:
        w, h = (int(x) for x in text.lower().split("x"))
    except ValueError:
        raise UsageError(f"--video-size must be WIDTHxHEIGHT, e.g. 320x240, got {text!r}") from None
    if not (16 <= w <= 4096 and 16 <= h <= 4096):
        raise UsageError(f"--video-size must be between 16x16 and 4096x4096, got {text!r}")
    return w, h


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0], epilog=__doc__.split("\n\n", 1)[1],
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("runs", nargs="+", help="run directories made by train.py, or exported policy_*.npz files")
    p.add_argument("--adversary-from", default=None,
                   help="run (or policy_adversary.npz) whose adversary attacks every protagonist "
                        "(default: each Adv-SAC run's own)")
    p.add_argument("--alphas", default="0,0.5,0.8,1.0", help="comma-separated amplitudes (default Table I's)")
    p.add_argument("--sources", default="zero,random,adversary", help="disturbance sources to evaluate")
    p.add_argument("--episodes", type=int, default=100, help="episodes per condition (default 100)")
    p.add_argument("--seed", type=int, default=0, help="evaluation key (the same for every policy)")
    p.add_argument("--deterministic-adversary", action="store_true",
                   help="the adversary acts with tanh(mean) instead of sampling its policy")
    p.add_argument("--sweep", action="store_true",
                   help="also sweep alpha from 0 to --sweep-max (one vmapped call per source) and plot Fig. 4")
    p.add_argument("--sweep-max", type=float, default=1.4, help="largest alpha of the sweep (default 1.4)")
    p.add_argument("--sweep-step", type=float, default=0.1, help="alpha step of the sweep (default 0.1)")
    p.add_argument("--valve-alpha", type=float, default=None, metavar="ALPHA",
                   help="also record the valve angle against time at this alpha and plot Fig. 5")
    p.add_argument("--mismatch", action="store_true",
                   help="also scale each task parameter (damping, friction, gain, mass...) by 0.5..2 and the first "
                        "two jointly, one vmapped call per grid (model-mismatch table and heat map)")
    p.add_argument("--mismatch-source", default="zero", help="disturbance during the mismatch grid (default zero)")
    p.add_argument("--mismatch-alpha", type=float, default=0.0, help="its amplitude (default 0)")
    p.add_argument("--out", default=None,
                   help="write the Table I results as JSON here (a .md table, sweep.json, valve_angle.json "
                        "and PNG figures beside it; two_arm.json and fig6_two_arm.png for DoubleArmPick policies)")
    p.add_argument("--video", default=None, metavar="DIR",
                   help="also write rollout videos of each policy per evaluated source (zero at alpha 0, the others "
                        "at --video-alpha) to DIR: <algo>_<run>_<source>_a<alpha>_ep<i>.<format>")
    p.add_argument("--video-episodes", type=int, default=2, help="episodes per video condition (default 2)")
    p.add_argument("--video-alpha", type=float, default=None,
                   help="amplitude of the videos' disturbances (default 0.8; 1.0 for DoubleArmPick)")
    p.add_argument("--video-format", default="gif", help="gif (Pillow) or mp4 (needs ffmpeg; default gif)")
    p.add_argument("--video-size", default="320x240", help="video frame WIDTHxHEIGHT (default 320x240)")
    p.add_argument("--sim2sim", nargs="?", const="advjax", default=None, choices=("advjax", "robel"),
                   help="DClawTurnFixed: also run each protagonist export in plain MuJoCo C next to MJX per source "
                        "and alpha (a 'sim2sim' entry per policy in the JSON, a table in the .md). 'advjax' (the "
                        "default value): advjax's own model under --sim2sim-physics, both engines stepping the "
                        "same disturbance; 'robel': ROBEL 0.1.2's original model and settings (fetch it once with "
                        "`python -m envs.robel`), every Table I cell next to the MJX evaluation's")
    p.add_argument("--sim2sim-episodes", type=int, default=None,
                   help="episodes per sim-to-sim condition (default 20; --sim2sim robel: --episodes)")
    p.add_argument("--sim2sim-physics", default="faithful",
                   help="physics profile of the MuJoCo C side (default faithful; MJX uses the policy's own)")
    p.add_argument("--exploit", action="store_true",
                   help="also train fresh adversaries from scratch against each frozen protagonist (--exploit-seeds "
                        "per alpha, all vmapped) and report its success under them (exploitability)")
    p.add_argument("--exploit-alphas", default=None, help="amplitudes of the fresh adversaries (default: the "
                                                          "non-zero --alphas)")
    p.add_argument("--exploit-seeds", type=int, default=3, help="fresh adversaries per alpha (default 3)")
    p.add_argument("--exploit-iterations", type=int, default=8, help="adversary phases of each (default 8)")
    p.add_argument("--exploit-envs", type=int, default=32, help="envs per adversary rollout (default 32)")
    p.add_argument("--exploit-updates", type=int, default=64, help="adversary updates per rollout (default 64)")
    p.add_argument("--exploit-batch", type=int, default=256, help="adversary batch size (default 256)")
    p.add_argument("--exploit-hidden", default="256,256", help="adversary layer widths (default 256,256)")
    p.add_argument("--no-compile-cache", action="store_true", help=NO_CACHE_HELP)
    args = p.parse_args(argv)
    compile_cache.configure(enabled=not args.no_compile_cache)
    try:
        from advjax import disturbance
        from advjax.evaluation import (aggregate_seeds, evaluate_policies, format_seed_table, format_table,
                                       make_evaluator)
        from advjax.exploit import format_exploit_table

        alphas = parse_floats(args.alphas, "--alphas")
        if any(a < 0 or a != a for a in alphas):
            raise UsageError(f"--alphas must be >= 0, got {args.alphas}")
        sources = [s.strip() for s in args.sources.split(",") if s.strip()]
        for s in sources:
            if s not in disturbance.SOURCES:
                raise UsageError(f"unknown condition {s!r}; choose from {', '.join(disturbance.SOURCES)}")
        if args.episodes < 1:
            raise UsageError("--episodes must be >= 1")
        sweep_alphas = []
        if args.sweep:
            if not (args.sweep_step > 0 and 0 <= args.sweep_max < 100):
                raise UsageError("--sweep-step must be > 0 and --sweep-max in [0, 100)")
            n = int(round(args.sweep_max / args.sweep_step)) + 1
            sweep_alphas = [round(i * args.sweep_step, 6) for i in range(n)]
        if args.mismatch and args.mismatch_source not in disturbance.SOURCES:
            raise UsageError(f"unknown condition {args.mismatch_source!r} for --mismatch-source")
        if not (args.mismatch_alpha >= 0):
            raise UsageError(f"--mismatch-alpha must be >= 0, got {args.mismatch_alpha}")
        if args.valve_alpha is not None and not (args.valve_alpha >= 0):
            raise UsageError(f"--valve-alpha must be >= 0, got {args.valve_alpha}")
        if args.video_episodes < 1:
            raise UsageError(f"--video-episodes must be >= 1, got {args.video_episodes}")
        if args.video_alpha is not None and not (0 <= args.video_alpha < 100):
            raise UsageError(f"--video-alpha must be >= 0, got {args.video_alpha}")
        args.video_format = args.video_format.lstrip(".").lower()
        if args.video_format not in VIDEO_FORMATS:
            raise UsageError(f"unknown --video-format {args.video_format!r}; choose from {', '.join(VIDEO_FORMATS)}")
        if args.video and args.video_format == "mp4":
            import shutil

            if shutil.which("ffmpeg") is None:
                raise UsageError("--video-format mp4 needs an ffmpeg binary on PATH and none was found; use gif")
        args.video_size = parse_size(args.video_size)
        if args.sim2sim_episodes is None:
            args.sim2sim_episodes = args.episodes if args.sim2sim == "robel" else 20
        if args.sim2sim_episodes < 1:
            raise UsageError(f"--sim2sim-episodes must be >= 1, got {args.sim2sim_episodes}")
        if args.sim2sim == "robel":
            from envs import robel

            try:
                robel.reference()
            except robel.MissingReference as e:
                raise UsageError(f"--sim2sim robel: {e}") from None
        from envs.dclaw import PROFILES as DCLAW_PROFILES

        if args.sim2sim_physics not in DCLAW_PROFILES:
            raise UsageError(f"--sim2sim-physics {args.sim2sim_physics!r} is not a physics profile; choose from "
                             f"{', '.join(DCLAW_PROFILES)}")
        exploit_budget = exploit_alphas = None
        if args.exploit:
            from advjax.exploit import ExploitBudget

            if args.exploit_seeds < 1:
                raise UsageError(f"--exploit-seeds must be >= 1, got {args.exploit_seeds}")
            exploit_alphas = (parse_floats(args.exploit_alphas, "--exploit-alphas") if args.exploit_alphas
                              else [a for a in alphas if a > 0])
            if not exploit_alphas or any(not (0 <= a < 100) for a in exploit_alphas):
                raise UsageError("--exploit needs amplitudes >= 0 (--exploit-alphas, or non-zero --alphas)")
            try:
                hidden = tuple(int(x) for x in args.exploit_hidden.split(","))
                exploit_budget = ExploitBudget(iterations=args.exploit_iterations, num_envs=args.exploit_envs,
                                               updates_per_rollout=args.exploit_updates,
                                               batch_size=args.exploit_batch, hidden=hidden)
            except ValueError as e:
                raise UsageError(f"bad --exploit-* setting: {e}") from None
        import envs

        shared_adv = None
        if args.adversary_from:
            shared_adv = load(args.adversary_from)
            shared_adv = shared_adv.adversary or shared_adv
        results, sweeps, valves, mismatches, two_arms, videos, labels = [], [], [], [], [], [], set()
        # Shared by the policies of one evaluation config (population members): compiled once.
        made_envs, evaluators, exploiters = {}, {}, {}
        policies = [pol for path in args.runs for pol in load_all(path)]
        for pro in policies:
            path = pro.source
            adv = shared_adv or pro.adversary
            if adv is not None and adv.task != pro.task:
                raise UsageError(f"the adversary is a {adv.task} policy but {path} is {pro.task}")
            run_sources = list(sources)
            if "adversary" in run_sources and adv is None:
                print(f"note: {path} has no trained adversary (pass --adversary-from); skipping that source",
                      file=sys.stderr)
                run_sources.remove("adversary")
            stats = pair_stats(pro, adv)
            cfg = evaluation_config(pro, adv, stats)
            if (cfg.task, cfg.physics) not in made_envs:
                made_envs[cfg.task, cfg.physics] = envs.make(
                    cfg.task, **({"physics": cfg.physics} if cfg.task != "PointReach" else {}))
            env = made_envs[cfg.task, cfg.physics]
            adv_det = args.deterministic_adversary or (adv is not None and not adv.can_sample)
            if adv is not None and not adv.can_sample and not args.deterministic_adversary:
                print(f"note: {adv.source} has no log-std head; its adversary acts deterministically",
                      file=sys.stderr)
            # alpha is the evaluator's argument, not part of it: members trained at other alphas share it
            ev_key = (dataclasses.replace(cfg, alpha=0.0), adv_det)
            if ev_key not in evaluators:
                evaluators[ev_key] = make_evaluator(env, cfg, args.episodes, adversary_deterministic=adv_det)
            ev = evaluators[ev_key]
            adv_params = adv.actor_params if adv else pro.actor_params
            res = evaluate_policies(ev, pro.actor_params, adv_params, stats, alphas, run_sources,
                                    args.seed)
            res.update(run=path, task=cfg.task, algo=cfg.algo, train_alpha=cfg.alpha, adversary_deterministic=adv_det,
                       adversary_from=adv.source if adv else None, env_steps=pro.env_steps, seed=pro.seed)
            results.append(res)
            extra = dict(run=path, algo=cfg.algo, adversary_from=res["adversary_from"], task=cfg.task,
                         train_alpha=cfg.alpha, env_steps=pro.env_steps, seed=pro.seed)
            if sweep_alphas:
                sweep_sources = [x for x in run_sources if x != "zero"]
                sweeps.append({**extra, **evaluate_policies(ev, pro.actor_params, adv_params, stats,
                                                            sweep_alphas, sweep_sources, args.seed)})
            if args.mismatch:
                from advjax.evaluation import make_mismatch_evaluator, mismatch_grid

                source = args.mismatch_source
                if source == "adversary" and adv is None:
                    raise UsageError(f"--mismatch-source adversary needs an adversary for {path}")
                mev = make_mismatch_evaluator(env, cfg, args.episodes, adversary_deterministic=adv_det)
                mismatches.append({**extra, **mismatch_grid(mev, env, pro.actor_params, adv_params,
                                                            stats, args.mismatch_alpha, source,
                                                            seed=args.seed)})
            if args.valve_alpha is not None:
                valves.append({**extra, **evaluate_policies(ev, pro.actor_params, adv_params, stats,
                                                            [args.valve_alpha], run_sources, args.seed,
                                                            traces=True)})
            names = TWO_ARM_NAMES if cfg.task == TWO_ARM_TASK else None
            if cfg.task == TWO_ARM_TASK:
                two_arms.append(two_arm_entry(res, lambda: evaluate_policies(
                    ev, pro.actor_params, adv_params, stats, [TWO_ARM_ALPHA], run_sources, args.seed)))
            if args.sim2sim:
                if cfg.task == SIM2SIM_TASK:
                    entry = (run_robel(args, pro, adv, res, run_sources, alphas) if args.sim2sim == "robel"
                             else run_sim2sim(args, pro, adv, run_sources, alphas))
                    if entry is not None:
                        res["sim2sim"] = entry
                else:
                    print(f"note: sim-to-sim covers {SIM2SIM_TASK} only; {path} is {cfg.task}", file=sys.stderr)
            if args.exploit:
                from advjax.exploit import Exploiter

                x_key = ev_key[0]  # fresh adversaries sample and act greedily whatever --deterministic-adversary
                if x_key not in exploiters:
                    try:
                        exploiters[x_key] = Exploiter(env, cfg, exploit_budget, args.episodes)
                    except ValueError as e:
                        raise UsageError(f"--exploit: {path}: {e}") from None
                res["exploit"] = exploiters[x_key](pro.actor_params, exploit_alphas, list(range(args.exploit_seeds)),
                                                    eval_seed=args.seed, log=print)
            if args.video:
                written = write_videos(args, env, cfg, pro, adv_params, stats, run_sources, adv_det, labels)
                videos.extend(written)
                for v in written:
                    print(f"wrote {v}")
            trained = f"trained alpha {cfg.alpha}" if cfg.algo == "adv-sac" else "no disturbance in training"
            if cfg.algo == "adv-sac" and cfg.disturbance_mode == "external":
                trained = "trained against the second robot at alpha 1"
            print(f"## {path} ({cfg.algo}, {trained}, {pro.env_steps:,} env steps)")
            for table in success_tables(res, names):
                print(table)
            print(format_table(res, "return", names))
            if "sim2sim" in res:
                print(format_sim2sim_entry(res["sim2sim"]))
            if "exploit" in res:
                print(format_exploit_table(res["exploit"], cfg.algo))
            seed_groups = aggregate_seeds(results)
            if args.out:  # after every policy: an evaluation cut short keeps the policies it finished
                write_tables(args.out, results, seed_groups, two_arms)
        for group in seed_groups:
            print(f"## mean and spread over seeds {group['seeds']}")
            print(format_seed_table(group, "success_once"))
        if two_arms:
            print(format_two_arm(two_arms))
        if args.out:  # the tables were written after the last policy
            out_dir = os.path.dirname(os.path.abspath(args.out))
            write_figures(out_dir, sweeps, valves, mismatches, two_arms)
    except UsageError as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    except (ValueError, FloatingPointError) as e:
        print(f"error: {e}", file=sys.stderr)
        return 1
    return 0


if __name__ == "__main__":
    sys.exit(main())
