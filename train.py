"""Train Adv-SAC (protagonist + adversary) or the normal-SAC baseline on an advjax task.

    python train.py --task DClawTurnFixed --algo adv-sac --alpha 0.6
    python train.py --task DClawTurnFixed --algo sac --preset gpu --out runs/sac
    python train.py --resume runs/sac --iterations 96
    python train.py --task DoubleArmPick --algo adv-sac --preset gpu   # the adversary is the second robot
    python train.py --alpha 0.2,0.4,0.6,0.8 --seeds 4 --preset gpu --out runs/pop   # a population, one program

Presets: `cpu` (the default without a GPU; D'Claw to a valve-turning protagonist in about 6 minutes on
2 CPU cores), `gpu` (the default where JAX sees a GPU: the paper's
env-step budget spread over 512 parallel envs with large batches), `paper` (the paper's settings: 100-episode
phases, batch 256, one update per env step, about 1M env steps per agent), `tiny` (the tests' preset; a few
CPU minutes). Every field of the preset can be overridden by a flag.

Time to target: after every chunk the protagonist is evaluated (--target-episodes per condition, one fixed
key) and the first time it reaches the bar (TrainConfig.target_*: by default at least 95 % success under
uniform noise and 60 % against its own adversary, both at alpha 0.8) is logged; --stop-at-target ends there.

DoubleArmPick (goal-conditioned, HER) trains in external mode, the adversary driving the second robot
(normal SAC locks that robot at zero action), with the simultaneous schedule of the paper's two-robot code
(`--schedule alternating` for Algorithm 1), and has its own values for some preset fields (TASK_PRESETS).

Population: several training alphas and/or `--seeds N` train every (alpha, seed) member in one vmapped,
compiled run (advjax.population); each member has its own protagonist, adversary, buffer and key, and is
the same as the run `--alpha a --seed s` alone. Members' policies are exported to DIR/members/a<alpha>-s<seed>/
and `evaluate.py DIR` evaluates them all (with mean and spread over seeds).
"""

from __future__ import annotations

import argparse
import dataclasses
import functools
import json
import math
import os
import sys
import time

from advjax import compile_cache
from advjax.compile_cache import NO_CACHE_HELP

PRESETS = {
    "tiny": dict(num_envs=16, pro_rollouts=1, adv_rollouts=1, iterations=6, iterations_per_chunk=2,
                 updates_per_rollout=64, warmup_rollouts=1, buffer_capacity=32_768,
                 sac=dict(hidden=(64, 64), critic_hidden=(64, 64), batch_size=256)),
    "cpu": dict(num_envs=16, pro_rollouts=3, adv_rollouts=1, iterations=80, iterations_per_chunk=8,
                updates_per_rollout=160, warmup_rollouts=1, buffer_capacity=200_000,
                sac=dict(hidden=(64, 64), critic_hidden=(64, 64), layer_norm=True, batch_size=128, actor_lr=1e-3,
                         critic_lr=1e-3, alpha_lr=1e-3, init_temperature=1.0)),
    "paper": dict(num_envs=100, pro_rollouts=1, adv_rollouts=1, iterations=250, iterations_per_chunk=10,
                  updates_per_rollout=4000, warmup_rollouts=3, buffer_capacity=1_000_000,
                  sac=dict(batch_size=256, actor_lr=3e-4, critic_lr=3e-4, alpha_lr=3e-4, gamma=0.99,
                           tau=0.005, init_temperature=0.2)),
    "gpu": dict(num_envs=512, pro_rollouts=1, adv_rollouts=1, iterations=48, iterations_per_chunk=8,
                updates_per_rollout=512, warmup_rollouts=1, buffer_capacity=1_000_000,
                sac=dict(batch_size=4096, layer_norm=True, tau=0.01, init_temperature=0.2)),
}


# Per-task values that replace the preset's (the "sac" dict is merged into the preset's).
TASK_PRESETS = {
    "DClawTurnFixed": {"cpu": dict(sac=dict(target_entropy=-4.5))},  # -|A|/2 for the claw's 9 joints, as brax
    "DoubleArmPick": {
        "tiny": dict(num_envs=8, iterations=2, iterations_per_chunk=2, updates_per_rollout=16,
                     buffer_capacity=8 * 50 * 8, sac=dict(hidden=(64, 64), critic_hidden=(64, 64))),
        # The paper's code: batch 512, lr 1e-4, polyak 0.95, 3 x 512 nets, gamma 0.98, HER k = 4, normalised
        # observations. Here 1024 parallel envs, each rollout followed by 2048 updates of batch 2048 (each
        # stored transition is sampled about 80 times, as in DDPG+HER's parallel runs), 96 iterations (4.9M
        # env steps per agent), lr 1e-3 as RL-Zoo's TQC+HER. The adversary learns at 1e-4 (the paper's code's
        # rate): with both at 1e-3 the protagonist's training success collapsed after 1M env steps
        # (benchmarks/RESULTS.md, DoubleArmPick run 2 against run 3).
        "gpu": dict(num_envs=1024, iterations=96, iterations_per_chunk=8, updates_per_rollout=2048,
                    buffer_capacity=1_000_000, her_k=4, normalize_obs=True,
                    sac=dict(batch_size=2048, gamma=0.98, tau=0.05, actor_lr=1e-3, critic_lr=1e-3),
                    adversary_sac=dict(actor_lr=1e-4, critic_lr=1e-4)),
    },
}

# Per-task defaults of fields that the presets do not set. DoubleArmPick's bar of time to target: at least 50 %
# against its co-trained adversary (the second robot) at alpha 1, the paper's result there; no noise condition.
TASK_DEFAULTS = {"DoubleArmPick": dict(disturbance_mode="external", schedule="simultaneous", target_alpha=1.0,
                                       target_noise_success=None, target_adversary_success=0.5)}


class UsageError(Exception):
    """Bad input: reported as one line, exit status 2."""


def parse_args(argv):
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0], epilog=__doc__.split("\n\n", 1)[1],
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--task", default=None,
                   help="DClawTurnFixed (default), DoubleArmPick, or PointReach (a tiny test task)")
    p.add_argument("--algo", default=None, help="adv-sac (default) or sac (adversary locked to zero)")
    p.add_argument("--alpha", default=None,
                   help="disturbance amplitude for adv-sac (default 0.6); several, comma-separated, train a population")
    p.add_argument("--seeds", type=int, default=None, metavar="N",
                   help="train N seeds (--seed .. --seed+N-1) of every alpha as one vmapped population")
    p.add_argument("--preset", default=None,
                   help=f"one of {', '.join(PRESETS)} (default: gpu where JAX sees a GPU, else cpu)")
    p.add_argument("--seed", type=int, default=None, help="PRNG seed (default 0)")
    p.add_argument("--out", default=None, help="run directory (default runs/<task>-<algo>-<preset>-s<seed>, or -pop for a population)")
    p.add_argument("--resume", default=None, metavar="DIR", help="continue the run in DIR exactly")
    p.add_argument("--iterations", type=int, default=None, help="protagonist+adversary iterations in total")
    p.add_argument("--num-envs", type=int, default=None, help="parallel envs (one rollout = that many episodes)")
    p.add_argument("--updates-per-rollout", type=int, default=None, help="gradient steps after each rollout")
    p.add_argument("--batch-size", type=int, default=None, help="SAC batch size of both agents")
    p.add_argument("--adversary-lr", type=float, default=None, metavar="LR",
                   help="the adversary's actor and critic learning rate (default: the protagonist's; 1e-4 in "
                        "DoubleArmPick's gpu preset)")
    p.add_argument("--fused-update", default=None, action=argparse.BooleanOptionalAction,
                   help="both agents: critic, actor and temperature gradients in one backward pass, the actor on "
                        "the pre-update critic (default off: three steps, the actor on the updated critic)")
    p.add_argument("--compute-dtype", default=None, choices=("float32", "bfloat16"),
                   help="dtype the networks' layers compute in (parameters, losses and Adam stay float32; "
                        "default float32)")
    p.add_argument("--buffer-capacity", type=int, default=None, help="replay rows (transitions)")
    p.add_argument("--physics", default=None, help="physics profile of the task (default fast)")
    p.add_argument("--adversary-objective", default=None,
                   help="consistent (default: SAC on -r) or literal (the paper's minimise-Q form)")
    p.add_argument("--n-step", type=int, default=None, help="n-step returns (default 1)")
    p.add_argument("--schedule", default=None,
                   help="alternating (Algorithm 1) or simultaneous (both agents update after every rollout); "
                        "default simultaneous for DoubleArmPick, alternating otherwise")
    p.add_argument("--update-every", type=int, default=None, metavar="K",
                   help="interleaved updates: every K env steps of all envs, the learning agent(s) take their share "
                        "of --updates-per-rollout (K divides the episode length; default 0: all after the rollout)")
    p.add_argument("--her-k", type=int, default=None, help="HER future goals per original (goal tasks; default 4)")
    p.add_argument("--normalize-obs", default=None, action=argparse.BooleanOptionalAction,
                   help="normalise each agent's observations with running statistics (default: the preset's)")
    p.add_argument("--no-save-buffer", action="store_true",
                   help="leave the replay buffer out of checkpoints (smaller; resume is then not exact)")
    p.add_argument("--max-chunks", type=int, default=None,
                   help="stop after this many chunks in this invocation (resume later with --resume)")
    p.add_argument("--time-limit", type=float, default=None, metavar="SECONDS",
                   help="stop cleanly (checkpoint kept) after the first chunk that ends past this wall-clock")
    p.add_argument("--eval-episodes", type=int, default=0,
                   help="after training, evaluate with this many episodes per condition (0: skip)")
    p.add_argument("--target-episodes", type=int, default=16, metavar="N",
                   help="after every chunk, evaluate the protagonist with N episodes per condition (one fixed key) "
                        "and log the time to target; 0: no check (default 16)")
    p.add_argument("--stop-at-target", action="store_true",
                   help="end the run once the protagonist (every member of a population) reaches the target")
    p.add_argument("--quiet", action="store_true", help="print only the final summary")
    p.add_argument("--no-compile-cache", action="store_true", help=NO_CACHE_HELP)
    p.add_argument("--devices", type=int, default=None,
                   help="spread envs, replay and batches over the first N devices (default: all of them)")
    p.add_argument("--impl", default="jax", choices=("jax", "warp"),
                   help="MJX backend of the physics: jax (default; CPU and GPU) or warp (CUDA GPUs with "
                        "mujoco-warp installed); a choice of this invocation, not of the run's config")
    p.add_argument("--warp-contacts-per-env", type=int, default=48, metavar="N",
                   help="with --impl warp: contact capacity per env (default 48); Warp drops contacts past it")
    p.add_argument("--distributed", action="store_true",
                   help="several hosts: call jax.distributed.initialize() first (see advjax/sharding.py)")
    p.add_argument("--coordinator", default=None, metavar="HOST:PORT",
                   help="with --distributed: process 0's address (auto-detected on SLURM/Open MPI)")
    p.add_argument("--num-processes", type=int, default=None, help="with --distributed: number of processes")
    p.add_argument("--process-id", type=int, default=None, help="with --distributed: this process, 0..N-1")
    return p.parse_args(argv)


def default_preset(backend=None) -> str:
    """The preset of a run without --preset: `gpu` where JAX's default backend (or `backend`) is a GPU,
    else `cpu`."""
    if backend is None:
        import jax

        backend = jax.default_backend()
    return "gpu" if backend in ("gpu", "cuda", "rocm") else "cpu"


def preset_name(args) -> str:
    """--preset, or the machine's default_preset()."""
    return args.preset or default_preset()


def build_config(args):
    from advjax.sac import SACConfig
    from advjax.training import TrainConfig

    name = preset_name(args)
    if name not in PRESETS:
        raise UsageError(f"unknown preset {name!r}; choose one of {', '.join(PRESETS)}")
    task = args.task or "DClawTurnFixed"
    preset = dict(PRESETS[name])
    sac = dict(preset.pop("sac"))
    per_task = dict(TASK_PRESETS.get(task, {}).get(name, {}))
    sac.update(per_task.pop("sac", {}))
    adversary_sac = per_task.pop("adversary_sac", {})  # the adversary's own values, over the shared ones
    preset.update(TASK_DEFAULTS.get(task, {}), **per_task)
    for name in _AGENT_FLAGS:
        if getattr(args, name) is not None:
            sac[name] = getattr(args, name)
    alphas = parse_alphas(args.alpha)
    flags = dict(task=args.task, algo=args.algo, alpha=alphas[0] if alphas else None, seed=args.seed,
                 iterations=args.iterations,
                 num_envs=args.num_envs, updates_per_rollout=args.updates_per_rollout,
                 buffer_capacity=args.buffer_capacity, physics=args.physics,
                 adversary_objective=args.adversary_objective, n_step=args.n_step, schedule=args.schedule,
                 her_k=args.her_k, normalize_obs=args.normalize_obs, update_every=args.update_every)
    fields = {**preset, **{k: v for k, v in flags.items() if v is not None}}
    if args.iterations is not None and fields["iterations"] % fields["iterations_per_chunk"]:
        fields["iterations_per_chunk"] = math.gcd(fields["iterations"], fields["iterations_per_chunk"])
    import envs

    task = fields.get("task", "DClawTurnFixed")
    if task not in envs.task_names():
        raise UsageError(f"unknown task {task!r}; choose one of {', '.join(envs.task_names())}")
    try:
        adv_sac = {**sac, **adversary_sac}
        if args.adversary_lr is not None:
            adv_sac.update(actor_lr=args.adversary_lr, critic_lr=args.adversary_lr)
        return TrainConfig(protagonist=SACConfig(**sac), adversary=SACConfig(**adv_sac), **fields)
    except (ValueError, TypeError) as e:
        raise UsageError(str(e)) from None


def parse_alphas(text):
    """The --alpha flag: None, or a list of finite amplitudes >= 0."""
    if text is None:
        return None
    try:
        values = [float(x) for x in str(text).split(",") if x.strip()]
    except ValueError:
        raise UsageError(f"--alpha must be a number or comma-separated numbers, got {text!r}") from None
    if not values:
        raise UsageError("--alpha is empty; give e.g. 0.6 or 0.2,0.4,0.6,0.8")
    for a in values:
        if not (math.isfinite(a) and a >= 0):
            raise UsageError(f"alpha must be a finite number >= 0, got {a}")
    return values


def population_members(args, cfg):
    """[(alpha, seed)] of a population run, or None for a single run."""
    alphas = parse_alphas(args.alpha) or [cfg.alpha]
    if args.seeds is not None and args.seeds < 1:
        raise UsageError(f"--seeds must be >= 1, got {args.seeds}")
    seeds = [cfg.seed + i for i in range(args.seeds or 1)]
    if len(alphas) == 1 and len(seeds) == 1:
        return None
    if len(set(alphas)) != len(alphas):
        raise UsageError(f"--alpha lists an amplitude twice: {args.alpha}")
    if cfg.algo == "sac" and len(alphas) > 1:
        raise UsageError("--algo sac ignores alpha; give one alpha (or none) and --seeds N")
    if cfg.disturbance_mode == "external" and len(alphas) > 1:
        raise UsageError(f"{cfg.task} trains with the second robot at alpha 1; give --seeds N, not several alphas")
    return [(a, s) for a in alphas for s in seeds]


def resumed_config(args):
    """The checkpoint's config; flags may only extend the run (--iterations), nothing else."""
    from advjax import checkpoint

    try:
        saved, options = checkpoint.read_config(args.resume)
    except ValueError as e:
        raise UsageError(str(e)) from None
    if "population" in options and (args.alpha is not None or args.seeds is not None or args.seed is not None):
        raise UsageError(f"--resume {args.resume}: a population's alphas and seeds are fixed; drop --alpha/--seed/--seeds")
    given = {k: v for k, v in vars(args).items() if v is not None and k in _CONFIG_FLAGS}
    if "alpha" in given:
        given["alpha"] = parse_alphas(args.alpha)[0]
    agent_flags = [f for f in _AGENT_FLAGS if getattr(args, f) is not None]
    if given or agent_flags or args.adversary_lr is not None:
        requested = build_config(args)
        bad = checkpoint.incompatible_fields(saved, requested)
        explicit = [b for b in bad if b in given or (b in ("protagonist", "adversary") and agent_flags)
                    or (b == "adversary" and args.adversary_lr is not None)]
        if explicit:
            b = explicit[0]
            raise UsageError(
                f"--resume {args.resume}: the checkpoint was made with {b}={getattr(saved, b)!r} but "
                f"{b}={getattr(requested, b)!r} was asked; drop that flag or start a new run with --out"
            )
    if args.iterations is not None:
        per_chunk = math.gcd(args.iterations, saved.iterations_per_chunk)
        if per_chunk != saved.iterations_per_chunk:
            raise UsageError(f"--iterations must be a multiple of {saved.iterations_per_chunk} to resume this run")
        saved = dataclasses.replace(saved, iterations=args.iterations)
    return saved, options


_CONFIG_FLAGS = ("task", "algo", "alpha", "seed", "num_envs", "updates_per_rollout", "buffer_capacity",
                 "physics", "adversary_objective", "n_step", "schedule", "her_k", "normalize_obs", "update_every")
# Flags that set a field of both agents' SACConfig.
_AGENT_FLAGS = ("batch_size", "fused_update", "compute_dtype")


def format_line(m: dict, steps_per_s: float, episode_length: int) -> str:
    def g(k, fmt="{:.1f}"):
        return fmt.format(m[k]) if k in m else "-"

    parts = [f"it {int(m['iteration']):4d}", f"env steps {int(m['env_steps']):9d}",
             f"episodes {int(m['env_steps']) // episode_length:7d}",
             f"pro return {g('pro/return')}", f"pro success {g('pro/success_once', '{:.2f}')}",
             f"pro Qloss {g('pro/critic_loss', '{:.3g}')}", f"pro T {g('pro/temperature', '{:.3g}')}"]
    if "adv/return" in m:
        parts += [f"adv return {g('adv/return')}", f"adv Qloss {g('adv/critic_loss', '{:.3g}')}"]
    parts.append(f"{steps_per_s:,.0f} steps/s")
    return " | ".join(parts)


@functools.cache
def _finite_check(population: bool):
    """The jitted check behind parameters_finite (built once per kind of run, compiled once per shape)."""
    import jax
    import jax.numpy as jnp

    def agent_ok(state):
        leaves = jax.tree.leaves((state.actor_params, state.critic_params, state.log_alpha))
        per_leaf = [jnp.isfinite(x.reshape(x.shape[0] if population else 1, -1)).all(axis=1) for x in leaves]
        return jnp.stack(per_leaf).all(axis=0)

    return jax.jit(lambda pro, adv: jnp.stack([agent_ok(pro), agent_ok(adv)], axis=1))


def parameters_finite(ts, population: bool):
    """Whether each agent's learned parameters are all finite, in one device call: bools [members, 2]
    (protagonist, adversary), one row for a lone run (a population's leaves have a leading member axis)."""
    import jax

    return jax.device_get(_finite_check(population)(ts.pro, ts.adv))


def first_non_finite(metrics, params_ok):
    """(agent, what, iteration index) for the first NaN/inf in one agent pair's losses, or in its parameters
    (params_ok: that pair's row of parameters_finite; index -1), or None."""
    import numpy as np

    for name, values in metrics.items():
        bad = ~np.isfinite(np.asarray(values))
        if bad.any():
            agent = "protagonist" if name.startswith("pro/") else "adversary"
            return agent, name.split("/", 1)[-1], int(np.argmax(bad))
    for agent, ok in zip(("protagonist", "adversary"), params_ok):
        if not ok:
            return agent, "parameters", -1
    return None


def first(x) -> int:
    """A counter of a run (iteration, env steps) as an int: the first member's, equal over a population."""
    import numpy as np

    return int(np.asarray(x).reshape(-1)[0])


def make_device_mesh(devices=None):
    """A data mesh over the first `devices` devices (default all), or None for a single device."""
    import jax

    from advjax.sharding import make_mesh

    available = jax.devices()
    n = len(available) if devices is None else devices
    if not 1 <= n <= len(available):
        raise UsageError(f"--devices must be between 1 and {len(available)} (the devices JAX sees), got {n}")
    return make_mesh(available[:n]) if n > 1 else None


def env_backend(task: str, impl: str, contacts_per_env: int, batch: int) -> dict:
    """The env options that select MJX's backend: {} for the JAX backend, else impl="warp" with a contact
    capacity of `contacts_per_env` for each of the `batch` envs stepped together (Warp's default capacity is
    one env's worth for the whole batch, and what overflows it is dropped)."""
    if impl == "jax":
        return {}
    import importlib.util

    import jax

    if task == "PointReach":
        raise UsageError("--impl warp needs an MJX task; PointReach is not simulated by MuJoCo, use --impl jax")
    if jax.default_backend() != "gpu" or importlib.util.find_spec("mujoco_warp") is None:
        missing = "CUDA GPU" if jax.default_backend() != "gpu" else "mujoco-warp package"
        raise UsageError(f"--impl warp needs a CUDA GPU with mujoco-warp and warp-lang installed, and this "
                         f"machine has no {missing}; use --impl jax")
    if contacts_per_env < 1:
        raise UsageError(f"--warp-contacts-per-env must be >= 1, got {contacts_per_env}")
    return {"impl": "warp", "warp_naconmax": contacts_per_env * batch}


def format_population_line(m: dict, steps_per_s: float) -> str:
    """One iteration of a population: mean [min, max] over members of the key metrics."""
    def g(k, fmt="{:.1f}"):
        if k not in m:
            return "-"
        v = np.asarray(m[k])
        return f"{fmt.format(v.mean())} [{fmt.format(v.min())}, {fmt.format(v.max())}]"

    import numpy as np

    parts = [f"it {int(np.asarray(m['iteration'])[0]):4d}", f"env steps/member {int(np.asarray(m['env_steps'])[0]):9d}",
             f"pro return {g('pro/return')}", f"pro success {g('pro/success_once', '{:.2f}')}"]
    if "adv/return" in m:
        parts.append(f"adv return {g('adv/return')}")
    parts.append(f"{steps_per_s:,.0f} steps/s (all members)")
    return " | ".join(parts)


class TargetWatch:
    """Time to target: after every chunk, one jitted evaluation of every protagonist (`episodes` per
    condition, advjax.evaluation.make_target_check), and for each member the first time it reached the
    config's bar, in seconds since `clock_start` (a time.perf_counter() value)."""

    def __init__(self, env, cfg, episodes: int, n_members: int, population: bool, clock_start: float):
        from advjax.evaluation import make_target_check

        self.cfg, self.episodes, self.clock_start = cfg, episodes, clock_start
        self.check = make_target_check(env, cfg, episodes, population)
        self.times = [None] * n_members

    def __call__(self, ts) -> list:
        """Each member's metrics-row fields: check/<condition> success rates and time_to_target_s (None
        until reached)."""
        import jax
        import numpy as np

        from advjax.evaluation import target_met

        rates = jax.device_get(self.check(ts.pro.actor_params, ts.adv.actor_params, ts.obs_stats))
        now = time.perf_counter() - self.clock_start
        met = np.atleast_1d(target_met(self.cfg, rates))
        self.times = [now if t is None and m else t for t, m in zip(self.times, met)]
        rows = [{f"check/{k}": float(np.atleast_1d(v)[i]) for k, v in rates.items()} for i in range(len(met))]
        return [{**row, "time_to_target_s": t} for row, t in zip(rows, self.times)]

    @property
    def all_reached(self) -> bool:
        return all(t is not None for t in self.times)


def format_check_line(rows: list, episodes: int, target_alpha: float) -> str:
    """The target check of one chunk: each condition's success (mean [min, max] over a population's
    members) and how many members have reached the bar."""
    import numpy as np

    names = {"check/undisturbed": "undisturbed", "check/noise": f"noise a{target_alpha:g}",
             "check/adversary": f"adversary a{target_alpha:g}"}
    parts = []
    for key, name in names.items():
        if key in rows[0]:
            v = 100 * np.asarray([r[key] for r in rows])
            parts.append(f"{name} {v.mean():.0f}%" + (f" [{v.min():.0f}, {v.max():.0f}]" if len(rows) > 1 else ""))
    times = [r["time_to_target_s"] for r in rows]
    if len(rows) == 1:
        state = f"target reached at {times[0]:.1f} s" if times[0] is not None else "target not reached"
    else:
        state = f"{sum(t is not None for t in times)}/{len(rows)} members at target"
    return f"check ({episodes} episodes each): " + " | ".join(parts) + f"; {state}"


def train(cfg, run_dir: str, resume: bool = False, save_buffer: bool = True, max_chunks=None,
          quiet: bool = False, log=print, time_limit=None, devices=None, members=None, impl="jax",
          warp_contacts_per_env=48, eval_episodes=0, target_episodes=0, stop_at_target=False,
          clock_start=None):
    """Runs (or resumes) training into `run_dir`; returns (final TrainState, list of per-iteration metrics).

    `devices`: spread the run over the first that many devices (default all; one device: no sharding).
    `impl`: MJX backend ("jax" or "warp", see env_backend; Warp's contact capacity covers every env stepped
    at once: num_envs, or eval_episodes if larger, times the members).
    `members`: [(alpha, seed)] trains that population in one vmapped program (every TrainState leaf gets a
    leading member axis; metrics rows carry `member`, `alpha` and `seed`).
    `target_episodes`: after every chunk, check the bar of time to target with that many episodes per
    condition (TargetWatch; 0: no check); the last row of each chunk gets the check's fields, the time
    counted from `clock_start` (default: this call). `stop_at_target`: end once every member has reached it.
    """
    import jax
    import numpy as np
    from tensorboardX import SummaryWriter

    import envs
    from advjax import checkpoint
    from advjax.population import member, member_name
    from advjax.sharding import shard_train_state
    from advjax.training import budget, make_trainer

    env_kwargs = {"physics": cfg.physics} if cfg.task != "PointReach" else {}
    if stop_at_target and target_episodes < 1:
        raise UsageError("--stop-at-target needs the target check; give --target-episodes >= 1")
    if target_episodes < 0:
        raise UsageError(f"--target-episodes must be >= 0, got {target_episodes}")
    clock_start = time.perf_counter() if clock_start is None else clock_start
    batch = max(cfg.num_envs, eval_episodes, target_episodes) * (len(members) if members else 1)
    env_kwargs.update(env_backend(cfg.task, impl, warp_contacts_per_env, batch))
    try:
        env = envs.make(cfg.task, **env_kwargs)
    except ValueError as e:  # e.g. an unknown --physics profile: a usage error like every other bad flag
        raise UsageError(str(e)) from None
    if impl != "jax":
        log(f"MJX backend {impl}, contact capacity {env_kwargs['warp_naconmax']:,} "
            f"({warp_contacts_per_env} x {batch} envs)")
    if members and (devices or 1) > 1:
        raise UsageError("population training runs on one device; pass --devices 1")
    mesh = make_device_mesh(1 if members else devices)  # None on one device: the single-device program
    try:
        trainer = make_trainer(env, cfg) if mesh is None else make_trainer(env, cfg, mesh=mesh)
    except ValueError as e:  # a config that does not fit the task (or the devices)
        raise UsageError(f"{e}; change it or pick another --devices" if mesh is not None else str(e)) from None
    if mesh is not None:
        log(f"data-parallel over {mesh.devices.size} devices ({jax.process_count()} process(es))")
    ckpts = checkpoint.Checkpoints(run_dir, include_buffer=save_buffer)  # saved jointly by every process
    primary = jax.process_index() == 0  # several hosts: only process 0 writes config, metrics and policies
    if jax.process_count() > 1:  # every process has checked the run directory before process 0 writes
        from jax.experimental import multihost_utils

        multihost_utils.sync_global_devices("advjax train: run directory checked")
    init, warmup, train_chunk = trainer.init, trainer.warmup, trainer.train_chunk
    if members:
        from advjax.population import make_population, member_keys

        pop = make_population(trainer)
        alphas = np.asarray([cfg.training_alpha(a) for a, _ in members], np.float32)
        keys = member_keys([s for _, s in members])
        init, warmup, train_chunk = (lambda _: pop.init(keys, alphas)), pop.warmup, pop.train_chunk
    ts = jax.jit(init)(jax.random.key(cfg.seed))  # with a mesh, already laid out over it
    if resume:
        ts = shard_train_state(ckpts.restore(ts), mesh)
        log(f"resumed {run_dir} at iteration {first(ts.iteration)} ({first(ts.env_steps)} env steps)")
    else:
        if primary:
            options = {"save_buffer": save_buffer, "impl": impl}
            if members:
                options["population"] = {"alphas": [a for a, _ in members], "seeds": [s for _, s in members]}
            checkpoint.write_config(run_dir, cfg, options)
        b = budget(cfg, env.episode_length)
        how = f"alpha={cfg.alpha}" if cfg.disturbance_mode == "internal" else "external, alpha 1 in training"
        if members:
            how = f"population of {len(members)} (alpha, seed): {', '.join(member_name(*m) for m in members)}"
        log(f"{cfg.task} {cfg.algo} {how}, {cfg.schedule}: {cfg.iterations} iterations, {b['pro_env_steps']:,} "
            f"protagonist and {b['adv_env_steps']:,} adversary env steps, {b['pro_updates']:,}+"
            f"{b['adv_updates']:,} updates{' per member' if members else ''}, into {run_dir}")
        t0 = time.perf_counter()
        ts = jax.block_until_ready(jax.jit(warmup, donate_argnums=0)(ts))
        log(f"warmup: {first(ts.env_steps):,} random env steps{' per member' if members else ''} in "
            f"{time.perf_counter() - t0:.1f} s (with compile)")
    t0 = time.perf_counter()
    chunk = jax.jit(train_chunk, donate_argnums=0).lower(ts).compile()
    log(f"compiled the training chunk in {time.perf_counter() - t0:.1f} s")
    started = time.perf_counter()
    writer = SummaryWriter(run_dir) if primary else None
    history = []
    done_chunks = first(ts.iteration) // cfg.iterations_per_chunk
    n_members = len(members) if members else 1
    total_chunks = cfg.iterations // cfg.iterations_per_chunk
    watch = TargetWatch(env, cfg, target_episodes, n_members, bool(members), clock_start) if target_episodes else None
    ran = 0
    with open(os.path.join(run_dir, "metrics.jsonl") if primary else os.devnull, "a") as jsonl:
        for c in range(done_chunks, total_chunks):
            if max_chunks is not None and ran >= max_chunks:
                break
            if time_limit is not None and time.perf_counter() - started > time_limit:
                log(f"time limit reached after iteration {first(ts.iteration)}; continue with --resume {run_dir}")
                break
            steps_before, t0 = first(ts.env_steps), time.perf_counter()
            ts, metrics = chunk(ts)
            metrics = jax.device_get(metrics)
            secs = time.perf_counter() - t0
            rate = (first(ts.env_steps) - steps_before) * n_members / secs
            per_member = [metrics] if not members else [jax.tree.map(lambda x: x[i], metrics) for i in range(n_members)]
            params_ok = parameters_finite(ts, population=bool(members))
            for i, m in enumerate(per_member):
                bad = first_non_finite(m, params_ok[i])
                if bad:
                    agent, what, j = bad
                    it = int(m["iteration"][max(j, 0)])
                    who = f" (population member {member_name(*members[i])})" if members else ""
                    raise FloatingPointError(
                        f"non-finite {what} of the {agent}{who} at iteration {it}; stopped without saving, the "
                        f"last good checkpoint in {run_dir}/checkpoints is intact (lower the learning rates or "
                        f"enable --n-step/LayerNorm and resume)"
                    )
            checked = watch(ts) if watch else [{}] * n_members
            last = cfg.iterations_per_chunk - 1
            for j in range(cfg.iterations_per_chunk):
                for i, m in enumerate(per_member):
                    row = {k: float(np.asarray(v)[j]) for k, v in m.items()}
                    row.update(chunk_seconds=secs, steps_per_s=rate, **(checked[i] if j == last else {}))
                    prefix = ""
                    if members:
                        row.update(member=i, alpha=members[i][0], seed=members[i][1])
                        prefix = f"{member_name(*members[i])}/"
                    history.append(row)
                    jsonl.write(json.dumps(row) + "\n")
                    for k, v in row.items() if primary else ():
                        if v is not None:
                            writer.add_scalar(prefix + k, v, int(row["env_steps"]))
                    if not quiet and not members:
                        log(format_line(row, rate, env.episode_length))
                if not quiet and members:
                    log(format_population_line({k: np.asarray(v)[:, j] for k, v in metrics.items()}, rate))
            jsonl.flush()
            if watch and not quiet:
                log(format_check_line(checked, target_episodes, cfg.target_alpha))
            ckpts.save(first(ts.iteration), ts)
            if primary:
                export_all(run_dir, ts, cfg, env, members)
            ran += 1
            if stop_at_target and watch.all_reached:
                log(f"target reached after iteration {first(ts.iteration)}; stopped (--stop-at-target)")
                break
    if primary:
        writer.close()
    return ts, history, env, trainer


def export_all(run_dir, ts, cfg, env, members=None):
    """The run's policy exports; a population's under run_dir/members/<a..-s..>/ with their own config."""
    from advjax import checkpoint
    from advjax.population import member, member_name

    if not members:
        return checkpoint.export_policies(run_dir, ts, cfg, env)
    paths = []
    for i, (alpha, seed) in enumerate(members):
        d = os.path.join(run_dir, "members", member_name(alpha, seed))
        os.makedirs(d, exist_ok=True)
        paths += checkpoint.export_policies(d, member(ts, i, buffer=False), member_config(cfg, alpha, seed), env)
    return paths


def member_config(cfg, alpha, seed):
    return dataclasses.replace(cfg, alpha=alpha, seed=seed)


def evaluate_after_training(env, trainer, ts, cfg, members, episodes, run_dir):
    """--eval-episodes: the Table I conditions for every member, printed and written to run_dir/eval.json."""
    from advjax.evaluation import evaluate_run_state, format_table
    from advjax.population import member, member_name

    results = []
    for i, (alpha, seed) in enumerate(members or [(cfg.alpha, cfg.seed)]):
        member_ts = member(ts, i, buffer=False) if members else ts
        res = evaluate_run_state(env, trainer, member_ts, member_config(cfg, alpha, seed), episodes=episodes)
        results.append({**res, "seed": seed})
        if members:
            print(f"## {member_name(alpha, seed)}")
        print(format_table(res))
    with open(os.path.join(run_dir, "eval.json"), "w") as f:
        json.dump(results if members else results[0], f, indent=1)


def run_summary(history, members, iteration, env_steps, seconds, check_episodes) -> dict:
    """What the run reached (written to summary.json): per member the last target check's rates and the
    time to target (None if never reached in this invocation); for the run, the time at which every member
    had reached it."""
    from advjax.population import member_name

    rows = []
    for i, (alpha, seed) in enumerate(members):
        checks = [r for r in history if "time_to_target_s" in r and int(r.get("member", 0)) == i]
        last = checks[-1] if checks else {}
        rows.append({"name": member_name(alpha, seed), "alpha": alpha, "seed": seed,
                     "time_to_target_s": last.get("time_to_target_s"),
                     **{k.split("/", 1)[1] + "_success": v for k, v in last.items() if k.startswith("check/")}})
    times = [r["time_to_target_s"] for r in rows]
    return {"iteration": iteration, "env_steps": env_steps, "seconds": seconds, "check_episodes": check_episodes,
            "time_to_target_s": max(times) if None not in times else None, "members": rows}


def seconds_or_never(t) -> str:
    return "not reached" if t is None else f"{t:.1f} s"


def final_line(summary: dict, cfg, run_dir: str, population: bool) -> str:
    """The last line of a run: how far it got, the protagonist's undisturbed success, its time to target,
    where the run is, and the commands to evaluate and to continue it."""
    import shlex

    import numpy as np

    from advjax.evaluation import UNDISTURBED_ALPHA

    d = shlex.quote(run_dir)
    parts = [f"trained to iteration {summary['iteration']} ({summary['env_steps']:,} env steps"
             f"{' per member' if population else ''}) in {summary['seconds']:.1f} s"]
    rates = [m["undisturbed_success"] for m in summary["members"] if "undisturbed_success" in m]
    if rates:
        v = 100 * np.asarray(rates)
        spread = f" [{v.min():.0f}, {v.max():.0f}] over {len(v)} members" if population else ""
        parts.append(f"success {v.mean():.0f}%{spread} under uniform noise at alpha {UNDISTURBED_ALPHA:g} "
                     f"({summary['check_episodes']} episodes)")
        parts.append(f"time to target{' (every member)' if population else ''} "
                     f"{seconds_or_never(summary['time_to_target_s'])}")
    more = "" if summary["iteration"] < cfg.iterations else f" --iterations {2 * cfg.iterations}"
    parts.append(f"run in {run_dir}; evaluate: python evaluate.py {d} --episodes 100; "
                 f"continue: python train.py --resume {d}{more}")
    return "; ".join(parts)


def main(argv=None):
    started = time.perf_counter()  # time to target counts from here
    args = parse_args(argv)
    compile_cache.configure(enabled=not args.no_compile_cache)
    if args.distributed or args.coordinator or args.num_processes is not None or args.process_id is not None:
        import jax

        jax.config.update("jax_cpu_collectives_implementation", "gloo")  # CPU collectives; GPUs use NCCL
        jax.distributed.initialize(args.coordinator, args.num_processes, args.process_id)
    try:
        if args.resume:
            cfg, options = resumed_config(args)
            run_dir, save_buffer = args.resume, options.get("save_buffer", True)
            pop = options.get("population")
            members = list(zip(pop["alphas"], pop["seeds"])) if pop else None
            if not pop and (len(parse_alphas(args.alpha) or [0]) > 1 or (args.seeds or 1) > 1):
                raise UsageError(f"--resume {args.resume}: a single run cannot become a population; use --out")
        else:
            cfg = build_config(args)
            members = population_members(args, cfg)
            kind = "pop" if members else f"s{cfg.seed}"
            run_dir = args.out or os.path.join("runs", f"{cfg.task}-{cfg.algo}-{preset_name(args)}-{kind}")
            save_buffer = not args.no_save_buffer
            if os.path.exists(os.path.join(run_dir, "config.json")):
                raise UsageError(f"{run_dir} already holds a run; use --resume {run_dir} or another --out")
        t0 = time.perf_counter()
        ts, history, env, trainer = train(cfg, run_dir, resume=bool(args.resume), save_buffer=save_buffer,
                                          max_chunks=args.max_chunks, quiet=args.quiet,
                                          time_limit=args.time_limit, devices=args.devices, members=members,
                                          impl=args.impl, warp_contacts_per_env=args.warp_contacts_per_env,
                                          eval_episodes=args.eval_episodes, target_episodes=args.target_episodes,
                                          stop_at_target=args.stop_at_target, clock_start=started)
        summary = run_summary(history, members or [(cfg.alpha, cfg.seed)], first(ts.iteration),
                              first(ts.env_steps), time.perf_counter() - t0, args.target_episodes)
        import jax

        if jax.process_index() == 0:  # several hosts: process 0 writes, as for metrics
            with open(os.path.join(run_dir, "summary.json"), "w") as f:
                json.dump(summary, f, indent=1)
        if args.eval_episodes:
            evaluate_after_training(env, trainer, ts, cfg, members, args.eval_episodes, run_dir)
        if members:
            for m in summary["members"]:
                print(f"{m['name']}: time to target {seconds_or_never(m['time_to_target_s'])}")
        print(final_line(summary, cfg, run_dir, population=bool(members)))
    except UsageError as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    except (FloatingPointError, ValueError) as e:
        print(f"error: {e}", file=sys.stderr)
        return 1
    except KeyboardInterrupt:
        print("interrupted; the last checkpoint is kept (continue with --resume)", file=sys.stderr)
        return 130
    return 0


if __name__ == "__main__":
    sys.exit(main())
