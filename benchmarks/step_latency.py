"""Latency of one batched control step (D'Claw or DoubleArmPick), per MJX backend (JAX or Warp), physics
profile and batch size.

    python benchmarks/step_latency.py --impl jax --profiles fast fast-10x10ms fast-newton3 \
        --num-envs 64 1024 8192 --steps 40 --time-limit 480 --out results/step_latency

For every case (impl, profile, num_envs) it builds `envs.make("DClawTurnFixed", physics=..., impl=...)`,
jits one `lax.scan` of `--steps` control steps of `jax.vmap(env.step)` with uniform random actions drawn
inside the scan (nothing crosses to the host while it runs), compiles it ahead of time (`compile_s`), runs it
once as a warm-up, then times `--repeats` further calls, each blocked on (`block_until_ready`).
`ms_per_step` is the median call's seconds / steps, for the whole batch; `env_steps_per_s` = num_envs x
steps / that median. `--raw-physics` times the physics alone instead: `mjx.step` of the env's MJX model, the
same substeps per control step, batched the same way, with random controls and no task logic.

Every record is one line of `DIR/records.jsonl`, written and flushed as soon as it exists; a failed case
writes a record with `error` instead of timings. `--time-limit` (seconds from the start) or `--deadline` (a
Unix time) stops starting cases whose estimated cost would pass it; what is done is written.

`--task` picks the env (default DClawTurnFixed); a case may name its own as `task/impl:profile:num_envs`.

Profiles: a key of the task's PROFILES (`fast`, `faithful`; D'Claw's `fast-10x10ms`, 10 ms x 10
substeps, the same 0.1 s control period), for D'Claw `fast-newton3` (3 Newton iterations), or a name with field overrides
(`fast+iterations=3+ls_iterations=4`). Under Warp two overrides set mujoco_warp's launch options instead of the
profile: `warp.graph_conditional=0` (the solver's loops run their fixed trip counts, without CUDA's conditional
graph nodes) and `warp.graph_mode=WARP_STAGED` (how each physics call is captured into a CUDA graph: NONE, JAX,
WARP, WARP_STAGED, WARP_STAGED_EX; MJX's default on a GPU is WARP).

`--trace-envs N` then records one `jax.profiler` trace of one jitted control step of N envs (the first
profile, under `--trace-impl`, default jax) and writes `DIR/trace_summary.json`: kernels, memory copies (device to host ones are the
host round trips of XLA's while loops on a GPU) and GPU busy time per control step and per substep, and the
while loops, conditionals and custom calls of the compiled program. The raw trace (`*.xplane.pb`) is copied
to DIR when smaller than `--trace-max-mb`.
"""

from __future__ import annotations

import argparse
import collections
import contextlib
import dataclasses
import glob
import gzip
import io
import json
import os
import platform
import re
import shutil
import statistics
import sys
import tempfile
import time

START = time.time()
ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
sys.path.insert(0, ROOT)

TASK = "DClawTurnFixed"
NAMED_VARIANTS = {  # profile name -> overrides of the `fast` profile (fast-10x10ms is one of envs/dclaw.py's)
    "fast-newton3": {"iterations": 3},
}


def log(msg: str) -> None:
    print(f"[{time.time() - START:7.1f} s] {msg}", flush=True)


WARP_OPTIONS = ("graph_conditional", "graph_mode")  # `warp.<name>=value` overrides: mujoco_warp's, not the profile's
GRAPH_MODES = ("NONE", "JAX", "WARP", "WARP_STAGED", "WARP_STAGED_EX")


def task_profiles(task: str) -> dict:
    from envs import dclaw, double_arm

    return {"DClawTurnFixed": dclaw.PROFILES, "DoubleArmPick": double_arm.PROFILES}[task]


def split_profile(text: str) -> tuple[str, dict]:
    """(the profile text without its `warp.` overrides, those overrides as {name: value})."""
    kept, warp = [], {}
    name, *overrides = text.split("+")
    for o in overrides:
        k, v = o.split("=", 1)
        if k.startswith("warp."):
            k = k[len("warp."):]
            if k not in WARP_OPTIONS:
                raise ValueError(f"unknown Warp option {k!r}; choose from {', '.join(WARP_OPTIONS)}")
            if k == "graph_mode" and v not in GRAPH_MODES:
                raise ValueError(f"unknown graph mode {v!r}; choose from {', '.join(GRAPH_MODES)}")
            warp[k] = bool(int(v)) if k == "graph_conditional" else v
        else:
            kept.append(o)
    return "+".join([name, *kept]), warp


def resolve_profile(text: str, task: str = TASK):
    """A PhysicsProfile from a name of the task's PROFILES, of NAMED_VARIANTS (D'Claw), or a name with
    overrides (`warp.` ones are ignored here: see split_profile)."""
    profiles = task_profiles(task)
    name, *overrides = split_profile(text)[0].split("+")
    variants = NAMED_VARIANTS if task == TASK else {}
    if name in variants:
        base = dataclasses.replace(profiles["fast"], **variants[name])
    elif name in profiles:
        base = profiles[name]
    else:
        raise ValueError(f"unknown profile {name!r} of {task}; choose from {', '.join([*profiles, *variants])}")
    fields = {}
    for o in overrides:
        k, v = o.split("=", 1)
        fields[k] = type(getattr(base, k))(v)
    return dataclasses.replace(base, **fields)


def build_env(impl: str, profile_text: str, num_envs: int, contacts_per_env: int, task: str = TASK):
    """The task's env under `impl` and the profile; under Warp with the profile's `warp.` options applied to its
    MJX model."""
    import envs

    extra = {"impl": "warp", "warp_naconmax": contacts_per_env * num_envs} if impl == "warp" else {}
    env = envs.make(task, physics=resolve_profile(profile_text, task), **extra)
    options = split_profile(profile_text)[1]
    if options and impl != "warp":
        raise ValueError(f"{profile_text}: warp.* options need impl warp")
    if options:
        import warp

        m = env.mjx_model
        fields = dict(options)
        if "graph_mode" in fields:
            fields["graph_mode"] = getattr(warp.JaxCallableGraphMode, fields["graph_mode"])
        env.mjx_model = m.replace(opt=m.opt.replace(_impl=m.opt._impl.replace(**fields)))
    return env


def make_rollout(env, steps: int, raw_physics: bool):
    """jit of (states, key) -> (states, mean rewards): `steps` batched control steps in one lax.scan."""
    import jax

    if raw_physics:
        from envs.core import physics_step

        model = env.mjx_model
        nu = env.mj_model.nu

        def one(d, ctrl):
            return physics_step(model, d.replace(ctrl=ctrl), env.profile.n_substeps)

        def rollout(data, key):
            def body(carry, _):
                d, k = carry
                k, sub = jax.random.split(k)
                ctrl = jax.random.uniform(sub, (d.qpos.shape[0], nu), minval=-0.5, maxval=0.5)
                d = jax.vmap(one)(d, ctrl)
                return (d, k), d.qpos[:, 0].mean()

            (data, _), out = jax.lax.scan(body, (data, key), None, length=steps)
            return data, out

        return jax.jit(rollout, donate_argnums=0)
    from benchmarks.env_throughput import make_rollout as env_rollout  # the env's own step: the same program

    return env_rollout(env, steps)


def initial_states(env, num_envs: int, raw_physics: bool):
    import jax

    states = jax.jit(jax.vmap(env.reset))(jax.random.split(jax.random.key(0), num_envs))
    return states.data if raw_physics else states


def settings(env) -> dict:
    p = env.profile
    return {"timestep": p.timestep, "substeps": p.n_substeps, "iterations": p.iterations,
            "ls_iterations": p.ls_iterations, "solver": p.solver, "cone": p.cone, "condim": p.condim,
            "max_contact_points": p.max_contact_points, "control_dt": p.control_dt}


def measure(case: dict, args, device: str) -> dict:
    """One case's record: compile, warm up, then `repeats` timed calls of the jitted scan."""
    import jax

    impl, profile, num_envs, task = case["impl"], case["profile"], case["num_envs"], case["task"]
    rec = {"device": device, "task": task, "impl": impl, "profile": profile, "num_envs": num_envs,
           "what": "physics_step" if args.raw_physics else "env_step", "steps": args.steps}
    t0 = time.perf_counter()
    env = build_env(impl, profile, num_envs, args.warp_contacts_per_env, task)
    rec.update(settings(env))
    if impl == "warp":
        rec.update({f"warp_{k}": (v.name if hasattr(v, "name") else v) for k, v in
                    (("graph_mode", env.mjx_model.opt._impl.graph_mode),
                     ("graph_conditional", bool(env.mjx_model.opt._impl.graph_conditional)))})
        rec["warp_naconmax"] = env.config.warp_naconmax
        if not args.warp_warn_overflow:  # no device printf of "iterations limit reached" from every world
            m = env.mjx_model
            env.mjx_model = m.replace(opt=m.opt.replace(_impl=m.opt._impl.replace(warn_overflow=0)))
        rec["warp_warn_overflow"] = int(env.mjx_model.opt._impl.warn_overflow)
    states = initial_states(env, num_envs, args.raw_physics)
    jax.block_until_ready(states)
    rec["setup_s"] = time.perf_counter() - t0
    rollout = make_rollout(env, args.steps, args.raw_physics)
    t0 = time.perf_counter()
    compiled = rollout.lower(states, jax.random.key(1)).compile()
    rec["compile_s"] = time.perf_counter() - t0

    def call(i):
        nonlocal states
        t = time.perf_counter()
        states, out = compiled(states, jax.random.key(i))
        jax.block_until_ready((states, out))
        return time.perf_counter() - t, out

    rec["warmup_s"], out = call(2)
    seconds = [call(3 + i)[0] for i in range(args.repeats)]
    med = statistics.median(seconds)
    rec.update({
        "call_s": seconds,
        "ms_per_step": 1e3 * med / args.steps,
        "ms_per_step_min": 1e3 * min(seconds) / args.steps,
        "ms_per_substep": 1e3 * med / args.steps / env.profile.n_substeps,
        "env_steps_per_s": num_envs * args.steps / med,
        "finite": bool(jax.numpy.isfinite(out).all()),
    })
    return rec


# ---- the trace ----------------------------------------------------------------------------------------------
def hlo_summary(text: str) -> dict:
    """Counts in a compiled program's HLO text: while loops, conditionals, custom calls (by target),
    fusions and copies."""
    targets = collections.Counter(re.findall(r'custom_call_target="([^"]+)"', text))
    return {
        "while_loops": len(re.findall(r"\swhile\(", text)),
        "conditionals": len(re.findall(r"\sconditional\(", text)),
        "custom_calls": dict(targets),
        "fusion_calls": len(re.findall(r"\bfusion\(", text)),
        "copy_start": text.count("copy-start("),
        "hlo_chars": len(text),
    }


KERNEL_SKIP = ("Memcpy", "Memset", "memcpy", "memset")


def xspace_summary(path: str, n_calls: int, substeps: int) -> dict:
    """Kernels, copies and busy time on the device planes of one xplane.pb (a trace of n_calls calls)."""
    from jax.profiler import ProfileData

    data = ProfileData.from_file(path)
    planes = []
    for plane in data.planes:
        lines = list(plane.lines)
        n_events = sum(len(list(line.events)) for line in lines)
        planes.append({"name": plane.name, "lines": [line.name for line in lines][:12], "events": n_events})
    gpu = [p for p in data.planes if p.name.startswith("/device:GPU")]
    out = {"planes": planes}
    if not gpu:
        out["note"] = "no GPU plane in the trace (CPU run): kernel counts need a GPU"
        return out
    kernels, copies, names = 0, collections.Counter(), collections.Counter()
    busy_ns, first, last = 0, None, None
    stream_lines = 0
    for plane in gpu:
        for line in plane.lines:
            lname = line.name or ""
            if not lname.lower().startswith("stream"):
                continue  # "XLA Ops", "XLA Modules", "Launch Stats" etc. repeat the stream events
            stream_lines += 1
            for ev in line.events:
                nm = ev.name
                first = ev.start_ns if first is None else min(first, ev.start_ns)
                last = ev.end_ns if last is None else max(last, ev.end_ns)
                if nm.startswith(KERNEL_SKIP) or "Memcpy" in nm or "memcpy" in nm:
                    kind = ("DtoH" if re.search(r"D2H|DtoH|Device to Host", nm, re.I) else
                            "HtoD" if re.search(r"H2D|HtoD|Host to Device", nm, re.I) else
                            "DtoD" if re.search(r"D2D|DtoD", nm, re.I) else nm[:40])
                    copies[kind] += 1
                else:
                    kernels += 1
                    busy_ns += ev.duration_ns
                    names[re.sub(r"[._]\d+$", "", nm)[:80]] += 1
    host = data.find_plane_with_name("/host:CPU")
    host_counts = collections.Counter()
    if host is not None:
        for line in host.lines:
            for ev in line.events:
                if re.search(r"cuStreamSynchronize|cuEventSynchronize|cuMemcpyDtoH|cudaMemcpy|MemcpyD2H|"
                             r"WhileThunk|while", ev.name):
                    host_counts[ev.name[:60]] += 1
    per = lambda x: x / n_calls  # noqa: E731
    out.update({
        "stream_lines": stream_lines,
        "calls_traced": n_calls,
        "kernels_per_step": per(kernels),
        "kernels_per_substep": per(kernels) / substeps,
        "copies_per_step": {k: per(v) for k, v in copies.items()},
        "copies_per_substep": {k: per(v) / substeps for k, v in copies.items()},
        "kernel_busy_ms_per_step": per(busy_ns) / 1e6,
        "device_span_ms_per_step": per((last - first) if first is not None else 0) / 1e6,
        "top_kernels": names.most_common(25),
        "host_events_per_step": {k: per(v) for k, v in host_counts.most_common(25)},
    })
    return out


def trace_step(args, device: str, out_dir: str) -> dict:
    """One jax.profiler trace of `--trace-calls` calls of one jitted control step of --trace-envs envs."""
    import jax

    profile, impl, task = args.profiles[0], args.trace_impl, args.task
    n = args.trace_envs
    env = build_env(impl, profile, n, args.warp_contacts_per_env, task)
    states = initial_states(env, n, False)
    step = jax.jit(jax.vmap(env.step))
    actions = jax.random.uniform(jax.random.key(3), (n, env.action_size), minval=-1.0, maxval=1.0)
    t0 = time.perf_counter()
    compiled = step.lower(states, actions).compile()
    compile_s = time.perf_counter() - t0
    hlo = compiled.as_text()
    for _ in range(3):  # warm-up
        states = jax.block_until_ready(compiled(states, actions))
    untraced = []
    for _ in range(10):
        t = time.perf_counter()
        states = jax.block_until_ready(compiled(states, actions))
        untraced.append(time.perf_counter() - t)
    tdir = tempfile.mkdtemp(prefix="step_trace_")
    traced = []
    with jax.profiler.trace(tdir):
        for i in range(args.trace_calls):
            with jax.profiler.TraceAnnotation(f"dclaw_step_{i}"):
                t = time.perf_counter()
                states = jax.block_until_ready(compiled(states, actions))
                traced.append(time.perf_counter() - t)
    summary = {
        "device": device, "task": task, "impl": impl, "profile": profile, "num_envs": n, **settings(env),
        "compile_s": compile_s,
        "ms_per_step_untraced_median": 1e3 * statistics.median(untraced),
        "ms_per_step_traced_median": 1e3 * statistics.median(traced),
        "ms_per_substep_untraced": 1e3 * statistics.median(untraced) / env.profile.n_substeps,
        "hlo": hlo_summary(hlo),
    }
    with gzip.open(os.path.join(out_dir, "trace_step_hlo.txt.gz"), "wt") as f:
        f.write(hlo)
    xs = sorted(glob.glob(os.path.join(tdir, "**", "*.xplane.pb"), recursive=True))
    summary["xplane_files"] = [os.path.relpath(x, tdir) for x in xs]
    if xs:
        try:
            summary["trace"] = xspace_summary(xs[0], args.trace_calls, env.profile.n_substeps)
        except Exception as e:  # noqa: BLE001 - the trace's summary is best effort; the timings stand
            summary["trace_error"] = f"{type(e).__name__}: {e}"
        size_mb = os.path.getsize(xs[0]) / 2**20
        summary["xplane_mb"] = size_mb
        if size_mb <= args.trace_max_mb:
            shutil.copy(xs[0], os.path.join(out_dir, "trace_step.xplane.pb"))
    shutil.rmtree(tdir, ignore_errors=True)
    return summary


# ---- the driver ---------------------------------------------------------------------------------------------
def parse_cases(args) -> list[dict]:
    if args.cases:
        cases = []
        for c in args.cases:
            task, _, c = c.rpartition("/")
            impl, profile, n = c.split(":")
            cases.append({"task": task or args.task, "impl": impl, "profile": profile, "num_envs": int(n)})
        return cases
    return [{"task": args.task, "impl": i, "profile": p, "num_envs": n}
            for i in args.impl for p in args.profiles for n in args.num_envs]


def estimate_s(case: dict, done: list[dict]) -> float:
    """Seconds the case should take, from the finished cases of the same impl (0 where none finished)."""
    same = [r for r in done if r["impl"] == case["impl"] and r["task"] == case["task"] and "call_s" in r]
    if not same:
        return 0.0
    last = same[-1]
    scale = max(1.0, case["num_envs"] / last["num_envs"])
    run = last["warmup_s"] + sum(last["call_s"])
    return 0.8 * (last["compile_s"] + last["setup_s"]) + run * scale


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--task", default=TASK, choices=(TASK, "DoubleArmPick"), help="the env (cases may name their own)")
    p.add_argument("--impl", nargs="+", default=["jax"], choices=("jax", "warp"), help="MJX backends")
    p.add_argument("--profiles", nargs="+", default=["fast"],
                   help="fast, fast-10x10ms, fast-newton3, faithful, or NAME+field=value...")
    p.add_argument("--num-envs", nargs="+", type=int, default=[64, 1024, 8192])
    p.add_argument("--cases", nargs="+", default=None,
                   help="an ordered list of impl:profile:num_envs, instead of impl x profiles x num-envs")
    p.add_argument("--steps", type=int, default=40, help="control steps per timed scan")
    p.add_argument("--repeats", type=int, default=5, help="timed calls after the warm-up")
    p.add_argument("--raw-physics", action="store_true",
                   help="time mjx.step of the env's model (the same substeps, random ctrl), not env.step")
    p.add_argument("--warp-contacts-per-env", type=int, default=48,
                   help="Warp: contact capacity per env; naconmax = this x num_envs (as train.py)")
    p.add_argument("--warp-warn-overflow", action="store_true",
                   help="Warp: keep mujoco_warp's printed overflow warnings (off by default: a printf per world)")
    p.add_argument("--time-limit", type=float, default=None, help="seconds from the start")
    p.add_argument("--deadline", type=float, default=None, help="a Unix time (shared by several processes)")
    p.add_argument("--trace-envs", type=int, default=0, help="also trace one control step of this many envs")
    p.add_argument("--trace-impl", default="jax", choices=("jax", "warp"), help="the traced step's backend")
    p.add_argument("--trace-calls", type=int, default=5, help="calls of the step inside the trace")
    p.add_argument("--trace-max-mb", type=float, default=5.0, help="copy the xplane.pb to --out up to this size")
    p.add_argument("--out", required=True, help="folder for records.jsonl (appended) and trace_summary.json")
    args = p.parse_args(argv)

    from advjax.run import cpu_pool

    cpu_pool.configure()
    import jax

    device = str(jax.devices()[0].device_kind)
    print(f"device: {device}", flush=True)
    os.makedirs(args.out, exist_ok=True)
    deadline = min(x for x in (args.deadline, None if args.time_limit is None else START + args.time_limit,
                               float("inf")) if x is not None)
    if "warp" in args.impl or args.trace_impl == "warp" or any("warp:" in c for c in args.cases or []):
        with contextlib.suppress(ImportError):
            import warp

            warp.config.quiet = True
    with contextlib.redirect_stdout(io.StringIO()):
        import envs  # noqa: F401  (mujoco.mjx prints "Failed to import warp" where warp is absent)
    import mujoco

    log(f"jax {jax.__version__}, mujoco {mujoco.__version__}, {platform.platform()}, "
        f"{jax.device_count()} device(s), platform {jax.default_backend()}")
    path = os.path.join(args.out, "records.jsonl")
    done = []
    for case in parse_cases(args):
        left = deadline - time.time()
        est = estimate_s(case, done)
        if left < 5 or est > left:
            log(f"skipped {case}: {left:.0f} s left, estimated {est:.0f} s")
            rec = {"device": device, **case, "skipped": f"time limit ({left:.0f} s left, "
                                                                      f"estimated {est:.0f} s)"}
        else:
            log(f"start {case}")
            try:
                rec = measure(case, args, device)
                log(f"{case['task']} {case['impl']:4s} {case['profile']:14s} {case['num_envs']:6d} envs: "
                    f"{rec['ms_per_step']:8.3f} ms/step ({rec['ms_per_substep']:.3f} ms/substep), "
                    f"{rec['env_steps_per_s']:10.0f} env steps/s, compile {rec['compile_s']:.1f} s, "
                    f"setup {rec['setup_s']:.1f} s, warm-up {rec['warmup_s']:.1f} s")
            except Exception as e:  # noqa: BLE001 - a failed case is a record too; the others go on
                rec = {"device": device, **case, "error": f"{type(e).__name__}: {e}"[:2000]}
                log(f"FAILED {case}: {rec['error'][:500]}")
        rec["time"] = time.strftime("%Y-%m-%dT%H:%M:%S")
        done.append(rec)
        with open(path, "a") as f:
            f.write(json.dumps(rec) + "\n")
            f.flush()
            os.fsync(f.fileno())
    if args.trace_envs:
        if deadline - time.time() < 30:
            log("trace skipped: time limit")
        else:
            log(f"trace: one control step of {args.trace_envs} envs of {args.task}, impl {args.trace_impl}, "
                f"profile {args.profiles[0]}")
            try:
                summary = trace_step(args, device, args.out)
            except Exception as e:  # noqa: BLE001
                summary = {"device": device, "error": f"{type(e).__name__}: {e}"[:2000]}
            with open(os.path.join(args.out, "trace_summary.json"), "w") as f:
                json.dump(summary, f, indent=1)
            log("trace summary: " + json.dumps({k: v for k, v in summary.items() if k != "trace"})[:1500])
            if "trace" in summary:
                t = summary["trace"]
                log("trace: " + json.dumps({k: v for k, v in t.items() if k not in ("planes", "top_kernels")}))
    return 0


if __name__ == "__main__":
    sys.exit(main())
