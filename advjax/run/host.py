"""The host side of a training run: `train(cfg, opts)` builds the env and the compiled programs, then loops
over training chunks (metrics.jsonl, TensorBoard, progress lines, NaN checks, the time to target,
checkpoints, policy exports, the time limit); `run(cfg, opts)` adds summary.json, the evaluation after
training and the final line. train.py parses the flags into a TrainConfig and RunOptions and calls `run`.

The loop's concerns live beside it: advjax.run.backend (devices, the physics backend), compiling (programs
compiled beside the warm-up), target_watch (the time to target), nan_checks, and after (exports, the evaluation
after training, summary.json).
"""

from __future__ import annotations

from typing import Any, NamedTuple

import dataclasses
import json
import os
import time

import jax
import numpy as np
from jax.experimental import multihost_utils
from tensorboardX import SummaryWriter

import envs
from advjax.io import checkpoint
from advjax.run import compile_cache
from advjax.run import interrupts
from advjax.training import trainer as training
from advjax.errors import InputError
from advjax.config import RunOptions, TrainConfig, budget
from advjax.evaluation.evaluators import device_name
from advjax.files import replace_file
from advjax.run.host_format import (final_lines, format_check_line, format_line, format_population_line, seconds_or_never)
from advjax.training.population import make_population, member_keys, member_name
from advjax.training.sharding import shard_train_state
from advjax.run.after import (evaluate_after_training, export_all, exports_missing, member_config,  # noqa: F401
                               read_summary, run_summary)
from advjax.run.backend import backend_line, choose_impl, env_backend, has_warp, make_device_mesh  # noqa: F401
from advjax.run.compiling import (compile_in_background, compile_workers, shapes_of,  # noqa: F401
                                  stop_background_compiles)
from advjax.run.nan_checks import check_finite, first_non_finite, parameters_finite  # noqa: F401
from advjax.run.target_watch import TargetWatch, check_args  # noqa: F401


def first(x) -> int:
    """A counter of a run (iteration, env steps) as an int: the first member's, equal over a population."""
    return int(np.asarray(x).reshape(-1)[0])


# ---- setting a run up ---------------------------------------------------------------------------------------------
def make_env(cfg: TrainConfig, opts: RunOptions):
    """(the task's env under opts.impl, the line that says which backend steps it); usage errors for options that
    do not fit."""
    batch = max(cfg.num_envs, opts.eval_episodes, opts.target_episodes) * (len(opts.members) if opts.members else 1)
    env_kwargs = env_backend(cfg.task, opts.impl, opts.warp_contacts_per_env, batch)
    try:
        env = envs.make_run_env(cfg.task, cfg.physics, **env_kwargs)
    except ValueError as e:  # e.g. an unknown --physics profile: a usage error like every other bad flag
        raise InputError(str(e)) from None
    return env, backend_line(cfg.task, opts.impl, env_kwargs, opts.warp_contacts_per_env, batch)


def make_programs(env, cfg: TrainConfig, opts: RunOptions, log):
    """(trainer, mesh, (init, warmup, train_chunk, chunk)): a population's vmapped programs where opts.members;
    `chunk` (the training chunk that also runs the warm-up, Trainer.chunk) None where the warm-up cannot share
    it."""
    members = opts.members
    if members and (opts.devices or 1) > 1:
        raise InputError("population training runs on one device; pass --devices 1")
    mesh = make_device_mesh(1 if members else opts.devices)  # None on one device: the single-device program
    try:
        trainer = training.make_trainer(env, cfg, mesh=mesh, check_episodes=opts.target_episodes)
    except ValueError as e:  # a config that does not fit the task (or the devices)
        raise InputError(f"{e}; change it or pick another --devices" if mesh is not None else str(e)) from None
    if mesh is not None:
        log(f"data-parallel over {mesh.devices.size} devices ({jax.process_count()} process(es))")
    if not members:
        return trainer, mesh, (trainer.init, trainer.warmup, trainer.train_chunk, trainer.chunk)
    pop = make_population(trainer)
    alphas = np.asarray([cfg.training_alpha(a) for a, _ in members], np.float32)
    keys = member_keys([s for _, s in members])
    return trainer, mesh, ((lambda _: pop.init(keys, alphas)), pop.warmup, pop.train_chunk, pop.chunk)


def initial_state(cfg: TrainConfig, opts: RunOptions, ckpts, mesh, init, log):
    """The run's first TrainState: restored from the latest checkpoint on resume, else freshly initialised (not
    yet warmed up)."""
    ts = jax.jit(init)(jax.random.key(cfg.seed))  # with a mesh, already laid out over it
    if opts.resume:
        ts = shard_train_state(ckpts.restore(ts), mesh)
        log(f"resumed {opts.run_dir} at iteration {first(ts.iteration)} ({first(ts.env_steps)} env steps)")
    return ts


def warm_up(env, cfg: TrainConfig, opts: RunOptions, ts, primary: bool, warmup, log, notes=(), compiles=None,
            shared=None):
    """A fresh run's config.json, its first line (then the lines of `notes`) and the warm-up (random actions into
    the buffer), whose compile figures (and Warp's kernel cache before and after) go into `compiles`. `shared`
    (a ChunkProgram of Trainer.chunk): the warm-up runs in the training chunk's program, waited for here,
    instead of its own."""
    compiles = {} if compiles is None else compiles
    members, run_dir = opts.members, opts.run_dir
    if primary:
        options = {"save_buffer": opts.save_buffer, "impl": choose_impl(cfg.task, opts.impl)[0]}
        if members:
            options["population"] = {"alphas": [a for a, _ in members], "seeds": [s for _, s in members]}
        checkpoint.write_config(run_dir, cfg, options)
    b = budget(cfg, env.episode_length)
    how = f"alpha={cfg.alpha}" if cfg.disturbance_mode == "internal" else "external, alpha 1 in training"
    if members:
        how = f"population of {len(members)} (alpha, seed): {', '.join(member_name(*m) for m in members)}"
    log(f"{cfg.task} {cfg.algo} {how}, {cfg.schedule}: {cfg.iterations} iterations, {b['pro_env_steps']:,} "
        f"protagonist and {b['adv_env_steps']:,} adversary env steps, {b['pro_updates']:,}+"
        f"{b['adv_updates']:,} updates{' per member' if members else ''}, into {run_dir}, on {device_name()}")
    for note in notes:
        log(note)
    if shared is not None:
        return shared.warm_up(ts, cfg, members, log, compiles)
    tally = compile_cache.Tally()

    def run():
        with tally:
            return jax.jit(warmup, donate_argnums=0)(ts)

    return timed_warm_up(run, members, log, compiles, lambda: f"its compile included ({tally.describe()})",
                         tally.record)


def timed_warm_up(run, members, log, compiles: dict, how, record):
    """Runs the warm-up (`run()`: the warmed TrainState) and logs its line, ending in `how()`, and what it did to
    Warp's kernel cache; `compiles` keeps `record(seconds)` and the kernel cache's counts."""
    t0, before = time.perf_counter(), compile_cache.warp_kernel_modules()
    ts = jax.block_until_ready(run())
    seconds, after = time.perf_counter() - t0, compile_cache.warp_kernel_modules()
    log(f"warmup: {first(ts.env_steps):,} random env steps{' per member' if members else ''} in {seconds:.1f} s, "
        f"{how()}")
    warp_line = compile_cache.describe_warp_cache(before, after)
    if warp_line:
        log(warp_line)
    compiles["warmup"] = record(seconds)
    if after:
        compiles["warp_kernels"] = {"dir": after[0], "modules_before": before[1] if before else 0,
                                    "modules_after": after[1]}
    return ts


class ChunkProgram:
    """The training chunk's background compile, waited for once (`wait`: logs its compile line). Where the
    program is Trainer.chunk (one compile of the physics, networks and replay for the warm-up and training), it
    runs the warm-up (`warm_up`: called with the warm-up rollouts left), and calling this object runs a
    training chunk (none left)."""

    def __init__(self, future, clock_start: float, per_call: int, checks: bool = False):
        self.future, self.clock_start, self.per_call, self.program = future, clock_start, per_call, None
        self.checks = checks  # the program runs the target check too (Trainer.check)
        self.none_left = jax.numpy.int32(0)
        self.rates = None  # the target check's rates of the last chunk, where the program runs the check too

    def wait(self, log, compiles: dict, warm: bool):
        """The compiled program, once compiled; logs its compile line (with the moment training starts, unless
        the warm-up comes first)."""
        if self.program is None:
            t0 = time.perf_counter()
            self.program, seconds, tally = self.future.result()
            waited = time.perf_counter() - t0
            runs = [w for w, on in (("the warm-up", warm), ("the target check", self.checks)) if on]
            note = f"; it runs {' and '.join(runs)} too" if runs else ""
            log(f"compiled the training chunk in {seconds:.1f} s ({tally.describe()}{note}; {waited:.1f} s waited "
                f"for it){'' if warm else self.starts(compiles)}")
            compiles["chunk"] = tally.record(seconds)
        return self.program

    def starts(self, compiles: dict) -> str:
        ready = time.perf_counter() - self.clock_start
        compiles["training_starts_s"] = ready  # from clock_start (train.py: the process's start) to the first chunk
        began = compiles.get("startup", {}).get("compile_started_s")
        return f"; training starts {ready:.1f} s after the start" + (
            f" (its compile began at {began:.1f} s)" if began is not None else "")

    def warm_up(self, ts, cfg: TrainConfig, members, log, compiles: dict):
        if not cfg.warmup_rollouts:  # none: nothing to run before training
            self.wait(log, compiles, warm=False)
            return ts
        program = self.wait(log, compiles, warm=True)

        def run(ts=ts):
            for left in range(cfg.warmup_rollouts, 0, -self.per_call):
                ts = program(ts, jax.numpy.int32(left))[0]
            return ts

        return timed_warm_up(run, members, log, compiles,
                             lambda: f"in the training chunk's program{self.starts(compiles)}",
                             lambda seconds: {"seconds": seconds, "in_chunk": True})

    def __call__(self, ts):
        if not self.checks:
            return self.program(ts, self.none_left)
        ts, metrics, self.rates = self.program(ts, self.none_left)  # the chunk ran the target check too
        return ts, metrics


# ---- the chunk loop ---------------------------------------------------------------------------------------------
@dataclasses.dataclass
class _Loop:
    """What the chunk loop writes to: the run's metrics rows, metrics.jsonl, TensorBoard and the log."""

    cfg: TrainConfig
    opts: RunOptions
    env: object
    log: object
    primary: bool
    jsonl: object
    writer: object
    history: list = dataclasses.field(default_factory=list)

    def record(self, metrics, per_member: list, checked: list, secs: float, rate: float) -> None:
        """One chunk's rows (the check's fields on its last), written and, unless quiet, printed."""
        members, quiet = self.opts.members, self.opts.quiet
        last = self.cfg.iterations_per_chunk - 1
        for j in range(self.cfg.iterations_per_chunk):
            for i, m in enumerate(per_member):
                row = {k: float(np.asarray(v)[j]) for k, v in m.items()}
                row.update(chunk_seconds=secs, steps_per_s=rate, **(checked[i] if j == last else {}))
                prefix = ""
                if members:
                    row.update(member=i, alpha=members[i][0], seed=members[i][1])
                    prefix = f"{member_name(*members[i])}/"
                self.history.append(row)
                self.jsonl.write(json.dumps(row) + "\n")
                for k, v in row.items() if self.primary else ():
                    if v is not None:
                        self.writer.add_scalar(prefix + k, v, int(row["env_steps"]))
                if not quiet and not members:
                    self.log(format_line(row, rate, self.env.episode_length))
            if not quiet and members:
                self.log(format_population_line({k: np.asarray(v)[:, j] for k, v in metrics.items()}, rate))
        self.jsonl.flush()


class TimeBudget:
    """RunOptions.time_limit as a bound on the process's wall-clock: seconds since `clock_start` (a
    time.perf_counter() value; train.py passes its process's start, so imports, compilation and the warm-up
    count). A chunk starts only if the longest chunk so far (training, target check, checkpoint and exports)
    would end within the limit; the first one only if the limit has not passed yet. limit None: no bound."""

    def __init__(self, limit: float | None, clock_start: float, clock=time.perf_counter):
        self.limit, self.clock_start, self.clock = limit, clock_start, clock
        self.longest = 0.0

    def elapsed(self) -> float:
        return self.clock() - self.clock_start

    def allows_next(self) -> bool:
        return self.limit is None or self.elapsed() + self.longest <= self.limit

    def record(self, seconds: float):
        """One chunk's whole duration, from its start to its exports."""
        self.longest = max(self.longest, seconds)

    def stop_message(self, iteration: int, run_dir: str) -> str:
        why = ("the next chunk would end past it" if self.elapsed() <= self.limit
               else f"{self.elapsed():.0f} s have passed")
        return (f"time limit of {self.limit:g} s from the start reached after iteration {iteration} ({why}); "
                f"continue with --resume {run_dir}")


def run_chunks(loop: _Loop, ts, chunk, ckpts, watch, clock_start: float):
    """Trains chunk after chunk until the run's last iteration, opts.max_chunks, opts.time_limit (TimeBudget,
    seconds since `clock_start`) or (with opts.stop_at_target) the target; checkpoints and exports after each.
    Returns the last TrainState."""
    cfg, opts, log = loop.cfg, loop.opts, loop.log
    members, run_dir = opts.members, opts.run_dir
    n_members = len(members) if members else 1
    budget_left = TimeBudget(opts.time_limit, clock_start)
    ran = 0
    for _ in range(first(ts.iteration) // cfg.iterations_per_chunk, cfg.iterations // cfg.iterations_per_chunk):
        if opts.max_chunks is not None and ran >= opts.max_chunks:
            break
        if not budget_left.allows_next():
            log(budget_left.stop_message(first(ts.iteration), run_dir))
            break
        steps_before, t0 = first(ts.env_steps), time.perf_counter()
        ts, metrics = chunk(ts)
        metrics = jax.device_get(metrics)
        secs = time.perf_counter() - t0
        rate = (first(ts.env_steps) - steps_before) * n_members / secs
        per_member = [metrics] if not members else [jax.tree.map(lambda x: x[i], metrics) for i in range(n_members)]
        check_finite(ts, per_member, members, run_dir)
        checked = watch(ts) if watch else [{}] * n_members
        loop.record(metrics, per_member, checked, secs, rate)
        if watch and not opts.quiet:
            log(format_check_line(checked, watch.episodes, cfg.target_alpha))
        ckpts.save(first(ts.iteration), ts)
        if loop.primary:
            export_all(run_dir, ts, cfg, loop.env, members)
        interrupts.raise_pending()  # a Ctrl-C lost in a callback during the chunk: the checkpoint above is kept
        budget_left.record(time.perf_counter() - t0)
        ran += 1
        if opts.stop_at_target and watch is not None and watch.all_reached:
            log(f"target reached after iteration {first(ts.iteration)}; stopped (--stop-at-target)")
            break
    return ts


class Trained(NamedTuple):
    """What train() returns."""

    state: Any  # the final TrainState (a population's: every leaf with a leading member axis)
    history: list  # the per-iteration metrics rows of this invocation
    env: Any  # the env it trained on
    trainer: Any  # advjax.types.Trainer: the run's pure functions
    compiles: dict  # per program (warmup, chunk, check): seconds and advjax.run.compile_cache.Tally's fields


def train(cfg: TrainConfig, opts: RunOptions, log=print) -> Trained:
    """Runs (or, with opts.resume, resumes) training into opts.run_dir; returns a Trained (final TrainState,
    per-iteration metrics rows, env, trainer). See RunOptions for devices, impl, members and the target check
    (whose time counts from opts.clock_start, default this call). The training chunk compiles in the background
    from the start and runs the warm-up and the target check too where it can (Trainer.chunk, Trainer.check),
    else the target check compiles beside the first chunk (compile_in_background)."""
    clock_start = time.perf_counter() if opts.clock_start is None else opts.clock_start
    startup = {"train_called_s": time.perf_counter() - clock_start}  # where the time before the compile goes
    env, physics_line = make_env(cfg, opts)
    startup["env_built_s"] = time.perf_counter() - clock_start
    trainer, mesh, (init, warmup, train_chunk, shared_chunk) = make_programs(env, cfg, opts, log)
    ckpts = checkpoint.Checkpoints(opts.run_dir, include_buffer=opts.save_buffer, config=cfg)  # saved by every process
    primary = jax.process_index() == 0  # several hosts: only process 0 writes config, metrics and policies
    if jax.process_count() > 1:  # every process has checked the run directory before process 0 writes
        multihost_utils.sync_global_devices("advjax train: run directory checked")
    members = opts.members
    if opts.resume and ckpts.latest_step() is None:  # stopped before its first checkpoint: nothing to lose
        log(f"{opts.run_dir} has no checkpoint yet; training it from the beginning with its saved config")
        opts = dataclasses.replace(opts, resume=False)
    startup["programs_built_s"] = time.perf_counter() - clock_start
    ts = initial_state(cfg, opts, ckpts, mesh, init, log)
    startup["state_ready_s"] = time.perf_counter() - clock_start
    if opts.resume and primary:  # the run's end as this invocation extends it; no row past the checkpoint
        checkpoint.record_iterations(opts.run_dir, cfg.iterations)
        checkpoint.trim_metrics(os.path.join(opts.run_dir, "metrics.jsonl"), first(ts.iteration))
    compiled_for = shapes_of(ts)
    watch = None
    if shared_chunk is not None:  # one program for the warm-up and the training chunks
        jobs = [(jax.jit(shared_chunk, donate_argnums=0), (compiled_for, jax.numpy.int32(0)))]
    else:
        jobs = [(jax.jit(train_chunk, donate_argnums=0), (compiled_for,))]
    in_chunk = trainer.check is not None  # the check runs in the chunk's program (Trainer.chunk)
    if opts.target_episodes:
        watch = TargetWatch(env, cfg, opts.target_episodes, len(members) if members else 1, bool(members),
                            clock_start, None if opts.quiet else log)
        if not in_chunk:
            jobs.append((watch.check, check_args(compiled_for)))
    what = ("the training chunk" + (" (it runs the target check too)" if in_chunk else "")
            + (" and the target check" if watch and not in_chunk else ""))
    compiling_note = f"compiling {what} in the background ({compile_cache.describe()})"
    compiling = compile_in_background(jobs)
    startup["compile_started_s"] = time.perf_counter() - clock_start
    # what each program's compile cost, for summary.json; "startup": seconds from clock_start (train.py: the
    # process's start, its imports included) to train()'s call, the env built, the programs built (traced
    # nothing yet), the initial state (its init compiled and run, or restored) and the background compile begun
    compiles = {"startup": startup}
    program = ChunkProgram(compiling[0], clock_start, cfg.iterations_per_chunk * training.make_plan(cfg).rollouts,
                           checks=in_chunk)
    if in_chunk:
        watch.in_chunk(program, trainer.check.episodes)
        compiles["check"] = {"in_chunk": True}
    if not opts.resume:
        ts = warm_up(env, cfg, opts, ts, primary, warmup, log, (physics_line, compiling_note), compiles,
                     program if shared_chunk is not None else None)
    else:
        log(physics_line)
        log(compiling_note)
    compiled = program.wait(log, compiles, warm=False)  # logged already where it ran the warm-up
    chunk = program if shared_chunk is not None else compiled
    if shapes_of(ts) != compiled_for:  # the warm-up changed a weak type or a layout: compile for what it made
        t0 = time.perf_counter()
        chunk = jax.jit(train_chunk, donate_argnums=0).lower(ts).compile()
        log(f"the warm-up changed the state's types; compiled the training chunk again in "
            f"{time.perf_counter() - t0:.1f} s")
        if watch:  # train_chunk runs no check: the check's own program, compiled on first use
            watch.compiled, watch.rates_from = None, None
            compiles.pop("check", None)
    elif watch and not in_chunk:
        watch.compiled = compiling[1]
    if watch:
        watch.compiles = compiles
    writer = SummaryWriter(opts.run_dir) if primary else None
    metrics = os.path.join(opts.run_dir, "metrics.jsonl") if primary else os.devnull
    with open(metrics, "a" if opts.resume else "w") as jsonl:  # a fresh start drops rows of no checkpoint
        loop = _Loop(cfg, opts, env, log, primary, jsonl, writer)
        ts = run_chunks(loop, ts, chunk, ckpts, watch, clock_start)
    if primary:
        writer.close()
        if exports_missing(opts.run_dir, members):  # no chunk ran (a finished run, a time limit): from the checkpoint
            export_all(opts.run_dir, ts, cfg, env, members)
    return Trained(ts, loop.history, env, trainer, compiles)


# ---- after training -------------------------------------------------------------------------------------------
def check_episodes(trainer, opts: RunOptions) -> int:
    """The target check's episodes per condition: what its chunk rows hold where the chunk runs it
    (trainer.check), else opts.target_episodes."""
    return trainer.check.episodes if trainer.check is not None else opts.target_episodes


def run(cfg: TrainConfig, opts: RunOptions, log=print) -> dict:
    """train(), then summary.json, the evaluation of opts.eval_episodes, and the final lines; returns the
    summary."""
    members = opts.members
    t0 = time.perf_counter()
    previous = read_summary(opts.run_dir) if opts.resume else None
    ts, history, env, trainer, compiles = train(cfg, opts, log)
    summary = run_summary(history, members or [(cfg.alpha, cfg.seed)], first(ts.iteration),
                          first(ts.env_steps), time.perf_counter() - t0, check_episodes(trainer, opts), previous)
    summary["compiles"] = compiles
    if jax.process_index() == 0:  # several hosts: process 0 writes, as for metrics
        replace_file(os.path.join(opts.run_dir, "summary.json"), json.dumps(summary, indent=1))  # whole, as exports
    if opts.eval_episodes:
        evaluate_after_training(env, trainer, ts, cfg, members, opts.eval_episodes, opts.run_dir)
    if members:
        for m in summary["members"]:
            print(f"{m['name']}: time to target {seconds_or_never(m['time_to_target_s'])}")
    print("\n".join(final_lines(summary, cfg, opts.run_dir, population=bool(members))))
    return summary
