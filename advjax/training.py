"""Adversarial SAC training as pure, jitted functions: rollouts, replay, alternating phases.

The paper's Algorithm 1: each iteration runs M episodes in which only the protagonist learns (the adversary
acts, frozen), then N episodes in which only the adversary learns (the protagonist frozen). Here an episode
batch is `num_envs` episodes stepped together (all envs reset together with fresh keys, then
`episode_length` steps), a phase is a `lax.scan` over such rollouts each followed by gradient updates, and a
chunk of training is a `lax.scan` over iterations. The host calls `train_chunk` repeatedly and logs,
evaluates and checkpoints between calls.

Adversary objectives (`adversary_objective`):
  * "consistent" (default): the adversary is a standard SAC agent on r_adv = -r. Its critic learns its own
    soft value of -r (entropy counted as its own bonus) and its actor maximises that: a well-posed
    maximum-entropy game.
  * "literal": the paper's form. The adversary's critic learns the protagonist-style soft value of r
    (target r + gamma * (min Q' - alpha log pi')) and its actor minimises alpha log pi + min(Q1, Q2). This
    mixes signs (the critic counts the adversary's entropy as reward for the protagonist while the actor
    minimises it, and min over twin critics is the optimistic choice for a minimiser); kept for comparison.

Schedules (`schedule`):
  * "alternating" (default): Algorithm 1 as above.
  * "simultaneous": every rollout is followed by `updates_per_rollout` updates of the protagonist and then as
    many of the adversary (what the paper's code did for the two-robot task). An iteration is `pro_rollouts`
    such rollouts; `adv_rollouts` is unused, and both agents' env-step counters count every rollout.

Interleaved updates (`update_every` = k > 0, either schedule): a rollout's T steps run in bursts of k; after
each burst its transitions are stored and the learning agent(s) take updates_per_rollout * k / T updates, so
later steps of the episode act with the updated policies. Episodes stay whole, so phases still end at episode
ends, and the env keys are those of the un-interleaved rollout.

External disturbance (`disturbance_mode="external"`): the adversary drives a second robot, the env action is
concat(a_pro, alpha * a_adv), and the adversary acts on its own view `env.adversary_obs(state)` where the env
has one. Training keeps alpha = 1 (the paper does not scale the other robot in training; alpha is a test-time
factor of evaluation only), whatever `cfg.alpha` says.

Goal-conditioned tasks (envs with a pure `compute_reward(achieved, desired)`) store whole episodes in a
`her.EpisodeBuffer` of `buffer_capacity // episode_length` episode slots and sample with HER's "future"
relabelling (`her_k` relabelled goals per original; 0 keeps the stored goals). The env's observation must end
with the goal (`goal_size` floats); the buffer keeps observations without it and the sampler appends the
(possibly relabelled) goal. Only one-step targets; episodes only truncate, so every transition bootstraps.

Normal SAC (`algo="sac"`) is the same code with the adversary's action fixed to zero (alpha has no effect)
and no adversary phase, so the protagonist gets the same number of episodes and updates as in Adv-SAC.
"""

from __future__ import annotations

import dataclasses
import math
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
from brax.training.acme import running_statistics, specs
from flax import struct

from advjax import disturbance, her, replay, sharding
from advjax.nstep import nstep_transitions
from advjax.sac import AgentState, SACConfig, Transition, make_sac

ALGOS = ("adv-sac", "sac")
ADVERSARY_OBJECTIVES = ("consistent", "literal")
SCHEDULES = ("alternating", "simultaneous")


@dataclasses.dataclass(frozen=True)
class TrainConfig:
    """Everything that defines a training run. Frozen: derive new configs with dataclasses.replace."""

    task: str = "DClawTurnFixed"  # task name for envs.make
    physics: str = "fast"  # physics profile of MJX tasks ("fast" for training)
    algo: str = "adv-sac"  # "adv-sac" (protagonist + adversary) or "sac" (adversary locked to zero)
    alpha: float = 0.6  # disturbance amplitude of the internal mode (the paper trains at 0.6)
    disturbance_mode: str = "internal"  # "internal" (joint space) or "external" (a second robot)
    adversary_objective: str = "consistent"  # "consistent" (SAC on -r) or "literal" (the paper's form)
    num_envs: int = 16  # envs stepped together; one rollout is num_envs episodes
    pro_rollouts: int = 1  # rollouts per protagonist phase (M = pro_rollouts * num_envs episodes)
    adv_rollouts: int = 1  # rollouts per adversary phase (N = adv_rollouts * num_envs episodes)
    iterations: int = 8  # protagonist+adversary iterations in the whole run
    iterations_per_chunk: int = 2  # iterations per jitted call (logging/checkpoint granularity)
    updates_per_rollout: int = 40  # gradient steps of the learning agent after each rollout
    warmup_rollouts: int = 1  # rollouts of uniform random actions (both agents) before learning
    buffer_capacity: int = 65_536  # transitions in the replay buffer (both agents' actions per row)
    n_step: int = 1  # n-step returns (1: plain one-step targets)
    normalize_obs: bool = False  # normalise each agent's observations with running statistics (ObsStats)
    schedule: str = "alternating"  # "alternating" (Algorithm 1) or "simultaneous" (both update every rollout)
    her_k: int = 4  # HER "future" relabelled goals per original for goal-conditioned tasks (0: no relabelling)
    # Interleaved updates: every update_every env steps of all envs, the rollout's steps so far are stored and the
    # learning agent(s) take updates_per_rollout * update_every / episode_length updates; 0: all updates after
    # the rollout. Episodes (and so phase boundaries) stay whole; needs one-step targets and a non-goal task.
    update_every: int = 0
    seed: int = 0  # PRNG seed of the whole run
    # The bar of time to target (train.py checks it after every chunk, advjax.evaluation.make_target_check):
    # success_once of the deterministic protagonist at target_alpha under uniform noise and against the run's
    # own adversary (Adv-SAC only); None leaves that condition out of the bar.
    target_alpha: float = 0.8
    target_noise_success: float | None = 0.95
    target_adversary_success: float | None = 0.6
    protagonist: SACConfig = dataclasses.field(default_factory=SACConfig)  # protagonist hyperparameters
    adversary: SACConfig = dataclasses.field(default_factory=SACConfig)  # adversary hyperparameters

    def __post_init__(self):
        def check(ok, msg):
            if not ok:
                raise ValueError(msg)

        check(self.algo in ALGOS, f"unknown algo {self.algo!r}; choose one of {', '.join(ALGOS)}")
        check(
            isinstance(self.alpha, (int, float)) and math.isfinite(self.alpha) and self.alpha >= 0,
            f"alpha must be a finite number >= 0, got {self.alpha}",
        )
        check(self.disturbance_mode in disturbance.MODES, f"unknown disturbance mode {self.disturbance_mode!r}")
        check(
            self.adversary_objective in ADVERSARY_OBJECTIVES,
            f"unknown adversary objective {self.adversary_objective!r}; choose one of consistent, literal",
        )
        check(self.schedule in SCHEDULES,
              f"unknown schedule {self.schedule!r}; choose one of {', '.join(SCHEDULES)}")
        check(self.her_k >= 0, f"her_k must be >= 0, got {self.her_k}")
        check(math.isfinite(self.target_alpha) and self.target_alpha >= 0,
              f"target_alpha must be a finite number >= 0, got {self.target_alpha}")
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
        if self.algo != "adv-sac":
            return False
        return self.schedule == "simultaneous" or self.adv_rollouts > 0

    @property
    def train_source(self) -> str:
        """Where the adversary's action comes from during training."""
        return "adversary" if self.algo == "adv-sac" else "zero"

    def training_alpha(self, alpha: float | None = None) -> float:
        """The amplitude training runs at, for `alpha` (default self.alpha): as given for Adv-SAC's internal
        disturbance, 1 in external mode (the second robot is not scaled in training), 0 for normal SAC."""
        if self.disturbance_mode == "external":
            return 1.0
        if self.algo != "adv-sac":
            return 0.0
        return self.alpha if alpha is None else alpha

    def adversary_sac(self) -> SACConfig:
        objective = "max" if self.adversary_objective == "consistent" else "min_literal"
        return dataclasses.replace(self.adversary, objective=objective)


def budget(cfg: TrainConfig, episode_length: int) -> dict:
    """Derived totals of a run (env steps and updates per agent)."""
    rollout_steps = cfg.num_envs * episode_length
    adv_rollouts = cfg.adv_rollouts if cfg.learns_adversary else 0
    if cfg.schedule == "simultaneous":  # the adversary learns after every (shared) rollout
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


@struct.dataclass
class Stored:
    """One replay row: an n-step transition with both players' actions."""

    obs: jax.Array  # [obs_size] float32
    a_pro: jax.Array  # [pro_action_size] float32, the protagonist's own action
    a_adv: jax.Array  # [adv_action_size] float32, the adversary's own action (before alpha)
    reward: jax.Array  # [] float32, n-step discounted protagonist reward
    discount: jax.Array  # [] float32, bootstrap multiplier
    next_obs: jax.Array  # [obs_size] float32


# The observation normaliser: (obs - running mean) / running std, the std floored at NORM_STD_MIN and the
# result clipped to +-NORM_CLIP (HER's normaliser: without the floor, a feature that barely moves, such as a
# locked robot's gripper, would be blown up to noise). Applied only when `TrainConfig.normalize_obs` is set.
NORM_STD_MIN = 1e-2
NORM_CLIP = 5.0


@struct.dataclass
class ObsStats:
    """Each agent's observation statistics (running_statistics states, or anything with `mean` and `std`).

    The adversary keeps its own: in external mode it sees the scene from the second robot's side, and in
    evaluation the two agents may come from different runs.
    """

    pro: Any  # statistics of the protagonist's input (goal included for goal-conditioned tasks)
    adv: Any  # statistics of the adversary's input


def normalize_obs(obs: jax.Array, stats) -> jax.Array:
    """The normaliser of `TrainConfig.normalize_obs` for one agent's `stats` (see NORM_STD_MIN)."""
    std = jnp.maximum(stats.std, NORM_STD_MIN)
    return jnp.clip((obs - stats.mean) / std, -NORM_CLIP, NORM_CLIP)


@struct.dataclass
class TrainState:
    """The complete state of a run: restoring it continues the run exactly."""

    pro: AgentState  # protagonist
    adv: AgentState  # adversary
    buffer: Any  # shared replay: replay.ReplayState of Stored rows, or her.EpisodeBuffer for goal tasks
    obs_stats: ObsStats  # each agent's observation normaliser (updated only if normalize_obs)
    alpha: jax.Array  # [] float32 disturbance amplitude (traced: sweeps and schedules never recompile)
    key: jax.Array  # PRNG key
    iteration: jax.Array  # [] int32 completed iterations
    env_steps: jax.Array  # [] int32 env steps so far (warmup included)
    pro_env_steps: jax.Array  # [] int32 env steps of protagonist phases
    adv_env_steps: jax.Array  # [] int32 env steps of adversary phases


class Rollout(NamedTuple):
    """A time-major batch of episodes, [T, B, ...]."""

    obs: jax.Array
    a_pro: jax.Array
    a_adv: jax.Array
    reward: jax.Array
    next_obs: jax.Array
    terminated: jax.Array
    metrics: dict
    achieved_goal: Any = None  # [T, B, goal_size] goal achieved after each step (goal-conditioned tasks)
    desired_goal: Any = None  # [T, B, goal_size]
    adv_obs: Any = None  # [T, B, adv_obs_size] the adversary's own observation (external mode), else None
    adv_next_obs: Any = None  # [T, B, adv_obs_size]
    captured: Any = None  # [T + 1, B, ...] rollout(capture=f): f(state) of the reset state, then after each step


def adversary_action_size(env, mode: str) -> int:
    """Internal disturbance acts on the protagonist's joints; external drives the second robot."""
    if mode == "internal":
        return env.action_size
    return env.adversary_action_size


def protagonist_action_size(env, mode: str) -> int:
    return env.action_size if mode == "internal" else env.protagonist_action_size


class Trainer(NamedTuple):
    """Pure functions of one run, built by make_trainer."""

    init: Any  # key -> TrainState
    warmup: Any  # TrainState -> TrainState
    train_chunk: Any  # TrainState -> (TrainState, metrics [iterations_per_chunk])
    rollout: Any  # (pro_params, adv_params, obs_stats, alpha, key, source, deterministic) -> Rollout
    pro: Any  # SAC functions of the protagonist
    adv: Any  # SAC functions of the adversary


def is_goal_task(env) -> bool:
    return hasattr(env, "compute_reward")


def her_episode_slots(env, cfg: TrainConfig) -> int:
    return cfg.buffer_capacity // env.episode_length


def check_interleaving(env, cfg: TrainConfig, goal_task: bool) -> None:
    """update_every must split the episode, and the updates, into whole bursts of one-step transitions."""
    k, T = cfg.update_every, env.episode_length
    if not k:
        return
    if T % k or (cfg.updates_per_rollout * k) % T:
        raise ValueError(f"update_every {k} must divide the episode length {T} and split updates_per_rollout "
                         f"{cfg.updates_per_rollout} evenly over its {T // k if T % k == 0 else T / k:g} bursts")
    if goal_task or cfg.n_step > 1:
        raise ValueError(f"update_every needs one-step targets (n_step 1) and a task without HER replay, not "
                         f"{cfg.task} with n_step {cfg.n_step}; use update_every 0")


def make_trainer(env, cfg: TrainConfig, mesh=None) -> Trainer:
    """Builds the pure functions of a run on `env` (an advjax env object).

    `mesh` (advjax.sharding.make_mesh) spreads the run over its devices: env states, stored rows, the replay
    buffer's rows and every sampled batch are split along their leading axis, the rest is replicated. None
    (or a one-device mesh) is the single-device program.
    """
    goal_task = is_goal_task(env)
    if goal_task and cfg.n_step > 1:
        raise ValueError(f"n_step {cfg.n_step} is not supported with HER (goal-conditioned {cfg.task}); use 1")
    check_interleaving(env, cfg, goal_task)
    if sharding.is_sharded(mesh):
        sharding.check_divisible("num_envs", cfg.num_envs, mesh)
        if goal_task:
            sharding.check_divisible("HER episode slots", her_episode_slots(env, cfg), mesh)
        else:
            sharding.check_divisible("buffer_capacity", cfg.buffer_capacity, mesh)
        for who, used in (("protagonist", cfg.pro_rollouts > 0), ("adversary", cfg.learns_adversary)):
            if used:
                sharding.check_divisible(f"{who} batch_size", getattr(cfg, who).batch_size, mesh)
    else:
        mesh = None
    batch_split = lambda tree: sharding.constrain_batch(tree, mesh)  # noqa: E731
    mode = cfg.disturbance_mode
    obs_size = env.observation_size
    pro_size, adv_size = protagonist_action_size(env, mode), adversary_action_size(env, mode)
    own_adv_obs = mode == "external" and hasattr(env, "adversary_obs")
    adv_obs_size = getattr(env, "adversary_observation_size", obs_size) if own_adv_obs else obs_size
    pro = make_sac(obs_size, pro_size, cfg.protagonist)
    adv = make_sac(adv_obs_size, adv_size, cfg.adversary_sac())
    T, B = env.episode_length, cfg.num_envs
    goal_size = env.goal_size if goal_task else 0
    relabel_prob = her.relabel_probability(cfg.her_k)

    def check_her_slots():
        slots = her_episode_slots(env, cfg)
        if slots < B:
            raise ValueError(
                f"buffer_capacity {cfg.buffer_capacity} holds {slots} episodes of {T} steps, fewer than "
                f"num_envs {B}; use buffer_capacity >= {B * T}")
        return slots

    def init_buffer():
        if not goal_task:
            example = Stored(
                obs=jnp.zeros(obs_size, jnp.float32),
                a_pro=jnp.zeros(pro_size, jnp.float32),
                a_adv=jnp.zeros(adv_size, jnp.float32),
                reward=jnp.zeros((), jnp.float32),
                discount=jnp.zeros((), jnp.float32),
                next_obs=jnp.zeros(obs_size, jnp.float32),
            )
            return replay.init_replay(example, cfg.buffer_capacity)
        bare, goal = jnp.zeros(obs_size - goal_size, jnp.float32), jnp.zeros(goal_size, jnp.float32)
        adv_bare = jnp.zeros(adv_obs_size - goal_size, jnp.float32) if own_adv_obs else None
        example = her.GoalStep(obs=bare, next_obs=bare, achieved_next=goal, desired_goal=goal,
                               a_pro=jnp.zeros(pro_size, jnp.float32), a_adv=jnp.zeros(adv_size, jnp.float32),
                               adv_obs=adv_bare, adv_next_obs=adv_bare)
        return her.init_episode_buffer(example, check_her_slots(), T)

    def normalize(obs, stats: ObsStats, who: str):
        """`who`'s ("pro" or "adv") normalised input; `stats` is unused (may be None) without normalisation."""
        return normalize_obs(obs, getattr(stats, who)) if cfg.normalize_obs else obs

    def update_stats(stats: ObsStats, pro_obs, adv_obs) -> ObsStats:
        """Both agents' statistics after a rollout's observations ([T, B, size] each)."""
        if not cfg.normalize_obs:
            return stats
        up = lambda st, x: running_statistics.update(st, x, std_min_value=NORM_STD_MIN)  # noqa: E731
        return ObsStats(pro=up(stats.pro, pro_obs), adv=up(stats.adv, adv_obs))

    def init(key: jax.Array) -> TrainState:
        k_pro, k_adv, key = jax.random.split(key, 3)
        zero = jnp.zeros((), jnp.int32)
        ts = TrainState(
            pro=pro.init(k_pro),
            adv=adv.init(k_adv),
            buffer=init_buffer(),
            obs_stats=ObsStats(
                pro=running_statistics.init_state(specs.Array((obs_size,), jnp.dtype("float32"))),
                adv=running_statistics.init_state(specs.Array((adv_obs_size,), jnp.dtype("float32")))),
            alpha=jnp.asarray(cfg.training_alpha(), jnp.float32),
            key=key,
            iteration=zero,
            env_steps=zero,
            pro_env_steps=zero,
            adv_env_steps=zero,
        )
        return sharding.constrain_train_state(ts, mesh)

    def reset_all(key, env_params=None):
        reset = env.reset if env_params is None else (lambda k: env.reset(k, env_params))
        return batch_split(jax.vmap(reset)(jax.random.split(key, B)))

    def rollout(pro_params, adv_params, obs_stats, alpha, key, source: str, deterministic: bool = False,
                random_protagonist: bool = False, env_params=None, adversary_deterministic=None,
                capture=None) -> Rollout:
        """num_envs episodes from a synchronous reset; `source` and the flags are static.

        `adversary_deterministic` defaults to `deterministic`. `capture` (static, e.g. for videos) is a function
        of one env State returning a pytree; when given, `Rollout.captured` stacks it for the reset state and
        after every step, [T + 1, B, ...].
        """
        k_reset, k_steps = jax.random.split(key)
        _, r = run_steps(reset_all(k_reset, env_params), jax.random.split(k_steps, T), pro_params, adv_params,
                         obs_stats, alpha, source, deterministic, random_protagonist, adversary_deterministic,
                         capture)
        return r

    def run_steps(states, step_keys, pro_params, adv_params, obs_stats, alpha, source: str,
                  deterministic: bool = False, random_protagonist: bool = False, adversary_deterministic=None,
                  capture=None):
        """len(step_keys) steps of the whole batch from `states`: (the states after them, their Rollout)."""
        adv_det = deterministic if adversary_deterministic is None else adversary_deterministic
        adv_view = (lambda s: jax.vmap(env.adversary_obs)(s)) if own_adv_obs else (lambda s: s.obs)  # noqa: E731

        def body(s, k):
            k_pro, k_adv = jax.random.split(k)
            obs = normalize(s.obs, obs_stats, "pro")
            if random_protagonist:
                a_pro = jax.random.uniform(k_pro, (B, pro_size), minval=-1.0, maxval=1.0)
            else:
                a_pro = pro.act(pro_params, obs, k_pro, deterministic)
            if source == "adversary":
                learned = adv.act(adv_params, normalize(adv_view(s), obs_stats, "adv"), k_adv, adv_det)
            else:
                learned = None
            a_adv = disturbance.adversary_action(source, learned, (B, adv_size), k_adv)
            s = batch_split(jax.vmap(env.step)(s, disturbance.combine(mode, a_pro, a_adv, alpha)))
            extra = (s.achieved_goal, s.desired_goal) if goal_task else (None, None)
            extra += (adv_view(s),) if own_adv_obs else (None,)
            extra += (jax.vmap(capture)(s),) if capture is not None else (None,)
            return s, (a_pro, a_adv, s.reward, s.obs, s.terminated, s.metrics, *extra)

        last, (a_pro, a_adv, reward, next_obs, terminated, metrics, achieved, desired, adv_next, captured) = (
            jax.lax.scan(body, states, step_keys))
        if capture is not None:
            captured = jax.tree.map(lambda first, rest: jnp.concatenate([first[None], rest], axis=0),
                                    jax.vmap(capture)(states), captured)
        shift = lambda first, nxt: jnp.concatenate([first[None], nxt[:-1]], axis=0)  # noqa: E731
        obs = shift(states.obs, next_obs)
        adv_obs = shift(adv_view(states), adv_next) if own_adv_obs else None
        return last, Rollout(obs, a_pro, a_adv, reward, next_obs, terminated, metrics, achieved, desired, adv_obs,
                             adv_next, captured)

    def store_episodes(ts: TrainState, r: Rollout) -> TrainState:
        check_her_slots()
        bare = lambda x: None if x is None else x[..., : x.shape[-1] - goal_size]  # noqa: E731
        steps = her.GoalStep(obs=bare(r.obs), next_obs=bare(r.next_obs), achieved_next=r.achieved_goal,
                             desired_goal=r.desired_goal, a_pro=r.a_pro, a_adv=r.a_adv, adv_obs=bare(r.adv_obs),
                             adv_next_obs=bare(r.adv_next_obs))
        episodes = batch_split(jax.tree.map(lambda x: jnp.swapaxes(x, 0, 1), steps))  # [B, T, ...]
        stats = update_stats(ts.obs_stats, r.obs, r.adv_obs if own_adv_obs else r.obs)
        ts = ts.replace(buffer=her.insert_episodes(ts.buffer, episodes), obs_stats=stats,
                        env_steps=ts.env_steps + T * B)
        return sharding.constrain_train_state(ts, mesh)

    def store(ts: TrainState, r: Rollout) -> TrainState:
        if goal_task:
            return store_episodes(ts, r)
        n = nstep_transitions(r.obs, r.a_pro, r.reward, r.next_obs, r.terminated, cfg.n_step,
                              cfg.protagonist.gamma)
        rows = Stored(obs=n.obs, a_pro=n.action, a_adv=r.a_adv, reward=n.reward, discount=n.discount,
                      next_obs=n.next_obs)
        count = r.reward.shape[0] * B  # a whole rollout, or one burst of an interleaved one
        rows = batch_split(jax.tree.map(lambda x: x.reshape(count, *x.shape[2:]), rows))
        ts = ts.replace(buffer=replay.insert(ts.buffer, rows), obs_stats=update_stats(ts.obs_stats, r.obs, r.obs),
                        env_steps=ts.env_steps + count)
        return sharding.constrain_train_state(ts, mesh)  # buffer rows stay split, the rest replicated

    def batch_for(row: Stored, learner: str, obs_stats) -> Transition:
        if learner == "pro":
            action, reward = row.a_pro, row.reward
        else:
            action = row.a_adv
            # Consistent: SAC on -r. Literal: the critic keeps the protagonist's reward r.
            reward = -row.reward if cfg.adversary_objective == "consistent" else row.reward
        return Transition(obs=normalize(row.obs, obs_stats, learner), action=action, reward=reward,
                          discount=row.discount, next_obs=normalize(row.next_obs, obs_stats, learner))

    def learn(ts: TrainState, learner: str, key: jax.Array, n_updates: int):
        agent, sac = (ts.pro, pro) if learner == "pro" else (ts.adv, adv)
        batch_size = (cfg.protagonist if learner == "pro" else cfg.adversary).batch_size

        gamma = (cfg.protagonist if learner == "pro" else cfg.adversary).gamma

        def sample(k):
            if not goal_task:
                return batch_for(replay.sample(ts.buffer, k, batch_size), learner, ts.obs_stats)
            batch = her.sample(ts.buffer, k, batch_size, relabel_prob, env.compute_reward, gamma, learner)
            if learner == "adv" and cfg.adversary_objective == "literal":  # the critic keeps r
                batch = batch.replace(reward=-batch.reward)
            return batch.replace(obs=normalize(batch.obs, ts.obs_stats, learner),
                                 next_obs=normalize(batch.next_obs, ts.obs_stats, learner))

        def body(a, k):
            k_sample, k_update = jax.random.split(k)
            # Split over the devices, the batch's losses are still means over the global batch, so XLA's
            # partitioned gradients are per-device partial sums all-reduced: gradients averaged over devices.
            return sac.update(a, batch_split(sample(k_sample)), k_update)

        agent, metrics = jax.lax.scan(body, agent, jax.random.split(key, n_updates))
        metrics = jax.tree.map(jnp.mean, metrics)
        return (ts.replace(pro=agent) if learner == "pro" else ts.replace(adv=agent)), metrics

    def learn_step(ts: TrainState, learner: str, key: jax.Array, n_updates: int):
        """n_updates of `learner` ("pro", "adv", or "both": the protagonist, then the adversary): (ts, losses of
        each agent that learned, by "pro"/"adv")."""
        if learner != "both":
            ts, losses = learn(ts, learner, key, n_updates)
            return ts, {learner: losses}
        k_pro, k_adv = jax.random.split(key)
        ts, pro_losses = learn(ts, "pro", k_pro, n_updates)
        ts, adv_losses = learn(ts, "adv", k_adv, n_updates)
        return ts, {"pro": pro_losses, "adv": adv_losses}

    def interleaved(ts: TrainState, learner: str, k_roll: jax.Array, k_learn: jax.Array):
        """One rollout in bursts of update_every steps, each stored and followed by its share of the updates;
        the same env keys as `rollout`. (ts, the whole Rollout, losses averaged over the bursts)."""
        bursts = T // cfg.update_every
        k_reset, k_steps = jax.random.split(k_roll)
        step_keys = jax.random.split(k_steps, T).reshape(bursts, cfg.update_every)

        def burst(carry, xs):
            ts, states = carry
            keys, k = xs
            states, r = run_steps(states, keys, ts.pro.actor_params, ts.adv.actor_params, ts.obs_stats, ts.alpha,
                                  cfg.train_source)
            ts, losses = learn_step(store(ts, r), learner, k, cfg.updates_per_rollout // bursts)
            return (ts, states), (r, losses)

        (ts, _), (r, losses) = jax.lax.scan(burst, (ts, reset_all(k_reset)),
                                            (step_keys, jax.random.split(k_learn, bursts)))
        return ts, jax.tree.map(lambda x: x.reshape(T, *x.shape[2:]), r), jax.tree.map(jnp.mean, losses)

    def rollout_and_learn(ts: TrainState, learner: str):
        key, k_roll, k_learn = jax.random.split(ts.key, 3)
        ts = ts.replace(key=key)
        if cfg.update_every:
            ts, r, losses = interleaved(ts, learner, k_roll, k_learn)
        else:
            r = rollout(ts.pro.actor_params, ts.adv.actor_params, ts.obs_stats, ts.alpha, k_roll, cfg.train_source)
            ts, losses = learn_step(store(ts, r), learner, k_learn, cfg.updates_per_rollout)
        steps = T * B
        summary = jax.tree.map(jnp.mean, episode_summary(r))
        if learner == "both":  # simultaneous schedule: both agents' counters count the rollout
            ts = ts.replace(pro_env_steps=ts.pro_env_steps + steps, adv_env_steps=ts.adv_env_steps + steps)
            return ts, {f"{who}/{k}": v for who in ("pro", "adv") for k, v in {**summary, **losses[who]}.items()}
        if learner == "pro":
            ts = ts.replace(pro_env_steps=ts.pro_env_steps + steps)
        else:
            ts = ts.replace(adv_env_steps=ts.adv_env_steps + steps)
        return ts, {**summary, **losses[learner]}

    def phase(ts: TrainState, learner: str, n_rollouts: int):
        ts, m = jax.lax.scan(lambda s, _: rollout_and_learn(s, learner), ts, None, length=n_rollouts)
        return ts, jax.tree.map(jnp.mean, m)

    def iteration(ts: TrainState, _):
        metrics = {}
        if cfg.schedule == "simultaneous":
            if cfg.pro_rollouts:
                ts, m = phase(ts, "both" if cfg.learns_adversary else "pro", cfg.pro_rollouts)
                metrics.update(m if cfg.learns_adversary else {f"pro/{k}": v for k, v in m.items()})
        else:
            if cfg.pro_rollouts:
                ts, m = phase(ts, "pro", cfg.pro_rollouts)
                metrics.update({f"pro/{k}": v for k, v in m.items()})
            if cfg.learns_adversary:
                ts, m = phase(ts, "adv", cfg.adv_rollouts)
                metrics.update({f"adv/{k}": v for k, v in m.items()})
        ts = ts.replace(iteration=ts.iteration + 1)
        metrics.update(iteration=ts.iteration, env_steps=ts.env_steps)
        return ts, metrics

    def train_chunk(ts: TrainState):
        return jax.lax.scan(iteration, ts, None, length=cfg.iterations_per_chunk)

    def warmup(ts: TrainState) -> TrainState:
        source = "random" if cfg.train_source == "adversary" else "zero"

        def body(s, _):
            key, k = jax.random.split(s.key)
            r = rollout(s.pro.actor_params, s.adv.actor_params, s.obs_stats, s.alpha, k, source,
                        random_protagonist=True)
            return store(s.replace(key=key), r), None

        ts, _ = jax.lax.scan(body, ts, None, length=cfg.warmup_rollouts)
        return ts

    return Trainer(init=init, warmup=warmup, train_chunk=train_chunk, rollout=rollout, pro=pro, adv=adv)


def episode_summary(r: Rollout) -> dict:
    """Per-episode results of a rollout: return, and the success notions the task reports, each [B]."""
    out = {"return": r.reward.sum(0)}
    if "success_once" in r.metrics:
        out["success_once"] = r.metrics["success_once"][-1]
    if "success" in r.metrics:
        out["success_final"] = r.metrics["success"][-1]
    return out
