"""Adversarial SAC in JAX."""

import contextlib as _contextlib
import io as _io

# mujoco.mjx prints "Failed to import warp" on import when its optional Warp backend is not installed; the JAX
# backend needs nothing of it (train.py refuses --impl warp with its own one-line error).
with _contextlib.redirect_stdout(_io.StringIO()):
    from mujoco import mjx as _mjx  # noqa: F401
