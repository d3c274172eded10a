"""How the adversary's action enters the environment, and where the adversary's action comes from.

Two modes of the paper:
  * internal: a joint-space disturbance on the protagonist's own robot,
    executed = clip(a_pro + alpha * a_adv, -1, 1). alpha is a traced scalar.
  * external: a second robot driven by the adversary, executed = concat(a_pro, a_adv). alpha does not
    scale the second robot in training (the paper: "it is not reasonable to modify the action amplitude
    of another robot"); it may be used as a test-time factor.

Sources of the adversary's action: the learned adversary, uniform noise U(-1, 1), or zero (no disturbance,
or a locked second robot).
"""

from __future__ import annotations

import math

import jax
import jax.numpy as jnp
import numpy as np

from advjax.agents.networks import LOG_STD_MAX, LOG_STD_MIN
from advjax.types import MODES, SOURCES, Mode, Source, alpha_problem


def combine(mode: str, a_pro: jax.Array, a_adv: jax.Array, alpha: jax.Array) -> jax.Array:
    """The action the environment executes."""
    if mode == Mode.INTERNAL:
        return jnp.clip(a_pro + alpha * a_adv, -1.0, 1.0)
    if mode == Mode.EXTERNAL:
        return jnp.concatenate([a_pro, alpha * a_adv], axis=-1)
    raise ValueError(f"unknown disturbance mode {mode!r}; choose one of {', '.join(MODES)}")


def adversary_action(source: str, learned: jax.Array | None, shape, key: jax.Array) -> jax.Array:
    """The adversary's action for `source`; `learned` is the adversary policy's action (or None)."""
    if source == Source.ADVERSARY:
        return learned
    if source == Source.RANDOM:
        return jax.random.uniform(key, shape, minval=-1.0, maxval=1.0)
    if source == Source.ZERO:
        return jnp.zeros(shape, jnp.float32)
    raise ValueError(f"unknown disturbance source {source!r}; choose one of {', '.join(SOURCES)}")


# ---- The internal disturbance on the host, in NumPy: plain-MuJoCo evaluation (advjax.evaluation.sim2sim) and the deploy loop.
_LOG_STD_OFFSET = math.log((0.0 - LOG_STD_MIN) / (LOG_STD_MAX - 0.0))


def host_source(source: str) -> Source:
    """`source` as a Source; a ValueError naming SOURCES when it is none of them."""
    if source not in SOURCES:
        raise ValueError(f"unknown disturbance source {source!r}; choose one of {', '.join(SOURCES)}")
    return Source(source)


def executed_action(a_pro, a_adv, alpha: float) -> np.ndarray:
    """The internal disturbance `combine("internal", ...)` in float64 NumPy: clip(a_pro + alpha * a_adv, -1, 1)."""
    return np.clip(np.asarray(a_pro, np.float64) + alpha * np.asarray(a_adv, np.float64), -1.0, 1.0)


def sample_policy(policy, obs, rng: np.random.Generator) -> np.ndarray:
    """A sample of an exported tanh-Gaussian policy (`advjax.io.policy.NumpyPolicy`; its mean when the export has
    no log-std head)."""
    x = policy.features(obs)
    mean = x @ policy.head[0] + policy.head[1]
    if policy.log_std_head is None:
        return np.tanh(mean)
    raw = x @ policy.log_std_head[0] + policy.log_std_head[1]
    log_std = LOG_STD_MIN + (LOG_STD_MAX - LOG_STD_MIN) / (1.0 + np.exp(-(raw + _LOG_STD_OFFSET)))
    return np.tanh(mean + np.exp(log_std) * rng.standard_normal(mean.shape).astype(np.float32))


class Disturbance:
    """The internal disturbance in NumPy, from one of SOURCES: zero, uniform U(-1, 1)^n, or an exported adversary
    (sampled from its tanh-Gaussian, or its mean with `deterministic`).

    `executed(a_pro, obs)` returns (a_adv, a_exec) with a_exec = clip(a_pro + alpha * a_adv, -1, 1); works on
    one observation [obs_size] or a batch [B, obs_size].
    """

    def __init__(self, source: str, alpha: float, adversary=None, rng=None, deterministic: bool = False,
                 action_size: int = 9):
        source = host_source(source)
        if (problem := alpha_problem(alpha)) is not None:
            raise ValueError(problem)
        if source == Source.ADVERSARY and adversary is None:
            raise ValueError("the adversary source needs an adversary policy")
        self.source, self.alpha, self.adversary = source, float(alpha), adversary
        self.rng = rng if rng is not None else np.random.default_rng(0)
        self.deterministic = deterministic
        self.action_size = action_size

    def adversary_action(self, obs) -> np.ndarray:
        shape = np.shape(obs)[:-1] + (self.action_size,)
        if self.source == Source.ZERO:
            return np.zeros(shape)
        if self.source == Source.RANDOM:
            return self.rng.uniform(-1.0, 1.0, shape)
        if self.deterministic:
            return np.asarray(self.adversary(obs), np.float64)
        return np.asarray(sample_policy(self.adversary, obs, self.rng), np.float64)

    def executed(self, a_pro, obs) -> tuple[np.ndarray, np.ndarray]:
        a_adv = self.adversary_action(obs)
        return a_adv, executed_action(a_pro, a_adv, self.alpha)
