"""How far each physics profile drifts from `faithful` on the same actions, and how much faster it is.

    python benchmarks/physics_drift.py --batch 256 --out drift.json

Every profile runs the same `batch` episodes of uniform random actions from the deterministic reset. Reported
per profile: the valve angle's absolute difference from faithful at every step (median and 90th percentile
over episodes, at the final step and the worst step), the mean episode return and its difference from
faithful, and env steps/s of the batched rollout (compile excluded). Contact dynamics are chaotic, so single
episodes can diverge; the distribution is the honest comparison.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import sys
import time

import jax
import numpy as np

sys.path.insert(0, __file__.rsplit("/benchmarks/", 1)[0])
import envs  # noqa: E402
from envs import dclaw  # noqa: E402


def rollout_fn(env):
    def run(actions):  # actions [T, B, 9]
        states = jax.vmap(env.reset)(jax.random.split(jax.random.key(0), actions.shape[1]))

        def body(s, a):
            s = jax.vmap(env.step)(s, a)
            return s, (s.data.qpos[:, env.valve_qpos], s.reward)

        _, (angle, reward) = jax.lax.scan(body, states, actions)
        return angle, reward

    return jax.jit(run)


def timed(fn, *args):
    jax.block_until_ready(fn(*args))  # compile
    t0 = time.perf_counter()
    out = jax.block_until_ready(fn(*args))
    return out, time.perf_counter() - t0


CANDIDATES = {
    # Cheaper variants worth measuring against faithful; `fast` is the one training uses.
    "faithful_5iter": dataclasses.replace(dclaw.PROFILES["faithful"], iterations=5, ls_iterations=8),
    "fast_3iter": dataclasses.replace(dclaw.PROFILES["fast"], iterations=3, ls_iterations=4),
    "fast_elliptic": dataclasses.replace(dclaw.PROFILES["fast"], cone="elliptic", condim=4),
    "fast_cg": dataclasses.replace(dclaw.PROFILES["fast"], solver="cg"),
}


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--batch", type=int, default=256, help="episodes per profile")
    p.add_argument("--candidates", action="store_true", help="also measure the variants in CANDIDATES")
    p.add_argument("--out", default=None)
    args = p.parse_args(argv)
    profiles = dict(dclaw.PROFILES)
    if args.candidates:
        profiles.update(CANDIDATES)
    T = 40
    actions = jax.random.uniform(jax.random.key(7), (T, args.batch, 9), minval=-1.0, maxval=1.0)
    out = {"device": str(jax.devices()[0].device_kind), "batch": args.batch, "profiles": {}}
    ref = None
    for name, profile in profiles.items():
        env = envs.make("DClawTurnFixed", physics=profile)
        (angle, reward), secs = timed(rollout_fn(env), actions)
        angle, ret = np.asarray(angle), np.asarray(reward).sum(0)
        if ref is None:
            ref = (angle, ret)
        err = np.abs(angle - ref[0])
        row = {
            "profile": dataclasses.asdict(profile),
            "env_steps_per_s": T * args.batch / secs,
            "final_angle_err_median": float(np.median(err[-1])),
            "final_angle_err_p90": float(np.percentile(err[-1], 90)),
            "max_over_steps_err_median": float(np.median(err.max(0))),
            "mean_abs_final_angle": float(np.abs(angle[-1]).mean()),
            "mean_return": float(ret.mean()),
            "return_diff_vs_faithful": float(ret.mean() - ref[1].mean()),
        }
        out["profiles"][name] = row
        print(f"{name:15s} {row['env_steps_per_s']:10.0f} steps/s  final err median {row['final_angle_err_median']:.4f}"
              f" p90 {row['final_angle_err_p90']:.4f}  mean|final| {row['mean_abs_final_angle']:.3f}"
              f"  return {row['mean_return']:.1f} ({row['return_diff_vs_faithful']:+.1f})", flush=True)
    speed = out["profiles"]
    for name in speed:
        speed[name]["speedup_vs_faithful"] = speed[name]["env_steps_per_s"] / speed["faithful"]["env_steps_per_s"]
    if args.out:
        with open(args.out, "w") as f:
            json.dump(out, f, indent=1)
    return out


if __name__ == "__main__":
    main()
