"""Data-parallel training: a 4-device run equals the 1-device run; a 1-device mesh changes nothing.

The 4-device check needs XLA_FLAGS before JAX starts, and conftest has already started JAX with one CPU
device, so it runs this file as a script in a subprocess (`python tests/training/test_sharding.py`).
"""

import dataclasses
import os
import re
import subprocess
import sys
import time

import jax
import numpy as np
import pytest

import envs
import train as train_cli
from advjax.config import SACConfig
from advjax.training.sharding import make_mesh, shard_train_state
from advjax.training.trainer import make_trainer
from tests.helpers import ROOT, point_config

TINY_SAC = SACConfig(hidden=(16, 16), critic_hidden=(16, 16), batch_size=32, gamma=0.9, actor_lr=1e-3,
                     critic_lr=1e-3, temperature_lr=1e-3, init_temperature=0.05)


def tiny_config(**kw):
    return point_config(**{**dict(num_envs=8, updates_per_rollout=4, buffer_capacity=256, protagonist=TINY_SAC,
                                  adversary=TINY_SAC), **kw})


def run(env, cfg, mesh, chunks=2, keep_compiled=False):
    """init + warmup + `chunks` training chunks from seed 0, as train.py runs them."""
    tr = make_trainer(env, cfg) if mesh is None else make_trainer(env, cfg, mesh=mesh)
    ts = shard_train_state(jax.jit(tr.init)(jax.random.key(0)), mesh)
    initial_critics = jax.device_get((ts.pro.critic_params, ts.adv.critic_params))
    ts = jax.jit(tr.warmup, donate_argnums=0)(ts)
    chunk = jax.jit(tr.train_chunk, donate_argnums=0).lower(ts).compile()
    metrics = []
    for _ in range(chunks):
        ts, m = chunk(ts)
        metrics.append(jax.device_get(m))
    return ts, metrics, (chunk if keep_compiled else None), initial_critics


def _allclose(a, b, what):
    la, lb = jax.tree.leaves(a), jax.tree.leaves(b)
    assert len(la) == len(lb), what
    for x, y in zip(la, lb):
        np.testing.assert_allclose(np.asarray(x), np.asarray(y), rtol=1e-4, atol=1e-5, err_msg=what)


def four_device_check():
    """Run in a subprocess with 4 forced CPU devices."""
    assert len(jax.devices()) == 4, jax.devices()
    env, cfg = envs.make("PointReach"), tiny_config()
    mesh = make_mesh()
    t0 = time.perf_counter()
    ref, ref_metrics, _, _ = run(env, cfg, None)
    t1 = time.perf_counter()
    got, got_metrics, chunk, initial_critics = run(env, cfg, mesh, keep_compiled=True)
    t2 = time.perf_counter()

    # Same global batch and key: the same run up to float reassociation of the cross-device reductions.
    for name in ("pro", "adv", "buffer", "obs_stats", "alpha"):
        _allclose(getattr(got, name), getattr(ref, name), name)
    for m_got, m_ref in zip(got_metrics, ref_metrics):
        assert m_got.keys() == m_ref.keys()
        for k in m_ref:
            np.testing.assert_allclose(m_got[k], m_ref[k], rtol=1e-4, atol=1e-5, err_msg=k)
    assert int(got.env_steps) == int(ref.env_steps) and int(got.iteration) == 4
    assert np.array_equal(jax.random.key_data(got.key), jax.random.key_data(ref.key))
    # Both agents really learned (so agreement is not two untouched initialisations).
    for before, agent in zip(initial_critics, (got.pro, got.adv)):
        pairs = zip(jax.tree.leaves(before), jax.tree.leaves(agent.critic_params))
        assert max(float(np.abs(np.asarray(a) - np.asarray(b)).max()) for a, b in pairs) > 1e-3

    # The replay rows live split over the 4 devices; parameters are replicated.
    for leaf in jax.tree.leaves(got.buffer.data):
        shards = leaf.addressable_shards
        assert len(shards) == 4 and {s.device for s in shards} == set(jax.devices())
        assert all(s.data.shape[0] == cfg.buffer_capacity // 4 for s in shards)
        assert not leaf.sharding.is_fully_replicated
    for leaf in jax.tree.leaves((got.pro, got.adv)):
        assert leaf.sharding.is_fully_replicated and len(leaf.sharding.device_set) == 4

    # XLA all-reduces partial gradient sums across devices, and never gathers the whole buffer.
    hlo = chunk.as_text()
    collectives = [ln for ln in hlo.splitlines() if re.search(r"\b(all-reduce|all-gather|all-to-all)\(", ln)]
    assert any("all-reduce(" in ln and "f32[2,16,16]" in ln for ln in collectives), "no critic gradient all-reduce"
    capacity_sized = [ln for ln in collectives if re.search(rf"= \(?\w+\[{cfg.buffer_capacity}[,\]]", ln)]
    assert not capacity_sized, capacity_sized[:2]

    # Sizes that do not split over 4 devices fail at once, with the name of the field.
    for bad, field in ((dict(num_envs=6), "num_envs"), (dict(buffer_capacity=250), "buffer_capacity"),
                       (dict(protagonist=dataclasses.replace(TINY_SAC, batch_size=30)), "protagonist batch_size")):
        with pytest.raises(ValueError, match=rf"{field} \(\d+\) must be divisible by the number of devices \(4\)"):
            make_trainer(env, tiny_config(**bad), mesh=mesh)
    ts250 = jax.eval_shape(make_trainer(env, tiny_config(buffer_capacity=250)).init, jax.random.key(0))
    with pytest.raises(ValueError, match=r"buffer_capacity \(250\) must be divisible"):
        shard_train_state(ts250, mesh)
    # train.py: default all devices; a device count that does not divide num_envs is a usage error.
    with pytest.raises(train_cli.UsageError, match="num_envs .* --devices"):
        train_cli.train(tiny_config(num_envs=6), "/nonexistent/never-written", devices=4, log=lambda *a: None)
    print(f"OK unsharded {t1 - t0:.1f} s, sharded {t2 - t1:.1f} s")


@pytest.mark.slow
def test_four_devices_equal_one_device_with_same_global_batch_and_key():
    env = {**os.environ, "XLA_FLAGS": "--xla_force_host_platform_device_count=4", "JAX_PLATFORMS": "cpu",
           "TF_CPP_MIN_LOG_LEVEL": "3", "PYTHONPATH": os.pathsep.join([ROOT, os.environ.get("PYTHONPATH", "")])}
    proc = subprocess.run([sys.executable, os.path.abspath(__file__)], env=env, cwd=ROOT, capture_output=True,
                          text=True, timeout=300)
    assert proc.returncode == 0 and "OK" in proc.stdout, proc.stdout[-3000:] + proc.stderr[-5000:]


@pytest.mark.slow
def test_one_device_mesh_is_bit_identical_to_no_mesh():
    env = envs.make("PointReach")
    cfg = tiny_config(iterations_per_chunk=1)
    ref, ref_metrics, *_ = run(env, cfg, None, chunks=1)
    got, got_metrics, *_ = run(env, cfg, make_mesh(jax.devices()[:1]), chunks=1)
    for a, b in zip(jax.tree.leaves((ref.pro, ref.adv, ref.buffer, ref_metrics)),
                    jax.tree.leaves((got.pro, got.adv, got.buffer, got_metrics))):
        np.testing.assert_array_equal(np.asarray(a), np.asarray(b))
    assert train_cli.make_device_mesh() is None  # one device: train.py builds no mesh
    with pytest.raises(train_cli.UsageError, match="--devices must be between 1 and 1"):
        train_cli.make_device_mesh(2)


def test_mesh_helpers_on_one_device_lay_out_the_train_state_and_name_indivisible_sizes():
    """The mesh helpers without a training chunk: one device splits nothing, a state placed on its mesh keeps
    its values with the buffer rows as the only data-split leaves, and sizes are checked per device count."""
    from types import SimpleNamespace

    from advjax.training import sharding

    mesh = make_mesh(jax.devices()[:1])
    assert sharding.device_count(None) == sharding.device_count(mesh) == 1 and not sharding.is_sharded(mesh)
    tree = {"x": np.arange(4.0)}
    assert sharding.constrain_batch(tree, mesh) is tree and sharding.constrain_replicated(tree, None) is tree
    two = SimpleNamespace(devices=np.empty(2, dtype=object))  # what the helpers read of a 2-device mesh
    assert sharding.is_sharded(two)
    sharding.check_divisible("num_envs", 8, two)
    with pytest.raises(ValueError, match=r"num_envs \(7\) must be divisible by the number of devices \(2\)"):
        sharding.check_divisible("num_envs", 7, two)
    ts = make_trainer(envs.make("PointReach"), tiny_config()).init(jax.random.key(0))
    assert shard_train_state(ts, None) is ts
    specs = sharding.train_state_shardings(ts, mesh)
    rows = {id(x) for x in jax.tree.leaves(specs.buffer.data)}
    assert rows and all(s.spec == sharding.data_sharding(mesh).spec for s in jax.tree.leaves(specs.buffer.data))
    others = [s for s in jax.tree.leaves(specs) if id(s) not in rows]
    assert others and all(s.spec == sharding.replicated(mesh).spec for s in others)
    placed = shard_train_state(ts, mesh)
    data = lambda t: (jax.random.key_data(t.key), t.replace(key=None))  # noqa: E731
    for a, b in zip(jax.tree.leaves(data(ts)), jax.tree.leaves(data(placed))):
        np.testing.assert_array_equal(np.asarray(a), np.asarray(b))


if __name__ == "__main__":
    four_device_check()
