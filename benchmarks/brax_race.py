"""A race on DClawTurnFixed: brax's SAC trainer against advjax's own normal-SAC training, same budget, same device.

    python benchmarks/brax_race.py --env-steps 1000000 --num-envs 512 --batch-size 4096 \
        --out results/brax_race_gpu.json

Both trainers run in this one process on the first device, one after the other (advjax first), on the same
task: `envs.make("DClawTurnFixed", physics="fast")`, 40-step episodes.

  * advjax: `train.train(cfg, tmpdir, quiet=True, devices=1, save_buffer=False)` with
    `cfg = train.build_config(train.parse_args(["--task", "DClawTurnFixed", "--algo", "sac", "--preset",
    "gpu", ...]))`: the gpu preset (LayerNorm critics, tau 0.01, lr 3e-4, initial temperature 0.2, buffer
    1M, one warm-up rollout of uniform random actions) with --num-envs, --batch-size, --updates-per-rollout
    = grad_updates_per_step * 40 and --iterations = round(env_steps / (num_envs * 40)) - 1 (minus the one
    warm-up rollout). Its timings come from train.train itself: the training chunks are compiled ahead of
    time (that compile and the warm-up, whose time includes its compile, are "compile"); "train s" is the sum
    of the chunks' wall-clock, which covers every rollout and update after the warm-up.
  * brax: `brax.training.agents.sac.train.train` on `envs.brax_env.BraxAdapter(env)`, wrapped by brax itself
    (`wrap_env=True`: VmapWrapper, EpisodeWrapper(episode_length=40, action_repeat=1), AutoResetWrapper),
    with the same num_envs, batch size, grad_updates_per_step, lr 3e-4, discounting 0.99, tau 0.01, reward
    scaling 1, replay size as ours, min_replay_size = num_envs * 40 (the same one rollout's worth of prefill
    as our warm-up, though brax fills it with its initial policy), LayerNorm in the Q network (as ours),
    hidden (256, 256), no observation normalisation, `max_devices_per_host=1`, deterministic eval on 128 envs.
    brax's own choices stay: initial alpha 1, target entropy -action_size/2, the actor stepping on the
    pre-update critic, truncated transitions masked out of the critic loss. Its training is split into
    --brax-epochs pmapped epochs (num_evals = epochs + 1; brax evaluates after each) and timed from its
    progress_fn metrics: brax's `training/walltime` W_k after epoch k counts the prefill and epochs 1..k,
    the first of each including its compile; the steady epoch time is (W_E - W_1) / (E - 1), "train s" is E
    times that, and "compile" is W_1 minus one steady epoch (prefill with its compile + the epoch compile),
    so both rows split their time the same way. brax's own `training/sps` (median over epochs 2..E) is kept
    in the JSON beside ours.

Gradient updates per env step: the gpu preset does 512 updates per 512 x 40 = 20,480-step rollout, 0.025 per
env step. brax's grad_updates_per_step is an integer per `num_envs`-env-step actor step, so the default is
round(0.025 * num_envs) (13 at 512 envs, 0.0254 per env step, +1.6 % over the preset) and advjax is given
the same, 13 * 40 = 520 updates per rollout, so both do exactly the same number of updates per env step.

Final success: each trainer's final policy, deterministic (tanh of the mean; brax: `make_policy(params,
deterministic=True)`) and also stochastic, is rolled out for --eval-episodes 40-step episodes of the plain
env by the same jitted function with the same key; success = the episode's last `success_once` (the valve
came within 0.1 rad of the target at least once), averaged over the episodes. DClawTurnFixed's reset is
deterministic, so every deterministic episode is the same episode (0 or 100 %); the stochastic rollouts
give a graded number. Also recorded: advjax's last training rollout's `pro/success_once` and brax's final
eval metrics (brax's `eval/episode_success_once` is the *sum* over the episode of the per-step flag, i.e.
steps spent after the first success, not a rate).

Shims for removed jax APIs (brax 0.14.2 against jax 0.10.x), applied only where the attribute is missing:
  * `jax.device_put_replicated(x, devices)` (removed in jax 0.10.0; brax's SAC trainer replicates its
    initial TrainingState with it, and `brax.training.pmap.bcast_local_devices` uses it): every leaf is
    stacked len(devices) times along a new leading axis and put with a NamedSharding over a 1-D mesh of
    those devices, split along that axis: one slice per device, what the old function returned and what
    pmap expects of its inputs.
Nothing else brax's SAC trainer calls is missing from jax 0.10.2 (checked attribute by attribute:
jax.pmap, jax.local_devices, jax.tree_util.*, jax.experimental.pjit, jax.random.PRNGKey, ...).
"""

from __future__ import annotations

import argparse
import functools
import json
import re
import statistics
import sys
import tempfile
import time

import jax
import jax.numpy as jnp
import numpy as np


# ---- shims for jax APIs that brax 0.14.2 still calls ---------------------------------------------------
def _device_put_replicated(x, devices):
    """The removed `jax.device_put_replicated`: x stacked along a new leading axis, slice i on devices[i]."""
    devices = list(devices)
    if not devices:
        raise ValueError("`devices` argument to `device_put_replicated` must be a non-empty sequence.")
    mesh = jax.sharding.Mesh(np.array(devices), ("replicas",))
    sharding = jax.sharding.NamedSharding(mesh, jax.sharding.PartitionSpec("replicas"))
    stacked = jax.tree.map(lambda a: jnp.stack([jnp.asarray(a)] * len(devices)), x)
    return jax.device_put(stacked, sharding)


SHIMS = []
if not hasattr(jax, "device_put_replicated"):
    jax.device_put_replicated = _device_put_replicated
    SHIMS.append("jax.device_put_replicated")

sys.path.insert(0, __file__.rsplit("/benchmarks/", 1)[0])
import envs  # noqa: E402
import train as advjax_train  # noqa: E402
from envs.brax_env import BraxAdapter  # noqa: E402
from advjax.training.players import normalize_obs  # noqa: E402

GPU_PRESET = advjax_train.PRESETS["gpu"]


def preset_updates_per_env_step(episode_length: int) -> float:
    return GPU_PRESET["updates_per_rollout"] / (GPU_PRESET["num_envs"] * episode_length)


# ---- one evaluation for both final policies ------------------------------------------------------------
def make_rollout_eval(env, episodes: int):
    """policy(obs [B, o], key, deterministic: traced bool) -> actions; returns per-episode results."""

    def evaluate(policy, params, key, deterministic):
        k_reset, k_steps = jax.random.split(key)
        states = jax.vmap(env.reset)(jax.random.split(k_reset, episodes))

        def body(s, k):
            s = jax.vmap(env.step)(s, policy(params, s.obs, k, deterministic))
            return s, (s.reward, s.metrics["success_once"], s.metrics["success"])

        _, (reward, once, success) = jax.lax.scan(body, states, jax.random.split(k_steps, env.episode_length))
        return {"return": reward.sum(0), "success_once": once[-1], "success_final": success[-1]}

    return jax.jit(evaluate, static_argnums=0)


def run_eval(evaluate, policy, params, seed: int) -> dict:
    out = {}
    key = jax.random.key(seed)
    for name, det in (("deterministic", True), ("stochastic", False)):
        res = jax.device_get(evaluate(policy, params, key, jnp.asarray(det)))
        out[name] = {k: float(np.mean(v)) for k, v in res.items()}
    return out


# ---- advjax ----------------------------------------------------------------------------------------------
def run_advjax(args, env, gups: int, buffer_rows: int):
    T = env.episode_length
    rollout_steps = args.num_envs * T
    warmup = GPU_PRESET["warmup_rollouts"]
    iterations = max(1, round(args.env_steps / rollout_steps) - warmup)
    argv = ["--task", args.task, "--algo", "sac", "--preset", "gpu", "--seed", str(args.seed),
            "--num-envs", str(args.num_envs), "--batch-size", str(args.batch_size),
            "--updates-per-rollout", str(gups * T), "--iterations", str(iterations),
            "--buffer-capacity", str(buffer_rows)]
    if envs.has_physics(args.task):
        argv += ["--physics", args.physics]
    cfg = advjax_train.build_config(advjax_train.parse_args(argv))
    logs = []
    log = lambda msg: (logs.append(msg), print(f"  [advjax] {msg}", flush=True))  # noqa: E731
    with tempfile.TemporaryDirectory(prefix="brax_race_advjax_") as run_dir:
        t0 = time.perf_counter()
        ts, history, env_used, trainer, _ = advjax_train.train(cfg, run_dir, quiet=True, log=log, devices=1,
                                                            save_buffer=False)
        jax.block_until_ready(ts)
        wall = time.perf_counter() - t0
    text = "\n".join(logs)
    warm = re.search(r"warmup: [\d,]+ random env steps in ([\d.]+) s", text)
    comp = re.search(r"compiled the training chunk in ([\d.]+) s", text)
    warmup_s = float(warm.group(1)) if warm else float("nan")
    chunk_compile_s = float(comp.group(1)) if comp else float("nan")
    per_chunk = cfg.iterations_per_chunk
    chunk_secs = [history[i]["chunk_seconds"] for i in range(0, len(history), per_chunk)]
    train_s = float(sum(chunk_secs))
    train_env_steps = iterations * rollout_steps
    updates = iterations * cfg.updates_per_rollout
    actor = trainer.pro

    def policy(params, obs, key, deterministic):
        actor_params, stats = params
        if cfg.normalize_obs:
            obs = normalize_obs(obs, stats)
        return actor.act(actor_params, obs, key, deterministic)

    row = {
        "trainer": "advjax", "env_steps": int(ts.env_steps), "train_env_steps": train_env_steps,
        "warmup_env_steps": warmup * rollout_steps, "iterations": iterations,
        "iterations_per_chunk": per_chunk, "updates_per_rollout": cfg.updates_per_rollout,
        "gradient_updates": updates, "updates_per_env_step": updates / train_env_steps,
        "wall_s": wall, "compile_s": warmup_s + chunk_compile_s, "warmup_with_compile_s": warmup_s,
        "chunk_compile_s": chunk_compile_s, "train_s": train_s, "chunk_seconds": chunk_secs,
        "env_steps_per_s": train_env_steps / train_s, "updates_per_s": updates / train_s,
        "final_train_rollout": {k: history[-1][k] for k in ("pro/success_once", "pro/return") if k in history[-1]},
        "config": {"num_envs": cfg.num_envs, "batch_size": cfg.protagonist.batch_size,
                   "layer_norm": cfg.protagonist.layer_norm, "tau": cfg.protagonist.tau,
                   "buffer_capacity": cfg.buffer_capacity, "normalize_obs": cfg.normalize_obs},
    }
    return row, policy, (ts.pro.actor_params, ts.obs_stats.pro)


# ---- brax ------------------------------------------------------------------------------------------------
def run_brax(args, env, gups: int, buffer_rows: int):
    from brax.training.agents.sac import networks as sac_networks
    from brax.training.agents.sac import train as brax_sac

    T = env.episode_length
    epochs = args.brax_epochs
    prefill = args.num_envs * T
    net_kwargs = dict(hidden_layer_sizes=(256, 256), q_network_layer_norm=True)
    calls = []

    def progress(step, metrics):
        calls.append((time.perf_counter(), int(step), {k: float(np.asarray(v)) for k, v in metrics.items()}))
        m = calls[-1][2]
        print(f"  [brax] step {step:,}: walltime {m.get('training/walltime', 0):.1f} s, sps "
              f"{m.get('training/sps', 0):,.0f}, eval reward {m.get('eval/episode_reward', float('nan')):.1f}",
              flush=True)

    t0 = time.perf_counter()
    make_policy, params, final_metrics = brax_sac.train(
        environment=BraxAdapter(env), num_timesteps=args.env_steps, episode_length=T, wrap_env=True,
        action_repeat=1, num_envs=args.num_envs, num_eval_envs=args.eval_episodes, learning_rate=3e-4,
        discounting=0.99, seed=args.seed, batch_size=args.batch_size, num_evals=epochs + 1,
        normalize_observations=False, max_devices_per_host=1, reward_scaling=1.0, tau=0.01,
        min_replay_size=prefill, max_replay_size=buffer_rows, grad_updates_per_step=gups,
        deterministic_eval=True, network_factory=functools.partial(sac_networks.make_sac_networks, **net_kwargs),
        progress_fn=progress,
    )
    jax.block_until_ready(params)
    wall = time.perf_counter() - t0
    after = [c for c in calls if "training/walltime" in c[2]]  # progress calls after training epochs
    walltimes = [c[2]["training/walltime"] for c in after]
    E = len(after)
    actor_steps_per_epoch = -(-(args.env_steps - prefill) // (epochs * args.num_envs))
    train_env_steps = E * actor_steps_per_epoch * args.num_envs
    updates = E * actor_steps_per_epoch * gups
    if E >= 2:
        steady = (walltimes[-1] - walltimes[0]) / (E - 1)
        train_s = E * steady
        compile_s = walltimes[0] - steady
        brax_sps = statistics.median(c[2]["training/sps"] for c in after[1:])
    else:  # one epoch: compile cannot be told apart from training
        steady, train_s, compile_s, brax_sps = float("nan"), walltimes[0], float("nan"), float("nan")
    last = final_metrics if final_metrics else (after[-1][2] if after else {})
    keep = ("eval/episode_reward", "eval/episode_success_once", "eval/episode_success", "eval/avg_episode_length",
            "eval/epoch_eval_time", "training/critic_loss", "training/actor_loss", "training/alpha")
    row = {
        "trainer": "brax", "env_steps": int(after[-1][1]) if after else None, "train_env_steps": train_env_steps,
        "warmup_env_steps": prefill, "epochs": E, "actor_steps_per_epoch": actor_steps_per_epoch,
        "grad_updates_per_step": gups, "gradient_updates": updates,
        "updates_per_env_step": updates / train_env_steps, "wall_s": wall, "compile_s": compile_s,
        "train_s": train_s, "steady_epoch_s": steady, "first_progress_s": calls[0][0] - t0 if calls else None,
        "first_epoch_progress_s": after[0][0] - t0 if after else None,
        "env_steps_per_s": train_env_steps / train_s, "updates_per_s": updates / train_s,
        "brax_training_sps_median": brax_sps, "training_walltime": walltimes,
        "final_brax_eval": {k: float(np.asarray(last[k])) for k in keep if k in last},
        "progress": [{"step": s, "t": t - t0, **{k: v for k, v in m.items() if k in keep or k.startswith("training/")}}
                     for t, s, m in calls],
        "config": {"num_envs": args.num_envs, "batch_size": args.batch_size, "q_layer_norm": True, "tau": 0.01,
                   "max_replay_size": buffer_rows, "min_replay_size": prefill},
    }

    def policy(p, obs, key, deterministic):
        det, _ = make_policy(p, deterministic=True)(obs, key)
        sto, _ = make_policy(p, deterministic=False)(obs, key)
        return jnp.where(deterministic, det, sto)

    return row, policy, params


# ---- report ----------------------------------------------------------------------------------------------
def markdown(rows) -> str:
    lines = ["| trainer | env steps | updates | wall-clock s | compile s | train s | env steps/s | updates/s "
             "| success (det) | success (stoch) | return (det) |",
             "|---|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|"]
    for r in rows:
        ev = r.get("eval", {})
        det, sto = ev.get("deterministic", {}), ev.get("stochastic", {})
        pct = lambda d: f"{100 * d['success_once']:.0f} %" if "success_once" in d else "-"  # noqa: E731
        lines.append(
            f"| {r['trainer']} | {r['env_steps']:,} | {r['gradient_updates']:,} | {r['wall_s']:.1f} | "
            f"{r['compile_s']:.1f} | {r['train_s']:.1f} | {r['env_steps_per_s']:,.0f} | {r['updates_per_s']:,.1f} | "
            f"{pct(det)} | {pct(sto)} | {det.get('return', float('nan')):.1f} |")
    return "\n".join(lines)


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--env-steps", type=int, default=1_000_000, help="env-step budget of each trainer")
    p.add_argument("--num-envs", type=int, default=512)
    p.add_argument("--batch-size", type=int, default=4096)
    p.add_argument("--grad-updates-per-step", type=int, default=None,
                   help="updates per num_envs env steps, both trainers (default round(0.025 * num_envs))")
    p.add_argument("--buffer-capacity", type=int, default=None,
                   help="replay rows of both (default the gpu preset's 1M, at most --env-steps)")
    p.add_argument("--brax-epochs", type=int, default=10,
                   help="brax training epochs (one compile, then E-1 steady ones; num_evals = E + 1)")
    p.add_argument("--eval-episodes", type=int, default=128)
    p.add_argument("--task", default="DClawTurnFixed", help=argparse.SUPPRESS)  # PointReach: quick checks
    p.add_argument("--physics", default="fast")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--skip-brax", action="store_true")
    p.add_argument("--skip-ours", action="store_true")
    p.add_argument("--out", default=None, help="write the results as JSON here")
    args = p.parse_args(argv)

    env = envs.make_run_env(args.task, args.physics)
    T = env.episode_length
    per_step = preset_updates_per_env_step(T)
    gups = args.grad_updates_per_step or max(1, round(per_step * args.num_envs))
    buffer_rows = args.buffer_capacity or min(GPU_PRESET["buffer_capacity"], args.env_steps)
    if args.batch_size > buffer_rows:
        p.error(f"--batch-size {args.batch_size} exceeds the replay capacity {buffer_rows}")
    dev = jax.devices()[0]
    import brax

    results = {"benchmark": "brax_race", "task": args.task, "physics": args.physics, "episode_length": T,
               "device": dev.device_kind, "platform": dev.platform, "jax": jax.__version__,
               "brax": brax.__version__, "shims": SHIMS, "env_steps_budget": args.env_steps,
               "num_envs": args.num_envs, "batch_size": args.batch_size, "grad_updates_per_step": gups,
               "updates_per_env_step": gups / args.num_envs, "preset_updates_per_env_step": per_step,
               "buffer_capacity": buffer_rows, "eval_episodes": args.eval_episodes, "seed": args.seed,
               "date": time.strftime("%Y-%m-%d %H:%M:%S"), "rows": []}
    print(f"device: {dev.device_kind} ({dev.platform}), jax {jax.__version__}, brax {brax.__version__}, "
          f"shims: {', '.join(SHIMS) or 'none'}", flush=True)
    print(f"{args.task}: budget {args.env_steps:,} env steps, {args.num_envs} envs, batch {args.batch_size}, "
          f"{gups} updates per {args.num_envs} env steps ({gups / args.num_envs:.4f}/step; preset "
          f"{per_step:.4f}/step)", flush=True)
    evaluate = make_rollout_eval(env, args.eval_episodes)

    def save():
        if args.out:
            with open(args.out, "w") as f:
                json.dump(results, f, indent=1)

    runs = [("advjax", run_advjax)] * (not args.skip_ours) + [("brax", run_brax)] * (not args.skip_brax)
    for name, fn in runs:
        print(f"== {name}", flush=True)
        row, policy, params = fn(args, env, gups, buffer_rows)
        print(f"  {name}: {row['env_steps_per_s']:,.0f} env steps/s, {row['updates_per_s']:,.1f} updates/s, "
              f"{row['wall_s']:.1f} s wall-clock", flush=True)
        results["rows"].append(row)
        save()  # the timings are kept even if the evaluation below is cut short
        t0 = time.perf_counter()
        row["eval"] = run_eval(evaluate, policy, params, args.seed + 1000)
        row["eval_s_with_compile"] = time.perf_counter() - t0
        print(f"  {name}: success det {row['eval']['deterministic']['success_once']:.2f} "
              f"stoch {row['eval']['stochastic']['success_once']:.2f}", flush=True)
        save()
    print()
    print(markdown(results["rows"]))
    return results


if __name__ == "__main__":
    main()
