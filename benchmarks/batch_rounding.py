"""Do identical D'Claw episodes stay identical in one batch? Resets every row to the deterministic start, steps
all rows with one fixed deterministic feedback policy (tanh of a fixed random linear map of the observation)
and reports, per batch size, how many distinct valve trajectories the rows follow and from which step.

    python benchmarks/batch_rounding.py --batch-sizes 8 100 --steps 40

Rows can differ only by floating-point rounding that depends on a row's place in the vmapped batch and on the
batch size; the contact dynamics then amplify it. This is why Table I's alpha-0 cells are reported as neither
independent episodes nor exactly one trajectory.
"""

from __future__ import annotations

import argparse
import json
import os
import sys

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
sys.path.insert(0, ROOT)

import jax  # noqa: E402
import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402

import envs  # noqa: E402
from advjax.evaluation.evaluators import device_name  # noqa: E402


def valve_traces(env, n: int, steps: int, weights) -> np.ndarray:
    """[steps, n] valve angles of n rows reset alike and driven by tanh(obs @ weights)."""
    def run(keys):
        def body(s, _):
            s = jax.vmap(env.step)(s, jnp.tanh(s.obs @ weights))
            return s, s.metrics["valve_angle"]
        return jax.lax.scan(body, jax.vmap(env.reset)(keys), None, length=steps)[1]
    return np.asarray(jax.jit(run)(jax.random.split(jax.random.key(1), n)))


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--batch-sizes", type=int, nargs="+", default=[8, 100])
    p.add_argument("--steps", type=int, default=40)
    p.add_argument("--out", help="JSON of the rows per batch size")
    args = p.parse_args(argv)
    env = envs.make("DClawTurnFixed")
    weights = 0.3 * jax.random.normal(jax.random.key(0), (env.observation_size, env.action_size))
    print(f"DClawTurnFixed on {device_name()}: {args.steps} steps, one deterministic policy, identical resets")
    rows = []
    for n in args.batch_sizes:
        va = valve_traces(env, n, args.steps, weights)
        spread = va.max(axis=1) - va.min(axis=1)  # [steps]
        row = {"batch": n, "distinct_final": int(len(np.unique(va[-1]))), "final_spread_rad": float(spread[-1]),
               "first_differing_step": int(np.argmax(spread > 0)) + 1 if (spread > 0).any() else None,
               "row0_final_rad": float(va[-1, 0])}
        rows.append(row)
        print(json.dumps(row))
    if args.out:
        with open(args.out, "w") as f:
            json.dump({"device": device_name(), "steps": args.steps, "rows": rows}, f, indent=1)
    return 0


if __name__ == "__main__":
    sys.exit(main())
