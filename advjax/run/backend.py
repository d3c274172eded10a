"""The devices of a run and its physics backend: a device mesh, MJX's Warp or JAX backend (--impl auto) and the
line that says which."""

from __future__ import annotations
import importlib.util
import jax
import envs
from advjax.errors import InputError
from advjax.training.sharding import make_mesh


def make_device_mesh(devices=None):
    """A data mesh over the first `devices` devices (default all), or None for a single device."""
    available = jax.devices()
    n = len(available) if devices is None else devices
    if not 1 <= n <= len(available):
        raise InputError(f"--devices must be between 1 and {len(available)} (the devices JAX sees), got {n}")
    return make_mesh(available[:n]) if n > 1 else None


def has_warp() -> bool:
    """Whether MJX's Warp backend can load: warp-lang installed (MJX carries its own copy of mujoco_warp)."""
    return importlib.util.find_spec("warp") is not None


def choose_impl(task: str, impl: str) -> tuple[str, str]:
    """(the backend, why): "auto" is Warp on a CUDA GPU where warp-lang is installed and the task is simulated
    by MuJoCo, else JAX."""
    if impl != "auto":
        return impl, "asked for"
    if not envs.has_physics(task):
        return "jax", f"{task} is not simulated by MuJoCo"
    if jax.default_backend() != "gpu":
        return "jax", "no CUDA GPU (on a CPU the JAX backend is the faster)"
    if not has_warp():
        return "jax", 'warp-lang is not installed (pip install -e ".[cuda]" installs it)'
    return "warp", "a CUDA GPU with warp-lang"


def env_backend(task: str, impl: str, contacts_per_env: int, batch: int) -> dict:
    """The env options that select MJX's backend (`impl` "auto", "jax" or "warp"; see choose_impl): {} for the
    JAX backend, else impl="warp" with a contact capacity of `contacts_per_env` for each of the `batch` envs
    stepped together (Warp's default capacity is one env's worth for the whole batch, and what overflows it is
    dropped)."""
    impl = choose_impl(task, impl)[0]
    if impl == "jax":
        return {}
    if not envs.has_physics(task):
        raise InputError(f"--impl warp needs an MJX task; {task} is not simulated by MuJoCo, use --impl jax")
    if not has_warp():
        raise InputError('--impl warp needs warp-lang (pip install -e ".[warp]", or ".[cuda]" on a GPU machine), '
                         "and this machine has none; use --impl jax")
    if contacts_per_env < 1:
        raise InputError(f"--warp-contacts-per-env must be >= 1, got {contacts_per_env}")
    return {"impl": "warp", "warp_naconmax": contacts_per_env * batch}


def backend_line(task: str, impl: str, env_kwargs: dict, contacts_per_env: int, batch: int) -> str:
    """The one line that says which physics backend the run steps, and why."""
    chosen, why = choose_impl(task, impl)
    device = jax.devices()[0].device_kind
    if not envs.has_physics(task):
        return f"physics: pure JAX on {device} ({why})"
    if env_kwargs.get("impl") != "warp":
        return f"physics: MJX's JAX backend on {device} ({why})"
    import warp

    where = "" if jax.default_backend() == "gpu" else ", Warp's CPU device: slow, for checks"
    return (f"physics: MJX's Warp backend (warp-lang {warp.__version__}) on {device} ({why}{where}); contact "
            f"capacity {env_kwargs['warp_naconmax']:,} ({contacts_per_env} x {batch} envs)")
