"""SAC gradient updates per second: advjax's update against brax's, at batch sizes 256 to 16384.

    python benchmarks/sac_updates.py --batch-sizes 256 1024 4096 16384 --updates 200 --repeats 3 \
        --out results/sac_updates_gpu.json

What one "update" is, for each row (obs size 21, action size 9, hidden (256, 256) for the actor and each of
the two critics unless `--hidden` says otherwise, Adam lr 3e-4 everywhere, as in DClawTurnFixed):

  * `advjax`: `advjax.agents.sac.make_sac(21, 9, SACConfig(...)).update(state, batch, key)`: critic step, actor
    step (on the freshly updated critics), temperature step, Polyak target update.
  * `advjax+LN`: the same with `layer_norm=True` (LayerNorm in the critic hidden layers), as the `gpu`
    preset of train.py uses.
  * `advjax-fused` (and `advjax-fused+LN`): `SACConfig(fused_update=True)`: critic, actor and temperature
    losses in one `jax.value_and_grad`, the actor run once on next_obs and obs together and updated on the
    pre-update critics (brax's order), then the three Adam steps and the Polyak update.
  * `advjax-bf16` (and `advjax-bf16+LN`): `SACConfig(compute_dtype="bfloat16")`: the default update with
    the networks' Dense (and LayerNorm) layers computing in bfloat16; parameters, network outputs, losses
    and Adam stay float32.
  * `advjax-fused-bf16` (and `advjax-fused-bf16+LN`): both options.
  * `brax` (and `brax+LN`, LayerNorm in brax's Q network: `q_network_layer_norm=True`): brax's SAC update as `brax.training.agents.sac.train` composes one `sgd_step`: the
    losses of `sac.losses.make_losses` on `sac.networks.make_sac_networks`, each wrapped by
    `brax.training.gradients.gradient_update_fn` (alpha, then critic, then actor on the pre-update critic,
    as brax does), then its Polyak target update; brax's fixed alpha Adam lr 3e-4, no observation
    normalisation. By default jitted with `pmap_axis_name=None` (so no gradient `pmean`); `--brax-pmap`
    instead runs it as the trainer does, under a one-device `jax.pmap` with `pmean` over axis "i".

`--variants` picks a subset of the rows (default: all of them), e.g. `--variants advjax-fused-bf16+LN brax`.

Each measurement jits one `lax.scan` of K updates (`--unroll` of them per loop iteration, for every row
alike). Every update first samples its batch: B row indices from `jax.random.randint` into a fixed pool of
random transitions held on the device (`--pool-size` rows, default 1M as in the gpu preset's replay buffer),
then gathers them, so the buffer sampling of training is included. The compile
(`jit(...).lower(...).compile()`) is timed apart; one warm-up call is run and not timed; then `--repeats`
calls are timed with `jax.block_until_ready` and the median is reported. updates/s = K / median seconds,
samples/s = updates/s * B; "vs brax" is the ratio of a row's updates/s to brax's at the same batch size with the
same critic (a `+LN` row against `brax+LN`, the others against `brax`; `brax_compared` names it). Each
advjax row of the JSON output also records its `sac_overrides` of the SACConfig.

Every row also counts the kernels of its compiled program (`kernels`: the fusion and custom-call, e.g.
cuBLAS, instructions of the optimised HLO; with --unroll 1 nearly all of them are the loop body, i.e. one
update), and the JSON records XLA_FLAGS, so runs under other XLA settings (e.g. CUDA graphs of the whole
loop) can be told apart.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import re
import statistics
import sys
import time
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
import optax

sys.path.insert(0, __file__.rsplit("/benchmarks/", 1)[0])
from advjax.config import SACConfig
from advjax.agents.sac import make_sac  # noqa: E402
from advjax.types import Transition

OBS_SIZE, ACTION_SIZE, HIDDEN, LR, GAMMA = 21, 9, (256, 256), 3e-4, 0.99


# ---- the device-resident pool of transitions, sampled like a replay buffer --------------------------------
def make_pool(size: int, key: jax.Array) -> dict:
    """`size` random transitions (plain arrays on the default device), shared by every variant."""
    k = jax.random.split(key, 5)
    pool = {
        "obs": jax.random.normal(k[0], (size, OBS_SIZE), jnp.float32),
        "action": jax.random.uniform(k[1], (size, ACTION_SIZE), jnp.float32, -1.0, 1.0),
        "reward": jax.random.normal(k[2], (size,), jnp.float32),
        "next_obs": jax.random.normal(k[3], (size, OBS_SIZE), jnp.float32),
        # One step in 40 ends an episode by the time limit (as DClawTurnFixed's 40-step episodes).
        "truncation": (jax.random.uniform(k[4], (size,)) < 1.0 / 40).astype(jnp.float32),
    }
    return jax.device_put(pool)


def sample_rows(pool: dict, key: jax.Array, batch: int) -> dict:
    idx = jax.random.randint(key, (batch,), 0, pool["obs"].shape[0])
    return jax.tree.map(lambda x: jnp.take(x, idx, axis=0), pool)


# ---- advjax ----------------------------------------------------------------------------------------------
# The SACConfig overrides of every advjax row: each speed option, with and without the critics' LayerNorm.
_SPEED_OPTIONS = {"": {}, "-fused": {"fused_update": True}, "-bf16": {"compute_dtype": "bfloat16"},
                  "-fused-bf16": {"fused_update": True, "compute_dtype": "bfloat16"}}
ADVJAX_VARIANTS = {f"advjax{speed}{ln}": {**options, **({"layer_norm": True} if ln else {})}
                   for speed, options in _SPEED_OPTIONS.items() for ln in ("", "+LN")}
BRAX_VARIANTS = {"brax": False, "brax+LN": True}  # brax's update, without and with LayerNorm in its Q network
VARIANTS = (*ADVJAX_VARIANTS, *BRAX_VARIANTS)


def advjax_variant(batch: int, hidden=HIDDEN, **overrides):
    """advjax's update at this batch size; `overrides` are SACConfig fields (e.g. layer_norm, fused_update)."""
    cfg = SACConfig(hidden=hidden, critic_hidden=hidden, actor_lr=LR, critic_lr=LR, temperature_lr=LR, gamma=GAMMA,
                    batch_size=batch, **overrides)
    sac = make_sac(OBS_SIZE, ACTION_SIZE, cfg)

    def to_batch(rows):
        # advjax's discount already holds gamma (0 would mean termination; DClaw never terminates).
        return Transition(obs=rows["obs"], action=rows["action"], reward=rows["reward"],
                          discount=jnp.full_like(rows["reward"], GAMMA), next_obs=rows["next_obs"])

    def one_update(state, pool, key):
        k_sample, k_update = jax.random.split(key)
        state, metrics = sac.update(state, to_batch(sample_rows(pool, k_sample, batch)), k_update)
        return state, metrics["critic_loss"]

    return sac.init, one_update


# ---- brax ------------------------------------------------------------------------------------------------
class BraxLearner(NamedTuple):
    """What brax's sgd_step reads and writes of its TrainingState."""

    policy_params: Any
    policy_opt_state: Any
    q_params: Any
    q_opt_state: Any
    target_q_params: Any
    log_temperature: jax.Array
    temperature_opt_state: Any
    normalizer_params: Any


def brax_variant(batch: int, pmap_axis_name: str | None, q_layer_norm: bool = False, hidden=HIDDEN):
    from brax.training import gradients
    from brax.training import types as brax_types
    from brax.training.acme import running_statistics, specs
    from brax.training.agents.sac import losses as sac_losses
    from brax.training.agents.sac import networks as sac_networks

    tau = 0.005
    # normalize_observations=False in brax's trainer: the preprocessor ignores the normaliser state.
    nets = sac_networks.make_sac_networks(OBS_SIZE, ACTION_SIZE, preprocess_observations_fn=lambda x, y: x,
                                          hidden_layer_sizes=hidden, q_network_layer_norm=q_layer_norm)
    temperature_loss, critic_loss, actor_loss = sac_losses.make_losses(nets, reward_scaling=1.0, discounting=GAMMA,
                                                                 action_size=ACTION_SIZE)
    temperature_opt, policy_opt, q_opt = optax.adam(3e-4), optax.adam(LR), optax.adam(LR)  # brax: alpha lr fixed 3e-4
    alpha_update = gradients.gradient_update_fn(temperature_loss, temperature_opt, pmap_axis_name=pmap_axis_name)
    critic_update = gradients.gradient_update_fn(critic_loss, q_opt, pmap_axis_name=pmap_axis_name)
    actor_update = gradients.gradient_update_fn(actor_loss, policy_opt, pmap_axis_name=pmap_axis_name)

    def init(key):
        k_policy, k_q = jax.random.split(key)
        policy_params = nets.policy_network.init(k_policy)
        q_params = nets.q_network.init(k_q)
        log_temperature = jnp.asarray(0.0, jnp.float32)
        return BraxLearner(
            policy_params=policy_params, policy_opt_state=policy_opt.init(policy_params),
            q_params=q_params, q_opt_state=q_opt.init(q_params),
            target_q_params=jax.tree.map(jnp.copy, q_params), log_temperature=log_temperature,
            temperature_opt_state=temperature_opt.init(log_temperature),
            normalizer_params=running_statistics.init_state(specs.Array((OBS_SIZE,), jnp.dtype("float32"))),
        )

    def to_batch(rows):
        # brax's transitions: discount = 1 - done (the loss multiplies by `discounting`), truncation in extras.
        return brax_types.Transition(
            observation=rows["obs"], action=rows["action"], reward=rows["reward"],
            discount=jnp.ones_like(rows["reward"]), next_observation=rows["next_obs"],
            extras={"state_extras": {"truncation": rows["truncation"]}, "policy_extras": {}},
        )

    def one_update(s: BraxLearner, pool, key):
        k_sample, k_step = jax.random.split(key)
        t = to_batch(sample_rows(pool, k_sample, batch))
        k_alpha, k_critic, k_actor = jax.random.split(k_step, 3)
        # The order and arguments of brax's sgd_step: alpha first; the critic uses the old alpha; the actor
        # uses the old alpha and the critic parameters from before this step's critic update.
        _, log_temperature, temperature_opt_state = alpha_update(
            s.log_temperature, s.policy_params, s.normalizer_params, t, k_alpha, optimizer_state=s.temperature_opt_state)
        alpha = jnp.exp(s.log_temperature)
        c_loss, q_params, q_opt_state = critic_update(
            s.q_params, s.policy_params, s.normalizer_params, s.target_q_params, alpha, t, k_critic,
            optimizer_state=s.q_opt_state)
        _, policy_params, policy_opt_state = actor_update(
            s.policy_params, s.normalizer_params, s.q_params, alpha, t, k_actor,
            optimizer_state=s.policy_opt_state)
        target = jax.tree.map(lambda x, y: x * (1 - tau) + y * tau, s.target_q_params, q_params)
        new = BraxLearner(policy_params, policy_opt_state, q_params, q_opt_state, target, log_temperature,
                          temperature_opt_state, s.normalizer_params)
        return new, c_loss

    return init, one_update


# ---- measurement -----------------------------------------------------------------------------------------
def scanned(one_update, k_updates: int, unroll: int = 1):
    """(state, pool, key) -> (state, mean critic loss) after K sampled updates, one XLA program; `unroll`
    updates per loop iteration (the same updates, fewer trips through the device loop)."""

    def run(state, pool, key):
        def body(s, k):
            return one_update(s, pool, k)

        state, losses = jax.lax.scan(body, state, jax.random.split(key, k_updates), unroll=unroll)
        return state, jnp.mean(losses)

    return run


_KERNEL = re.compile(r"= [^=]*? (?:fusion|custom-call)\(")


def count_kernels(compiled) -> int | None:
    """Launched kernels of a compiled program: its fusion and custom-call instructions (None if no HLO text)."""
    try:
        return sum(1 for line in compiled.as_text().splitlines() if _KERNEL.search(line))
    except Exception:  # noqa: BLE001 (some backends have no text)
        return None


def measure(name, init, one_update, pool, batch, k_updates, repeats, pmap_one_device=False, unroll=1):
    run = scanned(one_update, k_updates, unroll)
    state = jax.jit(init)(jax.random.key(0))
    key = jax.random.key(1)
    if pmap_one_device:  # as brax's trainer: a leading device axis of 1, pmean over "i"
        device = jax.devices()[:1]
        fn = jax.pmap(run, axis_name="i", in_axes=(0, None, 0), devices=device, donate_argnums=0)
        state = jax.tree.map(lambda x: x[None], state)
        keys = lambda i: jax.random.split(jax.random.fold_in(key, i), 1)  # noqa: E731
        # pmap compiles at its first call, and again at the second (its outputs are laid out unlike the
        # inputs): both calls are untimed warm-ups, and their excess over a timed call is the compile time.
        t0 = time.perf_counter()
        out = jax.block_until_ready(fn(state, pool, keys(0)))
        out = jax.block_until_ready(fn(out[0], pool, keys(0)))
        compile_s = time.perf_counter() - t0  # (includes two runs of K updates, subtracted below)
    else:
        keys = lambda i: jax.random.fold_in(key, i)  # noqa: E731
        t0 = time.perf_counter()
        fn = jax.jit(run, donate_argnums=0).lower(state, pool, keys(0)).compile()
        compile_s = time.perf_counter() - t0
        out = jax.block_until_ready(fn(state, pool, keys(0)))  # warm-up call, not timed
    state = out[0]
    times = []
    for i in range(repeats):
        t0 = time.perf_counter()
        state, loss = jax.block_until_ready(fn(state, pool, keys(i + 1)))
        times.append(time.perf_counter() - t0)
    run_s = statistics.median(times)
    if pmap_one_device:
        compile_s = max(compile_s - 2 * run_s, 0.0)
        kernels = None
    else:
        kernels = count_kernels(fn)
    loss = float(np.asarray(loss).reshape(-1)[0])
    if not np.isfinite(loss):
        print(f"warning: {name} at batch {batch}: non-finite critic loss {loss}", file=sys.stderr)
    return {"impl": name, "batch": batch, "updates": k_updates, "repeats": repeats, "compile_s": compile_s,
            "run_s_median": run_s, "run_s_all": times, "updates_per_s": k_updates / run_s,
            "samples_per_s": k_updates * batch / run_s, "final_critic_loss": loss, "kernels": kernels}


def markdown(rows) -> str:
    lines = ["| batch | impl | updates/s | samples/s | vs brax | kernels | compile s |",
             "|---:|---|---:|---:|---:|---:|---:|"]
    for r in rows:
        ratio = f"{r['ratio_vs_brax']:.2f}x" if r.get("ratio_vs_brax") is not None else "-"
        kernels = "-" if r.get("kernels") is None else r["kernels"]
        lines.append(f"| {r['batch']} | {r['impl']} | {r['updates_per_s']:,.0f} | {r['samples_per_s']:,.0f} | "
                     f"{ratio} | {kernels} | {r['compile_s']:.1f} |")
    return "\n".join(lines)


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--batch-sizes", nargs="+", type=int, default=[256, 1024, 4096, 16384])
    p.add_argument("--updates", type=int, default=200, help="K: updates per timed call (one lax.scan)")
    p.add_argument("--unroll", type=int, default=1,
                   help="updates per iteration of that scan, for every variant (lax.scan's unroll; default 1)")
    p.add_argument("--repeats", type=int, default=3, help="timed calls per measurement; the median is reported")
    p.add_argument("--pool-size", type=int, default=1_000_000, help="rows of the device-resident batch pool")
    p.add_argument("--hidden", nargs="+", type=int, default=list(HIDDEN),
                   help="hidden layer sizes of the actor and of each critic (default: 256 256)")
    p.add_argument("--variants", "--impls", dest="variants", nargs="+", default=list(VARIANTS),
                   choices=VARIANTS, metavar="VARIANT",
                   help=f"rows to measure, any of {', '.join(VARIANTS)} (default: all)")
    p.add_argument("--brax-pmap", action="store_true",
                   help="run brax's update under a one-device jax.pmap with gradient pmean, as its trainer does")
    p.add_argument("--out", default=None, help="write the results as JSON here")
    args = p.parse_args(argv)
    if args.unroll < 1 or args.updates % args.unroll:
        p.error(f"--unroll must be >= 1 and divide --updates ({args.updates}), got {args.unroll}")

    dev = jax.devices()[0]
    results = {"benchmark": "sac_updates", "device": dev.device_kind, "platform": dev.platform,
               "host": platform.platform(), "jax": jax.__version__, "obs_size": OBS_SIZE,
               "action_size": ACTION_SIZE, "hidden": args.hidden, "lr": LR, "pool_size": args.pool_size,
               "brax_pmap": args.brax_pmap, "unroll": args.unroll, "variants": args.variants,
               "xla_flags": os.environ.get("XLA_FLAGS", ""), "date": time.strftime("%Y-%m-%d %H:%M:%S"), "rows": []}
    try:
        import brax

        results["brax"] = brax.__version__
    except Exception:  # noqa: BLE001
        pass
    print(f"device: {dev.device_kind} ({dev.platform}), jax {jax.__version__}, pool {args.pool_size:,} rows, "
          f"K={args.updates}, unroll={args.unroll}, repeats={args.repeats}", flush=True)
    pool = make_pool(args.pool_size, jax.random.key(123))
    for batch in args.batch_sizes:
        rows = []
        for impl in args.variants:
            if impl in BRAX_VARIANTS:
                init, upd = brax_variant(batch, "i" if args.brax_pmap else None, BRAX_VARIANTS[impl],
                                         tuple(args.hidden))
                row = measure(impl, init, upd, pool, batch, args.updates, args.repeats, args.brax_pmap, args.unroll)
            else:
                init, upd = advjax_variant(batch, tuple(args.hidden), **ADVJAX_VARIANTS[impl])
                row = measure(impl, init, upd, pool, batch, args.updates, args.repeats, unroll=args.unroll)
                row["sac_overrides"] = ADVJAX_VARIANTS[impl]
            rows.append(row)
            print(f"batch {batch:6d} {impl:20s}: {row['updates_per_s']:10,.0f} updates/s "
                  f"{row['samples_per_s']:14,.0f} samples/s, {row['kernels']} kernels "
                  f"(compile {row['compile_s']:.1f} s)", flush=True)
        # Each row against brax with the same critic (LayerNorm or not), where that brax row ran.
        brax_rates = {BRAX_VARIANTS[r["impl"]]: r["updates_per_s"] for r in rows if r["impl"] in BRAX_VARIANTS}
        for r in rows:
            ln = BRAX_VARIANTS[r["impl"]] if r["impl"] in BRAX_VARIANTS else r["impl"].endswith("+LN")
            r["ratio_vs_brax"] = r["updates_per_s"] / brax_rates[ln] if ln in brax_rates else None
            r["brax_compared"] = ("brax+LN" if ln else "brax") if ln in brax_rates else None
        compared = [r for r in rows if r["impl"] not in BRAX_VARIANTS and r["ratio_vs_brax"] is not None]
        if compared:
            print("  vs brax (same critic): " + ", ".join(f"{r['impl']} {r['ratio_vs_brax']:.2f}x" for r in compared),
                  flush=True)
        results["rows"] += rows
        if args.out:
            with open(args.out, "w") as f:
                json.dump(results, f, indent=1)
    print()
    print(markdown(results["rows"]))
    return results


if __name__ == "__main__":
    main()
