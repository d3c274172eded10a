"""The reports of evaluate.py, one function per kind, each returning its JSON-able entry: Table I, the alpha
sweep (Fig. 4), the valve angle against time (Fig. 5), the model-mismatch grid, the two-arm pick (Fig. 6),
sim-to-sim (advjax's model or ROBEL's in MuJoCo C next to MJX), exploitability, and rollout videos.

A report evaluates one `Pairing`: a protagonist, the adversary that attacks it, and the env, config and
observation statistics of the two. `Compiled` builds each env, evaluator and exploiter once for all the
pairings it fits.
"""

from __future__ import annotations

import dataclasses
import math
import sys

import numpy as np

from advjax.evaluation import sim2sim as sim2sim_lib
from advjax.evaluation import video
from advjax.training.disturbance import Disturbance
from advjax.evaluation.evaluators import (CellEvaluator, evaluate_policies, make_cell_evaluator, make_mismatch_evaluator, mismatch_grid)
from advjax.evaluation.exploit import ExploitBudget, Exploiter
from advjax.evaluation.plots import TWO_ARM_CONDITIONS
from advjax.io.policy import load_policy
from advjax.training.players import Lineup
from advjax.errors import InputError
from advjax.io.runs import Policy, attack_config, export_path, lineup, make_env, pair_stats, short_name
from advjax.types import ObsStats, Source

TWO_ARM_TASK = "DoubleArmPick"  # Fig. 6: the second robot as trained adversary, random robot, locked robot
# Fig. 6's amplitude of the second robot's action: the paper's test scripts scale it by 0.2 (their
# `test_ad_factor`: the random robot moves by 0.2 U(-1, 1) a step, the adversary by 0.2 of its mean action);
# at 1, a random robot drives the other robot's features far outside what a policy trained against a locked
# robot saw (benchmarks/RESULTS.md).
TWO_ARM_ALPHA = 0.2
TWO_ARM_NAMES = dict(TWO_ARM_CONDITIONS)  # source -> condition name, in Fig. 6's order
SIM2SIM_TASK = "DClawTurnFixed"
SIM2SIM_METRICS = ("success_once", "success_final", "mean_return")  # per engine, source and alpha
VIDEO_ALPHA = 0.8  # the videos' disturbance amplitude where none is given (TWO_ARM_ALPHA for the two-arm task)


@dataclasses.dataclass(frozen=True)
class Pairing:
    """A protagonist, the adversary that attacks it, and what evaluating the two takes."""

    pro: Policy
    adv: Policy | None  # None: no adversary (the adversary source is then not evaluated)
    lineup: Lineup  # runs.lineup(pro, adv, stats): the two players' networks and the disturbance mode
    env: object
    stats: ObsStats | None  # pair_stats(pro, adv)
    adversary_deterministic: bool  # asked for, or forced by an adversary export without a log-std head
    sources: tuple  # the disturbance sources to evaluate, in order

    @property
    def adv_params(self):
        """The adversary's actor; without an adversary the protagonist's fills the (unused) slot."""
        return self.adv.actor_params if self.adv is not None else self.pro.actor_params

    def meta(self) -> dict:
        """The fields that head each figure entry (sweep, valve angle, mismatch) of this pairing."""
        return dict(run=self.pro.source, algo=self.pro.algo, adversary_from=self.adv.source if self.adv else None,
                    task=self.pro.task, train_alpha=self.pro.train_alpha, env_steps=self.pro.env_steps,
                    seed=self.pro.seed)


class Compiled:
    """Envs, evaluators and exploiters, each built once and shared by the pairings of one evaluation config
    (the members of a population): alpha is the evaluator's argument, not part of it."""

    def __init__(self, episodes: int, workers: int = 1):
        self.episodes, self.workers = episodes, workers  # workers: cells evaluated at once (CellEvaluator)
        self._envs, self._evaluators, self._exploiters = {}, {}, {}

    def env(self, task: str, physics: str):
        if (task, physics) not in self._envs:
            self._envs[task, physics] = make_env(task, physics)
        return self._envs[task, physics]

    def evaluator(self, p: Pairing):
        """The pairing's CellEvaluator: one compiled program for every cell of its tables."""
        key = (p.pro.task, p.pro.physics, p.lineup, p.adversary_deterministic)
        if key not in self._evaluators:
            self._evaluators[key] = make_cell_evaluator(p.env, p.lineup, self.episodes,
                                                        adversary_deterministic=p.adversary_deterministic,
                                                        workers=self.workers)
        return self._evaluators[key]

    def exploiter(self, p: Pairing, budget: ExploitBudget) -> Exploiter:
        # fresh adversaries sample, whatever the pairing's adversary; the members' alphas are the exploiter's input
        cfg = attack_config(p.pro, p.lineup.normalize_obs)
        if cfg not in self._exploiters:
            try:
                self._exploiters[cfg] = Exploiter(p.env, cfg, budget, self.episodes)
            except ValueError as e:
                raise InputError(f"--exploit: {p.pro.source}: {e}") from None
        return self._exploiters[cfg]


def pair(pro: Policy, adv: Policy | None, sources, deterministic_adversary: bool, compiled: Compiled) -> Pairing:
    """`pro` against `adv`, under `sources` less the adversary where there is none (with a note on stderr)."""
    if adv is not None and adv.task != pro.task:
        raise InputError(f"the adversary is a {adv.task} policy but {pro.source} is {pro.task}")
    sources = list(sources)
    if Source.ADVERSARY in sources and adv is None:
        print(f"note: {pro.source} has no trained adversary (pass --adversary-from); skipping that source",
              file=sys.stderr)
        sources.remove(Source.ADVERSARY)
    stats = pair_stats(pro, adv)
    env = compiled.env(pro.task, pro.physics)
    adv_det = deterministic_adversary or (adv is not None and not adv.can_sample)
    if adv is not None and not adv.can_sample and not deterministic_adversary:
        print(f"note: {adv.source} has no log-std head; its adversary acts deterministically", file=sys.stderr)
    return Pairing(pro, adv, lineup(pro, adv, stats), env, stats, adv_det, tuple(sources))


def _evaluate(ev, p: Pairing, alphas, sources, seed: int, traces: bool = False, progress=None) -> dict:
    if isinstance(ev, CellEvaluator):  # its adversary slot is computed in every cell: None where there is none
        adv = p.adv.actor_params if p.adv is not None else None
        return evaluate_policies(ev, p.pro.actor_params, adv, p.stats, alphas, list(sources), seed, traces=traces,
                                 progress=progress)
    return evaluate_policies(ev, p.pro.actor_params, p.adv_params, p.stats, alphas, list(sources), seed,
                             traces=traces)


# ---- the reports -------------------------------------------------------------------------------------------
def table(ev, p: Pairing, alphas, seed: int, progress=None) -> dict:
    """Table I: per source and alpha, the means over episodes, with what was evaluated. `progress`: see
    advjax.evaluation.evaluators.CellEvaluator.run_cells."""
    res = _evaluate(ev, p, alphas, p.sources, seed, progress=progress)
    res.update(run=p.pro.source, task=p.pro.task, algo=p.pro.algo, train_alpha=p.pro.train_alpha,
               adversary_deterministic=p.adversary_deterministic, adversary_from=p.adv.source if p.adv else None,
               env_steps=p.pro.env_steps, seed=p.pro.seed,
               deterministic_reset=bool(getattr(p.env, "deterministic_reset", False)))
    return res


def alpha_sweep(ev, p: Pairing, alphas, seed: int, progress=None) -> dict:
    """Fig. 4: the disturbed sources (not zero) over the sweep's amplitudes."""
    return {**p.meta(), **_evaluate(ev, p, alphas, [s for s in p.sources if s != Source.ZERO], seed,
                                    progress=progress)}


def sweep_alphas(sweep_max: float, step: float) -> list:
    """0, step, 2 step, ... up to sweep_max, never past it (rounded to 6 decimals, so that 0.1 steps stay 0.1
    apart; the 1e-9 keeps a max that is a multiple of the step, such as 1.4 / 0.1, in)."""
    return [round(i * step, 6) for i in range(int(math.floor(sweep_max / step + 1e-9)) + 1)]


def valve_curves(ev, p: Pairing, alpha: float, seed: int) -> dict:
    """Fig. 5: per source at `alpha`, the valve angle's per-step mean, std, min and max over episodes."""
    return {**p.meta(), **_evaluate(ev, p, [alpha], p.sources, seed, traces=True)}


def mismatch(p: Pairing, episodes: int, alpha: float, source: str, seed: int) -> dict:
    """The model-mismatch grid: each task parameter scaled, and the first two jointly, under `source` at
    `alpha`."""
    if source == Source.ADVERSARY and p.adv is None:
        raise InputError(f"--mismatch-source adversary needs an adversary for {p.pro.source}")
    mev = make_mismatch_evaluator(p.env, p.lineup, episodes, adversary_deterministic=p.adversary_deterministic)
    return {**p.meta(), **mismatch_grid(mev, p.env, p.pro.actor_params, p.adv_params, p.stats, alpha, source,
                                        seed=seed)}


def two_arm(res: dict, ev, p: Pairing, seed: int, alpha: float = TWO_ARM_ALPHA) -> dict:
    """Fig. 6 of a DoubleArmPick pairing: each source at `alpha`, from its Table I `res` where that has
    `alpha`, else evaluated at `alpha` alone."""
    return two_arm_entry(res, lambda: _evaluate(ev, p, [alpha], p.sources, seed), alpha)


def two_arm_entry(res: dict, at_alpha, alpha: float = TWO_ARM_ALPHA) -> dict:
    """Fig. 6's numbers of one DoubleArmPick policy: each source at `alpha` (from the table when it has
    `alpha`, else from `at_alpha()`, an evaluation at `alpha` alone)."""
    src = res if alpha in res["alphas"] else at_alpha()
    i = src["alphas"].index(alpha)
    out = {k: res[k] for k in ("run", "task", "algo", "adversary_from", "env_steps", "seed") if k in res}
    out.update(alpha=float(alpha), episodes=0)
    for source in TWO_ARM_NAMES:
        if source in src:
            out[source] = {k: (v[i] if isinstance(v, list) else v) for k, v in src[source].items()}
            out["episodes"] = src[source]["episodes"]
    return out


def sim2sim(pro: Policy, adv: Policy | None, sources, alphas, *, episodes: int, physics: str, seed: int,
            deterministic_adversary: bool) -> dict | None:
    """The protagonist's export in MuJoCo C (`physics`) and MJX (its training physics), same disturbance and
    seed, per source and alpha (None without an export). zero does not depend on alpha: run once, repeated."""
    pro_npz = export_path(pro, "protagonist")
    if pro_npz is None:
        print(f"note: {pro.source} has no policy_protagonist.npz export; no sim-to-sim", file=sys.stderr)
        return None
    adv_npz = export_path(adv, "adversary") if adv is not None else None
    out = {"physics": physics, "mjx_physics": pro.physics, "episodes": episodes, "seed": seed, "policy": pro_npz,
           "adversary_policy": None, "alphas": [float(a) for a in alphas]}
    for source in sources:
        if source == Source.ADVERSARY:
            if adv_npz is None or not adv.can_sample:
                why = "no policy_adversary.npz export" if adv_npz is None else "its export has no log-std head"
                print(f"note: sim-to-sim skips the adversary of {pro.source} ({why})", file=sys.stderr)
                continue
            if deterministic_adversary:
                print("note: sim-to-sim samples the adversary (compare has no deterministic mode)", file=sys.stderr)
            out["adversary_policy"] = adv_npz
        runs = [sim2sim_lib.compare(pro_npz, source, a, episodes,
                                    adv_npz if source == Source.ADVERSARY else None, seed=seed, physics=physics,
                                    mjx_physics=pro.physics)
                for a in ([0.0] if source == Source.ZERO else alphas)]
        if source == Source.ZERO:
            runs = runs * len(alphas)
        out[source] = {m: {e: [r[m][e] for r in runs] for e in ("mujoco_c", "mjx")} for m in SIM2SIM_METRICS}
    return out


def sim2sim_robel(pro: Policy, adv: Policy | None, res: dict, sources, alphas, *, episodes: int,
                  mjx_episodes: int, seed: int, deterministic_adversary: bool) -> dict | None:
    """Each Table I cell (source, alpha) of `res` (`mjx_episodes` episodes each) on ROBEL 0.1.2's own model in
    MuJoCo C (its meshes, contacts and settings; the env's task logic), next to the cell's MJX evaluation (None
    without an export). zero (no disturbance, deterministic reset and policy) is one trajectory: run once and
    repeated."""
    adv_det = bool(deterministic_adversary)
    pro_npz, policy, adversary = _sim2sim_policies(pro, adv, adv_det)
    if policy is None:
        return None
    out = {"model": "robel", "episodes": episodes, "mjx_episodes": mjx_episodes, "mjx_physics": pro.physics,
           "seed": seed, "policy": pro_npz, "adversary_deterministic": adv_det, "alphas": [float(a) for a in alphas]}
    for source in sources:
        if source == Source.ADVERSARY and adversary is None:
            print(f"note: --sim2sim robel skips the adversary of {pro.source} (no usable export)", file=sys.stderr)
            continue
        zero = source == Source.ZERO
        runs = [sim2sim_lib.mujoco_c_episodes(
            policy, Disturbance(source, a, adversary, np.random.default_rng(seed), deterministic=adv_det),
            1 if zero else episodes, model="robel") for a in ([0.0] if zero else alphas)]
        runs = runs * len(alphas) if zero else runs
        out[source] = {m: {"robel": [r[m] for r in runs],
                           "mjx": list(res[source][m if m != "mean_return" else "return"])}
                       for m in SIM2SIM_METRICS}
    out["mean_abs_diff"] = robel_gap(out)
    return out


def _sim2sim_policies(pro: Policy, adv: Policy | None, adv_det: bool):
    """The export path of the protagonist and the NumPy policies of protagonist and adversary (None where absent,
    or where the adversary cannot be sampled and sampling is asked for), with a note when there is no export."""
    pro_npz = export_path(pro, "protagonist")
    if pro_npz is None:
        print(f"note: {pro.source} has no policy_protagonist.npz export; no sim-to-sim", file=sys.stderr)
        return None, None, None
    adv_npz = export_path(adv, "adversary") if adv is not None else None
    if adv_npz is not None and not (adv.can_sample or adv_det):
        adv_npz = None
    return pro_npz, load_policy(pro_npz), (load_policy(adv_npz) if adv_npz else None)


def robel_gap(entry: dict, metric: str = "success_once") -> float | None:
    """Mean |ROBEL - MJX| over the disturbed cells (noise and adversary at alpha > 0), in success points."""
    gaps = [abs(r - m) for source in (Source.RANDOM, Source.ADVERSARY) if source in entry
            for a, r, m in zip(entry["alphas"], entry[source][metric]["robel"], entry[source][metric]["mjx"])
            if a > 0]
    return float(100 * np.mean(gaps)) if gaps else None


def exploitability(exploiter: Exploiter, p: Pairing, alphas, n_seeds: int, seed: int) -> dict:
    """Fresh adversaries, `n_seeds` per alpha, trained from scratch against the frozen protagonist (progress on
    stdout), and its success under them, evaluated with key `seed`."""
    return exploiter(p.pro.actor_params, alphas, list(range(n_seeds)), eval_seed=seed, log=print)


def videos(p: Pairing, out_dir: str, used: set, *, alpha: float | None, episodes: int, fmt: str, size: tuple,
           seed: int) -> list:
    """Rollout videos of the pairing, `episodes` per evaluated source (zero once, at alpha 0; the others at
    `alpha`, by default VIDEO_ALPHA or TWO_ARM_ALPHA for the two-arm task), labelled <algo>_<run>; a label in
    `used` (the same run twice) gets a suffix -2, -3, ... Returns the paths written."""
    pro = p.pro
    if getattr(p.env, "mj_model", None) is None:
        print(f"note: {pro.task} has no MuJoCo model to render; no video of {pro.source}", file=sys.stderr)
        return []
    if alpha is None:
        alpha = TWO_ARM_ALPHA if pro.task == TWO_ARM_TASK else VIDEO_ALPHA
    conditions = ([(Source.ZERO.value, 0.0)] if Source.ZERO in p.sources else []) + [
        (s, alpha) for s in p.sources if s != Source.ZERO]
    label = base = f"{pro.algo}_{short_name(pro.source)}"
    n = 2
    while label in used:
        label, n = f"{base}-{n}", n + 1
    used.add(label)
    width, height = size
    return video.write_condition_videos(out_dir, p.env, p.lineup, pro.actor_params, p.adv_params, p.stats, conditions,
                                        episodes=episodes, label=label, seed=seed, fmt=fmt, width=width,
                                        height=height, adversary_deterministic=p.adversary_deterministic)
