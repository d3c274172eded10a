"""Actor and critic networks plus the tanh-Gaussian policy helpers.

Modules are flax.linen; the helpers are pure functions of arrays so the SAC
losses can be tested without building any network.

Every module takes a `dtype`, the dtype its Dense and LayerNorm layers compute
in (default float32). Parameters are always float32 (flax's `param_dtype`), so a
bfloat16 and a float32 module share one parameter tree, and every output (actor
mean and log_std, Q) is cast back to float32 so losses, log-probs and Adam stay
in float32.
"""

from __future__ import annotations

import math
from typing import Any, Callable, Sequence

import flax.linen as nn
import jax
import jax.numpy as jnp

# Bounds of the policy's log standard deviation.
LOG_STD_MIN = -5.0
LOG_STD_MAX = 2.0

_LOG2 = math.log(2.0)
_HALF_LOG_2PI = 0.5 * math.log(2.0 * math.pi)
# Offset so that a raw head output of 0 maps to log_std = 0 (std 1), which keeps
# early exploration as wide as an unsquashed head would give.
_LOG_STD_OFFSET = math.log((0.0 - LOG_STD_MIN) / (LOG_STD_MAX - 0.0))

Dtype = Any  # a jnp dtype (or its name) that flax layers compute in


def _to_float32(x: jax.Array) -> jax.Array:
    """A network output as handed to the losses: float32 whatever the compute dtype."""
    return x.astype(jnp.float32)


class MLP(nn.Module):
    """Dense -> [LayerNorm] -> activation for each hidden size; no output layer."""

    hidden: Sequence[int]  # widths of the hidden layers
    layer_norm: bool = False  # LayerNorm after each hidden Dense (before the activation)
    activation: Callable[[jax.Array], jax.Array] = nn.relu  # hidden nonlinearity
    dtype: Dtype = jnp.float32  # compute dtype of the layers; parameters stay float32

    @nn.compact
    def __call__(self, x: jax.Array) -> jax.Array:
        for width in self.hidden:
            x = nn.Dense(width, dtype=self.dtype)(x)
            if self.layer_norm:
                x = nn.LayerNorm(dtype=self.dtype)(x)
            x = self.activation(x)
        return x


def squash_log_std(raw: jax.Array) -> jax.Array:
    """Smoothly map an unbounded head output into (LOG_STD_MIN, LOG_STD_MAX).

    A scaled sigmoid instead of a hard clip, so the gradient never vanishes
    abruptly at the bounds; offset so raw=0 gives log_std=0.
    """
    return LOG_STD_MIN + (LOG_STD_MAX - LOG_STD_MIN) * jax.nn.sigmoid(raw + _LOG_STD_OFFSET)


class Actor(nn.Module):
    """Gaussian policy head over pre-tanh actions: obs -> (mean, log_std)."""

    action_size: int  # dimension of the action space
    hidden: Sequence[int]  # widths of the hidden layers
    layer_norm: bool = False  # LayerNorm in the hidden layers
    dtype: Dtype = jnp.float32  # compute dtype of the layers; parameters and outputs are float32

    @nn.compact
    def __call__(self, obs: jax.Array) -> tuple[jax.Array, jax.Array]:
        x = MLP(self.hidden, self.layer_norm, dtype=self.dtype)(obs)
        mean = _to_float32(nn.Dense(self.action_size, dtype=self.dtype)(x))
        log_std = squash_log_std(_to_float32(nn.Dense(self.action_size, dtype=self.dtype)(x)))
        return mean, log_std


class _Critic(nn.Module):
    """A single Q network: (obs, action) -> Q of shape [...], or with atoms > 0 the logits [..., atoms] of a
    categorical return distribution."""

    hidden: Sequence[int]  # widths of the hidden layers
    layer_norm: bool = False  # LayerNorm in the hidden layers
    dtype: Dtype = jnp.float32  # compute dtype of the layers; parameters and the output are float32
    atoms: int = 0  # 0: one Q value; else the number of logits of the distributional head

    @nn.compact
    def __call__(self, obs: jax.Array, action: jax.Array) -> jax.Array:
        x = jnp.concatenate([obs, action], axis=-1)
        x = MLP(self.hidden, self.layer_norm, dtype=self.dtype)(x)
        out = _to_float32(nn.Dense(max(self.atoms, 1), dtype=self.dtype)(x))
        return out if self.atoms else out[..., 0]


class Critics(nn.Module):
    """An ensemble of independent Q networks: (obs, action) -> Q of shape [..., n_critics], or with atoms > 0
    logits of shape [..., n_critics, atoms].

    nn.vmap stacks the parameters on a leading ensemble axis and splits the init
    RNG, so each member is a separately initialised parameter set.
    """

    hidden: Sequence[int]  # widths of the hidden layers of every member
    n_critics: int = 2  # ensemble size
    layer_norm: bool = False  # LayerNorm in the hidden layers
    dtype: Dtype = jnp.float32  # compute dtype of the layers; parameters and Q are float32
    atoms: int = 0  # 0: scalar Q; else the logits of a categorical return distribution per member

    @nn.compact
    def __call__(self, obs: jax.Array, action: jax.Array) -> jax.Array:
        ensemble = nn.vmap(
            _Critic,
            variable_axes={"params": 0},
            split_rngs={"params": True},
            in_axes=None,  # every member sees the same inputs
            out_axes=-2 if self.atoms else -1,
            axis_size=self.n_critics,
        )
        return ensemble(self.hidden, self.layer_norm, dtype=self.dtype, atoms=self.atoms, name="ensemble")(obs, action)


def log_one_minus_tanh_sq(u: jax.Array) -> jax.Array:
    """log(1 - tanh(u)^2) in a form that stays finite for large |u|."""
    return 2.0 * (_LOG2 - u - jax.nn.softplus(-2.0 * u))


def tanh_gaussian_log_prob(pre_tanh: jax.Array, mean: jax.Array, log_std: jax.Array) -> jax.Array:
    """Log density of tanh(u), u ~ N(mean, exp(log_std)^2), evaluated at u = pre_tanh.

    Shapes: [..., act] -> [...] (independent dimensions are summed).
    """
    z = (pre_tanh - mean) * jnp.exp(-log_std)
    gauss = -0.5 * jnp.square(z) - log_std - _HALF_LOG_2PI
    return jnp.sum(gauss - log_one_minus_tanh_sq(pre_tanh), axis=-1)


def sample_tanh_gaussian(
    mean: jax.Array, log_std: jax.Array, key: jax.Array
) -> tuple[jax.Array, jax.Array]:
    """Reparameterised sample of a tanh-squashed Gaussian.

    Returns (action [..., act] in (-1, 1), log_prob [...]). The log-prob is
    computed from the pre-tanh sample, so it stays exact even where tanh
    rounds to +-1 in float32.
    """
    noise = jax.random.normal(key, mean.shape, mean.dtype)
    pre_tanh = mean + jnp.exp(log_std) * noise
    return jnp.tanh(pre_tanh), tanh_gaussian_log_prob(pre_tanh, mean, log_std)


def deterministic_action(mean: jax.Array) -> jax.Array:
    """Evaluation action: tanh of the Gaussian mean (the median of the squashed policy)."""
    return jnp.tanh(mean)
