"""Warp kernel launches per physics substep, by stage, for a task's physics under solver and model variants.

MJX's Warp backend runs one CUDA graph per control step; on a GPU at 64 envs that step is bound by the number
of small kernels it launches (benchmarks/RESULTS.md: 2,431 kernels a control step of D'Claw `fast`, about
3.5 us each plus the gaps). The count does not need a GPU: this steps mujoco_warp on Warp's CPU device, each env
from its own state with contacts (`busy_state`), and records every `wp.launch` / `wp.launch_tiled` with the
mujoco_warp function that issued it. The solver's loop runs as on a GPU with conditional graph nodes: until
every env has converged or the iteration limit (mujoco_warp's own convergence floor holds even at tolerance 0,
so a state that converges early counts fewer iterations; D'Claw's states here run all of theirs).

    python benchmarks/kernel_count.py --task DClawTurnFixed --physics fast fast-10x10ms --out results/kernel_count_cpu

Each record (one JSON line per variant in OUT/records.jsonl): `task`, `profile`, `variant`, the model options
the variant changed, `kernels_per_substep`, `kernels_per_control_step`, and `by_stage`
(launches per substep under each top-level stage of mujoco_warp's step). The variants are the solver and model options mujoco_warp
reads (see VARIANTS); which of them keep the task is for benchmarks/physics_drift.py and the sim-to-sim replay.
"""

from __future__ import annotations

import argparse
import collections
import contextlib
import copy
import dataclasses
import json
import math
import os
import sys
import time

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
if ROOT not in sys.path:
    sys.path.insert(0, ROOT)

# name: (what it changes, a function of the MjModel that changes it in place). The baseline is the profile as is.
VARIANTS = {
    "profile": ("the profile as it is", lambda m: None),
    "iterations-4": ("4 solver iterations", lambda m: setattr(m.opt, "iterations", 4)),
    "iterations-3": ("3 solver iterations", lambda m: setattr(m.opt, "iterations", 3)),
    "iterations-1": ("1 solver iteration", lambda m: setattr(m.opt, "iterations", 1)),
    "ls-4": ("4 line-search iterations", lambda m: setattr(m.opt, "ls_iterations", 4)),
    "cg": ("the CG solver", lambda m: setattr(m.opt, "solver", 1)),
    "no-warmstart": ("no warm start", lambda m: _disable(m, "mjDSBL_WARMSTART")),
    "no-frictionloss": ("no joint friction loss", lambda m: _disable(m, "mjDSBL_FRICTIONLOSS")),
    "no-limit": ("no joint limits", lambda m: _disable(m, "mjDSBL_LIMIT")),
    "no-passive": ("no passive forces", lambda m: _disable(m, "mjDSBL_SPRING", "mjDSBL_DAMPER")),
    "no-sensor": ("no sensors", lambda m: _disable(m, "mjDSBL_SENSOR")),
    "implicitfast": ("the implicitfast integrator", lambda m: setattr(m.opt, "integrator", 3)),
    "no-contact": ("no contacts (a floor on what collision costs)", lambda m: _disable(m, "mjDSBL_CONTACT")),
}


def _disable(m, *flags):
    import mujoco

    for flag in flags:
        m.opt.disableflags |= int(getattr(mujoco.mjtDisableBit, flag))


@contextlib.contextmanager
def counting_launches():
    """Yields a Counter {(stage, issuing function): launches} filled by every Warp launch inside that is not
    empty (Warp returns at once from a launch of no threads, such as a flex kernel of a model without flexes);
    the stage is the outermost mujoco_warp function below `step` (and below `forward`) on the call stack, the
    issuer the innermost."""
    from advjax.run.warp_kernels import watching_launches

    counts: collections.Counter = collections.Counter()

    def where():
        frame, names = sys._getframe(3), []
        while frame is not None:
            if "mujoco_warp" in frame.f_code.co_filename:
                names.append(frame.f_code.co_name)
            frame = frame.f_back
        names = [n for n in names if n not in ("wrapper", "_wrapper")]
        if "step" in names:
            names = names[:names.index("step")]
        if len(names) > 1 and names[-1] == "forward":  # forward's own stages: fwd_position, solve, ...
            names = names[:-1]
        return (names[-1] if names else "?", names[0] if names else "?")

    def note(kernel, dim, kwargs):
        if math.prod((dim,) if isinstance(dim, int) else tuple(dim)) > 0:  # Warp skips an empty launch
            counts[where()] += 1

    with watching_launches(note):
        yield counts


def count(task: str, physics, variant: str, num_envs: int = 8) -> dict:
    """One substep of `num_envs` envs, each at its own busy state (`busy_state` of seed i), under `physics` (a
    profile's name, a PhysicsProfile or None for the task's default) and `variant`: its launches by stage."""
    import envs

    kw = {"physics": physics} if physics and envs.has_physics(task) else {}
    env = envs.make(task, **kw)
    mjm = copy.deepcopy(env.mj_model)
    VARIANTS[variant][1](mjm)
    n_substeps = int(env.profile.n_substeps) if hasattr(env, "profile") else 1
    states = [busy_state(mjm, n_substeps, seed=i) for i in range(num_envs)]
    counts, ncon = _launches(mjm, states)
    stages = collections.Counter()
    for (stage, _), n in counts.items():
        stages[stage] += n
    total = sum(counts.values())
    profile = physics if isinstance(physics, str) or physics is None else dataclasses.asdict(physics)
    return {"task": task, "profile": profile, "variant": variant, "changes": VARIANTS[variant][0],
            "opt": {"iterations": int(mjm.opt.iterations), "ls_iterations": int(mjm.opt.ls_iterations),
                    "solver": int(mjm.opt.solver), "integrator": int(mjm.opt.integrator),
                    "disableflags": int(mjm.opt.disableflags)},
            "num_envs": num_envs, "contacts_in_batch": ncon,
            "contacts_c": [int(d.ncon) for d in states], "constraints_c": [int(d.nefc) for d in states],
            "kernels_per_substep": total, "kernels_per_control_step": total * n_substeps,
            "n_substeps": n_substeps, "by_stage": dict(stages.most_common()),
            "by_issuer": {f"{s}/{i}": n for (s, i), n in counts.most_common()}}


def _launches(mjm, states):
    """The launches of one mujoco_warp step of len(states) worlds, world i at states[i] (Warp's CPU device),
    and the batch's contacts."""
    import numpy as np
    import warp

    from mujoco.mjx.third_party import mujoco_warp as mjw

    warp.config.quiet = True
    warp.config.log_level = warp.LOG_WARNING
    n = len(states)
    with warp.ScopedDevice("cpu"):
        m = mjw.put_model(mjm)
        m.opt.warn_overflow = 0  # mujoco_warp's "iterations limit reached" prints: the profiles run to their limit
        d = mjw.put_data(mjm, states[0], nworld=n, naconmax=64 * n)
        for field in ("qpos", "qvel", "ctrl", "qacc_warmstart"):
            getattr(d, field).assign(np.stack([getattr(s, field) for s in states]).astype(np.float32))
        mjw.step(m, d)  # builds the kernels (and moves every world one substep on)
        with counting_launches() as counts:
            mjw.step(m, d)
        warp.synchronize()
        ncon = int(np.asarray(d.nacon.numpy()).ravel()[0])
    return counts, ncon


def busy_state(mjm, n_substeps: int, control_steps: int = 40, seed: int = 0):
    """Of `control_steps` control periods of uniform random controls (within the actuators' ranges) from the
    model's reset, the state with the most contacts (MuJoCo C): the solver's work depends on its constraints,
    and a reset state may have none (D'Claw's fingertips start clear of the valve)."""
    import mujoco
    import numpy as np

    rng = np.random.default_rng(seed)
    d = mujoco.MjData(mjm)
    mujoco.mj_forward(mjm, d)
    lo, hi = mjm.actuator_ctrlrange[:, 0], mjm.actuator_ctrlrange[:, 1]
    best = (d.ncon, d.nefc, _snapshot(mjm, d))
    for _ in range(control_steps):
        d.ctrl[:] = rng.uniform(lo, hi)
        for _ in range(n_substeps):
            mujoco.mj_step(mjm, d)
        if (d.ncon, d.nefc) > best[:2]:
            best = (d.ncon, d.nefc, _snapshot(mjm, d))
    return best[2]


def _snapshot(mjm, d):
    import mujoco

    out = mujoco.MjData(mjm)
    mujoco.mj_copyData(out, mjm, d)
    return out


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0],
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--task", default="DClawTurnFixed")
    p.add_argument("--physics", nargs="+", default=[None], help="physics profiles (default: the task's default)")
    p.add_argument("--variants", nargs="+", default=list(VARIANTS), choices=list(VARIANTS), metavar="VARIANT",
                   help=f"default: all of {', '.join(VARIANTS)}")
    p.add_argument("--out", help="directory for records.jsonl (default: print only)")
    args = p.parse_args(argv)
    import advjax.run.backend as backend

    if not backend.has_warp():
        print('error: warp-lang is not installed; pip install -e ".[warp]" installs it', file=sys.stderr)
        return 2
    import envs

    if args.task not in envs.task_names() or not envs.has_physics(args.task):
        print(f"error: --task {args.task}: not an MJX task", file=sys.stderr)
        return 2
    if args.out:
        os.makedirs(args.out, exist_ok=True)
    print(f"device: Warp CPU ({os.cpu_count()} cores); counting launches, not timing them", flush=True)
    for physics in args.physics:
        base = None
        for variant in args.variants:
            t0 = time.perf_counter()
            rec = count(args.task, physics, variant)
            base = base or rec["kernels_per_substep"]
            stages = ", ".join(f"{k} {v}" for k, v in rec["by_stage"].items())
            print(f"{args.task} {physics or 'default'} {variant:16s} {rec['kernels_per_substep']:4d} a substep "
                  f"({rec['kernels_per_control_step']:5d} a control step, {rec['kernels_per_substep'] / base:.2f}x)"
                  f"  [{stages}]  {time.perf_counter() - t0:.0f} s", flush=True)
            if args.out:
                with open(os.path.join(args.out, "records.jsonl"), "a") as f:
                    f.write(json.dumps(rec) + "\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
