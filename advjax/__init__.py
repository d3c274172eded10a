"""Adversarial SAC in JAX."""
