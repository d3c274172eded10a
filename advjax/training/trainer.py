"""Adversarial SAC training as pure, jitted functions: rollouts, replay, alternating phases.

The paper's Algorithm 1: each iteration runs M episodes in which only the protagonist learns (the adversary
acts, frozen), then N episodes in which only the adversary learns (the protagonist frozen). Here an episode
batch is `num_envs` episodes stepped together (all envs reset together with fresh keys, then
`episode_length` steps), an iteration is one `lax.scan` over its rollouts, each followed by gradient updates
(whose, its Plan says: see Schedules), and a chunk of training is a `lax.scan` over iterations. The rollout is
traced once, whatever the schedule, so the physics compiles once per chunk, not once per phase. The host calls
`train_chunk` repeatedly and logs, evaluates and checkpoints between calls.

Adversary objectives (`adversary_objective`):
  * "consistent" (default): the adversary is a standard SAC agent on r_adv = -r. Its critic learns its own
    soft value of -r (entropy counted as its own bonus) and its actor maximises that: a well-posed
    maximum-entropy game.
  * "literal": the paper's form. The adversary's critic learns the protagonist-style soft value of r
    (target r + gamma * (min Q' - T log pi'), T the SAC temperature) and its actor minimises
    T log pi + min(Q1, Q2). This mixes signs (the critic counts the adversary's entropy as reward for the protagonist while the actor
    minimises it, and min over twin critics is the optimistic choice for a minimiser); kept for comparison.

Schedules (`schedule`) as plans: a schedule is a function of the config to a `Plan`, host data built once per run
(PLANS, make_plan), one row per rollout of an iteration, in order, and per agent a bool column: whether that
agent updates (`updates_per_rollout` updates) after that rollout; where both do, the protagonist updates first.
An agent's env-step counter counts the rollouts after which it learns, and its metrics ("pro/...", "adv/...";
only an agent that learns in some row has them) are the means over those rollouts, its phase. Every plan runs
through the same code: an iteration is one scan over the plan's rows, each `rollout_and_learn(p, ts, row)`.
Where the plan has several kinds of row, the updates after a rollout are one conditional over them chosen by
the scanned row (the idle agent's losses zero); a column that is constant is static, so an agent that never
learns is never traced and one that always learns needs no conditional. A new schedule is a new plan function
(or a Plan passed to `make_trainer`), not a new path through the chunk.
  * "alternating" (default): Algorithm 1 as above, `pro_rollouts` rows where the protagonist learns, then
    `adv_rollouts` rows where the adversary does.
  * "simultaneous": `pro_rollouts` rows after each of which the protagonist, then the adversary, learns (what
    the paper's code did for the two-robot task); `adv_rollouts` is unused, and both agents' env-step counters
    count every rollout.
  * normal SAC (or an adversary that does not learn): the same plans with the adversary's column all false
    (alternating: no adversary rows).

Interleaved updates (`update_every` = k > 0, any plan): a rollout's T steps run in bursts of k; after
each burst its transitions are stored and the row's learning agent(s) take updates_per_rollout * k / T updates, so
later steps of the episode act with the updated policies. Episodes stay whole, so phases still end at episode
ends, and the env keys are those of the un-interleaved rollout.

External disturbance (`disturbance_mode="external"`): the adversary drives a second robot, the env action is
concat(a_pro, alpha * a_adv), and the adversary acts on its own view `env.adversary_obs(state)` where the env
has one. Training keeps alpha = 1 (the paper does not scale the other robot in training; alpha is a test-time
factor of evaluation only), whatever `cfg.alpha` says.

Goal-conditioned tasks (envs with a pure `compute_reward(achieved, desired)`) store whole episodes in a
`her.EpisodeBuffer` of `buffer_capacity // episode_length` episode slots and sample with HER's "future"
relabelling (`her_k` relabelled goals per original; 0 keeps the stored goals). The buffer keeps goals apart from
observations (the env's `split_goal` / `join_goal` define its layout) and the sampler joins the (possibly
relabelled) goal back. Only one-step targets; episodes only truncate, so every transition bootstraps.

Normal SAC (`algo="sac"`) is the same code with the adversary's action fixed to zero (alpha has no effect)
and a plan without adversary rows, so the protagonist gets the same number of episodes and updates as in Adv-SAC.
"""


from __future__ import annotations

import functools
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from advjax.training import sharding
from advjax.training import players
from advjax.training.acting import (Acting, agent_input, episode_summary, init_obs_stats, make_acting, update_obs_stats)
from advjax.config import TrainConfig
from advjax.training.players import Agents, Lineup, is_goal_task, sizes
from advjax.training.target import CHECK_KEY, conditions
from advjax.agents.replay import make_replay
from advjax.agents.sac import SAC, make_sac, mean_metrics
from advjax.types import Replay, Role, Rollout, Schedule, Source, Trainer, TrainState


AGENTS = (Role.PRO, Role.ADV)  # a plan's columns, and the order in which agents learning after one rollout update


class Plan(NamedTuple):
    """Who learns after each rollout of an iteration: one row per rollout, in order, and per agent a column, true
    where that agent updates after that rollout (both: the protagonist first). Host data (numpy), static to the
    compiled chunk, which is one scan over the rows (run_plan); an agent's phase, whose rollouts its metrics
    average, is the rows where it learns. A schedule is a function of the config to a Plan (PLANS)."""

    pro: np.ndarray  # [rollouts] bool: the protagonist updates after that rollout
    adv: np.ndarray  # [rollouts] bool: the adversary does

    @classmethod
    def of(cls, pro, adv) -> "Plan":
        pro, adv = (np.array(c, bool).reshape(-1) for c in (pro, adv))
        if pro.shape != adv.shape:
            raise ValueError(f"a plan's columns must have one entry per rollout, got {pro.size} and {adv.size}")
        for c in (pro, adv):
            c.setflags(write=False)
        return cls(pro=pro, adv=adv)

    @property
    def rollouts(self) -> int:
        return int(self.pro.size)

    def column(self, who: Role) -> np.ndarray:
        return self.pro if who == Role.PRO else self.adv

    def rows(self, who: Role) -> np.ndarray:
        """The rows where `who` learns: its phase."""
        return np.flatnonzero(self.column(who))

    @property
    def kinds(self) -> tuple[tuple[bool, bool], ...]:
        """The distinct rows, (protagonist, adversary) flags, in order of first appearance."""
        return tuple(dict.fromkeys(zip(self.pro.tolist(), self.adv.tolist())))

    def scanned(self):
        """(xs, row): what the chunk scans over the rows (None where nothing varies) and the function of one
        row's slice of it to that row's Row. An agent's flag is static (a Python bool) where its column is
        constant, so an agent that never learns is not traced and one that always does costs no conditional."""
        kinds, xs, fixed = self.kinds, {}, {}
        for who in AGENTS:
            col = self.column(who)
            if col.all() or not col.any():
                fixed[who] = bool(col[0]) if col.size else False
            else:
                xs[who] = jnp.asarray(col)
        if len(kinds) > 1:
            which = np.asarray([kinds.index(k) for k in zip(self.pro.tolist(), self.adv.tolist())])
            xs["which"] = jnp.asarray(which == 1) if len(kinds) == 2 else jnp.asarray(which, jnp.int32)

        def row(x) -> Row:
            x = x or {}
            flag = {who: fixed[who] if who in fixed else x[who] for who in AGENTS}
            return Row(pro=flag[Role.PRO], adv=flag[Role.ADV], kinds=kinds, which=x.get("which"))

        return (xs or None), row


class Row(NamedTuple):
    """One plan row as the chunk traces it: each agent's flag a Python bool where its column is constant, else
    a traced bool; `kinds` the plan's distinct rows and `which` the traced index of this one among them
    (a bool where there are two), None where there is one."""

    pro: Any
    adv: Any
    kinds: tuple
    which: Any = None

    def trained(self) -> tuple[bool, bool]:
        """Whether each agent learns in some row of the plan."""
        return tuple(any(k[i] for k in self.kinds) for i in range(len(AGENTS)))


class CheckRows(NamedTuple):
    """The target check (advjax.training.target: `episodes` per condition, the protagonist deterministic, one
    fixed key) as rollouts of the training chunk's own rows, so that its physics is the chunk's: the chunk's
    last `iterations` iterations run `rows` rollouts of num_envs envs whose envs lay the conditions' episodes out
    one after another (env j of check row r is slot r * num_envs + j: condition slot // episodes, episode slot %
    episodes; slots past the last condition idle), store nothing, update no agent and count nothing. An episode's
    reset key is that of the check's own program, so with num_envs = episodes the rows replay its episodes."""

    names: tuple  # the conditions (advjax.training.target.conditions)
    alphas: np.ndarray  # [conditions]
    learned: np.ndarray  # [conditions] bool: the run's own adversary disturbs (else uniform noise)
    episodes: int  # per condition
    rows: int  # check rollouts
    iterations: int  # the chunk iterations they take (the rest of their rows skipped)

    def layout(self, num_envs: int, row: jax.Array):
        """Check row `row`'s envs (traced index): (condition index, episode index, whether the slot is used), [B]."""
        slot = row * num_envs + jnp.arange(num_envs)
        n = len(self.names)
        return jnp.minimum(slot // self.episodes, n - 1), slot % self.episodes, slot < n * self.episodes


def check_rows(cfg: TrainConfig, plan: Plan, episodes: int) -> CheckRows | None:
    """The check of at least `episodes` per condition as chunk rows, or None where the chunk cannot run it
    (interleaved updates, a plan without rollouts) or its rows would step more than twice the envs it uses
    (num_envs much larger than the check: its own program of 3 x episodes envs is cheaper there). The rows'
    envs step anyway, so the check takes as many episodes per condition as they hold (16 asked of 3 conditions
    in 64 envs: 21 each): the same physics, a less lucky read."""
    if not episodes or cfg.update_every or not plan.rollouts:
        return None
    c = conditions(cfg)
    rows = -(-len(c.names) * episodes // cfg.num_envs)
    if rows * cfg.num_envs > 2 * len(c.names) * episodes:
        return None
    filled = rows * cfg.num_envs // len(c.names)
    return CheckRows(c.names, c.alphas, c.learned, filled, rows, -(-rows // plan.rollouts))


def alternating_plan(cfg: TrainConfig) -> Plan:
    """Algorithm 1: pro_rollouts rows where the protagonist learns, then adv_rollouts where the adversary does
    (none where it does not learn: normal SAC)."""
    n_pro, n_adv = cfg.pro_rollouts, cfg.adv_rollouts if cfg.learns_adversary else 0
    adv = np.arange(n_pro + n_adv) >= n_pro
    return Plan.of(pro=~adv, adv=adv)


def simultaneous_plan(cfg: TrainConfig) -> Plan:
    """pro_rollouts rows after each of which the protagonist, then the adversary (where it learns), updates."""
    return Plan.of(pro=np.ones(cfg.pro_rollouts, bool), adv=np.full(cfg.pro_rollouts, cfg.learns_adversary))


PLANS = {Schedule.ALTERNATING: alternating_plan, Schedule.SIMULTANEOUS: simultaneous_plan}


def make_plan(cfg: TrainConfig) -> Plan:
    """The plan of cfg.schedule."""
    return PLANS[cfg.schedule](cfg)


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


def check_run(env, cfg: TrainConfig, mesh, plan: Plan):
    """Raises ValueError where `cfg` (and its plan) does not fit `env` or the mesh; returns the mesh, or None
    when the run is the single-device program."""
    goal_task = is_goal_task(env)
    if goal_task and cfg.n_step > 1:
        raise ValueError(f"n_step {cfg.n_step} is not supported with HER (goal-conditioned {cfg.task}); use 1")
    check_interleaving(env, cfg, goal_task)
    if not sharding.is_sharded(mesh):
        return None
    sharding.check_divisible("num_envs", cfg.num_envs, mesh)
    if goal_task:
        sharding.check_divisible("HER episode slots", her_episode_slots(env, cfg), mesh)
    else:
        sharding.check_divisible("buffer_capacity", cfg.buffer_capacity, mesh)
    for who, used in (("protagonist", plan.pro.any()), ("adversary", plan.adv.any())):
        if used:
            sharding.check_divisible(f"{who} batch_size", getattr(cfg, who).batch_size, mesh)
    return mesh


class Parts(NamedTuple):
    """The static pieces of one run that its pure functions close over."""

    env: Any
    cfg: TrainConfig
    pro: SAC  # the protagonist's SAC functions
    adv: SAC  # the adversary's
    acting: Acting  # rollouts of cfg.num_envs envs
    agents: Agents  # the policies of both agents
    replay: Replay
    mesh: Any  # None: one device
    plan: Plan  # who learns after each rollout of an iteration
    check: CheckRows | None = None  # the target check as rows of the training chunk

    def split(self, tree):
        return sharding.constrain_batch(tree, self.mesh)

    def constrain(self, ts: TrainState) -> TrainState:
        return sharding.constrain_train_state(ts, self.mesh)


def init(p: Parts, key: jax.Array) -> TrainState:
    k_pro, k_adv, key = jax.random.split(key, 3)
    zero = jnp.zeros((), jnp.int32)
    ts = TrainState(pro=p.pro.init(k_pro), adv=p.adv.init(k_adv), buffer=p.replay.init(),
                    obs_stats=init_obs_stats(p.acting.size),
                    alpha=jnp.asarray(p.cfg.training_alpha(), jnp.float32), key=key, iteration=zero,
                    env_steps=zero, pro_env_steps=zero, adv_env_steps=zero)
    return p.constrain(ts)


def store(p: Parts, ts: TrainState, r: Rollout) -> TrainState:
    """The rollout's steps into the replay, both agents' observation statistics and the env-step counter."""
    adv_obs = r.obs if r.adv_obs is None else r.adv_obs
    ts = ts.replace(buffer=p.replay.insert(ts.buffer, r),
                    obs_stats=update_obs_stats(p.cfg.normalize_obs, ts.obs_stats, r.obs, adv_obs),
                    env_steps=ts.env_steps + r.reward.shape[0] * r.reward.shape[1])
    return p.constrain(ts)  # buffer rows stay split, the rest replicated


def training_players(p: Parts, ts: TrainState) -> tuple[players.Policy, players.Policy]:
    """The protagonist (sampling) and the training disturbance (cfg.train_source; the adversary sampling)."""
    return (p.agents.protagonist(ts.pro.actor_params, ts.obs_stats),
            p.agents.disturbance(p.cfg.train_source, ts.adv.actor_params, ts.obs_stats))


def learn(p: Parts, ts: TrainState, learner: Role, key: jax.Array, n_updates: int):
    """n_updates of one agent on batches from the replay: (ts, its losses averaged over the updates)."""
    agent, sac = (ts.pro, p.pro) if learner == Role.PRO else (ts.adv, p.adv)

    def sample(k):
        t = p.replay.sample(ts.buffer, k, learner)
        norm = p.cfg.normalize_obs
        return t.replace(obs=agent_input(norm, t.obs, ts.obs_stats, learner),
                         next_obs=agent_input(norm, t.next_obs, ts.obs_stats, learner))

    def body(a, k):
        k_sample, k_update = jax.random.split(k)
        # Split over the devices, the batch's losses are still means over the global batch, so XLA's
        # partitioned gradients are per-device partial sums all-reduced: gradients averaged over devices.
        return sac.update(a, p.split(sample(k_sample)), k_update)

    agent, metrics = jax.lax.scan(body, agent, jax.random.split(key, n_updates))
    metrics = mean_metrics(metrics)
    return (ts.replace(pro=agent) if learner == Role.PRO else ts.replace(adv=agent)), metrics


def learn_kind(p: Parts, ts: TrainState, kind: tuple[bool, bool], trained: tuple[bool, bool], key: jax.Array,
               n_updates: int):
    """n_updates of each agent that learns in `kind` (its (protagonist, adversary) flags; both: the protagonist,
    then the adversary, on the two halves of the key): (ts, {Role.PRO: .., Role.ADV: ..}), an agent's losses
    zero where it is idle here but `trained` (it learns in another row of the plan), empty where it is not."""
    if all(kind):
        k_pro, k_adv = jax.random.split(key)
        ts, pro_losses = learn(p, ts, Role.PRO, k_pro, n_updates)
        ts, adv_losses = learn(p, ts, Role.ADV, k_adv, n_updates)
        return ts, {Role.PRO: pro_losses, Role.ADV: adv_losses}
    before, losses = ts, {}
    for who, learns in zip(AGENTS, kind):
        if learns:
            ts, losses[who] = learn(p, ts, who, key, n_updates)
    for who, learns, trains in zip(AGENTS, kind, trained):
        if not learns:
            shape = jax.eval_shape(lambda who=who: learn(p, before, who, key, n_updates)[1]) if trains else {}
            losses[who] = jax.tree.map(lambda x: jnp.zeros(x.shape, x.dtype), shape)
    return ts, losses


def learn_step(p: Parts, ts: TrainState, row: Row, key: jax.Array, n_updates: int):
    """learn_kind() of the plan row `row`. Where the plan has several kinds of row, the agents' updates are one
    conditional over them chosen at run time (row.which), so that one program, and one copy of the physics
    before it, serves every row (both phases of Algorithm 1); where it has one, only its learners are traced."""
    trained = row.trained()
    branches = [functools.partial(learn_kind, p, ts, kind, trained, key, n_updates) for kind in row.kinds]
    if row.which is None:
        return branches[0]()
    if len(branches) == 2:
        return jax.lax.cond(row.which, branches[1], branches[0])
    return jax.lax.switch(row.which, branches)


def interleaved(p: Parts, ts: TrainState, row: Row, k_roll: jax.Array, k_learn: jax.Array):
    """One rollout in bursts of update_every steps, each stored and followed by its share of the updates;
    the same env keys as a whole rollout. (ts, the whole Rollout, losses averaged over the bursts)."""
    cfg, T = p.cfg, p.env.episode_length
    bursts = T // cfg.update_every
    k_reset, k_steps = jax.random.split(k_roll)
    step_keys = jax.random.split(k_steps, T).reshape(bursts, cfg.update_every)

    def burst(carry, xs):
        ts, states = carry
        keys, k = xs
        states, r = p.acting.steps(states, keys, *training_players(p, ts), ts.alpha)
        ts, losses = learn_step(p, store(p, ts, r), row, k, cfg.updates_per_rollout // bursts)
        return (ts, states), (r, losses)

    (ts, _), (r, losses) = jax.lax.scan(burst, (ts, p.acting.reset(k_reset)),
                                        (step_keys, jax.random.split(k_learn, bursts)))
    # Each burst's actor_updated is the share of its updates that ran the actor: the weights across bursts.
    return ts, jax.tree.map(lambda x: x.reshape(T, *x.shape[2:]), r), {w: mean_metrics(m) for w, m in losses.items()}


def counted(counter: jax.Array, learns, steps: int) -> jax.Array:
    """An agent's env-step counter after a rollout of `steps` steps, counted where the agent learns after it."""
    if learns is True:
        return counter + steps
    if learns is False:
        return counter
    return counter + jnp.where(learns, steps, 0)


def zeros_of(shapes):
    return jax.tree.map(lambda x: jnp.zeros(x.shape, x.dtype), shapes)


def warmup_players(p: Parts) -> tuple[players.Policy, players.Policy]:
    """The warm-up's players: uniform random actions of the protagonist, and of the adversary where it trains
    (cfg.train_source "adversary"; else the training disturbance's source without params: zero or noise)."""
    source = Source.RANDOM if p.cfg.train_source == Source.ADVERSARY else Source.ZERO
    return players.uniform(p.acting.size.pro_action), p.agents.disturbance(source)


class Special(NamedTuple):
    """What a row of a warm-up call or of the check runs instead of training (traced; see chunk)."""

    warm: Any = False  # a warm-up rollout: the warm-up's players and keys, stored, no updates
    check: Any = False  # a check rollout: the check's players, keys and amplitudes, nothing stored
    check_row: Any = 0  # which check row (CheckRows.layout)


def check_players(p: Parts, ts: TrainState, cond: jax.Array):
    """The check's disturbance per env of a check row: the run's own adversary (sampling) where its condition's
    `learned` holds, else uniform noise."""
    noise = players.uniform(p.acting.size.adv_action)
    if not p.check.learned.any():
        return noise
    own = jnp.asarray(p.check.learned)[cond][:, None]
    adversary = p.agents.adversary(ts.adv.actor_params, ts.obs_stats)
    return lambda state, key: jnp.where(own, adversary(state, key), noise(state, key))


def rollout_and_learn(p: Parts, ts: TrainState, row: Row, special: Special | None = None):
    """One rollout of the training disturbance, stored, and the updates of the agent(s) that learn in the plan
    row `row`, whose env-step counters count the rollout: (ts, {"rollout": the rollout's summary, Role.PRO: the
    protagonist's losses, Role.ADV: the adversary's}), the same structure for every row of a plan (learn_kind's
    losses: zero where the agent is idle in this row, empty where it learns in no row).

    `special` (None: a training row) may make it, by traced flags, a warm-up rollout instead (as `warmup` runs
    it: the warm-up's players, the key split as warmup splits it, stored, no updates and no agent's env-step
    count) or, where the run has CheckRows (p.check), a check rollout (its players, fixed keys and amplitudes;
    nothing stored, no updates, the run's key untouched; "check" then holds the row's successes per condition).
    The players are chosen and the updates skipped by the flags, so every kind shares one copy of the rollout."""
    cfg = p.cfg
    key, k_roll, k_learn = jax.random.split(ts.key, 3)
    if special is None:
        ts = ts.replace(key=key)
        if cfg.update_every:
            ts, r, losses = interleaved(p, ts, row, k_roll, k_learn)
        else:
            r = p.acting.rollout(*training_players(p, ts), ts.alpha, k_roll)
            ts, losses = learn_step(p, store(p, ts, r), row, k_learn, cfg.updates_per_rollout)
        extra = {}
    else:
        warm, check = special.warm, special.check
        warm_key, k_warm = jax.random.split(ts.key)
        ts = ts.replace(key=jnp.where(check, ts.key, jnp.where(warm, warm_key, key)))
        (pro, dist), (w_pro, w_dist) = training_players(p, ts), warmup_players(p)
        alpha, roll_key = ts.alpha, jnp.where(warm, k_warm, k_roll)
        if p.check is not None:
            cond, episode, used = p.check.layout(cfg.num_envs, special.check_row)
            pro = p.agents.protagonist(ts.pro.actor_params, ts.obs_stats, deterministic=check)
            dist = players.choose(check, check_players(p, ts, cond), dist)
            alpha = jnp.where(check, jnp.asarray(p.check.alphas)[cond][:, None], alpha)
            roll_key = jnp.where(check, jax.random.key(CHECK_KEY), roll_key)
        # acting.rollout's reset and steps; each check env resets as its episode does in the check's own program
        # (make_target_check)
        k_reset, k_steps = jax.random.split(roll_key)
        reset_keys = None
        if p.check is not None:
            reset_keys = jnp.where(check, jax.random.split(k_reset, p.check.episodes)[episode],
                                   jax.random.split(k_reset, cfg.num_envs))
        states = p.acting.reset(k_reset, keys=reset_keys)
        r = p.acting.steps(states, jax.random.split(k_steps, p.env.episode_length), players.choose(warm, w_pro, pro),
                           players.choose(warm, w_dist, dist), alpha).rollout
        if p.check is not None:
            ts = jax.lax.cond(check, lambda: ts, lambda: store(p, ts, r))
            won = episode_summary(r)["success_once"] * used
            hits = jnp.zeros(len(p.check.names), won.dtype).at[cond].add(won)
            extra = {"check": jnp.where(check, hits, 0.0)}
        else:
            ts, extra = store(p, ts, r), {}
        # jitted, so that its shapes (the skipped branch's zeros) and the conditional share one trace
        learned = jax.jit(functools.partial(learn_step, p, ts, row, k_learn, cfg.updates_per_rollout))
        zeros = zeros_of(jax.eval_shape(learned)[1])
        idle = jnp.logical_or(warm, check)
        ts, losses = jax.lax.cond(idle, lambda: (ts, zeros), learned)
        row = row._replace(pro=jnp.logical_and(row.pro, ~idle), adv=jnp.logical_and(row.adv, ~idle))
    steps = r.reward.shape[0] * r.reward.shape[1]
    summary = jax.tree.map(jnp.mean, episode_summary(r))
    ts = ts.replace(pro_env_steps=counted(ts.pro_env_steps, row.pro, steps),
                    adv_env_steps=counted(ts.adv_env_steps, row.adv, steps))
    return ts, {"rollout": summary, **losses, **extra}


def phase_rows(x: jax.Array, rows: np.ndarray):
    """The entries `rows` (host indices, ascending) of x's leading axis: all of x, a slice where contiguous."""
    if rows.size == x.shape[0]:
        return x
    if rows[-1] - rows[0] + 1 == rows.size:
        return x[int(rows[0]):int(rows[-1]) + 1]
    return x[rows]


def run_plan(p: Parts, ts: TrainState, plan: Plan, special=None):
    """The plan's rollouts as one scan over its rows (one copy of the rollout and the replay, whatever the
    plan): (ts, {role: its metrics}) for each agent that learns in some row, its metrics (the rollout summaries
    and its losses) the mean over the rows where it learns, i.e. over its phase.

    `special` (None: a training iteration) is a chunk iteration's traced (warming, warm-up rollouts still to
    run at its first row, checking, its first check row): warming, the first rows run those warm-up rollouts;
    checking, they run the check rows left (p.check.rows); the rest are skipped (see chunk). With check rows the
    metrics hold "check", the iteration's successes per condition."""
    if not plan.rollouts:
        return ts, {}
    xs, row = plan.scanned()
    if special is None:
        body = lambda s, x: rollout_and_learn(p, s, row(x))  # noqa: E731
    else:
        xs = {"plan": xs, "index": jnp.arange(plan.rollouts)}
        warming, warm_left, checking, check_first = special
        n_check = p.check.rows if p.check is not None else 0

        def body(s, x):
            kind = Special(warm=warming, check=checking, check_row=check_first + x["index"])
            # jitted, so that its shapes (the skipped rows' zero metrics) and the conditional share one trace
            run = jax.jit(lambda s: rollout_and_learn(p, s, row(x["plan"]), kind))
            skipped = zeros_of(jax.eval_shape(run, s)[1])
            skip = (warming & (x["index"] >= warm_left)) | (checking & (kind.check_row >= n_check))
            return jax.lax.cond(skip, lambda s: (s, skipped), run, s)
    ts, m = jax.lax.scan(body, ts, xs, length=plan.rollouts)
    metrics = {}
    for who in AGENTS:
        rows = plan.rows(who)
        if rows.size:
            metrics[who] = mean_metrics(jax.tree.map(lambda x: phase_rows(x, rows), {**m["rollout"], **m[who]}))
    if "check" in m:
        metrics["check"] = m["check"].sum(0)
    return ts, metrics


def phase(p: Parts, ts: TrainState, learner: Role, n_rollouts: int):
    """n_rollouts rollouts after each of which `learner` (Role.PRO or Role.ADV) learns, run alone: a plan of one
    phase. (ts, its metrics, unprefixed)."""
    ts, m = run_plan(p, ts, Plan.of(pro=np.full(n_rollouts, learner == Role.PRO),
                                    adv=np.full(n_rollouts, learner == Role.ADV)))
    return ts, m[learner]


def both_phases(p: Parts, ts: TrainState):
    """Algorithm 1's protagonist phase then its adversary phase (alternating_plan) as one scan: (ts,
    {Role.PRO: the protagonist phase's metrics, Role.ADV: the adversary phase's}), each the mean over its own
    rollouts, as two phase() calls give."""
    return run_plan(p, ts, alternating_plan(p.cfg))


def iteration(p: Parts, ts: TrainState, special=None):
    """One iteration of the run's plan (p.plan): its rollouts, each followed by its row's updates, then each
    agent's metrics under its prefix ("pro/...", "adv/..."; only an agent that learns in some row), and the
    iteration and env-step counts. In a warm-up or check iteration of a chunk (`special`: see run_plan and
    chunk) its rows run warm-up or check rollouts instead, or nothing, and the iteration does not count."""
    ts, by_role = run_plan(p, ts, p.plan, special)
    check = by_role.pop("check", None)
    metrics = {f"{who}/{k}": v for who, m in by_role.items() for k, v in m.items()}
    counts = 1 if special is None else (~(special[0] | special[2])).astype(ts.iteration.dtype)
    ts = ts.replace(iteration=ts.iteration + counts)
    metrics.update(iteration=ts.iteration, env_steps=ts.env_steps)
    if check is not None:
        metrics["check"] = check
    return ts, metrics


def train_chunk(p: Parts, ts: TrainState):
    return jax.lax.scan(functools.partial(iteration, p), ts, None, length=p.cfg.iterations_per_chunk)


def chunk(p: Parts, ts: TrainState, warm_left: jax.Array):
    """train_chunk and the warm-up as one program: with `warm_left` (int32 scalar) 0 a training chunk, as
    train_chunk; with warm-up rollouts left, the next min(warm_left, rollouts per chunk) of them, as `warmup`
    runs them (the same players, keys and counts; the buffer the same up to XLA's float rounding, which differs
    between the two programs), in the chunk's own rows (later rows skipped, no iteration counted, metrics
    meaningless). A run then compiles its physics, networks and replay once for both:
    on 2 CPU cores the warm-up's own program was 40 % of the XLA time before the first chunk. The host calls
    it with warm_left = cfg.warmup_rollouts, less the rollouts per chunk each call, until none are left.

    Where the run has CheckRows (p.check, make_trainer's check_episodes), a training chunk then runs the target
    check in p.check.iterations more iterations of the same rows, and the program returns (ts, metrics, each
    condition's success rate: {name: rate}), the rates meaningless in a warm-up call; so the check compiles no
    physics of its own either."""
    per_iteration, n = p.plan.rollouts, p.cfg.iterations_per_chunk
    extra = p.check.iterations if p.check is not None else 0
    warming = warm_left > 0

    def body(ts, i):
        # a warm-up call's check iterations are warm-up iterations with no rollout left: all rows skipped
        checking = (i >= n) & ~warming
        left = jnp.where(i < n, warm_left - i * per_iteration, 0)
        return iteration(p, ts, (warming, left, checking, (i - n) * per_iteration))

    ts, metrics = jax.lax.scan(body, ts, jnp.arange(n + extra, dtype=jnp.int32))
    if p.check is None:
        return ts, metrics
    hits = metrics.pop("check")[n:].sum(0) / p.check.episodes
    metrics = jax.tree.map(lambda x: x[:n], metrics)
    return ts, metrics, {name: hits[i] for i, name in enumerate(p.check.names)}


def warmup(p: Parts, ts: TrainState) -> TrainState:
    """cfg.warmup_rollouts rollouts of uniform random actions of both agents (the adversary's only where it
    trains), stored (warmup_players). `chunk` runs the same inside the training program."""

    def body(s, _):
        key, k = jax.random.split(s.key)
        r = p.acting.rollout(*warmup_players(p), s.alpha, k)
        return store(p, s.replace(key=key), r), None

    ts, _ = jax.lax.scan(body, ts, None, length=p.cfg.warmup_rollouts)
    return ts


def make_trainer(env, cfg: TrainConfig, mesh=None, plan: Plan | None = None, check_episodes: int = 0) -> Trainer:
    """Builds the pure functions of a run on `env` (an advjax env object).

    `plan` (default make_plan(cfg), the plan of cfg.schedule) says who learns after each rollout of an
    iteration.

    `check_episodes` (per condition; 0: none) puts the target check into `chunk` where it fits (check_rows;
    Trainer.check then describes it, else it is None and the check needs its own program).

    `mesh` (advjax.training.sharding.make_mesh) spreads the run over its devices: env states, stored rows, the replay
    buffer's rows and every sampled batch are split along their leading axis, the rest is replicated. None
    (or a one-device mesh) is the single-device program.
    """
    plan = make_plan(cfg) if plan is None else plan
    mesh = check_run(env, cfg, mesh, plan)
    size = sizes(env, cfg.disturbance_mode)
    pro = make_sac(size.obs, size.pro_action, cfg.protagonist)
    adv = make_sac(size.adv_obs, size.adv_action, cfg.adversary_sac())
    split = lambda tree: sharding.constrain_batch(tree, mesh)  # noqa: E731
    acting = make_acting(env, cfg.disturbance_mode, cfg.num_envs, split)
    agents = players.make_agents(env, Lineup.of(cfg), pro.act, adv.act)
    p = Parts(env=env, cfg=cfg, pro=pro, adv=adv, acting=acting, agents=agents,
              replay=make_replay(env, cfg, size, split), mesh=mesh, plan=plan,
              check=check_rows(cfg, plan, check_episodes))  # None where the chunk cannot run it
    return Trainer(init=functools.partial(init, p), warmup=functools.partial(warmup, p),
                   train_chunk=functools.partial(train_chunk, p), acting=acting, agents=agents, pro=pro, adv=adv,
                   chunk=None if cfg.update_every or not plan.rollouts else functools.partial(chunk, p),
                   check=p.check)
