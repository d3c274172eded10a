"""Helpers shared by test files of several folders: `from tests.helpers import ROOT, point_config` (pyproject.toml's
pytest pythonpath puts the repository root on sys.path; tests/ is a namespace package, no __init__.py)."""

import os

import jax
import numpy as np

from advjax.config import SACConfig, TrainConfig

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))  # the repository root

SMALL_SAC = SACConfig(hidden=(32, 32), critic_hidden=(32, 32), batch_size=128, gamma=0.9, actor_lr=1e-3,
                      critic_lr=1e-3, temperature_lr=1e-3, init_temperature=0.05)


def point_config(**kw):
    """A small Adv-SAC config on PointReach (pure JAX, cheap to compile): 16 envs, 4 iterations in chunks of 2."""
    base = dict(task="PointReach", algo="adv-sac", alpha=0.5, num_envs=16, iterations=4, iterations_per_chunk=2,
                updates_per_rollout=16, buffer_capacity=4096, protagonist=SMALL_SAC, adversary=SMALL_SAC)
    base.update(kw)
    return TrainConfig(**base)


def leaves_equal(a, b):
    """Whether two pytrees hold the same arrays, bit for bit."""
    return all(np.array_equal(np.asarray(x), np.asarray(y)) for x, y in zip(jax.tree.leaves(a), jax.tree.leaves(b)))
