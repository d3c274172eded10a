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

import jax
import jax.numpy as jnp

MODES = ("internal", "external")
SOURCES = ("adversary", "random", "zero")


def combine(mode: str, a_pro: jax.Array, a_adv: jax.Array, alpha: jax.Array) -> jax.Array:
    """The action the environment executes."""
    if mode == "internal":
        return jnp.clip(a_pro + alpha * a_adv, -1.0, 1.0)
    if mode == "external":
        return jnp.concatenate([a_pro, alpha * a_adv], axis=-1)
    raise ValueError(f"unknown disturbance mode {mode!r}; choose one of {', '.join(MODES)}")


def adversary_action(source: str, learned: jax.Array | None, shape, key: jax.Array) -> jax.Array:
    """The adversary's action for `source`; `learned` is the adversary policy's action (or None)."""
    if source == "adversary":
        return learned
    if source == "random":
        return jax.random.uniform(key, shape, minval=-1.0, maxval=1.0)
    if source == "zero":
        return jnp.zeros(shape, jnp.float32)
    raise ValueError(f"unknown disturbance source {source!r}; choose one of {', '.join(SOURCES)}")
