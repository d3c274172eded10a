"""Run directories: the config as JSON, orbax checkpoints of the full TrainState, and policy exports.

Layout of a run directory:
    config.json          the TrainConfig (and run options) that made the run
    checkpoints/<step>/  orbax checkpoints of the whole TrainState (both agents, targets, optimiser states,
                         temperatures, replay buffer unless --no-save-buffer, counters, PRNG key), each with
                         the sha256 of its files (advjax_sha256.json), checked before it is restored or trusted
    policy_protagonist.npz, policy_adversary.npz   small NumPy exports (advjax.io.policy)
    metrics.jsonl, events.out.tfevents.*            per-iteration metrics
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import os
import sys

import jax
import numpy as np
import orbax.checkpoint as ocp
from flax import serialization

from advjax.files import replace_file
from advjax.io.policy import export_policy
from advjax.errors import DataError, InputError
from advjax.config import SACConfig, TrainConfig
from advjax.training.players import NORM_CLIP
from advjax.types import TrainState

# Fields a resumed run may change; every other field must match the checkpoint's config.
RESUMABLE_CHANGES = ("iterations",)


def config_to_dict(cfg: TrainConfig) -> dict:
    return dataclasses.asdict(cfg)


def config_from_dict(d: dict) -> TrainConfig:
    d = dict(d)
    for who in ("protagonist", "adversary"):
        sac = dict(d[who])
        if "alpha_lr" in sac:  # configs written before the temperature's fields were named for it
            sac["temperature_lr"] = sac.pop("alpha_lr")
        # and before the SAC objective took the adversary objective's names
        sac["objective"] = {"max": "consistent", "min_literal": "literal"}.get(sac.get("objective"),
                                                                             sac.get("objective", "consistent"))
        sac["hidden"], sac["critic_hidden"] = tuple(sac["hidden"]), tuple(sac["critic_hidden"])
        d[who] = SACConfig(**sac)
    return TrainConfig(**d)


def write_config(run_dir: str, cfg: TrainConfig, options: dict) -> None:
    os.makedirs(run_dir, exist_ok=True)
    with open(os.path.join(run_dir, "config.json"), "w") as f:
        json.dump({"config": config_to_dict(cfg), "options": options}, f, indent=1)


def record_iterations(run_dir: str, iterations: int) -> None:
    """Sets config.json's iterations (what a resume with --iterations extends the run to), so that a plain
    --resume later continues to the same end."""
    path = os.path.join(run_dir, "config.json")
    with open(path) as f:
        raw = json.load(f)
    if raw["config"]["iterations"] == iterations:
        return
    raw["config"]["iterations"] = iterations
    replace_file(path, json.dumps(raw, indent=1))


def trim_metrics(path: str, iteration: int) -> None:
    """Drops metrics.jsonl's rows after `iteration` (the checkpoint a resume restored): rows are written
    before their chunk's checkpoint, so a run stopped between the two logged iterations it has to train
    again. A torn last line (a kill or a full disk mid-write) is dropped too; an unreadable line before it
    is a ValueError naming it."""
    if not os.path.exists(path):
        return
    with open(path) as f:
        lines = f.readlines()
    keep = []
    for n, line in enumerate(lines, 1):
        try:
            row = json.loads(line) if line.strip() else {}
        except json.JSONDecodeError as e:
            if n == len(lines):
                continue
            raise DataError(f"{path} line {n} is not a metrics row ({e}); delete that line and resume again") from None
        if row.get("iteration", 0) <= iteration:
            keep.append(line)
    if len(keep) != len(lines):
        replace_file(path, "".join(keep))


def read_config(run_dir: str) -> tuple[TrainConfig, dict]:
    """(config, options) of config.json; a InputError where there is none (not a run: exit 2), a ValueError
    where it is corrupt (exit 1)."""
    path = os.path.join(run_dir, "config.json")
    if not os.path.exists(path):
        raise InputError(f"{run_dir} is not a run directory (no config.json); pass the --out of a train.py run")
    try:
        with open(path) as f:
            raw = json.load(f)
        return config_from_dict(raw["config"]), raw.get("options", {})
    except (ValueError, KeyError, TypeError) as e:
        raise DataError(f"{path} is corrupt or from another version ({type(e).__name__}: {e})") from None


def incompatible_fields(saved: TrainConfig, requested: TrainConfig) -> list[str]:
    a, b = config_to_dict(saved), config_to_dict(requested)
    return [k for k in a if k not in RESUMABLE_CHANGES and a[k] != b[k]]


def config_differences(saved: TrainConfig, requested: TrainConfig) -> list[tuple[str, object, object]]:
    """(field, saved value, requested value) for each of incompatible_fields(saved, requested); an agent's
    (a SACConfig's) fields that differ as "protagonist.critic_lr" and so on."""
    out = []
    for name in incompatible_fields(saved, requested):
        was, asked = getattr(saved, name), getattr(requested, name)
        if dataclasses.is_dataclass(was):
            out += [(f"{name}.{f.name}", getattr(was, f.name), getattr(asked, f.name)) for f in dataclasses.fields(was)
                    if getattr(was, f.name) != getattr(asked, f.name)]
        else:
            out.append((name, was, asked))
    return out


# The key of the config in a checkpoint's orbax step metadata.
CONFIG_KEY = "advjax_config"


def _short(value) -> str:
    text = json.dumps(value)
    return text if len(text) <= 60 else text[:57] + "..."


# AgentState fields as checkpoints before the rename of the SAC temperature's fields called them.
OLD_AGENT_NAMES = {"log_temperature": "log_alpha", "temperature_opt_state": "alpha_opt_state"}


def _renamed(tree: dict, names: dict) -> dict:
    """`tree` (a TrainState's state dict) with both agents' fields renamed by `names`."""
    agents = {who: {names.get(k, k): v for k, v in tree[who].items()} for who in ("pro", "adv")}
    return {**tree, **agents}


def _to_tree(ts: TrainState, include_buffer: bool) -> dict:
    tree = serialization.to_state_dict(ts.replace(key=jax.random.key_data(ts.key)))
    if not include_buffer:
        tree.pop("buffer")
    return tree


def latest_saved_step(run_dir: str) -> int | None:
    """The step (iteration) of the newest finished checkpoint in `run_dir/checkpoints`, or None where there is
    none; reads only the directory names (orbax names a finished one by its step, one in progress otherwise)."""
    return max(_saved_steps(run_dir), default=None)


# Beside orbax's files in checkpoints/<step>/: {relative path: sha256} of every other file there, written once
# the checkpoint is finished, so a damaged one is found before orbax reads it (a restore of damaged arrays
# fails only after TensorStore has started reads it then abandons).
MANIFEST = "advjax_sha256.json"


def _step_dir(run_dir: str, step: int) -> str:
    return os.path.join(run_dir, "checkpoints", str(step))


def _file_hashes(folder: str) -> dict[str, str]:
    out = {}
    for root, _, files in os.walk(folder):
        for name in files:
            path = os.path.join(root, name)
            rel = os.path.relpath(path, folder)
            if rel == MANIFEST:
                continue
            digest = hashlib.sha256()
            with open(path, "rb") as f:
                for block in iter(lambda: f.read(1 << 20), b""):
                    digest.update(block)
            out[rel] = digest.hexdigest()
    return dict(sorted(out.items()))


def write_manifest(run_dir: str, step: int) -> None:
    """Records the sha256 of checkpoint `step`'s files in it (MANIFEST)."""
    folder = _step_dir(run_dir, step)
    replace_file(os.path.join(folder, MANIFEST), json.dumps(_file_hashes(folder), indent=0))


def check_saved_step(run_dir: str, step: int) -> None:
    """Raises a ValueError (one line: which checkpoint, what is wrong, what to remove) where checkpoint `step`'s
    files differ from the sha256 recorded with them. A checkpoint without a record (written before records
    were kept) passes: its restore reports damage itself."""
    folder = _step_dir(run_dir, step)
    try:
        with open(os.path.join(folder, MANIFEST)) as f:
            recorded = json.load(f)
        if not isinstance(recorded, dict):
            raise ValueError("not a table")
    except FileNotFoundError:
        return
    except (OSError, ValueError) as e:
        problem = f"its checksum file {MANIFEST} is unreadable ({type(e).__name__})"
    else:
        found = _file_hashes(folder)
        missing = [k for k in recorded if k not in found]
        changed = [k for k in recorded if k in found and found[k] != recorded[k]]
        problem = (f"{missing[0]} is missing" if missing else
                   f"{changed[0]} does not match its checksum" + (f" (and {len(changed) - 1} more files)"
                                                                  if len(changed) > 1 else "") if changed else None)
        if problem is None:
            return
    older = [s for s in _saved_steps(run_dir) if s < step]
    then = f"a resume then starts from checkpoint {max(older)}" if older else "a resume then trains from the start"
    raise DataError(f"checkpoint {step} is corrupt: {problem}; remove {folder} ({then})")


def _saved_steps(run_dir: str) -> list[int]:
    try:
        names = os.listdir(os.path.join(run_dir, "checkpoints"))
    except OSError:
        return []
    return sorted(int(n) for n in names if n.isdigit())


def _drop_closed_loop_callbacks() -> None:
    """Installs (once) an unraisable-exception hook that drops "Event loop is closed" RuntimeErrors: TensorStore
    finishes the reads of a damaged checkpoint after orbax has closed their event loop, and each would print
    a traceback around the one-line error. Every other unraisable exception goes to the previous hook."""
    previous = sys.unraisablehook
    if getattr(previous, "_advjax", False):
        return

    def hook(unraisable):
        exc = unraisable.exc_value
        if isinstance(exc, RuntimeError) and str(exc) == "Event loop is closed":
            return
        previous(unraisable)
    hook._advjax = True
    sys.unraisablehook = hook


_reads_abandoned = False


def reads_abandoned() -> bool:
    """Whether a restore failed on a damaged checkpoint in this process: orbax leaves that restore's array reads
    unfinished, and at interpreter shutdown each prints a traceback (hundreds of lines after the one-line error),
    so a command-line tool ends with os._exit then (cli.exit_now)."""
    return _reads_abandoned


class Checkpoints:
    """Orbax checkpoints of a TrainState in `run_dir/checkpoints`, keeping the last `keep`."""

    def __init__(self, run_dir: str, include_buffer: bool = True, keep: int = 2, config: TrainConfig | None = None):
        """With `config`, every checkpoint records it (in orbax's step metadata) and `restore` refuses one that a
        config differing in more than RESUMABLE_CHANGES made (a checkpoints/ folder copied from another run)."""
        self.include_buffer = include_buffer
        self.config = config
        self.run_dir = run_dir
        self.manager = ocp.CheckpointManager(
            os.path.abspath(os.path.join(run_dir, "checkpoints")),
            options=ocp.CheckpointManagerOptions(max_to_keep=keep, enable_async_checkpointing=False),
        )

    def latest_step(self):
        return self.manager.latest_step()

    def save(self, step: int, ts: TrainState) -> None:
        made_by = {CONFIG_KEY: config_to_dict(self.config)} if self.config is not None else None
        self.manager.save(step, args=ocp.args.StandardSave(_to_tree(ts, self.include_buffer)),
                          custom_metadata=made_by)
        self.manager.wait_until_finished()
        if jax.process_index() == 0:  # several hosts: the primary host's folder holds every file
            write_manifest(self.run_dir, step)

    def _check_made_by(self, step: int) -> None:
        """Raises a ValueError where checkpoint `step` records a config that differs from self.config in a field
        a resume may not change; checkpoints that record none (written before configs were recorded) pass."""
        if self.config is None:
            return
        try:  # orbax's step metadata file (the manager's own reader warns about the items it does not restore)
            with open(os.path.join(self.manager.directory, str(step), "_CHECKPOINT_METADATA")) as f:
                saved = (json.load(f).get("custom_metadata") or {}).get(CONFIG_KEY)
            made_by = config_from_dict(saved) if saved else None
        except (OSError, ValueError, AttributeError, KeyError, TypeError):  # the restore reports damage itself
            return
        differ = config_differences(made_by, self.config) if made_by else []
        if differ:
            shown = "; ".join(f"{k}: {_short(was)} there, {_short(ours)} here" for k, was, ours in differ[:3])
            more = f" and {len(differ) - 3} more" if len(differ) > 3 else ""
            raise DataError(f"checkpoint {step} was made by another config ({shown}{more}); use it from the run "
                             f"directory that made it, or train afresh into a new --out")

    def _restore(self, step: int, target: dict) -> dict:
        return self.manager.restore(step, args=ocp.args.StandardRestore(target))

    def restore(self, template: TrainState) -> TrainState:
        """The latest checkpoint, shaped like `template` (a freshly initialised state of the same config).

        Without a saved buffer the template's (empty) buffer is kept.
        """
        step = self.manager.latest_step()
        if step is None:
            raise ValueError("no checkpoint to resume from in this run directory")
        check_saved_step(self.run_dir, step)
        self._check_made_by(step)
        _drop_closed_loop_callbacks()
        target = _to_tree(template, self.include_buffer)
        try:
            restored = self._restore(step, target)
        except Exception as e:  # noqa: BLE001 - orbax raises many types for damaged or mismatched files
            try:  # a checkpoint written before the temperature's fields were named for it
                restored = _renamed(self._restore(step, _renamed(target, OLD_AGENT_NAMES)),
                                    {v: k for k, v in OLD_AGENT_NAMES.items()})
            except Exception:  # noqa: BLE001
                global _reads_abandoned
                _reads_abandoned = True
                why = str(e).splitlines()[0].split(" See full TensorStore details")[0][:200]
                raise ValueError(
                    f"checkpoint {step} cannot be restored into this config ({type(e).__name__}: {why}); it is "
                    f"corrupt (without {os.path.join('checkpoints', str(step))} a resume starts from the checkpoint "
                    f"before it, if any) or was made with another config"
                ) from None
        if not self.include_buffer:
            restored["buffer"] = serialization.to_state_dict(template.buffer)
        with_key_data = template.replace(key=jax.random.key_data(template.key))
        ts = serialization.from_state_dict(with_key_data, restored)
        return ts.replace(key=jax.random.wrap_key_data(ts.key))


def export_policies(run_dir: str, ts: TrainState, cfg: TrainConfig, env) -> list[str]:
    """Writes the protagonist's (and, for Adv-SAC, the adversary's) deterministic policy, each with its own
    observation normaliser (identity when training did not normalise)."""
    common = {"task": cfg.task, "physics": cfg.physics, "algo": cfg.algo, "alpha": cfg.alpha,
              "disturbance_mode": cfg.disturbance_mode, "seed": cfg.seed,
              "iteration": int(ts.iteration), "env_steps": int(ts.env_steps)}
    paths = []
    roles = [("protagonist", ts.pro, ts.obs_stats.pro)]
    if cfg.algo == "adv-sac":
        roles.append(("adversary", ts.adv, ts.obs_stats.adv))
    for role, agent, stats in roles:
        size = int(np.shape(stats.mean)[-1])
        if cfg.normalize_obs:
            mean, std = np.asarray(stats.mean), np.asarray(stats.std)  # std already floored at NORM_STD_MIN
            extra = {"obs_clip": NORM_CLIP}
        else:
            mean, std, extra = np.zeros(size, np.float32), np.ones(size, np.float32), {}
        path = os.path.join(run_dir, f"policy_{role}.npz")
        export_policy(path, jax.device_get(agent.actor_params), mean, std,
                      {**common, "observation_size": size, "role": role, **extra})
        paths.append(path)
    return paths
