"""DoubleArmPick probe: does a random second robot hurt a protagonist through contact or through what it sees?

The same episodes (one fixed key) are run twice with the second robot acting uniformly at random: once with the
protagonist seeing its true observation, once with the other robot's features (grip point, grip velocity,
fingers: observation [25:33]) held at their reset values, so the protagonist is blind to the other robot's
motion while the physics is unchanged. A large gap means the loss comes from out-of-distribution observations
(e.g. a policy trained with the robot locked), not from the robot touching the block.

    python benchmarks/pick_blind_probe.py results/double_arm_gpu_run2/sac_policy_protagonist.npz --episodes 100
"""

from __future__ import annotations

import argparse
import json
import sys

sys.path.insert(0, __file__.rsplit("/benchmarks/", 1)[0])

OTHER = slice(25, 33)  # the other robot's grip point, grip velocity * dt and finger positions


def probe(path: str, episodes: int, seed: int = 0) -> dict:
    import jax
    import jax.numpy as jnp

    import envs
    from advjax.io import runs
    from advjax.config import SACConfig
    from advjax.agents.sac import make_sac
    from advjax.training.players import normalize_obs

    pol = runs.load(path)
    if pol.task != "DoubleArmPick":
        raise ValueError(f"{path} is a {pol.task} policy; the probe needs a DoubleArmPick protagonist")
    env = envs.make("DoubleArmPick", physics=pol.physics)
    params, stats = pol.actor_params, pol.obs_mean_std  # stats None: trained without normalisation
    sac = make_sac(env.observation_size, env.protagonist_action_size, SACConfig(hidden=pol.hidden))

    def episode(key, blind: bool):
        k_reset, k_steps = jax.random.split(key)
        s = env.reset(k_reset)
        at_reset = s.obs[OTHER]

        def body(s, k):
            obs = s.obs.at[OTHER].set(at_reset) if blind else s.obs
            a_pro = sac.act(params, obs if stats is None else normalize_obs(obs, stats), k, True)
            a_adv = jax.random.uniform(k, (env.adversary_action_size,), minval=-1.0, maxval=1.0)
            s = env.step(s, jnp.concatenate([a_pro, a_adv]))
            return s, (s.metrics["success"], s.metrics["block_off_table"])

        _, (success, off) = jax.lax.scan(body, s, jax.random.split(k_steps, env.episode_length))
        return success.max(), success[-1], off[-1]

    keys = jax.random.split(jax.random.key(seed), episodes)
    out = {"policy": path, "episodes": episodes, "seed": seed, "device": str(jax.devices()[0])}
    for name, blind in (("sees_other_robot", False), ("blind_to_other_robot", True)):
        once, final, off = jax.jit(jax.vmap(lambda k: episode(k, blind)))(keys)
        out[name] = {"success_once": float(once.mean()), "success_final": float(final.mean()),
                     "block_off_table": float(off.mean())}
        print(f"{name}: success once {100 * out[name]['success_once']:.0f}%, final "
              f"{100 * out[name]['success_final']:.0f}%, block off the table {100 * out[name]['block_off_table']:.0f}%",
              flush=True)
    return out


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("policy", help="a DoubleArmPick protagonist export (policy_protagonist.npz)")
    p.add_argument("--episodes", type=int, default=100, help="episodes per condition (default 100)")
    p.add_argument("--seed", type=int, default=0, help="key of the episodes (default 0)")
    p.add_argument("--out", default=None, help="write the result as JSON here")
    args = p.parse_args(argv)
    if args.episodes < 1:
        print("error: --episodes must be >= 1", file=sys.stderr)
        return 2
    from advjax.errors import InputError as UsageError

    try:
        res = probe(args.policy, args.episodes, args.seed)
    except (ValueError, UsageError) as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    if args.out:
        with open(args.out, "w") as f:
            json.dump(res, f, indent=1)
    return 0


if __name__ == "__main__":
    sys.exit(main())
