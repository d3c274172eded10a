"""Every setting of a run, each default defined once: the SAC agent, the training run, the presets.

`TrainConfig()` is the `tiny` preset (the tests' size); `preset_config(name, task)` is any other preset for a
task, a TrainConfig like every other. The CLIs build their flags from these dataclasses' fields and comments
(advjax.run.cli), so a field's comment is its `--help`.
"""

from __future__ import annotations

import dataclasses
import math
from typing import Any


from advjax.types import (ADVERSARY_OBJECTIVES, ALGOS, MODES, OBJECTIVES, SCHEDULES, Algo, Mode, Objective, Schedule,
                          Source, alpha_problem)

COMPUTE_DTYPES = ("float32", "bfloat16")


def _check(ok: bool, message: str) -> None:
    if not ok:
        raise ValueError(message)


def _positive_int_tuple(name: str, value: Any) -> tuple[int, ...]:
    widths = tuple(value)
    _check(len(widths) > 0 and all(isinstance(w, int) and w > 0 for w in widths),
           f"{name} must be one or more positive ints, got {value!r}")
    return widths


@dataclasses.dataclass(frozen=True)
class SACConfig:
    """Hyperparameters of one SAC agent."""

    hidden: tuple[int, ...] = (256, 256)  # actor hidden widths
    critic_hidden: tuple[int, ...] = (256, 256)  # critic hidden widths (each ensemble member)
    layer_norm: bool = False  # LayerNorm in the critic hidden layers (the actor never uses it)
    n_critics: int = 2  # size of the critic ensemble; targets use the min over it
    actor_lr: float = 3e-4  # Adam learning rate of the actor
    critic_lr: float = 3e-4  # Adam learning rate of the critics
    temperature_lr: float = 3e-4  # Adam learning rate of log(temperature)
    gamma: float = 0.99  # per-step discount (the replayed Transition.discount already contains it)
    tau: float = 0.005  # Polyak rate of the target critics, applied every update
    init_temperature: float = 0.2  # initial entropy temperature
    target_entropy: float | None = None  # entropy target of the temperature update; None means -action_size
    batch_size: int = 256  # transitions per gradient step (used by the caller when sampling)
    reward_scale: float = 1.0  # multiplies the replayed reward inside the critic target
    actor_delay: int = 1  # update actor and temperature once every actor_delay critic updates
    grad_clip: float | None = None  # global-norm clip of actor and critic gradients; None disables
    # "consistent": maximise the reward given (standard SAC; the consistent adversary is fed -r); "literal": the
    # paper's adversary (critic on r, actor minimising temperature * log pi + min Q). Set by TrainConfig.
    objective: str = Objective.CONSISTENT
    # One value_and_grad for critic, actor and temperature, the actor on the PRE-update critic (brax's order);
    # False: three steps, the actor on the freshly updated critic. Needs actor_delay == 1.
    fused_update: bool = False
    compute_dtype: str = "float32"  # dtype the networks' layers compute in: "float32" or "bfloat16"
    # A distributional (C51) critic: each critic a categorical distribution over this many returns evenly spaced
    # in [v_min, v_max], trained by cross-entropy to the projected soft Bellman target; 0: scalar Q critics.
    critic_atoms: int = 0
    v_min: float = -100.0  # lowest return of the distributional critic's support (scaled reward units)
    v_max: float = 100.0  # highest return of the distributional critic's support

    def __post_init__(self):
        object.__setattr__(self, "hidden", _positive_int_tuple("hidden", self.hidden))
        object.__setattr__(self, "critic_hidden", _positive_int_tuple("critic_hidden", self.critic_hidden))
        _check(self.n_critics >= 1, f"n_critics must be >= 1, got {self.n_critics}")
        for name in ("actor_lr", "critic_lr", "temperature_lr"):
            _check(getattr(self, name) > 0, f"{name} must be > 0, got {getattr(self, name)}")
        _check(0 < self.gamma <= 1, f"gamma must be in (0, 1], got {self.gamma}")
        _check(0 < self.tau <= 1, f"tau must be in (0, 1], got {self.tau}")
        _check(self.init_temperature > 0, f"init_temperature must be > 0, got {self.init_temperature}")
        _check(
            self.target_entropy is None or math.isfinite(self.target_entropy),
            f"target_entropy must be finite or None, got {self.target_entropy}",
        )
        _check(self.batch_size >= 1, f"batch_size must be >= 1, got {self.batch_size}")
        # Sign flips belong to the caller (negated reward), so a negative scale is a bug.
        _check(self.reward_scale > 0, f"reward_scale must be > 0, got {self.reward_scale}")
        _check(
            isinstance(self.actor_delay, int) and self.actor_delay >= 1,
            f"actor_delay must be an int >= 1, got {self.actor_delay!r}",
        )
        _check(self.grad_clip is None or self.grad_clip > 0, f"grad_clip must be > 0 or None, got {self.grad_clip}")
        _check(self.objective in OBJECTIVES, f"objective must be one of {', '.join(OBJECTIVES)}, got {self.objective!r}")
        _check(isinstance(self.fused_update, bool), f"fused_update must be a bool, got {self.fused_update!r}")
        _check(
            not (self.fused_update and self.actor_delay > 1),
            f"fused_update=True updates actor and temperature at every step, so it needs actor_delay=1, "
            f"got actor_delay={self.actor_delay}; set fused_update=False to delay the actor",
        )
        _check(
            isinstance(self.critic_atoms, int) and (self.critic_atoms == 0 or self.critic_atoms >= 2),
            f"critic_atoms must be 0 (scalar critics) or an int >= 2, got {self.critic_atoms!r}",
        )
        _check(
            math.isfinite(self.v_min) and math.isfinite(self.v_max) and self.v_min < self.v_max,
            f"the distributional critic's support needs finite v_min < v_max, got [{self.v_min}, {self.v_max}]",
        )
        _check(
            self.compute_dtype in COMPUTE_DTYPES,
            f"compute_dtype must be one of {COMPUTE_DTYPES}, got {self.compute_dtype!r}",
        )


# The agents of TrainConfig(): small networks, the `tiny` preset's.
TINY_AGENT = SACConfig(hidden=(64, 64), critic_hidden=(64, 64))


@dataclasses.dataclass(frozen=True)
class TrainConfig:
    """Everything that defines a training run. Frozen: derive new configs with dataclasses.replace."""

    task: str = "DClawTurnFixed"  # task name for envs.make
    physics: str = "fast"  # physics profile of MJX tasks ("fast" for training)
    algo: str = Algo.ADV_SAC  # "adv-sac" (protagonist + adversary) or "sac" (adversary locked to zero)
    alpha: float = 0.6  # disturbance amplitude of the internal mode, in [0, 2] (the paper trains at 0.6)
    disturbance_mode: str = Mode.INTERNAL  # "internal" (joint space) or "external" (a second robot)
    adversary_objective: str = Objective.CONSISTENT  # "consistent" (SAC on -r) or "literal" (the paper's form)
    num_envs: int = 16  # envs stepped together; one rollout is num_envs episodes
    pro_rollouts: int = 1  # rollouts per protagonist phase (M = pro_rollouts * num_envs episodes)
    adv_rollouts: int = 1  # rollouts per adversary phase (N = adv_rollouts * num_envs episodes)
    iterations: int = 6  # protagonist+adversary iterations in the whole run
    iterations_per_chunk: int = 2  # iterations per jitted call (logging/checkpoint granularity)
    updates_per_rollout: int = 64  # gradient steps of the learning agent after each rollout
    warmup_rollouts: int = 1  # rollouts of uniform random actions (both agents) before learning
    buffer_capacity: int = 32_768  # transitions in the replay buffer (both agents' actions per row)
    n_step: int = 1  # n-step returns (1: plain one-step targets)
    normalize_obs: bool = False  # normalise each agent's observations with running statistics (ObsStats)
    schedule: str = Schedule.ALTERNATING  # "alternating" (Algorithm 1) or "simultaneous" (both update every rollout)
    her_k: int = 4  # HER "future" relabelled goals per original for goal-conditioned tasks (0: no relabelling)
    # The same for the adversary's batches (None: her_k). 0 trains the adversary only on the episode's own goal,
    # the one it is meant to keep the protagonist from; relabelled goals are ones the object did reach.
    adversary_her_k: int | None = None
    # Interleaved updates: every update_every env steps of all envs, the rollout's steps so far are stored and the
    # learning agent(s) take updates_per_rollout * update_every / episode_length updates; 0: all updates after
    # the rollout. Episodes (and so phase boundaries) stay whole; needs one-step targets and a non-goal task.
    update_every: int = 0
    seed: int = 0  # PRNG seed of the whole run
    # The bar of time to target (train.py checks it after every chunk, advjax.training.target.make_target_check):
    # success_once of the deterministic protagonist at target_alpha under uniform noise and against the run's
    # own adversary (Adv-SAC only); None leaves that condition out of the bar.
    target_alpha: float = 0.8
    target_noise_success: float | None = 0.95
    target_adversary_success: float | None = 0.6
    protagonist: SACConfig = dataclasses.field(default_factory=lambda: TINY_AGENT)  # protagonist hyperparameters
    adversary: SACConfig = dataclasses.field(default_factory=lambda: TINY_AGENT)  # adversary hyperparameters

    def __post_init__(self):
        def check(ok, msg):
            if not ok:
                raise ValueError(msg)

        check(self.algo in ALGOS, f"unknown algo {self.algo!r}; choose one of {', '.join(ALGOS)}")
        for name in ("alpha", "target_alpha"):
            problem = alpha_problem(getattr(self, name), name)
            check(problem is None, problem)
        check(self.disturbance_mode in MODES, f"unknown disturbance mode {self.disturbance_mode!r}")
        check(
            self.adversary_objective in ADVERSARY_OBJECTIVES,
            f"unknown adversary objective {self.adversary_objective!r}; choose one of consistent, literal",
        )
        check(self.schedule in SCHEDULES,
              f"unknown schedule {self.schedule!r}; choose one of {', '.join(SCHEDULES)}")
        check(self.her_k >= 0, f"her_k must be >= 0, got {self.her_k}")
        check(self.adversary_her_k is None or self.adversary_her_k >= 0,
              f"adversary_her_k must be >= 0 or None, got {self.adversary_her_k}")
        for name in ("target_noise_success", "target_adversary_success"):
            value = getattr(self, name)
            check(value is None or 0 <= value <= 1, f"{name} must be a rate in [0, 1] or None, got {value}")
        for name in ("num_envs", "iterations", "iterations_per_chunk", "n_step"):
            check(getattr(self, name) >= 1, f"{name} must be >= 1, got {getattr(self, name)}")
        for name in ("pro_rollouts", "adv_rollouts", "updates_per_rollout", "warmup_rollouts", "update_every"):
            check(getattr(self, name) >= 0, f"{name} must be >= 0, got {getattr(self, name)}")
        check(
            self.iterations % self.iterations_per_chunk == 0,
            f"iterations ({self.iterations}) must be a multiple of iterations_per_chunk "
            f"({self.iterations_per_chunk})",
        )
        for who in ("protagonist", "adversary"):
            batch = getattr(self, who).batch_size
            check(
                batch <= self.buffer_capacity,
                f"{who} batch_size {batch} is larger than buffer_capacity {self.buffer_capacity}; "
                "lower the batch or enlarge the buffer",
            )

    @property
    def learns_adversary(self) -> bool:
        if self.algo != Algo.ADV_SAC:
            return False
        return self.schedule == Schedule.SIMULTANEOUS or self.adv_rollouts > 0

    @property
    def train_source(self) -> str:
        """Where the adversary's action comes from during training."""
        return Source.ADVERSARY if self.algo == Algo.ADV_SAC else Source.ZERO

    def training_alpha(self, alpha: float | None = None) -> float:
        """The amplitude training runs at, for `alpha` (default self.alpha): as given for Adv-SAC's internal
        disturbance, 1 in external mode (the second robot is not scaled in training), 0 for normal SAC."""
        if self.disturbance_mode == Mode.EXTERNAL:
            return 1.0
        if self.algo != Algo.ADV_SAC:
            return 0.0
        return self.alpha if alpha is None else alpha

    def adversary_sac(self) -> SACConfig:
        return dataclasses.replace(self.adversary, objective=self.adversary_objective)


def budget(cfg: TrainConfig, episode_length: int) -> dict:
    """Derived totals of a run (env steps and updates per agent)."""
    rollout_steps = cfg.num_envs * episode_length
    adv_rollouts = cfg.adv_rollouts if cfg.learns_adversary else 0
    if cfg.schedule == Schedule.SIMULTANEOUS:  # the adversary learns after every (shared) rollout
        adv_rollouts = cfg.pro_rollouts if cfg.learns_adversary else 0
    return {
        "env_steps_per_rollout": rollout_steps,
        "warmup_env_steps": cfg.warmup_rollouts * rollout_steps,
        "pro_env_steps": cfg.iterations * cfg.pro_rollouts * rollout_steps,
        "adv_env_steps": cfg.iterations * adv_rollouts * rollout_steps,
        "pro_updates": cfg.iterations * cfg.pro_rollouts * cfg.updates_per_rollout,
        "adv_updates": cfg.iterations * adv_rollouts * cfg.updates_per_rollout,
        "chunks": cfg.iterations // cfg.iterations_per_chunk,
    }


# Each preset is what it changes in TrainConfig() (which is `tiny`, the tests' preset); "sac" holds the
# fields both agents change in TINY_AGENT, "adversary_sac" the adversary's own over those.
PRESETS = {
    "tiny": {},
    # D'Claw to a valve-turning protagonist in minutes on 2 CPU cores (the default where JAX sees no GPU). One
    # update per env step: on a CPU the contact-rich physics costs ~5x an update of batch 128, and at a quarter
    # of an update per env step the run needed 1.7x the env steps to the same check (benchmarks/RESULTS.md).
    "cpu": dict(pro_rollouts=3, iterations=32, iterations_per_chunk=8, updates_per_rollout=640,
                buffer_capacity=200_000,
                sac=dict(layer_norm=True, batch_size=128, actor_lr=1e-3, critic_lr=1e-3, temperature_lr=1e-3,
                         init_temperature=1.0)),
    # The paper's settings: 100-episode phases, batch 256, one update per env step, about 1M env steps per agent.
    "paper": dict(num_envs=100, iterations=250, iterations_per_chunk=10, updates_per_rollout=4000,
                  warmup_rollouts=3, buffer_capacity=1_000_000,
                  sac=dict(hidden=(256, 256), critic_hidden=(256, 256))),
    # The paper's env-step budget over 512 parallel envs with large batches (the default where JAX sees a GPU).
    # The plain float32 update: with LayerNorm critics at batch 4,096 it is the fastest path (1.05x brax's
    # update with LayerNorm, the fused bfloat16 one 0.59x; an H200, benchmarks/RESULTS.md).
    "gpu": dict(num_envs=512, iterations=48, iterations_per_chunk=8, updates_per_rollout=512,
                buffer_capacity=1_000_000,
                sac=dict(hidden=(256, 256), critic_hidden=(256, 256), batch_size=4096, layer_norm=True, tau=0.01)),
    # Time to a robust policy on one GPU: thousands of envs, many large-batch updates per rollout, the target
    # check after every iteration, brax's temperature settings (initial 1; target entropy per task below).
    "rapid": dict(num_envs=2048, iterations=40, iterations_per_chunk=1, updates_per_rollout=4096,
                  buffer_capacity=1_000_000,
                  sac=dict(hidden=(256, 256), critic_hidden=(256, 256), batch_size=8192, tau=0.01,
                           init_temperature=1.0)),
}

# Per task and preset, values over the preset's ("sac" merged into the preset's "sac").
TASK_PRESETS = {
    "DClawTurnFixed": {
        **{name: dict(sac=dict(target_entropy=-4.5)) for name in ("cpu", "rapid")},  # -|A|/2 for 9 joints, as brax
        # On 2 CPU cores: half the substeps (the fast-10x10ms profile: 10 ms x 10, the same 0.1 s control step) and
        # up to 64 iterations, stopping at the target. Seeds 0, 1 and 2 reached it at 410, 418 and 518 s, where
        # the fast profile's 32 iterations took 522 s and ended short of it; replayed on ROBEL's model their
        # protagonists are 8.0, 3.4 and 2.4 points from MJX over the disturbed cells, those of the fast profile
        # 2.1, 2.8 and 8.4 (100 episodes a cell; benchmarks/RESULTS.md).
        "cpu": dict(physics="fast-10x10ms", iterations=64, sac=dict(target_entropy=-4.5)),
        # On a GPU the time to target, not the throughput, picks the recipe: the cpu preset's agents in 64 envs,
        # one update of batch 128 per env step, checked every iteration. On an H100 it reached the bar in 224.7 s
        # cold where the 512-env recipe of batch 4,096 had not in 230 s (benchmarks/RESULTS.md, "time to target").
        "gpu": dict(pro_rollouts=3, num_envs=64, iterations=40, iterations_per_chunk=1, updates_per_rollout=2560,
                    buffer_capacity=200_000,
                    sac=dict(hidden=(64, 64), critic_hidden=(64, 64), layer_norm=True, batch_size=128, actor_lr=1e-3,
                             critic_lr=1e-3, temperature_lr=1e-3, init_temperature=1.0, tau=0.005,
                             target_entropy=-4.5)),
    },
    "DoubleArmPick": {
        "tiny": dict(num_envs=8, iterations=2, updates_per_rollout=16, buffer_capacity=8 * 50 * 8),
        # The paper's code: batch 512, lr 1e-4, polyak 0.95, 3 x 512 nets, gamma 0.98, HER k = 4, normalised
        # observations. Here 1024 parallel envs, each rollout followed by 2048 updates of batch 2048 (each
        # stored transition is sampled about 80 times, as in DDPG+HER's parallel runs), 96 iterations (4.9M
        # env steps per agent), lr 1e-3 as RL-Zoo's TQC+HER. The adversary learns at 1e-4 (the paper's code's
        # rate): with both at 1e-3 the protagonist's training success collapsed after 1M env steps
        # (benchmarks/RESULTS.md, DoubleArmPick run 2 against run 3).
        "gpu": dict(num_envs=1024, iterations=96, updates_per_rollout=2048, normalize_obs=True,
                    sac=dict(batch_size=2048, gamma=0.98, tau=0.05, actor_lr=1e-3, critic_lr=1e-3),
                    adversary_sac=dict(actor_lr=1e-4, critic_lr=1e-4)),
    },
}

# Per-task values of fields that no preset sets. DoubleArmPick's bar of time to target: at least 50 % against its
# co-trained adversary (the second robot) at alpha 1, the paper's result there; no noise condition.
TASK_DEFAULTS = {"DoubleArmPick": dict(disturbance_mode=Mode.EXTERNAL, schedule=Schedule.SIMULTANEOUS,
                                       target_alpha=1.0, target_noise_success=None, target_adversary_success=0.5)}


def preset_fields(name: str, task: str) -> tuple[dict, dict, dict]:
    """(TrainConfig fields, both agents' SACConfig fields, the adversary's own) of preset `name` for `task`,
    as changes from TrainConfig()."""
    if name not in PRESETS:
        raise ValueError(f"unknown preset {name!r}; choose one of {', '.join(PRESETS)}")
    fields = dict(PRESETS[name])
    sac = dict(fields.pop("sac", {}))
    per_task = dict(TASK_PRESETS.get(task, {}).get(name, {}))
    sac.update(per_task.pop("sac", {}))
    adversary_sac = per_task.pop("adversary_sac", {})
    fields.update(TASK_DEFAULTS.get(task, {}), **per_task)
    return {"task": task, **fields}, sac, adversary_sac


def make_config(fields: dict, sac: dict | None = None, adversary_sac: dict | None = None) -> TrainConfig:
    """TrainConfig(**fields) with both agents' TINY_AGENT changed by `sac`, the adversary's then by
    `adversary_sac`."""
    pro = dataclasses.replace(TINY_AGENT, **(sac or {}))
    adv = dataclasses.replace(pro, **(adversary_sac or {}))
    return TrainConfig(**fields, protagonist=pro, adversary=adv)


def preset_config(name: str, task: str = "DClawTurnFixed") -> TrainConfig:
    """Preset `name` for `task` as a TrainConfig."""
    return make_config(*preset_fields(name, task))


def default_preset(backend=None) -> str:
    """The preset of a run without --preset: `gpu` where JAX's default backend (or `backend`) is a GPU,
    else `cpu`."""
    if backend is None:
        import jax

        backend = jax.default_backend()
    return "gpu" if backend in ("gpu", "cuda", "rocm") else "cpu"


IMPLS = ("auto", "jax", "warp")  # MJX backends of the physics (RunOptions.impl; auto: advjax.run.host.env_backend)


@dataclasses.dataclass(frozen=True)
class RunOptions:
    """How one invocation runs a TrainConfig (advjax.run.host.train): where it writes, how long it runs, what it
    checks and prints. None of it is part of the run's config: a run resumes under other options. train.py
    builds its flags of these fields from their comments (advjax.run.cli)."""

    run_dir: str  # the run directory: config.json, checkpoints, metrics, summary and policy exports
    resume: bool = False  # continue the run in run_dir from its latest checkpoint
    save_buffer: bool = True  # keep the replay buffer in checkpoints (smaller without; resume is then not exact)
    max_chunks: int | None = None  # stop after this many chunks in this invocation (resume later with --resume)
    quiet: bool = False  # no per-chunk progress lines (the set-up lines and the final summary still print)
    # Seconds of wall-clock from the start (the process's, for train.py: compilation and warm-up count): no chunk
    # starts that the longest one so far says would end past it; the run stops cleanly, checkpoint kept, and
    # --resume continues it. None: no limit.
    time_limit: float | None = None
    devices: int | None = None  # spread envs, replay and batches over the first N devices (None: all of them)
    # A population: [(alpha, seed)] trained as one vmapped program (every TrainState leaf gets a leading member
    # axis; metrics rows carry member, alpha and seed); None: one run.
    members: tuple[tuple[float, int], ...] | None = None
    # MJX backend of the physics: "warp" (MJX's Warp backend: the GPU default where warp-lang is installed, as the
    # cuda extra does; on a CPU it runs on Warp's CPU device, slowly), "jax" (the CPU default and the fallback),
    # or "auto" (warp on a CUDA GPU with warp-lang, else jax); a choice of this invocation, not of the run's config.
    impl: str = "auto"
    # With impl "warp": contact capacity per env (the buffer covers every env stepped at once: num_envs, or
    # eval_episodes or target_episodes if larger, times the members); Warp drops contacts past it.
    warp_contacts_per_env: int = 48
    eval_episodes: int = 0  # after training, evaluate with this many episodes per condition (0: skip)
    # After every chunk, evaluate the protagonist with at least this many episodes per condition (one fixed key;
    # where the chunk's rows run it, as many as they hold) and log the time to target (the chunk's last metrics
    # row gets the check's fields); 0: no check.
    target_episodes: int = 16
    # End the run once the protagonist (every member of a population) reaches the target (--no-stop-at-target:
    # train every iteration); without the target check (--target-episodes 0) there is nothing to stop at.
    stop_at_target: bool = True
    clock_start: float | None = None  # time.perf_counter() the time to target counts from (None: when training starts)

    def __post_init__(self):
        if self.members is not None:
            object.__setattr__(self, "members", tuple(tuple(m) for m in self.members))
        for name, least in (("max_chunks", 1), ("devices", 1), ("warp_contacts_per_env", 1), ("eval_episodes", 0),
                            ("target_episodes", 0)):
            value = getattr(self, name)
            _check(value is None or (isinstance(value, int) and value >= least),
                   f"--{name.replace('_', '-')} must be an int >= {least}, got {value!r}")
        _check(self.time_limit is None or self.time_limit > 0,
               f"--time-limit must be a number of seconds > 0, got {self.time_limit!r}")
