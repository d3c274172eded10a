"""A small, self-contained policy export: NumPy arrays plus a JSON header, loadable without JAX or flax.

    export_policy("run/policy_protagonist.npz", actor_params, obs_mean, obs_std, meta)
    policy = load_policy("run/policy_protagonist.npz")
    action = policy(obs)            # deterministic tanh(mean), NumPy in, NumPy out

Evaluation in plain MuJoCo and deployment on hardware use this file; it holds the actor's hidden layers, its
mean head and its log-std head (for sampling the tanh-Gaussian, e.g. a deployed adversary), the observation
normaliser (obs_mean, obs_std: zeros and ones when training did not normalise) and a JSON header: the
format tag, the number of hidden layers and `meta`. Training's exports (`advjax.io.checkpoint.export_policies`)
put in `meta` the task, physics profile, algo, alpha, disturbance mode, seed, iteration, env steps,
observation size and role, and `obs_clip` (the bound of the normalised input) when training normalised.
"""

from __future__ import annotations

import io
import json

import numpy as np

from advjax.errors import DataError

from advjax.files import replace_file

FORMAT = "advjax-policy-v1"


def _actor_layers(actor_params) -> tuple[list, tuple, tuple]:
    p = actor_params["params"]
    mlp = p["MLP_0"]
    if any(not k.startswith("Dense_") for k in mlp):
        raise ValueError("policy export supports actors without LayerNorm only")
    hidden = [(np.asarray(mlp[f"Dense_{i}"]["kernel"]), np.asarray(mlp[f"Dense_{i}"]["bias"]))
              for i in range(len(mlp))]
    head = (np.asarray(p["Dense_0"]["kernel"]), np.asarray(p["Dense_0"]["bias"]))  # the mean head
    log_std = (np.asarray(p["Dense_1"]["kernel"]), np.asarray(p["Dense_1"]["bias"]))  # pre-squash log-std head
    return hidden, head, log_std


def export_policy(path: str, actor_params, obs_mean, obs_std, meta: dict) -> None:
    """Writes the deterministic policy of `actor_params` to `path` (.npz)."""
    hidden, head, log_std = _actor_layers(actor_params)
    arrays = {"obs_mean": np.asarray(obs_mean, np.float32), "obs_std": np.asarray(obs_std, np.float32),
              "head_kernel": head[0], "head_bias": head[1],
              "logstd_kernel": log_std[0], "logstd_bias": log_std[1]}
    for i, (k, b) in enumerate(hidden):
        arrays[f"hidden{i}_kernel"], arrays[f"hidden{i}_bias"] = k, b
    header = {"format": FORMAT, "n_hidden": len(hidden), **meta}
    data = io.BytesIO()
    np.savez(data, header=np.frombuffer(json.dumps(header).encode(), np.uint8), **arrays)
    replace_file(path, data.getvalue())  # an interrupted export leaves the previous one


class NumpyPolicy:
    """obs [..., obs_size] -> action [..., action_size] in [-1, 1], in NumPy (float32)."""

    def __init__(self, header: dict, arrays: dict):
        self.meta = header
        self.obs_mean, self.obs_std = arrays["obs_mean"], arrays["obs_std"]
        self.obs_clip = header.get("obs_clip")  # None: no clipping of the normalised input
        self.hidden = [(arrays[f"hidden{i}_kernel"], arrays[f"hidden{i}_bias"]) for i in range(header["n_hidden"])]
        self.head = (arrays["head_kernel"], arrays["head_bias"])
        self.log_std_head = (arrays["logstd_kernel"], arrays["logstd_bias"]) if "logstd_kernel" in arrays else None

    def features(self, obs: np.ndarray) -> np.ndarray:
        """The last hidden layer's output for obs (normalised and clipped as in training)."""
        x = (np.asarray(obs, np.float32) - self.obs_mean) / self.obs_std
        if self.obs_clip is not None:
            x = np.clip(x, -self.obs_clip, self.obs_clip)
        for k, b in self.hidden:
            x = np.maximum(x @ k + b, 0.0)
        return x

    def __call__(self, obs: np.ndarray) -> np.ndarray:
        return np.tanh(self.features(obs) @ self.head[0] + self.head[1])


def load_policy(path: str) -> NumpyPolicy:
    """Loads an exported policy; a one-line ValueError if the file is not one."""
    try:
        with np.load(path) as z:
            arrays = {k: z[k] for k in z.files}
        header = json.loads(arrays.pop("header").tobytes().decode())
    except Exception as e:  # noqa: BLE001 - any unreadable file gets the same clear message
        raise DataError(f"{path} is not a readable advjax policy export ({type(e).__name__}: {e})") from None
    if header.get("format") != FORMAT:
        raise DataError(f"{path}: unsupported policy format {header.get('format')!r}, expected {FORMAT}")
    return NumpyPolicy(header, arrays)


def actor_params_from_export(policy: NumpyPolicy):
    """Flax variables of `advjax.agents.networks.Actor` rebuilt from an export, for deterministic use in JAX.

    Exports written before the log-std head was saved get a zero head (std 1): use those deterministically.
    """
    hidden = {f"Dense_{i}": {"kernel": k, "bias": b} for i, (k, b) in enumerate(policy.hidden)}
    k, b = policy.head
    ls_k, ls_b = policy.log_std_head if policy.log_std_head is not None else (np.zeros_like(k), np.zeros_like(b))
    return {"params": {"MLP_0": hidden, "Dense_0": {"kernel": k, "bias": b},
                       "Dense_1": {"kernel": ls_k, "bias": ls_b}}}
