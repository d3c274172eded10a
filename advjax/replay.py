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
    write = lambda buf, x: buf.at[idx].set(x.astype(buf.dtype), unique_indices=True)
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
