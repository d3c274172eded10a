"""Device-resident ring buffer over an arbitrary pytree of fixed-shape items.

Writes are a scatter at (insert_pos + arange(n)) % capacity rather than a
dynamic_update_slice: it handles chunks that do not divide the capacity (and so
wrap mid-chunk) and touches only the n written rows, so it stays in place when
the state is donated to a jitted function.
"""

from __future__ import annotations

from typing import Any

import flax.struct
import jax
import jax.numpy as jnp

from advjax.agents import her
from advjax.agents.nstep import nstep_transitions
from advjax.types import Objective, Replay, Role, Stored, StoredOwnGamma, Transition

PyTree = Any


@flax.struct.dataclass
class ReplayState:
    """Ring buffer contents and cursor."""

    data: PyTree  # pytree of arrays, each [capacity, ...] with the dtype of the example item
    insert_pos: jax.Array  # [] int32, row the next item is written to
    size: jax.Array  # [] int32, number of filled rows, <= capacity


def capacity(state: ReplayState) -> int:
    """Static number of rows of the buffer."""
    return jax.tree.leaves(state.data)[0].shape[0]


def init_replay(example: PyTree, capacity: int) -> ReplayState:
    """Zero-filled buffer for items shaped like `example` (one item, no leading axis)."""
    if capacity < 1:
        raise ValueError(f"capacity must be >= 1, got {capacity}")

    def zeros(leaf):
        leaf = leaf if hasattr(leaf, "shape") and hasattr(leaf, "dtype") else jnp.asarray(leaf)
        return jnp.zeros((capacity, *leaf.shape), leaf.dtype)

    return ReplayState(
        data=jax.tree.map(zeros, example),
        insert_pos=jnp.zeros((), jnp.int32),
        size=jnp.zeros((), jnp.int32),
    )


def _chunk_length(state: ReplayState, items: PyTree) -> int:
    """Static leading length n of `items`, checked against the buffer's layout."""
    buffers, items_leaves = jax.tree.leaves(state.data), jax.tree.leaves(items)
    if jax.tree.structure(state.data) != jax.tree.structure(items):
        raise ValueError("items must have the same pytree structure as the buffer data")
    lengths = {leaf.shape[0] if leaf.ndim else None for leaf in items_leaves}
    if len(lengths) != 1 or None in lengths:
        raise ValueError(f"all item leaves need one common leading axis, got lengths {lengths}")
    for buf, leaf in zip(buffers, items_leaves):
        if buf.shape[1:] != leaf.shape[1:]:
            raise ValueError(f"item shape {leaf.shape[1:]} does not match buffer item shape {buf.shape[1:]}")
    n, cap = lengths.pop(), capacity(state)
    if n > cap:
        raise ValueError(f"cannot insert {n} items into a buffer of capacity {cap}")
    return n


def insert(state: ReplayState, items: PyTree) -> ReplayState:
    """Write n items (leading axis n, static) after the newest ones, overwriting the oldest."""
    n = _chunk_length(state, items)
    cap = capacity(state)
    idx = (state.insert_pos + jnp.arange(n, dtype=jnp.int32)) % cap
    # n <= capacity, so the rows are distinct; casting keeps the buffer's dtype.
    def write(buf, x):
        return buf.at[idx].set(x.astype(buf.dtype), unique_indices=True)
    return ReplayState(
        data=jax.tree.map(write, state.data, items),
        insert_pos=(state.insert_pos + n) % cap,
        size=jnp.minimum(state.size + n, cap),
    )


def sample(state: ReplayState, key: jax.Array, batch_size: int) -> PyTree:
    """batch_size items drawn uniformly, with replacement, from the filled rows [0, size).

    On an empty buffer this returns copies of row 0 (zeros); callers should
    only sample once something has been inserted.
    """
    idx = jax.random.randint(key, (batch_size,), 0, jnp.maximum(state.size, 1))
    return jax.tree.map(lambda buf: buf[idx], state.data)


def flat_replay(cfg, size, batch_split=lambda tree: tree) -> Replay:
    """The ring of n-step `Stored` rows (both players' actions per row) of `cfg.buffer_capacity` rows.
    `size`: advjax.training.players.sizes of the run; `batch_split` lays stored rows out over a device mesh."""
    if size.own_adv_obs:
        raise ValueError("the flat replay stores the protagonist's observations only; an adversary with its own "
                         "view needs a goal-conditioned task's episode buffer")

    own_gamma = cfg.adversary.gamma != cfg.protagonist.gamma  # the adversary's window needs its own discounting
    row_type = StoredOwnGamma if own_gamma else Stored

    def init():
        zeros = lambda n: jnp.zeros(n, jnp.float32)  # noqa: E731
        adv = dict(adv_reward=zeros(()), adv_discount=zeros(())) if own_gamma else {}
        example = row_type(obs=zeros(size.obs), a_pro=zeros(size.pro_action), a_adv=zeros(size.adv_action),
                           reward=zeros(()), discount=zeros(()), next_obs=zeros(size.obs), **adv)
        return init_replay(example, cfg.buffer_capacity)

    def windows(r, gamma):
        return nstep_transitions(r.obs, r.a_pro, r.reward, r.next_obs, r.terminated, cfg.n_step, gamma)

    def insert_rollout(buf, r) -> ReplayState:
        n = windows(r, cfg.protagonist.gamma)
        adv = {}
        if own_gamma:
            n_adv = windows(r, cfg.adversary.gamma)
            adv = dict(adv_reward=n_adv.reward, adv_discount=n_adv.discount)
        rows = row_type(obs=n.obs, a_pro=n.action, a_adv=r.a_adv, reward=n.reward, discount=n.discount,
                        next_obs=n.next_obs, **adv)
        count = r.reward.shape[0] * r.reward.shape[1]  # a whole rollout, or one burst of an interleaved one
        return insert(buf, batch_split(jax.tree.map(lambda x: x.reshape(count, *x.shape[2:]), rows)))

    def sample_for(buf, key, learner) -> Transition:
        if learner == Role.PRO:
            row = sample(buf, key, cfg.protagonist.batch_size)
            return Transition(obs=row.obs, action=row.a_pro, reward=row.reward, discount=row.discount,
                              next_obs=row.next_obs)
        row = sample(buf, key, cfg.adversary.batch_size)
        reward, discount = (row.adv_reward, row.adv_discount) if own_gamma else (row.reward, row.discount)
        # Consistent: SAC on -r. Literal: the critic keeps the protagonist's reward r.
        reward = -reward if cfg.adversary_objective == Objective.CONSISTENT else reward
        return Transition(obs=row.obs, action=row.a_adv, reward=reward, discount=discount, next_obs=row.next_obs)

    return Replay(init=init, insert=insert_rollout, sample=sample_for)


def make_replay(env, cfg, size, batch_split=lambda tree: tree) -> Replay:
    """The run's replay, chosen once: HER's episode buffer for goal-conditioned tasks (envs with a pure
    `compute_reward`), else the flat ring."""
    if hasattr(env, "compute_reward"):
        return her.her_replay(env, cfg, size, batch_split)
    return flat_replay(cfg, size, batch_split)
