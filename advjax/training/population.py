"""Population training: many (alpha, seed) members of one config trained in one vmapped, compiled run.

Every member has its own protagonist, adversary, replay buffer and PRNG key; only the config (shapes, code
paths) is shared. alpha is a traced field of TrainState, so members with different amplitudes are the same
program, and `jax.vmap` of the trainer's pure functions turns N runs into one:

    pop = make_population(trainer)
    ts = pop.init(keys, alphas)          # leading axis N on every leaf
    ts = pop.warmup(ts)
    ts, metrics = pop.train_chunk(ts)    # metrics [N, iterations_per_chunk]
"""

from __future__ import annotations

from typing import Callable, NamedTuple

import jax
import jax.numpy as jnp

from advjax.types import Trainer, TrainState


class Population(NamedTuple):
    """A trainer's pure functions vmapped over members, built by make_population."""

    init: Callable[[jax.Array, jax.Array], TrainState]  # (keys [N], alphas [N]) -> TrainState, leading axis N
    warmup: Callable[[TrainState], TrainState]  # TrainState[N] -> TrainState[N]
    train_chunk: Callable[[TrainState], tuple[TrainState, dict]]  # -> (TrainState[N], metrics [N, iterations])
    chunk: Callable | None = None  # (TrainState[N], warm-up rollouts left) -> train_chunk's: Trainer.chunk per member


def member_name(alpha: float, seed: int) -> str:
    """A member's directory name under a population run's `members/`."""
    return f"a{alpha:g}-s{seed}"


def member_keys(seeds) -> jax.Array:
    """The same keys a single run with `--seed s` starts from, one per member."""
    return jnp.stack([jax.random.key(int(s)) for s in seeds])


def make_population(trainer: Trainer) -> Population:
    def init(keys, alphas):
        ts = jax.vmap(trainer.init)(keys)
        return ts.replace(alpha=jnp.asarray(alphas, jnp.float32))

    return Population(init=init, warmup=jax.vmap(trainer.warmup), train_chunk=jax.vmap(trainer.train_chunk),
                      chunk=None if trainer.chunk is None else jax.vmap(trainer.chunk, in_axes=(0, None)))


def member(ts, i: int, buffer: bool = True):
    """Member i of a population state, as a single run's state. `buffer=False` leaves the replay buffer out
    (None): exports, checks and evaluations never read it, and slicing it copies a whole member's buffer."""
    return jax.tree.map(lambda x: x[i], ts if buffer else ts.replace(buffer=None))
