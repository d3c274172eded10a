r"""Data-parallel training over several devices with JAX's sharding (GSPMD).

A `Mesh` with one axis, "data", spans the devices. Everything batched is split along its leading axis over
that axis: the `num_envs` env states of a rollout, the rows written into the replay buffer, the buffer's
`capacity` rows themselves, and each sampled SAC batch. Everything else (network parameters, optimiser
states, temperatures, observation statistics, counters, the PRNG key) is replicated. The training code
stays the same single-program code as on one device: `make_trainer(env, cfg, mesh=mesh)` only adds sharding
constraints, and XLA partitions the computation and inserts the collectives. Because every SAC loss is a
mean over the global batch, the gradient of the partitioned loss is the sum of per-device partial sums
(an all-reduce), i.e. gradients are averaged across devices, and the result equals the one-device run with
the same global batch and key up to float reassociation. Random numbers do not depend on the layout
(`jax_threefry_partitionable`, the default), so the same key gives the same episodes and batches.

    from advjax.training.sharding import make_mesh, shard_train_state
    mesh = make_mesh()                               # all devices (of all hosts after jax.distributed)
    trainer = make_trainer(env, cfg, mesh=mesh)      # num_envs, batch_size, buffer_capacity divisible by
    ts = shard_train_state(jax.jit(trainer.init)(key), mesh)   # the device count, else ValueError

On a single device a mesh changes nothing (`make_trainer(env, cfg, mesh=None)` is the reference).

Cost: parameters are replicated, so every update all-reduces the gradients (and the small per-batch terms).
Each device reads a sampled batch from the rows it owns and the parts are summed across devices; a
rollout's new rows go to every device, which writes those it owns. Only sampled or inserted rows move,
never the buffer. A rollout split along envs is re-split along rows when stored; with `episode_length`
not a multiple of the device count XLA warns of an "involuntary full rematerialization" there (correct,
slightly more traffic).

Several hosts (multi-controller JAX): every host runs the same program, and `jax.distributed.initialize()`
must be called before any other JAX call. Then `jax.devices()` lists the devices of all hosts, so
`make_mesh()` spans them all and the global arrays are split over every host's devices. On a cluster that
JAX detects by itself (SLURM, Open MPI, Cloud TPU) `initialize()` needs no arguments; elsewhere it needs the
coordinator address (host 0's address and a free port, or the `JAX_COORDINATOR_ADDRESS` environment
variable), the number of processes and this process's index (0 .. N-1). `train.py --distributed` calls
`jax.distributed.initialize(coordinator, num_processes, process_id)` before anything else:

    # on host i of N (i = 0 .. N-1); host0:1234 must be reachable from every host
    python train.py --distributed --coordinator host0:1234 --num-processes N --process-id i \
        --preset gpu --out /shared/runs/adv
    # under SLURM or Open MPI (one process per host): srun python train.py --distributed --preset gpu ...

Give every host the same command otherwise (same config and seed). `--out` should be on a filesystem that
all hosts share: the checkpoints are written jointly by all processes; config, metrics and policy
files by process 0 only.
"""

from __future__ import annotations

from typing import Any, Optional, Sequence

import jax
import numpy as np
from jax.sharding import Mesh, NamedSharding, PartitionSpec as P

AXIS = "data"  # the mesh axis that batches are split along


def make_mesh(devices: Optional[Sequence[jax.Device]] = None) -> Mesh:
    """A one-axis ("data") mesh over `devices` (default: all devices, of every process)."""
    devices = jax.devices() if devices is None else list(devices)
    if not devices:
        raise ValueError("make_mesh needs at least one device")
    return Mesh(np.asarray(devices, dtype=object), (AXIS,))


def device_count(mesh: Optional[Mesh]) -> int:
    """Devices of the mesh (1 without a mesh)."""
    return 1 if mesh is None else mesh.devices.size


def is_sharded(mesh: Optional[Mesh]) -> bool:
    """True when the mesh splits work over more than one device."""
    return device_count(mesh) > 1


def data_sharding(mesh: Mesh) -> NamedSharding:
    """Leading axis split over the "data" axis, the rest of each array whole."""
    return NamedSharding(mesh, P(AXIS))


def replicated(mesh: Mesh) -> NamedSharding:
    """A full copy on every device of the mesh."""
    return NamedSharding(mesh, P())


def check_divisible(name: str, value: int, mesh: Optional[Mesh]) -> None:
    """One-line ValueError unless `value` splits evenly over the mesh's devices."""
    n = device_count(mesh)
    if value % n:
        raise ValueError(f"{name} ({value}) must be divisible by the number of devices ({n})")


def constrain_batch(tree: Any, mesh: Optional[Mesh]) -> Any:
    """Inside jit: every leaf of `tree` split along its leading axis over the devices (no-op on one device)."""
    if not is_sharded(mesh):
        return tree
    return jax.lax.with_sharding_constraint(tree, data_sharding(mesh))


def constrain_replicated(tree: Any, mesh: Optional[Mesh]) -> Any:
    """Inside jit: every leaf of `tree` replicated on every device (no-op on one device)."""
    if not is_sharded(mesh):
        return tree
    return jax.lax.with_sharding_constraint(tree, replicated(mesh))


def train_state_shardings(ts: Any, mesh: Mesh) -> Any:
    """Shardings of a TrainState: the buffer rows split over the devices, everything else replicated."""
    rep, rows = replicated(mesh), data_sharding(mesh)
    shardings = jax.tree.map(lambda _: rep, ts)
    return shardings.replace(buffer=shardings.buffer.replace(data=jax.tree.map(lambda _: rows, ts.buffer.data)))


def _check_capacity(ts: Any, mesh: Mesh) -> None:
    capacity = jax.tree.leaves(ts.buffer.data)[0].shape[0]
    check_divisible("buffer_capacity", capacity, mesh)


def constrain_train_state(ts: Any, mesh: Optional[Mesh]) -> Any:
    """Inside jit: `ts` laid out as `train_state_shardings` says (no-op on one device)."""
    if not is_sharded(mesh):
        return ts
    _check_capacity(ts, mesh)
    return jax.lax.with_sharding_constraint(ts, train_state_shardings(ts, mesh))


def shard_train_state(ts: Any, mesh: Optional[Mesh]) -> Any:
    """Places a TrainState on the mesh: buffer rows split over the devices (axis 0), the rest replicated."""
    if mesh is None:
        return ts
    _check_capacity(ts, mesh)
    return jax.device_put(ts, train_state_shardings(ts, mesh))
