"""Trained policies for evaluation: loaded from run directories, population runs or policy exports, and the
TrainConfig and observation statistics that evaluate a protagonist against an adversary.
"""

from __future__ import annotations

import dataclasses
import json
import os

import jax
import numpy as np

import envs  # noqa: F401  (loads MJX quietly, before brax imports it: see advjax/__init__.py)
from brax.training.acme.running_statistics import NestedMeanStd

from advjax.io import checkpoint
from advjax.errors import DataError, InputError
from advjax.config import SACConfig, TrainConfig
from advjax.training.players import Lineup
from advjax.io.policy import actor_params_from_export, load_policy
from advjax.training.population import member_name
from advjax.training.trainer import make_trainer
from advjax.types import Algo, ObsStats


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
    role: str = "protagonist"  # "protagonist" or "adversary" (an export's header; a run's own adversary)


def make_env(task: str, physics: str):
    """The env of `task` under the physics profile `physics` (where the task has profiles)."""
    return envs.make_run_env(task, physics)


def task_of(path: str) -> str | None:
    """The task of a run directory (its config.json) or of an export (its header), read without JAX; None
    where neither can be read (load() then says what is wrong)."""
    try:
        if path.endswith(".npz"):
            return load_policy(path).meta.get("task")
        with open(os.path.join(path, "config.json")) as f:
            saved = json.load(f)
        return saved.get("config", saved).get("task")
    except (OSError, ValueError, DataError, AttributeError):
        return None


def load(path: str) -> Policy:
    """A run directory (its latest checkpoint) or an exported `policy_*.npz`."""
    if path.endswith(".npz"):
        return _load_export(path)
    if not os.path.isdir(path):
        raise InputError(f"{path} is a file, not a run directory or a policy_*.npz export" if os.path.exists(path)
                         else f"run directory {path} does not exist")
    cfg, options = checkpoint.read_config(path)
    template = jax.jit(make_trainer(make_env(cfg.task, cfg.physics), cfg).init)(jax.random.key(cfg.seed))
    ckpts = checkpoint.Checkpoints(path, include_buffer=options.get("save_buffer", True), config=cfg)
    if ckpts.latest_step() is None:
        raise InputError(f"{path} has no checkpoint yet; train it (train.py --resume {path}) or pass its exports")
    try:
        ts = ckpts.restore(template)
    except ValueError as e:  # a damaged checkpoint: exit 1
        raise DataError(f"{path}: {e}") from None
    stats = lambda s: NestedMeanStd(mean=s.mean, std=s.std) if cfg.normalize_obs else None  # noqa: E731
    common = (cfg.task, cfg.physics, cfg.algo, cfg.alpha, cfg.disturbance_mode)
    pro = Policy(path, *common, cfg.protagonist.hidden, ts.pro.actor_params, stats(ts.obs_stats.pro),
                 int(ts.env_steps), seed=cfg.seed)
    if cfg.algo == Algo.ADV_SAC:
        pro.adversary = Policy(path, *common, cfg.adversary.hidden, ts.adv.actor_params, stats(ts.obs_stats.adv),
                               int(ts.env_steps), seed=cfg.seed, role="adversary")
    return pro


def _load_export(path: str) -> Policy:
    if not os.path.isfile(path):
        raise InputError(f"policy export {path} does not exist")
    pol = load_policy(path)
    m = pol.meta
    stats = None
    if np.any(pol.obs_mean != 0) or np.any(pol.obs_std != 1):
        stats = NestedMeanStd(mean=pol.obs_mean, std=pol.obs_std)
    return Policy(path, m["task"], m["physics"], m["algo"], m["alpha"], m["disturbance_mode"],
                  tuple(k.shape[1] for k, _ in pol.hidden), actor_params_from_export(pol), stats,
                  m.get("env_steps", -1), can_sample=pol.log_std_head is not None, seed=m.get("seed"),
                  role=m.get("role", "protagonist"))


def load_adversary(path: str) -> Policy:
    """The adversary of `path`: an Adv-SAC run's own or an exported policy_adversary.npz; a InputError for a
    protagonist export or a run without an adversary."""
    pol = load(path)
    if pol.role == "adversary":
        return pol
    if pol.adversary is None:
        what = "a protagonist export" if path.endswith(".npz") else f"a {pol.algo} run with no adversary"
        raise InputError(f"--adversary-from {path} is {what}; give an Adv-SAC run or its policy_adversary.npz")
    return pol.adversary


def load_all(path: str) -> list:
    """The policies of `path`: one for a run directory or export, every member's for a population run (from
    the members' exports, each protagonist with its own adversary)."""
    if not (os.path.isdir(path) and os.path.isfile(os.path.join(path, "config.json"))):
        return [load(path)]
    _, options = checkpoint.read_config(path)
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
        pro = load_exports(d, f"population member {d} has no policy export; let the run finish a chunk, or "
                              f"rebuild it from the checkpoint: python train.py --resume {path}")
        pro.seed = seed
        policies.append(pro)
    return policies


def load_exports(d: str, missing: str) -> Policy:
    """The protagonist exported in directory d, with the adversary exported beside it if there is one
    (`missing`: the error when there is no protagonist)."""
    pro_npz, adv_npz = (os.path.join(d, f"policy_{r}.npz") for r in ("protagonist", "adversary"))
    if not os.path.isfile(pro_npz):
        raise InputError(missing)
    pro = load(pro_npz)
    if os.path.isfile(adv_npz):
        pro.adversary = load(adv_npz)
    return pro


def pair_stats(pro: Policy, adv: Policy | None) -> ObsStats | None:
    """The evaluator's ObsStats for `pro` against `adv` (None when neither normalises its observations)."""
    pro_s = pro.obs_mean_std
    adv_s = adv.obs_mean_std if adv is not None else pro_s  # without an adversary the slot is unused
    if pro_s is None and adv_s is None:
        return None
    if pro_s is None or adv_s is None:
        raise InputError(f"{pro.source} and its adversary {adv.source} differ in observation normalisation (one "
                         "was trained with normalize_obs, the other not); pair policies trained alike")
    return ObsStats(pro=pro_s, adv=adv_s)


def lineup(pro: Policy, adv: Policy | None, stats) -> Lineup:
    """What evaluating `pro` against `adv` takes of their networks; `stats` is their pair_stats."""
    return Lineup(mode=pro.disturbance_mode, normalize_obs=stats is not None, protagonist=SACConfig(hidden=pro.hidden),
                  adversary=SACConfig(hidden=adv.hidden if adv else pro.hidden))


def attack_config(pro: Policy, normalize_obs: bool) -> TrainConfig:
    """The TrainConfig of `pro`'s run as far as an export tells it: what fresh adversaries (advjax.evaluation.exploit) are
    trained from."""
    return TrainConfig(task=pro.task, physics=pro.physics, algo=pro.algo, alpha=0.0,  # alphas: the exploiter's input
                       disturbance_mode=pro.disturbance_mode, normalize_obs=normalize_obs,
                       protagonist=SACConfig(hidden=pro.hidden), adversary=SACConfig(hidden=pro.hidden))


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
