"""Soft Actor-Critic with automatic temperature, as pure functions over pytrees.

One agent serves both players of adversarial SAC:
  * objective="consistent": standard SAC, maximising the reward it is given. The
    consistent adversary is this objective fed reward -r (the caller negates).
  * objective="literal": the adversary as literally written in the paper:
    the critic learns the protagonist-style soft value of r, and the actor
    minimises temperature*log_pi + min(Q1, Q2).

`critic_atoms > 0` makes every critic distributional (C51: a categorical
distribution over returns on a fixed support, trained by cross-entropy to the
projected soft Bellman target; the actor follows its expected value).

Two opt-in speed options (see SACConfig): `fused_update` computes the critic,
actor and temperature gradients in one backward pass (the actor then follows the
pre-update critic, as brax does), and `compute_dtype="bfloat16"` runs the
networks' layers in bfloat16 with float32 parameters, losses and optimisers.
"""

from __future__ import annotations

import math
from typing import Callable, NamedTuple

import jax
import jax.numpy as jnp
import optax

from advjax.config import SACConfig
from advjax.agents.networks import Actor, Critics, deterministic_action, sample_tanh_gaussian
from advjax.types import AgentState, Objective, Params, Transition

Metrics = dict[str, jax.Array]
ActorApply = Callable[[Params, jax.Array], tuple[jax.Array, jax.Array]]  # obs -> (mean, log_std)
# (obs, act) -> Q [..., n_critics]; inside the losses the critics' raw output (logits [..., n_critics, atoms]
# for a distributional critic, see q_values).
CriticApply = Callable[[Params, jax.Array, jax.Array], jax.Array]


class SAC(NamedTuple):
    """Pure functions of one agent, built by make_sac."""

    init: Callable[[jax.Array], AgentState]  # key -> fresh state
    act: Callable[..., jax.Array]  # (actor_params, obs, key, deterministic=False) -> action
    update: Callable[[AgentState, Transition, jax.Array], tuple[AgentState, Metrics]]  # one gradient step
    actor_apply: ActorApply  # (actor_params, obs) -> (mean, log_std)
    critic_apply: CriticApply  # (critic_params, obs, action) -> Q [..., n_critics] (expected, if distributional)


def resolve_target_entropy(cfg: SACConfig, action_size: int) -> float:
    """The entropy target: cfg.target_entropy, or the usual -action_size heuristic."""
    return -float(action_size) if cfg.target_entropy is None else float(cfg.target_entropy)


def critic_target(reward, discount, next_q_min, next_log_pi, temperature):
    """Soft Bellman target r + discount * (min Q'(s', a') - temperature * log pi(a'|s')).

    reward must already be multiplied by reward_scale (critic_loss does this).
    """
    return reward + discount * (next_q_min - temperature * next_log_pi)


def critic_loss(
    critic_params: Params,
    target_critic_params: Params,
    actor_params: Params,
    log_temperature: jax.Array,
    batch: Transition,
    key: jax.Array,
    *,
    critic_apply: CriticApply,
    actor_apply: ActorApply,
    cfg: SACConfig,
) -> tuple[jax.Array, dict[str, jax.Array]]:
    """Sum over critics of the batch-mean squared soft Bellman error (of the batch-mean cross-entropy to the
    projected target distribution, for a distributional critic).

    `key` is used as-is to sample a' ~ pi(.|next_obs). The target is the same
    for both objectives: under "literal" the critic still learns the
    protagonist-style soft value of r. Returns (loss, {"q": [B, n], "target": [B]}).
    """
    next_policy = actor_apply(actor_params, batch.next_obs)
    return _bellman_loss(
        critic_params, target_critic_params, next_policy, jnp.exp(log_temperature), batch, key,
        critic_apply=critic_apply, cfg=cfg,
    )


def _bellman_loss(critic_params, target_critic_params, next_policy, temperature, batch, key, *, critic_apply, cfg):
    """critic_loss given next_policy = (mean, log_std) of the policy at batch.next_obs."""
    next_action, next_log_pi = sample_tanh_gaussian(*next_policy, key)
    if cfg.critic_atoms:
        return _categorical_bellman_loss(critic_params, target_critic_params, next_action, next_log_pi, temperature,
                                         batch, critic_apply=critic_apply, cfg=cfg)
    next_q_min = jnp.min(critic_apply(target_critic_params, batch.next_obs, next_action), axis=-1)
    target = critic_target(cfg.reward_scale * batch.reward, batch.discount, next_q_min, next_log_pi, temperature)
    target = jax.lax.stop_gradient(target)
    q = critic_apply(critic_params, batch.obs, batch.action)
    batch_axes = tuple(range(q.ndim - 1))
    loss = jnp.sum(jnp.mean(jnp.square(q - target[..., None]), axis=batch_axes))
    return loss, {"q": q, "target": target}


def critic_support(cfg: SACConfig) -> jax.Array:
    """The returns [atoms] of the distributional critic: evenly spaced from v_min to v_max."""
    return jnp.linspace(cfg.v_min, cfg.v_max, cfg.critic_atoms, dtype=jnp.float32)


def q_values(critic_out: jax.Array, cfg: SACConfig) -> jax.Array:
    """Q [..., n_critics] from the critics' output: itself for scalar critics, the expected return of each
    categorical distribution (logits [..., n_critics, atoms]) for distributional ones."""
    if not cfg.critic_atoms:
        return critic_out
    return jnp.sum(jax.nn.softmax(critic_out, axis=-1) * critic_support(cfg), axis=-1)


def categorical_projection(target_returns: jax.Array, probs: jax.Array, support: jax.Array) -> jax.Array:
    """C51's projection: the distribution with mass probs[..., i] at target_returns[..., i] (clipped to the
    support's range), moved onto the evenly spaced support [K] by splitting each mass between its two
    neighbouring atoms in proportion to closeness. Keeps the total mass and, inside the range, the mean."""
    v_min, v_max = support[0], support[-1]
    position = (jnp.clip(target_returns, v_min, v_max) - v_min) / (support[1] - support[0])  # [..., K] in [0, K-1]
    atoms = jnp.arange(support.shape[0], dtype=position.dtype)
    weight = jnp.clip(1.0 - jnp.abs(position[..., :, None] - atoms), 0.0, 1.0)  # [..., K source, K atoms]
    return jnp.sum(probs[..., :, None] * weight, axis=-2)


def _categorical_bellman_loss(critic_params, target_critic_params, next_action, next_log_pi, temperature, batch, *,
                              critic_apply, cfg):
    """The distributional critic's loss: cross-entropy of every critic against the soft Bellman target
    r + discount * (z - temperature * log pi(a'|s')) of the target critic whose expected return at (s', a') is
    lowest (the min over the ensemble, as the scalar target), projected onto the support z."""
    support = critic_support(cfg)
    next_probs = jax.nn.softmax(critic_apply(target_critic_params, batch.next_obs, next_action), axis=-1)
    lowest = jnp.argmin(jnp.sum(next_probs * support, axis=-1), axis=-1)  # [...]
    next_probs = jnp.take_along_axis(next_probs, lowest[..., None, None], axis=-2)[..., 0, :]  # [..., K]
    returns = critic_target((cfg.reward_scale * batch.reward)[..., None], batch.discount[..., None], support,
                            next_log_pi[..., None], temperature)  # each atom's soft Bellman target [..., K]
    target = jax.lax.stop_gradient(categorical_projection(returns, next_probs, support))  # [..., K]
    logits = critic_apply(critic_params, batch.obs, batch.action)  # [..., n, K]
    cross_entropy = -jnp.sum(target[..., None, :] * jax.nn.log_softmax(logits, axis=-1), axis=-1)  # [..., n]
    batch_axes = tuple(range(cross_entropy.ndim - 1))
    loss = jnp.sum(jnp.mean(cross_entropy, axis=batch_axes))
    return loss, {"q": q_values(logits, cfg), "target": jnp.sum(target * support, axis=-1)}


def actor_loss(
    actor_params: Params,
    critic_params: Params,
    log_temperature: jax.Array,
    obs: jax.Array,
    key: jax.Array,
    *,
    critic_apply: CriticApply,
    actor_apply: ActorApply,
    cfg: SACConfig,
) -> tuple[jax.Array, jax.Array]:
    """Policy loss; returns (loss, log_pi [B]) with `key` used as-is for a ~ pi(.|obs).

    "consistent": mean(temperature * log_pi - min Q)  (maximise soft value)
    "literal":    mean(temperature * log_pi + min Q)  (minimise Q, still maximise entropy)
    The temperature is a constant here; it has its own loss.
    """
    temperature = jax.lax.stop_gradient(jnp.exp(log_temperature))
    return _policy_loss(actor_apply(actor_params, obs), critic_params, temperature, obs, key,
                        critic_apply=critic_apply, cfg=cfg)


def _policy_loss(policy, critic_params, temperature, obs, key, *, critic_apply, cfg):
    """actor_loss given policy = (mean, log_std) of the policy at obs and a constant temperature."""
    action, log_pi = sample_tanh_gaussian(*policy, key)
    q_min = jnp.min(q_values(critic_apply(critic_params, obs, action), cfg), axis=-1)
    q_sign = -1.0 if cfg.objective == Objective.CONSISTENT else 1.0
    return jnp.mean(temperature * log_pi + q_sign * q_min), log_pi


def temperature_loss(log_temperature: jax.Array, log_pi: jax.Array, target_entropy: float) -> jax.Array:
    """Temperature loss -log_temperature * (log_pi + target_entropy), identical for both objectives.

    Written in log_temperature so its gradient does not shrink as the temperature -> 0.
    """
    return -jnp.mean(log_temperature * jax.lax.stop_gradient(log_pi + target_entropy))


def fused_losses(
    params: tuple[Params, Params, jax.Array],
    target_critic_params: Params,
    batch: Transition,
    critic_key: jax.Array,
    actor_key: jax.Array,
    *,
    critic_apply: CriticApply,
    actor_apply: ActorApply,
    cfg: SACConfig,
    target_entropy: float,
) -> tuple[jax.Array, dict[str, jax.Array]]:
    """critic_loss + actor_loss + temperature_loss of params = (actor_params, critic_params, log_temperature), for one grad.

    Stop-gradients give each group exactly the gradient of its own loss: the critic loss sees constant actor
    outputs and temperature, the actor loss constant critic parameters (the PRE-update critic) and
    temperature, the temperature loss a constant log_pi (that of the actor loss's sample). The actor runs once, on
    next_obs and obs stacked on a new leading axis (2B rows; stacking rather than concatenating keeps a batch
    that is sharded along its first axis sharded the same way). critic_key samples the next action, actor_key
    the current one, as the separate steps do.
    Returns (sum of the three, {"critic_loss", "actor_loss", "temperature_loss", "q", "entropy"}).
    """
    actor_params, critic_params, log_temperature = params
    sg = jax.lax.stop_gradient
    mean, log_std = actor_apply(actor_params, jnp.stack([batch.next_obs, batch.obs]))  # [2, ..., act] each
    temperature = sg(jnp.exp(log_temperature))
    c_loss, c_aux = _bellman_loss(
        critic_params, target_critic_params, (sg(mean[0]), sg(log_std[0])), temperature, batch, critic_key,
        critic_apply=critic_apply, cfg=cfg,
    )
    a_loss, log_pi = _policy_loss(
        (mean[1], log_std[1]), sg(critic_params), temperature, batch.obs, actor_key,
        critic_apply=critic_apply, cfg=cfg,
    )
    t_loss = temperature_loss(log_temperature, log_pi, target_entropy)  # stop-gradients log_pi itself
    aux = {"critic_loss": c_loss, "actor_loss": a_loss, "temperature_loss": t_loss, "q": c_aux["q"],
           "entropy": -jnp.mean(log_pi)}
    return c_loss + a_loss + t_loss, aux


def polyak(target: Params, online: Params, tau: float) -> Params:
    """target <- (1 - tau) * target + tau * online, leafwise."""
    return jax.tree.map(lambda t, o: t + tau * (o - t), target, online)


def make_optimizer(lr: float, grad_clip: float | None) -> optax.GradientTransformation:
    """Adam, optionally preceded by global-norm gradient clipping."""
    adam = optax.adam(lr)
    return adam if grad_clip is None else optax.chain(optax.clip_by_global_norm(grad_clip), adam)


def _sgd_step(optimizer, loss_fn, params, opt_state, *args):
    """One optimiser step on loss_fn(params, *args) -> (loss, aux)."""
    (loss, aux), grads = jax.value_and_grad(loss_fn, has_aux=True)(params, *args)
    return *_apply_grads(optimizer, grads, params, opt_state), loss, aux


def _apply_grads(optimizer, grads, params, opt_state):
    """(new params, new optimiser state) after one optimiser step on grads."""
    updates, opt_state = optimizer.update(grads, opt_state, params)
    return optax.apply_updates(params, updates), opt_state


class _Optimizers(NamedTuple):
    """The three optimisers of one agent."""

    actor: optax.GradientTransformation
    critic: optax.GradientTransformation
    temperature: optax.GradientTransformation


def make_sac(obs_size: int, action_size: int, cfg: SACConfig) -> SAC:
    """Build the networks, optimisers and pure init/act/update functions of one agent."""
    dtype = jnp.dtype(cfg.compute_dtype)
    actor = Actor(action_size, cfg.hidden, dtype=dtype)
    critic = Critics(cfg.critic_hidden, cfg.n_critics, cfg.layer_norm, dtype=dtype, atoms=cfg.critic_atoms)
    opts = _Optimizers(
        actor=make_optimizer(cfg.actor_lr, cfg.grad_clip),
        critic=make_optimizer(cfg.critic_lr, cfg.grad_clip),
        temperature=optax.adam(cfg.temperature_lr),  # a scalar: clipping it would only rescale Adam's step
    )
    target_entropy = resolve_target_entropy(cfg, action_size)
    make_update = _make_fused_update if cfg.fused_update else _make_separate_update
    return SAC(
        init=_make_init(actor, critic, opts, obs_size, action_size, cfg),
        act=_make_act(actor),
        update=make_update(actor, critic, opts, target_entropy, cfg),
        actor_apply=actor.apply,
        critic_apply=lambda params, obs, action: q_values(critic.apply(params, obs, action), cfg),
    )


def _make_init(actor: Actor, critic: Critics, opts: _Optimizers, obs_size: int, action_size: int,
               cfg: SACConfig) -> Callable[[jax.Array], AgentState]:
    """key -> a fresh AgentState: initialised networks, a copy of the critics as target, fresh optimisers."""

    def init(key: jax.Array) -> AgentState:
        actor_key, critic_key = jax.random.split(key)
        obs = jnp.zeros((1, obs_size), jnp.float32)
        action = jnp.zeros((1, action_size), jnp.float32)
        actor_params = actor.init(actor_key, obs)
        critic_params = critic.init(critic_key, obs, action)
        log_temperature = jnp.asarray(math.log(cfg.init_temperature), jnp.float32)
        return AgentState(
            actor_params=actor_params,
            critic_params=critic_params,
            # A separate copy, so donating the state never donates one buffer twice.
            target_critic_params=jax.tree.map(jnp.copy, critic_params),
            log_temperature=log_temperature,
            actor_opt_state=opts.actor.init(actor_params),
            critic_opt_state=opts.critic.init(critic_params),
            temperature_opt_state=opts.temperature.init(log_temperature),
            steps=jnp.zeros((), jnp.int32),
        )

    return init


def _make_act(actor: Actor) -> Callable[..., jax.Array]:
    """(actor_params, obs, key, deterministic=False) -> a sampled action, or tanh(mean) when deterministic."""

    def act(actor_params: Params, obs: jax.Array, key: jax.Array, deterministic: bool = False) -> jax.Array:
        mean, log_std = actor.apply(actor_params, obs)
        def sample():
            return sample_tanh_gaussian(mean, log_std, key)[0]
        if isinstance(deterministic, bool):  # static flag: trace only the branch needed
            return deterministic_action(mean) if deterministic else sample()
        return jnp.where(deterministic, deterministic_action(mean), sample())  # traced flag

    return act


def _make_separate_update(actor: Actor, critic: Critics, opts: _Optimizers, target_entropy: float,
                          cfg: SACConfig) -> Callable[[AgentState, Transition, jax.Array], tuple[AgentState, Metrics]]:
    """The update of three optimiser steps: the critics, then (every cfg.actor_delay steps) the actor against
    the freshly updated critics, then the temperature."""
    nets = dict(critic_apply=critic.apply, actor_apply=actor.apply, cfg=cfg)

    def actor_and_temperature_step(state: AgentState, critic_params: Params, obs: jax.Array, key: jax.Array):
        def actor_loss_fn(p, *a):
            return actor_loss(p, *a, **nets)
        actor_params, actor_opt_state, a_loss, log_pi = _sgd_step(
            opts.actor, actor_loss_fn, state.actor_params, state.actor_opt_state,
            critic_params, state.log_temperature, obs, key,
        )
        def temperature_loss_fn(la):
            return temperature_loss(la, log_pi, target_entropy), None
        log_temperature, temperature_opt_state, t_loss, _ = _sgd_step(
            opts.temperature, temperature_loss_fn, state.log_temperature, state.temperature_opt_state
        )
        metrics = {"actor_loss": a_loss, "temperature_loss": t_loss, "entropy": -jnp.mean(log_pi)}
        return (actor_params, actor_opt_state, log_temperature, temperature_opt_state), metrics

    def skip_actor(state: AgentState, critic_params: Params, obs: jax.Array, key: jax.Array):
        # Zeros keep the metric structure static; `actor_updated` says which steps are real (mean_metrics).
        zero = jnp.zeros((), jnp.float32)
        params = (state.actor_params, state.actor_opt_state, state.log_temperature, state.temperature_opt_state)
        return params, {"actor_loss": zero, "temperature_loss": zero, "entropy": zero}

    def separate_update(state: AgentState, batch: Transition, key: jax.Array) -> tuple[AgentState, Metrics]:
        critic_key, actor_key = jax.random.split(key)
        def critic_loss_fn(p, *a):
            return critic_loss(p, *a, **nets)
        critic_params, critic_opt_state, c_loss, c_aux = _sgd_step(
            opts.critic, critic_loss_fn, state.critic_params, state.critic_opt_state,
            state.target_critic_params, state.actor_params, state.log_temperature, batch, critic_key,
        )
        # The policy follows the freshly updated critics.
        args = (state, critic_params, batch.obs, actor_key)
        if cfg.actor_delay == 1:
            actor_updated = jnp.ones((), jnp.bool_)
            (actor_params, actor_opt_state, log_temperature, temperature_opt_state), a_metrics = actor_and_temperature_step(*args)
        else:
            actor_updated = state.steps % cfg.actor_delay == 0
            (actor_params, actor_opt_state, log_temperature, temperature_opt_state), a_metrics = jax.lax.cond(
                actor_updated, actor_and_temperature_step, skip_actor, *args
            )
        return _finish(
            state, (actor_params, actor_opt_state, critic_params, critic_opt_state, log_temperature, temperature_opt_state),
            {"critic_loss": c_loss, "q": c_aux["q"], "actor_updated": actor_updated, **a_metrics}, cfg.tau,
        )

    return separate_update


def _make_fused_update(actor: Actor, critic: Critics, opts: _Optimizers, target_entropy: float,
                       cfg: SACConfig) -> Callable[[AgentState, Transition, jax.Array], tuple[AgentState, Metrics]]:
    """The update of one backward pass through fused_losses, then the three optimiser steps."""
    nets = dict(critic_apply=critic.apply, actor_apply=actor.apply, cfg=cfg)

    def fused_update(state: AgentState, batch: Transition, key: jax.Array) -> tuple[AgentState, Metrics]:
        critic_key, actor_key = jax.random.split(key)
        params = (state.actor_params, state.critic_params, state.log_temperature)
        (_, aux), (actor_grads, critic_grads, temperature_grad) = jax.value_and_grad(fused_losses, has_aux=True)(
            params, state.target_critic_params, batch, critic_key, actor_key, **nets, target_entropy=target_entropy
        )
        actor_params, actor_opt_state = _apply_grads(
            opts.actor, actor_grads, state.actor_params, state.actor_opt_state
        )
        critic_params, critic_opt_state = _apply_grads(
            opts.critic, critic_grads, state.critic_params, state.critic_opt_state
        )
        log_temperature, temperature_opt_state = _apply_grads(opts.temperature, temperature_grad, state.log_temperature, state.temperature_opt_state)
        return _finish(
            state, (actor_params, actor_opt_state, critic_params, critic_opt_state, log_temperature, temperature_opt_state),
            {**aux, "actor_updated": jnp.ones((), jnp.bool_)}, cfg.tau,
        )

    return fused_update


def _finish(state: AgentState, new: tuple, parts: dict, tau: float) -> tuple[AgentState, Metrics]:
    """The new state (with the Polyak target update) and the metrics of either update path."""
    actor_params, actor_opt_state, critic_params, critic_opt_state, log_temperature, temperature_opt_state = new
    new_state = AgentState(
        actor_params=actor_params,
        critic_params=critic_params,
        target_critic_params=polyak(state.target_critic_params, critic_params, tau),
        log_temperature=log_temperature,
        actor_opt_state=actor_opt_state,
        critic_opt_state=critic_opt_state,
        temperature_opt_state=temperature_opt_state,
        steps=state.steps + 1,
    )
    metrics = {
        "critic_loss": parts["critic_loss"],
        "q_mean": jnp.mean(parts["q"]),
        "temperature": jnp.exp(log_temperature),
        "actor_updated": parts["actor_updated"].astype(jnp.float32),
        **{k: parts[k] for k in ACTOR_METRICS},
    }
    return new_state, metrics


ACTOR_METRICS = ("actor_loss", "temperature_loss", "entropy")  # zero on the steps that skipped the actor


def mean_metrics(metrics: Metrics) -> Metrics:
    """The mean over a leading axis of metrics (of updates, bursts or rollouts; other keys alongside are plain
    means); an agent's ACTOR_METRICS weighted by its `actor_updated` (the same prefix, e.g. "pro/"), the share
    of each entry's updates that ran the actor, so that they average only the updates that did."""
    def mean(k, v):
        prefix, _, name = k.rpartition("/")
        ran = metrics.get(f"{prefix}/actor_updated" if prefix else "actor_updated")
        if name not in ACTOR_METRICS or ran is None:
            return jnp.mean(v, axis=0)
        return jnp.sum(v * ran, axis=0) / jnp.maximum(jnp.sum(ran, axis=0), 1.0)
    return {k: mean(k, v) for k, v in metrics.items()}
