"""Tests of the device-resident ring buffer."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from advjax.agents.replay import ReplayState, capacity, init_replay, insert, sample


def _example():
    return {
        "obs": jnp.zeros((3, 2), jnp.float32),
        "pixels": jnp.zeros((4,), jnp.uint8),
        "count": jnp.zeros((), jnp.int32),
        "half": jnp.zeros((2,), jnp.float16),
        "done": jnp.zeros((), jnp.bool_),
    }


def _items(start, n):
    """n items whose every field encodes its global index start..start+n-1."""
    i = np.arange(start, start + n)
    return {
        "obs": jnp.asarray(np.broadcast_to(i[:, None, None], (n, 3, 2)), jnp.float32),
        "pixels": jnp.asarray(np.broadcast_to(i[:, None] % 256, (n, 4)), jnp.uint8),
        "count": jnp.asarray(i, jnp.int32),
        "half": jnp.asarray(np.broadcast_to(i[:, None], (n, 2)), jnp.float16),
        "done": jnp.asarray(i % 2 == 1),
    }


@pytest.fixture(scope="module")
def jit_insert():
    return jax.jit(insert)


@pytest.fixture(scope="module")
def jit_sample():
    return jax.jit(sample, static_argnums=2)


def test_init_is_zeros_with_item_dtypes():
    state = init_replay(_example(), 7)
    assert isinstance(state, ReplayState) and capacity(state) == 7
    assert int(state.insert_pos) == 0 and int(state.size) == 0
    for name, leaf in _example().items():
        assert state.data[name].shape == (7, *leaf.shape)
        assert state.data[name].dtype == leaf.dtype
        assert not np.any(np.asarray(state.data[name]))


def test_wraps_with_chunks_not_dividing_capacity(jit_insert):
    cap, n = 7, 3
    state = init_replay(_example(), cap)
    ring = np.zeros(cap, np.int64)  # plain-Python ring of the global index held by each row
    written = 0
    for chunk in range(5):  # 15 items through 7 rows: wraps twice, mid-chunk
        state = jit_insert(state, _items(written, n))
        for j in range(n):
            ring[(written + j) % cap] = written + j
        written += n
        assert int(state.insert_pos) == written % cap
        assert int(state.size) == min(written, cap)
        np.testing.assert_array_equal(state.data["count"], ring if written >= cap else np.where(
            np.arange(cap) < written, ring, 0))
    # After 15 items rows hold [14, 8, 9, 10, 11, 12, 13]; the next write goes to row 1.
    np.testing.assert_array_equal(state.data["count"], [14, 8, 9, 10, 11, 12, 13])
    assert int(state.insert_pos) == 1 and int(state.size) == 7
    np.testing.assert_array_equal(state.data["obs"][:, 0, 0], ring.astype(np.float32))
    np.testing.assert_array_equal(state.data["done"], ring % 2 == 1)


def test_keeps_per_field_dtypes_and_values(jit_insert):
    state = jit_insert(init_replay(_example(), 5), _items(250, 4))
    for name, leaf in _example().items():
        assert state.data[name].dtype == leaf.dtype, name
    np.testing.assert_array_equal(state.data["pixels"][:4, 0], [250, 251, 252, 253])
    np.testing.assert_array_equal(state.data["half"][:4, 1], np.array([250, 251, 252, 253], np.float16))
    np.testing.assert_array_equal(state.data["done"][:4], [False, True, False, True])
    # Items of another dtype are cast to the buffer's dtype, not the other way round.
    items = {**_items(0, 1), "count": jnp.ones((1,), jnp.float32)}
    state = jit_insert(state, items)
    assert state.data["count"].dtype == jnp.int32 and int(state.data["count"][4]) == 1


def test_sample_returns_only_filled_rows(jit_insert, jit_sample):
    state = init_replay(_example(), 10)
    state = jit_insert(state, _items(1, 4))  # rows 0..3 hold 1..4, rows 4..9 are zeros
    batch = jit_sample(state, jax.random.key(0), 2000)
    counts = np.asarray(batch["count"])
    assert batch["obs"].shape == (2000, 3, 2) and batch["pixels"].dtype == jnp.uint8
    assert set(counts.tolist()) == {1, 2, 3, 4}  # never an unfilled row, every filled row
    # Fields of one sample come from the same row.
    np.testing.assert_array_equal(np.asarray(batch["obs"])[:, 0, 0], counts)
    np.testing.assert_array_equal(np.asarray(batch["done"]), counts % 2 == 1)


def test_sample_after_wrap_covers_whole_buffer(jit_insert, jit_sample):
    state = init_replay(_example(), 4)
    for start in (0, 3, 6):
        state = jit_insert(state, _items(start, 3))
    counts = set(np.asarray(jit_sample(state, jax.random.key(1), 500)["count"]).tolist())
    assert counts == {5, 6, 7, 8}


def test_insert_validation():
    state = init_replay(_example(), 3)
    with pytest.raises(ValueError, match="capacity"):
        insert(state, _items(0, 4))
    with pytest.raises(ValueError, match="shape"):
        insert(state, {**_items(0, 2), "obs": jnp.zeros((2, 3, 3))})
    with pytest.raises(ValueError, match="leading axis"):
        insert(state, {**_items(0, 2), "count": jnp.zeros((1,), jnp.int32)})
    with pytest.raises(ValueError, match="structure"):
        insert(state, {"obs": jnp.zeros((1, 3, 2))})


def test_flat_replay_discounts_the_adversarys_window_with_its_own_gamma():
    import dataclasses
    from types import SimpleNamespace

    from advjax.training.players import Sizes
    from advjax.config import TINY_AGENT, TrainConfig
    from advjax.agents.replay import flat_replay
    from advjax.types import Role

    size = Sizes(obs=1, pro_action=1, adv_action=1, adv_obs=1, own_adv_obs=False, goal=0)
    T, B = 2, 3  # two steps of three envs; rewards 1 then 10, no termination: every first-step window is full
    r = SimpleNamespace(obs=jnp.zeros((T, B, 1)), a_pro=jnp.zeros((T, B, 1)), a_adv=jnp.zeros((T, B, 1)),
                        next_obs=jnp.zeros((T, B, 1)), terminated=jnp.zeros((T, B), bool),
                        reward=jnp.asarray([[1.0] * B, [10.0] * B]))
    for adv_gamma in (0.99, 0.5):
        cfg = TrainConfig(num_envs=B, buffer_capacity=64, n_step=2,
                          protagonist=dataclasses.replace(TINY_AGENT, gamma=0.99, batch_size=64),
                          adversary=dataclasses.replace(TINY_AGENT, gamma=adv_gamma, batch_size=64))
        replay = flat_replay(cfg, size)
        buf = replay.insert(replay.init(), r)
        # Stored only where the gammas differ: equal ones keep the row layout of earlier checkpoints.
        assert hasattr(buf.data, "adv_reward") == (adv_gamma != 0.99)
        # One key for both: the same rows. Step 0's rows hold the two-step window (discount 0.99^2), step 1's
        # one step before the rollout ends (a truncation: it bootstraps after one step).
        pro = replay.sample(buf, jax.random.key(0), Role.PRO)
        adv = replay.sample(buf, jax.random.key(0), Role.ADV)
        first = np.asarray(pro.discount) < 0.99
        np.testing.assert_allclose(np.asarray(pro.reward)[first], 1 + 0.99 * 10, rtol=1e-6)
        np.testing.assert_allclose(np.asarray(adv.reward)[first], -(1 + adv_gamma * 10), rtol=1e-6)
        np.testing.assert_allclose(np.asarray(adv.discount)[first], adv_gamma**2, rtol=1e-6)
        np.testing.assert_allclose(np.asarray(adv.discount)[~first], adv_gamma, rtol=1e-6)
        np.testing.assert_allclose(np.asarray(adv.reward)[~first], -10.0)
        assert first.any() and (~first).any()
