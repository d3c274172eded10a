"""advjax.io.checkpoint's formats: a checkpoint of older field names restores, config.json records a resume's
extended end, and metrics.jsonl is trimmed to the restored checkpoint."""

import json
import os

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import envs
from advjax.io import checkpoint
from advjax.training.trainer import make_trainer
from tests.helpers import point_config


def test_checkpoint_from_before_the_temperature_rename_restores_exactly(tmp_path):
    """A checkpoint whose agents call the temperature's fields log_alpha / alpha_opt_state (the names before
    they were named for the temperature) restores into today's TrainState with the same values."""
    cfg = point_config(iterations=2)
    trainer = make_trainer(envs.make("PointReach"), cfg)
    ts = jax.jit(trainer.init)(jax.random.key(4))
    ts = ts.replace(pro=ts.pro.replace(log_temperature=jnp.float32(-1.25)))
    store = checkpoint.Checkpoints(str(tmp_path))
    old_tree = checkpoint._renamed(checkpoint._to_tree(ts, True), checkpoint.OLD_AGENT_NAMES)
    assert "log_alpha" in old_tree["pro"] and "log_temperature" not in old_tree["pro"]
    store.manager.save(1, args=checkpoint.ocp.args.StandardSave(old_tree))
    store.manager.wait_until_finished()
    restored = store.restore(jax.jit(trainer.init)(jax.random.key(5)))
    assert float(restored.pro.log_temperature) == -1.25
    for a, b in zip(jax.tree.leaves(restored.pro), jax.tree.leaves(ts.pro)):
        np.testing.assert_array_equal(np.asarray(a), np.asarray(b))
    np.testing.assert_array_equal(jax.random.key_data(restored.key), jax.random.key_data(ts.key))


def test_resume_records_the_extended_end_and_drops_rows_past_the_restored_checkpoint(tmp_path):
    d = str(tmp_path / "run")
    checkpoint.write_config(d, point_config(iterations=4), {"save_buffer": True})
    checkpoint.record_iterations(d, 8)
    cfg, options = checkpoint.read_config(d)
    assert cfg.iterations == 8 and options == {"save_buffer": True}
    path = os.path.join(d, "metrics.jsonl")
    with open(path, "w") as f:  # a stop between rows 3-4 and their checkpoint: they are trained again
        f.writelines(json.dumps({"iteration": float(i), "member": m}) + "\n" for i in (1, 2, 3, 4) for m in (0, 1))
    with open(path, "a") as f:
        f.write('{"iteration": 5.0, "adv/act')  # a row torn by a kill or a full disk: dropped
    checkpoint.trim_metrics(path, 2)
    rows = [json.loads(line) for line in open(path)]
    assert [(r["iteration"], r["member"]) for r in rows] == [(1.0, 0), (1.0, 1), (2.0, 0), (2.0, 1)]
    with open(path, "w") as f:  # an unreadable row before the last: named, nothing rewritten
        f.write('{"iteration": 1.0}\nnot json\n{"iteration": 2.0}\n')
    with pytest.raises(ValueError, match="metrics.jsonl line 2 is not a metrics row"):
        checkpoint.trim_metrics(path, 1)
    assert open(path).read().count("\n") == 3
