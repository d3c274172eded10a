"""Soft Actor-Critic with automatic temperature, as pure functions over pytrees.

One agent serves both players of adversarial SAC:
  * objective="max": standard SAC, maximising the reward it is given. The
    consistent adversary is this objective fed reward -r (the caller negates).
  * objective="min_literal": the adversary as literally written in the paper:
    the critic learns the protagonist-style soft value of r, and the actor
    minimises alpha*log_pi + min(Q1, Q2).

Two opt-in speed options (see SACConfig): `fused_update` computes the critic,
actor and temperature gradients in one backward pass (the actor then follows the
pre-update critic, as brax does), and `compute_dtype="bfloat16"` runs the
networks' layers in bfloat16 with float32 parameters, losses and optimisers.
"""

from __future__ import annotations

import dataclasses
import math
from typing import Any, Callable, NamedTuple

import flax.struct
import jax
import jax.numpy as jnp
import optax

from advjax.networks import Actor, Critics, deterministic_action, sample_tanh_gaussian

Params = Any
Metrics = dict[str, jax.Array]
ActorApply = Callable[[Params, jax.Array], tuple[jax.Array, jax.Array]]  # obs -> (mean, log_std)
CriticApply = Callable[[Params, jax.Array, jax.Array], jax.Array]  # (obs, act) -> [..., n_critics]

OBJECTIVES = ("max", "min_literal")
COMPUTE_DTYPES = ("float32", "bfloat16")


def _check(ok: bool, message: str) -> None:
    if not ok:
        raise ValueError(message)


def _positive_int_tuple(name: str, value: Any) -> tuple[int, ...]:
    widths = tuple(value)
    _check(all(isinstance(w, int) and w > 0 for w in widths), f"{name} must contain positive ints, got {value!r}")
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
    alpha_lr: float = 3e-4  # Adam learning rate of log(temperature)
    gamma: float = 0.99  # per-step discount (the replayed Transition.discount already contains it)
    tau: float = 0.005  # Polyak rate of the target critics, applied every update
    init_temperature: float = 0.2  # initial entropy temperature alpha
    target_entropy: float | None = None  # entropy target of the temperature update; None means -action_size
    batch_size: int = 256  # transitions per gradient step (used by the caller when sampling)
    reward_scale: float = 1.0  # multiplies the replayed reward inside the critic target
    actor_delay: int = 1  # update actor and temperature once every actor_delay critic updates
    grad_clip: float | None = None  # global-norm clip of actor and critic gradients; None disables
    objective: str = "max"  # "max" (standard SAC) or "min_literal" (the paper's literal adversary)
    # One value_and_grad for critic, actor and temperature, the actor on the PRE-update critic (brax's order);
    # False: three steps, the actor on the freshly updated critic. Needs actor_delay == 1.
    fused_update: bool = False
    compute_dtype: str = "float32"  # dtype the networks' layers compute in: "float32" or "bfloat16"

    def __post_init__(self):
        object.__setattr__(self, "hidden", _positive_int_tuple("hidden", self.hidden))
        object.__setattr__(self, "critic_hidden", _positive_int_tuple("critic_hidden", self.critic_hidden))
        _check(self.n_critics >= 1, f"n_critics must be >= 1, got {self.n_critics}")
        for name in ("actor_lr", "critic_lr", "alpha_lr"):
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
        _check(self.objective in OBJECTIVES, f"objective must be one of {OBJECTIVES}, got {self.objective!r}")
        _check(isinstance(self.fused_update, bool), f"fused_update must be a bool, got {self.fused_update!r}")
        _check(
            not (self.fused_update and self.actor_delay > 1),
            f"fused_update=True updates actor and temperature at every step, so it needs actor_delay=1, "
            f"got actor_delay={self.actor_delay}; set fused_update=False to delay the actor",
        )
        _check(
            self.compute_dtype in COMPUTE_DTYPES,
            f"compute_dtype must be one of {COMPUTE_DTYPES}, got {self.compute_dtype!r}",
        )


@flax.struct.dataclass
class AgentState:
    """Everything one agent learns, plus its optimiser states."""

    actor_params: Params  # flax variables of Actor
    critic_params: Params  # flax variables of Critics, leaves [n_critics, ...]
    target_critic_params: Params  # Polyak average of critic_params, same structure
    log_alpha: jax.Array  # [] float32, log of the entropy temperature
    actor_opt_state: optax.OptState  # Adam state of the actor
    critic_opt_state: optax.OptState  # Adam state of the critics
    alpha_opt_state: optax.OptState  # Adam state of log_alpha
    steps: jax.Array  # [] int32, number of critic updates done so far


@flax.struct.dataclass
class Transition:
    """A (possibly n-step) transition; leading dims [...] are batch/time."""

    obs: jax.Array  # [..., obs_dim] float32
    action: jax.Array  # [..., act_dim] float32, in [-1, 1]
    reward: jax.Array  # [...] float32, (discounted sum of) reward(s), unscaled
    discount: jax.Array  # [...] float32, bootstrap multiplier: gamma^m, or 0 if the episode terminated
    next_obs: jax.Array  # [..., obs_dim] float32, observation the bootstrap value is taken at


class SAC(NamedTuple):
    """Pure functions of one agent, built by make_sac."""

    init: Callable[[jax.Array], AgentState]  # key -> fresh state
    act: Callable[..., jax.Array]  # (actor_params, obs, key, deterministic=False) -> action
    update: Callable[[AgentState, Transition, jax.Array], tuple[AgentState, Metrics]]  # one gradient step
    actor_apply: ActorApply  # (actor_params, obs) -> (mean, log_std)
    critic_apply: CriticApply  # (critic_params, obs, action) -> Q [..., n_critics]


def resolve_target_entropy(cfg: SACConfig, action_size: int) -> float:
    """The entropy target: cfg.target_entropy, or the usual -action_size heuristic."""
    return -float(action_size) if cfg.target_entropy is None else float(cfg.target_entropy)


def critic_target(reward, discount, next_q_min, next_log_pi, temperature):
    """Soft Bellman target r + discount * (min Q'(s', a') - alpha * log pi(a'|s')).

    reward must already be multiplied by reward_scale (critic_loss does this).
    """
    return reward + discount * (next_q_min - temperature * next_log_pi)


def critic_loss(
    critic_params: Params,
    target_critic_params: Params,
    actor_params: Params,
    log_alpha: jax.Array,
    batch: Transition,
    key: jax.Array,
    *,
    critic_apply: CriticApply,
    actor_apply: ActorApply,
    cfg: SACConfig,
) -> tuple[jax.Array, dict[str, jax.Array]]:
    """Sum over critics of the batch-mean squared soft Bellman error.

    `key` is used as-is to sample a' ~ pi(.|next_obs). The target is the same
    for both objectives: under "min_literal" the critic still learns the
    protagonist-style soft value of r. Returns (loss, {"q": [B, n], "target": [B]}).
    """
    next_policy = actor_apply(actor_params, batch.next_obs)
    return _bellman_loss(
        critic_params, target_critic_params, next_policy, jnp.exp(log_alpha), batch, key,
        critic_apply=critic_apply, cfg=cfg,
    )


def _bellman_loss(critic_params, target_critic_params, next_policy, temperature, batch, key, *, critic_apply, cfg):
    """critic_loss given next_policy = (mean, log_std) of the policy at batch.next_obs."""
    next_action, next_log_pi = sample_tanh_gaussian(*next_policy, key)
    next_q_min = jnp.min(critic_apply(target_critic_params, batch.next_obs, next_action), axis=-1)
    target = critic_target(cfg.reward_scale * batch.reward, batch.discount, next_q_min, next_log_pi, temperature)
    target = jax.lax.stop_gradient(target)
    q = critic_apply(critic_params, batch.obs, batch.action)
    batch_axes = tuple(range(q.ndim - 1))
    loss = jnp.sum(jnp.mean(jnp.square(q - target[..., None]), axis=batch_axes))
    return loss, {"q": q, "target": target}


def actor_loss(
    actor_params: Params,
    critic_params: Params,
    log_alpha: jax.Array,
    obs: jax.Array,
    key: jax.Array,
    *,
    critic_apply: CriticApply,
    actor_apply: ActorApply,
    cfg: SACConfig,
) -> tuple[jax.Array, jax.Array]:
    """Policy loss; returns (loss, log_pi [B]) with `key` used as-is for a ~ pi(.|obs).

    "max":         mean(alpha * log_pi - min Q)  (maximise soft value)
    "min_literal": mean(alpha * log_pi + min Q)  (minimise Q, still maximise entropy)
    The temperature is a constant here; it has its own loss.
    """
    temperature = jax.lax.stop_gradient(jnp.exp(log_alpha))
    return _policy_loss(actor_apply(actor_params, obs), critic_params, temperature, obs, key,
                        critic_apply=critic_apply, cfg=cfg)


def _policy_loss(policy, critic_params, temperature, obs, key, *, critic_apply, cfg):
    """actor_loss given policy = (mean, log_std) of the policy at obs and a constant temperature."""
    action, log_pi = sample_tanh_gaussian(*policy, key)
    q_min = jnp.min(critic_apply(critic_params, obs, action), axis=-1)
    q_sign = -1.0 if cfg.objective == "max" else 1.0
    return jnp.mean(temperature * log_pi + q_sign * q_min), log_pi


def alpha_loss(log_alpha: jax.Array, log_pi: jax.Array, target_entropy: float) -> jax.Array:
    """Temperature loss -log_alpha * (log_pi + target_entropy), identical for both objectives.

    Written in log_alpha so its gradient does not shrink as alpha -> 0.
    """
    return -jnp.mean(log_alpha * jax.lax.stop_gradient(log_pi + target_entropy))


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
    """critic_loss + actor_loss + alpha_loss of params = (actor_params, critic_params, log_alpha), for one grad.

    Stop-gradients give each group exactly the gradient of its own loss: the critic loss sees constant actor
    outputs and temperature, the actor loss constant critic parameters (the PRE-update critic) and
    temperature, the alpha loss a constant log_pi (that of the actor loss's sample). The actor runs once, on
    next_obs and obs stacked on a new leading axis (2B rows; stacking rather than concatenating keeps a batch
    that is sharded along its first axis sharded the same way). critic_key samples the next action, actor_key
    the current one, as the separate steps do.
    Returns (sum of the three, {"critic_loss", "actor_loss", "alpha_loss", "q", "entropy"}).
    """
    actor_params, critic_params, log_alpha = params
    sg = jax.lax.stop_gradient
    mean, log_std = actor_apply(actor_params, jnp.stack([batch.next_obs, batch.obs]))  # [2, ..., act] each
    temperature = sg(jnp.exp(log_alpha))
    c_loss, c_aux = _bellman_loss(
        critic_params, target_critic_params, (sg(mean[0]), sg(log_std[0])), temperature, batch, critic_key,
        critic_apply=critic_apply, cfg=cfg,
    )
    a_loss, log_pi = _policy_loss(
        (mean[1], log_std[1]), sg(critic_params), temperature, batch.obs, actor_key,
        critic_apply=critic_apply, cfg=cfg,
    )
    t_loss = alpha_loss(log_alpha, log_pi, target_entropy)  # stop-gradients log_pi itself
    aux = {"critic_loss": c_loss, "actor_loss": a_loss, "alpha_loss": t_loss, "q": c_aux["q"],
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


def make_sac(obs_size: int, action_size: int, cfg: SACConfig) -> SAC:
    """Build the networks, optimisers and pure init/act/update functions of one agent."""
    dtype = jnp.dtype(cfg.compute_dtype)
    actor = Actor(action_size, cfg.hidden, dtype=dtype)
    critic = Critics(cfg.critic_hidden, cfg.n_critics, cfg.layer_norm, dtype=dtype)
    actor_opt = make_optimizer(cfg.actor_lr, cfg.grad_clip)
    critic_opt = make_optimizer(cfg.critic_lr, cfg.grad_clip)
    alpha_opt = optax.adam(cfg.alpha_lr)  # a scalar: clipping it would only rescale Adam's step
    target_entropy = resolve_target_entropy(cfg, action_size)
    nets = dict(critic_apply=critic.apply, actor_apply=actor.apply, cfg=cfg)

    def init(key: jax.Array) -> AgentState:
        actor_key, critic_key = jax.random.split(key)
        obs = jnp.zeros((1, obs_size), jnp.float32)
        action = jnp.zeros((1, action_size), jnp.float32)
        actor_params = actor.init(actor_key, obs)
        critic_params = critic.init(critic_key, obs, action)
        log_alpha = jnp.asarray(math.log(cfg.init_temperature), jnp.float32)
        return AgentState(
            actor_params=actor_params,
            critic_params=critic_params,
            # A separate copy, so donating the state never donates one buffer twice.
            target_critic_params=jax.tree.map(jnp.copy, critic_params),
            log_alpha=log_alpha,
            actor_opt_state=actor_opt.init(actor_params),
            critic_opt_state=critic_opt.init(critic_params),
            alpha_opt_state=alpha_opt.init(log_alpha),
            steps=jnp.zeros((), jnp.int32),
        )

    def act(actor_params: Params, obs: jax.Array, key: jax.Array, deterministic: bool = False) -> jax.Array:
        mean, log_std = actor.apply(actor_params, obs)
        sample = lambda: sample_tanh_gaussian(mean, log_std, key)[0]
        if isinstance(deterministic, bool):  # static flag: trace only the branch needed
            return deterministic_action(mean) if deterministic else sample()
        return jnp.where(deterministic, deterministic_action(mean), sample())  # traced flag

    def actor_and_alpha_step(state: AgentState, critic_params: Params, obs: jax.Array, key: jax.Array):
        actor_loss_fn = lambda p, *a: actor_loss(p, *a, **nets)
        actor_params, actor_opt_state, a_loss, log_pi = _sgd_step(
            actor_opt, actor_loss_fn, state.actor_params, state.actor_opt_state,
            critic_params, state.log_alpha, obs, key,
        )
        alpha_loss_fn = lambda la: (alpha_loss(la, log_pi, target_entropy), None)
        log_alpha, alpha_opt_state, t_loss, _ = _sgd_step(
            alpha_opt, alpha_loss_fn, state.log_alpha, state.alpha_opt_state
        )
        metrics = {"actor_loss": a_loss, "alpha_loss": t_loss, "entropy": -jnp.mean(log_pi)}
        return (actor_params, actor_opt_state, log_alpha, alpha_opt_state), metrics

    def skip_actor(state: AgentState, critic_params: Params, obs: jax.Array, key: jax.Array):
        # Zeros keep the metric structure static; `actor_updated` says which steps are real.
        zero = jnp.zeros((), jnp.float32)
        params = (state.actor_params, state.actor_opt_state, state.log_alpha, state.alpha_opt_state)
        return params, {"actor_loss": zero, "alpha_loss": zero, "entropy": zero}

    def separate_update(state: AgentState, batch: Transition, key: jax.Array) -> tuple[AgentState, Metrics]:
        critic_key, actor_key = jax.random.split(key)
        critic_loss_fn = lambda p, *a: critic_loss(p, *a, **nets)
        critic_params, critic_opt_state, c_loss, c_aux = _sgd_step(
            critic_opt, critic_loss_fn, state.critic_params, state.critic_opt_state,
            state.target_critic_params, state.actor_params, state.log_alpha, batch, critic_key,
        )
        # The policy follows the freshly updated critics.
        args = (state, critic_params, batch.obs, actor_key)
        if cfg.actor_delay == 1:
            actor_updated = jnp.ones((), jnp.bool_)
            (actor_params, actor_opt_state, log_alpha, alpha_opt_state), a_metrics = actor_and_alpha_step(*args)
        else:
            actor_updated = state.steps % cfg.actor_delay == 0
            (actor_params, actor_opt_state, log_alpha, alpha_opt_state), a_metrics = jax.lax.cond(
                actor_updated, actor_and_alpha_step, skip_actor, *args
            )
        return finish(
            state, (actor_params, actor_opt_state, critic_params, critic_opt_state, log_alpha, alpha_opt_state),
            {"critic_loss": c_loss, "q": c_aux["q"], "actor_updated": actor_updated, **a_metrics},
        )

    def fused_update(state: AgentState, batch: Transition, key: jax.Array) -> tuple[AgentState, Metrics]:
        critic_key, actor_key = jax.random.split(key)
        params = (state.actor_params, state.critic_params, state.log_alpha)
        (_, aux), (actor_grads, critic_grads, alpha_grad) = jax.value_and_grad(fused_losses, has_aux=True)(
            params, state.target_critic_params, batch, critic_key, actor_key, **nets, target_entropy=target_entropy
        )
        actor_params, actor_opt_state = _apply_grads(
            actor_opt, actor_grads, state.actor_params, state.actor_opt_state
        )
        critic_params, critic_opt_state = _apply_grads(
            critic_opt, critic_grads, state.critic_params, state.critic_opt_state
        )
        log_alpha, alpha_opt_state = _apply_grads(alpha_opt, alpha_grad, state.log_alpha, state.alpha_opt_state)
        return finish(
            state, (actor_params, actor_opt_state, critic_params, critic_opt_state, log_alpha, alpha_opt_state),
            {**aux, "actor_updated": jnp.ones((), jnp.bool_)},
        )

    def finish(state: AgentState, new: tuple, parts: dict) -> tuple[AgentState, Metrics]:
        """The new state (with the Polyak target update) and the metrics of either update path."""
        actor_params, actor_opt_state, critic_params, critic_opt_state, log_alpha, alpha_opt_state = new
        new_state = AgentState(
            actor_params=actor_params,
            critic_params=critic_params,
            target_critic_params=polyak(state.target_critic_params, critic_params, cfg.tau),
            log_alpha=log_alpha,
            actor_opt_state=actor_opt_state,
            critic_opt_state=critic_opt_state,
            alpha_opt_state=alpha_opt_state,
            steps=state.steps + 1,
        )
        metrics = {
            "critic_loss": parts["critic_loss"],
            "q_mean": jnp.mean(parts["q"]),
            "temperature": jnp.exp(log_alpha),
            "actor_updated": parts["actor_updated"].astype(jnp.float32),
            **{k: parts[k] for k in ("actor_loss", "alpha_loss", "entropy")},
        }
        return new_state, metrics

    update = fused_update if cfg.fused_update else separate_update
    return SAC(init=init, act=act, update=update, actor_apply=actor.apply, critic_apply=critic.apply)
