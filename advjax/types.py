"""The names and data types every module shares: one spelling for each role, source, mode and option, and the
pytrees that flow between acting, replay and learning.

The enums are `StrEnum`s: they equal their strings ("pro" == Role.PRO), so configs and JSON keep plain
strings, and they are hashable static arguments of jitted functions.
"""

from __future__ import annotations

import enum
import numbers
from typing import Any, Callable, NamedTuple

import flax.struct
import jax
import optax

Params = Any  # flax variables


class Role(enum.StrEnum):
    """Who learns (or acts): the protagonist or the adversary (a schedule's Plan says who learns after each
    rollout, advjax.training.trainer)."""

    PRO = "pro"
    ADV = "adv"


class Source(enum.StrEnum):
    """Where the adversary's action comes from: the learned adversary, uniform noise U(-1, 1), or zero (no
    disturbance, or a locked second robot)."""

    ADVERSARY = "adversary"
    RANDOM = "random"
    ZERO = "zero"


class Mode(enum.StrEnum):
    """How the adversary's action enters the env: on the protagonist's joints, or as a second robot."""

    INTERNAL = "internal"
    EXTERNAL = "external"


class Algo(enum.StrEnum):
    ADV_SAC = "adv-sac"  # protagonist + adversary
    SAC = "sac"  # the adversary's action locked at zero


class Objective(enum.StrEnum):
    """The adversary's objective (TrainConfig.adversary_objective, SACConfig.objective)."""

    CONSISTENT = "consistent"  # standard SAC on the reward it is fed (the adversary gets -r)
    LITERAL = "literal"  # the paper's form: critic on r, actor minimising temperature * log pi + min Q


class Schedule(enum.StrEnum):
    ALTERNATING = "alternating"  # Algorithm 1: protagonist phase, then adversary phase
    SIMULTANEOUS = "simultaneous"  # both agents update after every rollout


# The largest disturbance amplitude anything accepts. In the internal mode an adversary at alpha 2 can already set
# every joint wherever it likes whatever the protagonist does (|a_pro| <= 1, so a_pro + 2 a_adv covers [-1, 1]);
# above 2 only uniform noise changes, towards bang-bang. The paper tests 0 to 1.4.
MAX_ALPHA = 2.0


def alpha_problem(value, name: str = "alpha") -> str | None:
    """None when `value` is a disturbance amplitude in [0, MAX_ALPHA], else the one-line message that says so."""
    ok = isinstance(value, numbers.Real) and not isinstance(value, bool) and 0 <= value <= MAX_ALPHA
    if ok:
        return None
    return (f"{name} must be an amplitude in [0, {MAX_ALPHA:g}], got {value} (at {MAX_ALPHA:g} the adversary "
            "alone sets every joint; the paper tests 0 to 1.4)")


ROLES = tuple(Role)
SOURCES = tuple(Source)
MODES = tuple(Mode)
ALGOS = tuple(Algo)
OBJECTIVES = ADVERSARY_OBJECTIVES = tuple(Objective)
SCHEDULES = tuple(Schedule)


@flax.struct.dataclass
class AgentState:
    """Everything one agent learns, plus its optimiser states."""

    actor_params: Params  # flax variables of Actor
    critic_params: Params  # flax variables of Critics, leaves [n_critics, ...]
    target_critic_params: Params  # Polyak average of critic_params, same structure
    log_temperature: jax.Array  # [] float32, log of the entropy temperature
    actor_opt_state: optax.OptState  # Adam state of the actor
    critic_opt_state: optax.OptState  # Adam state of the critics
    temperature_opt_state: optax.OptState  # Adam state of log_temperature
    steps: jax.Array  # [] int32, number of critic updates done so far


@flax.struct.dataclass
class Transition:
    """A (possibly n-step) transition; leading dims [...] are batch/time."""

    obs: jax.Array  # [..., obs_dim] float32
    action: jax.Array  # [..., act_dim] float32, in [-1, 1]
    reward: jax.Array  # [...] float32, (discounted sum of) reward(s), unscaled
    discount: jax.Array  # [...] float32, bootstrap multiplier: gamma^m, or 0 if the episode terminated
    next_obs: jax.Array  # [..., obs_dim] float32, observation the bootstrap value is taken at


@flax.struct.dataclass
class Stored:
    """One replay row: an n-step transition with both players' actions."""

    obs: jax.Array  # [obs_size] float32
    a_pro: jax.Array  # [pro_action_size] float32, the protagonist's own action
    a_adv: jax.Array  # [adv_action_size] float32, the adversary's own action (before alpha)
    reward: jax.Array  # [] float32, n-step discounted protagonist reward
    discount: jax.Array  # [] float32, bootstrap multiplier
    next_obs: jax.Array  # [obs_size] float32


@flax.struct.dataclass
class StoredOwnGamma(Stored):
    """A replay row whose window is also discounted with the adversary's own gamma (where it differs from the
    protagonist's; otherwise rows are plain Stored, the layout of every earlier checkpoint)."""

    adv_reward: jax.Array  # [] float32, n-step discounted protagonist reward under the adversary's gamma
    adv_discount: jax.Array  # [] float32, the adversary's bootstrap multiplier


@flax.struct.dataclass
class ObsStats:
    """Each agent's observation statistics (running_statistics states, or anything with `mean` and `std`).

    The adversary keeps its own: in external mode it sees the scene from the second robot's side, and in
    evaluation the two agents may come from different runs.
    """

    pro: Any  # running_statistics.RunningStatisticsState of the protagonist's input (its goal included)
    adv: Any  # the same of the adversary's input


@flax.struct.dataclass
class TrainState:
    """The complete state of a run: restoring it continues the run exactly."""

    pro: AgentState  # protagonist
    adv: AgentState  # adversary
    buffer: Any  # the Replay's state: replay.ReplayState of Stored rows, or her.EpisodeBuffer for goal tasks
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


class Trainer(NamedTuple):
    """Pure functions of one run, built by advjax.training.trainer.make_trainer."""

    init: Callable[[jax.Array], TrainState]  # key -> TrainState
    warmup: Callable[[TrainState], TrainState]  # random-action rollouts into the replay
    train_chunk: Callable[[TrainState], tuple[TrainState, dict]]  # -> (TrainState, metrics [iterations_per_chunk])
    acting: Any  # advjax.training.acting.Acting of num_envs envs (its rollout takes advjax.training.players policies)
    agents: Any  # advjax.training.players.Agents: the run's policy builders
    pro: Any  # advjax.agents.sac.SAC: the protagonist's functions
    adv: Any  # advjax.agents.sac.SAC: the adversary's
    # (TrainState, warm-up rollouts left: int32 scalar) -> train_chunk's (TrainState, metrics): with 0 left a
    # training chunk, else the warm-up's next rollouts in the same program (its metrics then mean nothing); None
    # where the warm-up cannot share it (interleaved updates). See advjax.training.trainer.chunk.
    chunk: Callable[[TrainState, jax.Array], tuple] | None = None
    # advjax.training.trainer.CheckRows where make_trainer's check_episodes put the target check into `chunk`,
    # which then returns (TrainState, metrics, {condition: success rate}); None: the check needs its own program
    check: Any = None


class Replay(NamedTuple):
    """One replay interface (optax's style: a tuple of pure functions), implemented by the flat ring of
    n-step rows (advjax.agents.replay.flat_replay) and by HER's episode buffer (advjax.agents.her.her_replay); a run picks
    one with advjax.agents.replay.make_replay."""

    init: Callable[[], Any]  # () -> empty buffer
    insert: Callable[[Any, "Rollout"], Any]  # (buffer, Rollout [t, B, ...]) -> buffer with its steps stored
    # (buffer, key, learner: Role.PRO or Role.ADV) -> that learner's Transition batch [batch_size, ...], its
    # reward the learner's own (the adversary's by its objective), observations not yet normalised
    sample: Callable[[Any, jax.Array, str], "Transition"]
