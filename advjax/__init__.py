"""Adversarial SAC in JAX.

The package's modules load MJX only through `envs` (whose import keeps MJX's "Failed to import warp" notice
quiet), so that `advjax.run.interrupts` loads before JAX does.
"""
