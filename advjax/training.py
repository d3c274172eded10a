"""Adversarial SAC training as pure, jitted functions: rollouts, replay, alternating phases.

The paper's Algorithm 1: each iteration runs M episodes in which only the protagonist learns (the adversary
acts, frozen), then N episodes in which only the adversary learns (the protagonist frozen). Here an episode
batch is `num_envs` episodes stepped together (all envs reset together with fresh keys, then
`episode_length` steps), a phase is a `lax.scan` over such rollouts each followed by gradient updates, and a
chunk of training is a `lax.scan` over iterations. The two phases of an iteration run as one scan whose scanned
flag picks the learning agent (a conditional), so the physics compiles once per chunk, not once per phase.
The host calls `train_chunk` repeatedly and logs, evaluates and checkpoints between calls.

Adversary objectives (`adversary_objective`):
  * "consistent" (default): the adversary is a standard SAC agent on r_adv = -r. Its critic learns its own
    soft value of -r (entropy counted as its own bonus) and its actor maximises that: a well-posed
    maximum-entropy game.
  * "literal": the paper's form. The adversary's critic learns the protagonist-style soft value of r
    (target r + gamma * (min Q' - T log pi'), T the SAC temperature) and its actor minimises
    T log pi + min(Q1, Q2). This mixes signs (the critic counts the adversary's entropy as reward for the protagonist while the actor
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
relabelling (`her_k` relabelled goals per original; 0 keeps the stored goals). The buffer keeps goals apart from
observations (the env's `split_goal` / `join_goal` define its layout) and the sampler joins the (possibly
relabelled) goal back. Only one-step targets; episodes only truncate, so every transition bootstraps.

Normal SAC (`algo="sac"`) is the same code with the adversary's action fixed to zero (alpha has no effect)
and no adversary phase, so the protagonist gets the same number of episodes and updates as in Adv-SAC.
"""


from __future__ import annotations

import functools
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp

from advjax import sharding
from advjax import players
from advjax.acting import Acting, agent_input, episode_summary, init_obs_stats, make_acting, update_obs_stats
from advjax.config import TrainConfig
from advjax.players import Agents, Lineup, is_goal_task, sizes
from advjax.replay import make_replay
from advjax.sac import SAC, make_sac, mean_metrics
from advjax.types import Replay, Role, Rollout, Schedule, Source, Trainer, TrainState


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


def check_run(env, cfg: TrainConfig, mesh):
    """Raises ValueError where `cfg` does not fit `env` or the mesh; returns the mesh, or None when the run is
    the single-device program."""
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
    for who, used in (("protagonist", cfg.pro_rollouts > 0), ("adversary", cfg.learns_adversary)):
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


def learn_step(p: Parts, ts: TrainState, learner, key: jax.Array, n_updates: int):
    """n_updates of `learner` (Role.BOTH: the protagonist, then the adversary): (ts, losses of each agent that
    learned, by role). `learner` may also be a traced bool, true for the adversary: both agents' updates are
    then one conditional chosen at run time, with the idle agent's losses zero, so that one program (and one
    copy of the physics before it) serves both phases of Algorithm 1."""
    if not isinstance(learner, Role):
        return learn_either(p, ts, learner, key, n_updates)
    if learner != Role.BOTH:
        ts, losses = learn(p, ts, learner, key, n_updates)
        return ts, {learner: losses}
    k_pro, k_adv = jax.random.split(key)
    ts, pro_losses = learn(p, ts, Role.PRO, k_pro, n_updates)
    ts, adv_losses = learn(p, ts, Role.ADV, k_adv, n_updates)
    return ts, {Role.PRO: pro_losses, Role.ADV: adv_losses}


def learn_either(p: Parts, ts: TrainState, is_adv: jax.Array, key: jax.Array, n_updates: int):
    """learn() of the adversary where `is_adv`, else of the protagonist: (ts, {Role.PRO: .., Role.ADV: ..}), the
    losses of the agent that did not learn zero."""
    shapes = {r: jax.eval_shape(lambda r=r: learn(p, ts, r, key, n_updates)[1]) for r in (Role.PRO, Role.ADV)}

    def branch(learner: Role):
        def run():
            ts_out, losses = learn(p, ts, learner, key, n_updates)
            idle = Role.ADV if learner == Role.PRO else Role.PRO
            return ts_out, {learner: losses, idle: jax.tree.map(lambda x: jnp.zeros(x.shape, x.dtype), shapes[idle])}
        return run

    return jax.lax.cond(is_adv, branch(Role.ADV), branch(Role.PRO))


def interleaved(p: Parts, ts: TrainState, learner, k_roll: jax.Array, k_learn: jax.Array):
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
        ts, losses = learn_step(p, store(p, ts, r), learner, k, cfg.updates_per_rollout // bursts)
        return (ts, states), (r, losses)

    (ts, _), (r, losses) = jax.lax.scan(burst, (ts, p.acting.reset(k_reset)),
                                        (step_keys, jax.random.split(k_learn, bursts)))
    # Each burst's actor_updated is the share of its updates that ran the actor: the weights across bursts.
    return ts, jax.tree.map(lambda x: x.reshape(T, *x.shape[2:]), r), {w: mean_metrics(m) for w, m in losses.items()}


def rollout_and_learn(p: Parts, ts: TrainState, learner):
    """One rollout of the training disturbance, stored, and the learning agent(s)' updates: (ts, metrics).
    `learner` a traced bool (learn_step's, true for the adversary): metrics {"rollout": the rollout's summary,
    Role.PRO: .., Role.ADV: ..} with the idle agent's losses zero."""
    cfg = p.cfg
    key, k_roll, k_learn = jax.random.split(ts.key, 3)
    ts = ts.replace(key=key)
    if cfg.update_every:
        ts, r, losses = interleaved(p, ts, learner, k_roll, k_learn)
    else:
        r = p.acting.rollout(*training_players(p, ts), ts.alpha, k_roll)
        ts, losses = learn_step(p, store(p, ts, r), learner, k_learn, cfg.updates_per_rollout)
    steps = r.reward.shape[0] * r.reward.shape[1]
    summary = jax.tree.map(jnp.mean, episode_summary(r))
    if not isinstance(learner, Role):
        ts = ts.replace(pro_env_steps=ts.pro_env_steps + jnp.where(learner, 0, steps),
                        adv_env_steps=ts.adv_env_steps + jnp.where(learner, steps, 0))
        return ts, {"rollout": summary, **losses}
    if learner == Role.BOTH:  # simultaneous schedule: both agents' counters count the rollout
        ts = ts.replace(pro_env_steps=ts.pro_env_steps + steps, adv_env_steps=ts.adv_env_steps + steps)
        return ts, {f"{who}/{k}": v for who in (Role.PRO, Role.ADV) for k, v in {**summary, **losses[who]}.items()}
    if learner == Role.PRO:
        ts = ts.replace(pro_env_steps=ts.pro_env_steps + steps)
    else:
        ts = ts.replace(adv_env_steps=ts.adv_env_steps + steps)
    return ts, {**summary, **losses[learner]}


def phase(p: Parts, ts: TrainState, learner: Role, n_rollouts: int):
    ts, m = jax.lax.scan(lambda s, _: rollout_and_learn(p, s, learner), ts, None, length=n_rollouts)
    return ts, mean_metrics(m)


def both_phases(p: Parts, ts: TrainState):
    """Algorithm 1's protagonist phase then its adversary phase as one scan over their pro_rollouts +
    adv_rollouts rollouts, the learner a scanned flag: the rollout and the replay compile once, not once per
    phase. (ts, {Role.PRO: the protagonist phase's metrics, Role.ADV: the adversary phase's}), each the mean
    over its own rollouts, as two phase() calls give."""
    n_pro, n_adv = p.cfg.pro_rollouts, p.cfg.adv_rollouts
    ts, m = jax.lax.scan(lambda s, is_adv: rollout_and_learn(p, s, is_adv), ts, jnp.arange(n_pro + n_adv) >= n_pro)
    rows = {Role.PRO: slice(0, n_pro), Role.ADV: slice(n_pro, n_pro + n_adv)}
    return ts, {who: mean_metrics(jax.tree.map(lambda x: x[rows[who]], {**m["rollout"], **m[who]})) for who in rows}


def prefixed(who: Role, metrics: dict) -> dict:
    return {f"{who}/{k}": v for k, v in metrics.items()}


def iteration(p: Parts, ts: TrainState, _=None):
    """One iteration of the schedule: Algorithm 1's protagonist phase then adversary phase, or the simultaneous
    schedule's rollouts after each of which both agents learn."""
    cfg, metrics = p.cfg, {}
    if cfg.schedule == Schedule.SIMULTANEOUS:
        if cfg.pro_rollouts:
            ts, m = phase(p, ts, Role.BOTH if cfg.learns_adversary else Role.PRO, cfg.pro_rollouts)
            metrics.update(m if cfg.learns_adversary else prefixed(Role.PRO, m))
    else:
        if cfg.pro_rollouts and cfg.learns_adversary and cfg.adv_rollouts:
            ts, m = both_phases(p, ts)
            metrics.update({**prefixed(Role.PRO, m[Role.PRO]), **prefixed(Role.ADV, m[Role.ADV])})
        else:
            if cfg.pro_rollouts:
                ts, m = phase(p, ts, Role.PRO, cfg.pro_rollouts)
                metrics.update(prefixed(Role.PRO, m))
            if cfg.learns_adversary:
                ts, m = phase(p, ts, Role.ADV, cfg.adv_rollouts)
                metrics.update(prefixed(Role.ADV, m))
    ts = ts.replace(iteration=ts.iteration + 1)
    metrics.update(iteration=ts.iteration, env_steps=ts.env_steps)
    return ts, metrics


def train_chunk(p: Parts, ts: TrainState):
    return jax.lax.scan(functools.partial(iteration, p), ts, None, length=p.cfg.iterations_per_chunk)


def warmup(p: Parts, ts: TrainState) -> TrainState:
    """cfg.warmup_rollouts rollouts of uniform random actions of both agents (the adversary's only where it
    trains), stored."""
    source = Source.RANDOM if p.cfg.train_source == Source.ADVERSARY else Source.ZERO

    def body(s, _):
        key, k = jax.random.split(s.key)
        r = p.acting.rollout(players.uniform(p.acting.size.pro_action), p.agents.disturbance(source), s.alpha, k)
        return store(p, s.replace(key=key), r), None

    ts, _ = jax.lax.scan(body, ts, None, length=p.cfg.warmup_rollouts)
    return ts


def make_trainer(env, cfg: TrainConfig, mesh=None) -> Trainer:
    """Builds the pure functions of a run on `env` (an advjax env object).

    `mesh` (advjax.sharding.make_mesh) spreads the run over its devices: env states, stored rows, the replay
    buffer's rows and every sampled batch are split along their leading axis, the rest is replicated. None
    (or a one-device mesh) is the single-device program.
    """
    mesh = check_run(env, cfg, mesh)
    size = sizes(env, cfg.disturbance_mode)
    pro = make_sac(size.obs, size.pro_action, cfg.protagonist)
    adv = make_sac(size.adv_obs, size.adv_action, cfg.adversary_sac())
    split = lambda tree: sharding.constrain_batch(tree, mesh)  # noqa: E731
    acting = make_acting(env, cfg.disturbance_mode, cfg.num_envs, split)
    agents = players.make_agents(env, Lineup.of(cfg), pro.act, adv.act)
    p = Parts(env=env, cfg=cfg, pro=pro, adv=adv, acting=acting, agents=agents,
              replay=make_replay(env, cfg, size, split), mesh=mesh)
    return Trainer(init=functools.partial(init, p), warmup=functools.partial(warmup, p),
                   train_chunk=functools.partial(train_chunk, p), acting=acting, agents=agents, pro=pro, adv=adv)
